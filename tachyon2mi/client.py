"""The ``tachyon2mi`` command's first step: hand the command line to a warm render server.

A process of ours pays ~0.5 s to import Mitsuba and Dr.Jit and more before its first frame;
a caller that runs the program many times (Sage, VMD scripts, shell loops, a test suite)
pays it once when each run is forwarded to a server that already has them loaded
(:mod:`tachyon2mi.server`, which forks one worker per request).  This module is that
forwarder.  It imports neither numpy nor Mitsuba (only small parts of the standard
library), so its own start-up stays at a few milliseconds above Python's.

What it hands over, so that the worker renders exactly what an in-process run would:
``argv`` (with ``argv[0]``: the program name decides the Tachyon-compatible mode), the
open file descriptors 0, 1 and 2 themselves (``SCM_RIGHTS``, so output goes straight to
the caller's terminal, pipe or file, never mixed with another client's, and ``isatty`` is
exact; their terminal flags and the text layers' encodings are sent as well), the working
directory as a descriptor, the umask and the whole environment.  Ctrl-C (and SIGTERM,
SIGHUP, SIGQUIT, SIGTSTP/SIGCONT) are forwarded to the worker; the exit status comes back,
a worker killed by a signal kills the client with the same signal.

The server is started on first use, one per user and *start-up identity*
(:func:`identity`: interpreter, package folder, the environment variables read while
Mitsuba, Dr.Jit and libLLVM start, resource limits, CPU affinity, niceness), with its
UNIX socket in a folder only the user can open (:func:`socket_dir`).  Where it cannot
be used the command runs in this process with one warning on stderr (none in the
Tachyon-compatible mode, whose stderr stays silent).  ``TACHYON2MI_SERVER=off`` or ``--no-server``
always run in-process; ``TACHYON2MI_SERVER=require`` fails instead of falling back (for
CI).  ``--server status|stop`` is answered by :func:`server_command`.
"""
from __future__ import annotations

import _socket as socket      # the C module: `socket` adds ~4 ms of enum classes
import errno
import os
import struct
import sys
import time
import zlib

PROTOCOL = b"tachyon2mi-server-1"
ENV_MODE = "TACHYON2MI_SERVER"          # on (default) | off | require
ENV_DIR = "TACHYON2MI_SERVER_DIR"       # the socket folder (default: see socket_dir)
ENV_IDLE = "TACHYON2MI_SERVER_IDLE"     # seconds without a request before the server exits
ENV_MAX_RSS = "TACHYON2MI_SERVER_MAX_RSS"   # MB the idle server may hold (default 500)
OFF = ("off", "0", "no", "false")
PKG_DIR = os.path.dirname(os.path.abspath(__file__))
# Read once while the server starts (by Python, Dr.Jit, Mitsuba, libLLVM, the LLVM
# guard, the BLAS): a client whose values differ needs a server of its own.
STARTUP_PREFIXES = ("PYTHON", "DRJIT", "MI_", "MITSUBA", "LD_", "LLVM", "OMP_", "OPENBLAS",
                    "MKL_", "CUDA", "NVIDIA", "TACHYON2MI_LLVM", ENV_IDLE, ENV_MAX_RSS)
# (PATH is not among them: it changes with every virtual environment or pyenv shim, and
# only the libLLVM guard's last resort, a bare ``ldconfig``, would look it up.)
STARTUP_NAMES = ("HOME", "TMPDIR", "LANG", "LC_ALL", "LC_CTYPE", "XDG_CACHE_HOME")
# Commands that need no renderer: run in-process rather than start a server for them.
LIGHT_FLAGS = ("-h", "--help", "-help", "--version", "-version", "--check")
START_TIMEOUT_S = 180.0     # a server's imports and warm-up, on a loaded machine
ANSWER_TIMEOUT_S = 60.0     # a running server's first answer to a request
RETRY_AFTER_S = 60.0        # after a failed start, fall back without trying again for this long
FORWARDED = ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT")


class Unavailable(Exception):
    """The server cannot serve this run: render in-process (with one warning)."""


class Declined(Exception):
    """The server says this environment is rendered in-process (no warning: nothing is wrong
    with the server; the in-process run reports what it finds itself)."""


# --------------------------------------------------------------------------- where and who


def socket_dir(env=os.environ) -> str:
    """The user's private folder for sockets (created 0700): ``$TACHYON2MI_SERVER_DIR``, else
    ``$XDG_RUNTIME_DIR/tachyon2mi``, else ``/tmp/tachyon2mi-UID``.  Raises
    :class:`Unavailable` when it exists but another user could reach into it."""
    d = env.get(ENV_DIR)
    if not d:
        run = env.get("XDG_RUNTIME_DIR")
        if run and os.path.isdir(run) and _private(run):
            d = os.path.join(run, "tachyon2mi")
        else:
            d = os.path.join(env.get("TMPDIR") or "/tmp", f"tachyon2mi-{os.getuid()}")
    try:
        os.mkdir(d, 0o700)
    except FileExistsError:
        pass
    except OSError as e:
        raise Unavailable(f"cannot create {d}: {e.strerror}") from None
    if not _private(d):
        raise Unavailable(f"{d} is not a folder of this user's with mode 0700")
    return d


def _private(d: str) -> bool:
    import stat
    try:
        st = os.lstat(d)
    except OSError:
        return False
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o077


def identity(env=os.environ) -> str:
    """What a server's start-up depends on, as text (its CRC names the socket)."""
    import resource
    limits = [resource.getrlimit(getattr(resource, n)) for n in
              ("RLIMIT_AS", "RLIMIT_DATA", "RLIMIT_FSIZE", "RLIMIT_NOFILE", "RLIMIT_STACK",
               "RLIMIT_CPU", "RLIMIT_CORE") if hasattr(resource, n)]
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = []
    fields = [PROTOCOL.decode(), sys.executable, sys.version, PKG_DIR,
              sys.getfilesystemencoding(), sys.getfilesystemencodeerrors(), repr(limits),
              repr(cpus), str(os.getpriority(os.PRIO_PROCESS, 0)), str(os.getuid())]
    fields += sorted(f"{k}={v}" for k, v in env.items()
                     if k.startswith(STARTUP_PREFIXES) or k in STARTUP_NAMES)
    return "\n".join(fields)


def paths(env=os.environ, ident=None) -> dict:
    """The socket, lock, log, status and start-failure files of this identity's server."""
    ident = identity(env) if ident is None else ident
    raw = ident.encode("utf-8", "surrogateescape")
    name = f"{zlib.crc32(raw):08x}{zlib.adler32(raw):08x}"
    d = socket_dir(env)
    return {k: os.path.join(d, f"{name}.{k}") for k in ("sock", "lock", "log", "status", "failed")}


# --------------------------------------------------------------------------- the wire


def pack(fields) -> bytes:
    """Length-prefixed byte strings: the request's and the status file's framing."""
    out = [struct.pack("!I", len(fields))]
    for f in fields:
        f = f if isinstance(f, bytes) else str(f).encode("utf-8", "surrogateescape")
        out += [struct.pack("!I", len(f)), f]
    body = b"".join(out)
    return struct.pack("!I", len(body)) + body


def unpack(body: bytes) -> list:
    n, = struct.unpack_from("!I", body, 0)
    pos, fields = 4, []
    for _ in range(n):
        k, = struct.unpack_from("!I", body, pos)
        fields.append(body[pos + 4:pos + 4 + k])
        pos += 4 + k
    if pos != len(body):
        raise ValueError("trailing bytes in a request")
    return fields


def _stream_info(stream) -> str:
    """encoding, errors, line buffering, write-through of a standard stream ('' if closed)."""
    if stream is None:
        return ""
    return "\t".join((stream.encoding, stream.errors or "strict",
                      str(int(bool(getattr(stream, "line_buffering", False)))),
                      str(int(bool(getattr(stream, "write_through", False))))))


def request_fields(argv, ident: str):
    """(fields, fds) of one run: what :func:`tachyon2mi.server` needs to repeat this process."""
    fds, present, ttys = [], "", ""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            present += "0"
            ttys += "0"
            continue
        fds.append(fd)
        present += "1"
        ttys += "1" if os.isatty(fd) else "0"
    cwd = os.open(".", os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    fds.append(cwd)
    umask = os.umask(0o022)
    os.umask(umask)
    env = [k + b"=" + v for k, v in os.environb.items()]
    fields = [PROTOCOL, ident, present, ttys, str(umask), str(os.getpid()),
              _stream_info(sys.stdin), _stream_info(sys.stdout), _stream_info(sys.stderr),
              str(len(argv))] + [os.fsencode(a) for a in argv] + env
    return fields, fds


# --------------------------------------------------------------------------- one run


def _connect(path: str):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.connect(path)
        return s
    except (FileNotFoundError, ConnectionRefusedError):
        s.close()
        return None
    except OSError as e:
        s.close()
        raise Unavailable(f"cannot connect to {path}: {e.strerror or e}") from None


def _spawn(p: dict, lock_fd: int) -> int:
    """Start a server for this identity; it inherits the start lock as fd 3 and lets go of
    it once it listens (or fails)."""
    import fcntl
    if lock_fd == 3:
        lock_fd = fcntl.fcntl(lock_fd, fcntl.F_DUPFD_CLOEXEC, 4)
    boot = ("import sys; sys.path[:] = [p for p in sys.path if p not in ('', '.')]; "
            "sys.path.insert(0, sys.argv[1]); from tachyon2mi import server; "
            "raise SystemExit(server.main(sys.argv[2:]))")
    argv = [sys.executable, "-c", boot, os.path.dirname(PKG_DIR), "--socket", p["sock"],
            "--lock-fd", "3", "--package", PKG_DIR]
    actions = [(os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0),
               (os.POSIX_SPAWN_OPEN, 1, p["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600),
               (os.POSIX_SPAWN_DUP2, 1, 2),
               (os.POSIX_SPAWN_DUP2, lock_fd, 3)]
    try:
        return os.posix_spawn(sys.executable, argv, dict(os.environ), file_actions=actions,
                              setsid=True)
    except OSError as e:
        raise Unavailable(f"cannot start the server: {e.strerror or e}") from None


def _start(p: dict):
    """Connect to this identity's server, starting it if none listens; waits while another
    client or the server itself holds the start lock.  Returns a connected socket."""
    import fcntl
    deadline = time.monotonic() + START_TIMEOUT_S
    child = None
    while True:
        s = _connect(p["sock"])
        if s is not None:
            return s
        if child is not None:
            pid, status = os.waitpid(child, os.WNOHANG)
            if pid:
                _record_failure(p, f"the server exited while starting ({_status_text(status)}; "
                                   f"see {p['log']})")
        fd = os.open(p["lock"], os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                got = True
            except BlockingIOError:
                got = False             # a server is starting (it holds the lock)
            if got:
                s = _connect(p["sock"])
                if s is not None:
                    return s
                if child is not None:   # ours let go of the lock without listening
                    _record_failure(p, f"the server did not start (see {p['log']})")
                _check_recent_failure(p)
                try:
                    os.unlink(p["sock"])          # stale: nothing listens on it
                except FileNotFoundError:
                    pass
                child = _spawn(p, fd)
        finally:
            os.close(fd)
        if time.monotonic() > deadline:
            raise Unavailable(f"the server did not start within {START_TIMEOUT_S:.0f} s")
        time.sleep(0.01)


def _record_failure(p: dict, reason: str) -> None:
    try:
        with open(p["failed"], "w") as fh:
            fh.write(reason)
    except OSError:
        pass
    raise Unavailable(reason)


def _check_recent_failure(p: dict) -> None:
    try:
        st = os.stat(p["failed"])
        if time.time() - st.st_mtime < RETRY_AFTER_S:
            with open(p["failed"]) as fh:
                raise Unavailable(fh.read().strip() + " (not retried for a minute)")
    except FileNotFoundError:
        pass


def _status_text(status: int) -> str:
    if os.WIFSIGNALED(status):
        return f"signal {os.WTERMSIG(status)}"
    return f"exit status {os.WEXITSTATUS(status)}"


class _Relay:
    """Signals that arrive while a worker renders go to the worker."""

    def __init__(self):
        import signal
        self.signal = signal
        self.pid = None
        self.pending = []
        self.stop_pending = False
        self.old = {}
        for name in FORWARDED + ("SIGTSTP", "SIGCONT"):
            sig = getattr(signal, name, None)
            if sig is not None:
                self.old[sig] = signal.signal(sig, self.handle)

    def handle(self, sig, frame):
        s = self.signal
        if sig == getattr(s, "SIGTSTP", None):
            if self.pid is None:
                # the worker is not known yet: stopping now would leave it rendering while we
                # sleep, so stop together once its pid arrives (:meth:`started`)
                self.stop_pending = True
                return
            self._stop()
            return
        if sig == getattr(s, "SIGCONT", None):
            s.signal(s.SIGTSTP, self.handle)
        self.send(sig)

    def _stop(self):
        s = self.signal
        self.send(s.SIGSTOP)
        s.signal(s.SIGTSTP, s.SIG_DFL)
        os.kill(os.getpid(), s.SIGTSTP)        # stop ourselves as the shell expects

    def send(self, sig):
        if self.pid is None:
            self.pending.append(sig)
            return
        try:
            os.kill(self.pid, sig)
        except ProcessLookupError:
            pass

    def started(self, pid: int):
        self.pid = pid
        for sig in self.pending:
            self.send(sig)
        self.pending = []
        if self.stop_pending:
            self.stop_pending = False
            self._stop()

    def restore(self):
        for sig, h in self.old.items():
            self.signal.signal(sig, h)


def _serve(s, argv, ident: str) -> int:
    """Send one run over ``s``; returns its exit status (raises Unavailable/Declined)."""
    fields, fds = request_fields(argv, ident)
    data = pack(fields)
    relay = _Relay()
    try:
        try:
            sent = s.sendmsg([data], [(socket.SOL_SOCKET, socket.SCM_RIGHTS,
                                       struct.pack(f"{len(fds)}i", *fds))])
            if sent < len(data):
                s.sendall(data[sent:])
        except (BrokenPipeError, ConnectionResetError):
            pass                               # answered before it read: a restart, say
        except OSError as e:
            raise Unavailable(f"cannot send the request: {e.strerror or e}") from None
        finally:
            os.close(fds[-1])                  # the working directory's descriptor
        s.settimeout(ANSWER_TIMEOUT_S)
        buf = b""
        while True:
            try:
                chunk = s.recv(4096)
            except TimeoutError:
                raise Unavailable(f"no answer within {ANSWER_TIMEOUT_S:.0f} s") from None
            except OSError as e:
                chunk = b""
                if e.errno not in (errno.ECONNRESET,):
                    raise Unavailable(f"lost the server: {e.strerror or e}") from None
            if not chunk:
                if relay.pid is None:          # an idle server exiting as we came, say
                    raise _Restart("the server closed the connection")
                return _orphaned(relay.pid)
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                kind, _, rest = line.partition(b" ")
                if kind == b"P":
                    relay.started(int(rest))
                    s.settimeout(None)         # a render may take hours
                elif kind == b"X":
                    return int(rest)
                elif kind == b"K":
                    _die_by(int(rest), relay)
                    return 128 + int(rest)
                elif kind == b"R":
                    raise _Restart("the server kept asking for a restart")
                elif kind == b"D":
                    raise Declined(rest.decode("utf-8", "replace"))
                else:                          # E, or anything this client does not know
                    raise Unavailable(rest.decode("utf-8", "replace") or "bad answer")
    finally:
        relay.restore()


class _Restart(Exception):
    """Try again from the start: the installed package changed (the old server stops, a new
    one is started), or the server closed the connection unanswered (it was exiting)."""


def _die_by(sig: int, relay: _Relay) -> None:
    """The worker was killed by ``sig``: so is this process, as an in-process run would be."""
    relay.restore()
    s = relay.signal
    sys.stdout.flush()
    s.signal(sig, s.SIG_DFL)
    os.kill(os.getpid(), sig)


def _orphaned(pid: int) -> int:
    """The server went away mid-render: wait for the worker, then report an unknown end."""
    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        except PermissionError:
            break
        time.sleep(0.05)
    sys.stderr.write("tachyon2mi: error: the render server stopped during the render; "
                     "its exit status is unknown\n")
    return 1


# --------------------------------------------------------------------------- the command


def tachyon_mode(argv, env=os.environ) -> bool:
    """The Tachyon-compatible mode, whose stderr stays silent: the rule of
    :func:`tachyon2mi.compat.wanted` (run as ``tachyon``, ``--tachyon-compat``, or
    ``$TACHYON2MI_COMPAT``), repeated here without its imports (a test keeps them equal)."""
    name = os.path.basename(argv[0] if argv else "")
    if name.lower().endswith(".exe"):
        name = name[:-4]
    return (name == "tachyon" or "--tachyon-compat" in argv[1:]
            or env.get("TACHYON2MI_COMPAT", "").strip() not in ("", "0"))


def _mode(argv, env) -> str:
    """off, require or on, from the environment and ``--no-server``/``--server``."""
    for a in argv[1:]:
        if a == "--":
            break
        if a == "--no-server" or a == "--server" or a.startswith("--server="):
            return "off"
    mode = env.get(ENV_MODE, "on").strip().lower()
    if mode in OFF:
        return "off"
    return "require" if mode == "require" else "on"


def run(argv=None, mode: str = "on") -> int:
    """Forward ``argv`` to the server; returns the exit status, or None for "in-process".
    Raises :class:`Unavailable` or :class:`Declined` when the server cannot take it."""
    argv = list(sys.argv if argv is None else argv)
    if not hasattr(socket, "AF_UNIX") or not hasattr(os, "posix_spawn"):
        raise Declined("no UNIX sockets here")
    ident = identity()
    p = paths(ident=ident)
    light = mode != "require" and (len(argv) < 2 or any(a in LIGHT_FLAGS for a in argv[1:]))
    why = ""
    for _ in range(3):
        s = _connect(p["sock"])
        if s is None:
            if light:
                return None
            s = _start(p)
        try:
            return _serve(s, argv, ident)
        except _Restart as e:
            why = str(e)
            continue
        finally:
            s.close()
    raise Unavailable(why)


def _in_process() -> int:
    if sys.flags.no_site:        # started with -S (the Sage launcher): Mitsuba needs site-packages
        import site
        site.main()
    from .cli import console_main
    return console_main()


def main() -> int:
    """The ``tachyon2mi`` console script and ``python -m tachyon2mi``."""
    mode = _mode(sys.argv, os.environ)
    if mode == "off":
        return _in_process()
    try:
        rc = run(mode=mode)
    except Declined:
        rc = None
    except Unavailable as e:
        if mode == "require":
            sys.stderr.write(f"tachyon2mi: error: render server unavailable: {e} "
                             f"({ENV_MODE}=require)\n")
            return 1
        if not tachyon_mode(sys.argv):
            sys.stderr.write(f"tachyon2mi: warning: render server unavailable ({e}); "
                             f"rendering in this process\n")
            sys.stderr.flush()
        rc = None
    except KeyboardInterrupt:
        sys.stderr.write("tachyon2mi: interrupted\n")
        return 130
    if rc is None:
        return _in_process()
    return rc


# --------------------------------------------------------------------------- --server


def server_command(action: str, out=None) -> int:
    """``--server status``: one line per server of this user (``*``: the one this environment
    uses); ``--server stop``: stop them all (running renders finish first)."""
    import json
    import signal
    out = out or sys.stdout
    try:
        mine = paths()
    except Unavailable as e:
        print(f"tachyon2mi: error: {e}", file=sys.stderr)
        return 1
    d = os.path.dirname(mine["sock"])
    found = 0
    for name in sorted(os.listdir(d)):
        if not name.endswith(".status"):
            continue
        path = os.path.join(d, name)
        try:
            with open(path) as fh:
                st = json.load(fh)
        except (OSError, ValueError):
            continue
        sock = path[:-len(".status")] + ".sock"
        alive = _alive(st.get("pid"), sock)
        if not alive:                          # a server that died without tidying up
            try:
                os.unlink(path)
                s = _connect(sock)
                if s is None:
                    os.unlink(sock)
                else:
                    s.close()
            except (OSError, Unavailable):
                pass
            continue
        found += 1
        star = "*" if sock == mine["sock"] else " "
        if action == "stop":
            os.kill(st["pid"], signal.SIGTERM)
            print(f"{star} stopped pid {st['pid']} ({sock})", file=out)
        else:
            print(f"{star} pid {st['pid']}  up {time.time() - st['started']:.0f} s  "
                  f"{st['requests']} requests  {st['active']} rendering  "
                  f"rss {st['rss_mb']:.0f} MB  idle exit {st['idle_s']:.0f} s  "
                  f"package {st['package']}  {sock}", file=out)
    if not found:
        print(f"no render server running (folder {d})", file=out)
    return 0


def _alive(pid, sock: str) -> bool:
    if not isinstance(pid, int):
        return False
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            if b"tachyon2mi" not in fh.read():
                return False
    except OSError:
        try:
            os.kill(pid, 0)
        except OSError:
            return False
    return os.path.exists(sock)


if __name__ == "__main__":
    raise SystemExit(main())
