"""The render server: Mitsuba and Dr.Jit loaded once, one forked worker per command.

Started by :mod:`tachyon2mi.client` on first use (``python -c ... server.main``, in a session
of its own, stdout/stderr to ``<socket>.log``).  It imports the renderer, selects the CPU
variant, renders a few tiny scenes through the command line (libLLVM, the JIT, Embree,
the plugins, the image writers and their kernels are then warm) and listens on its UNIX
socket.  Each connection is served by a worker forked from this warm parent: the worker
takes the client's file descriptors as its stdin/stdout/stderr, its working directory,
umask, environment and ``sys.argv``, and runs :func:`tachyon2mi.cli.console_main`, the
very function an in-process run ends in; its exit status goes back to the client.  A
fork per request isolates everything that is global to a process (the Mitsuba variant,
Dr.Jit's thread count and kernel flags, ``os.chdir``, ``os.environ``, the memory cap),
so several clients are served at once without sharing state or output.

Dr.Jit's thread pool does not survive ``fork`` (a child has only the forking thread), so
the parent shrinks the pool to no worker threads before it forks and each worker sets
the thread count back (``dr.set_thread_count``), which starts fresh threads.  CUDA does
not survive ``fork`` either: the parent only ever initialises the LLVM backend.

The parent's loop is single-threaded (``poll``): it accepts, forks, reaps (SIGCHLD
through a wakeup pipe), reports exit statuses, and interrupts a worker whose client went
away (SIGINT, then SIGKILL after a grace period).  It exits after ``$TACHYON2MI_SERVER_IDLE``
seconds without a request (default 600), on SIGTERM (``--server stop``) once its workers
are done, when its resident memory exceeds ``$TACHYON2MI_SERVER_MAX_RSS`` MB (default 500)
after a request, and when the package's files change (a fingerprint of their sizes and
mtimes and of the Mitsuba/Dr.Jit installs, taken at every request): that request is
answered "restart" and the client starts a new server.  Where the start-up itself printed
a warning (the libLLVM guard replacing ``$DRJIT_LIBLLVM_PATH``, say) or failed, every
request is declined and runs in-process, where it prints what it must.
"""
from __future__ import annotations

import errno
import io
import json
import os
import select
import signal
import socket
import struct
import sys
import time
import zlib

from . import client as C

IDLE_S = 600.0
MAX_RSS_MB = 500.0
KILL_GRACE_S = 10.0
GONE_GRACE_S = 0.5      # a worker that reported its status is exiting: let it
MAX_WORKERS = 32
# Tiny scenes rendered once at start: spheres, a plane, a triangle mesh, cylinders and a
# light, through every stage of the command line, so that a worker's first frame finds the
# common kernels in the parent's memory.
WARM_SCENE = """BEGIN_SCENE
RESOLUTION {w} {h}
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 6
  CENTER 0 0 -8 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA
BACKGROUND 0.1 0.1 0.2
LIGHT CENTER 4 4 -6 RAD 0.1 COLOR 1 1 1
TEXDEF shiny AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0.3 OPACITY 1 PHONG PLASTIC 0.5
  PHONG_SIZE 30 COLOR 1 0.4 0.2 TEXFUNC 0
SPHERE CENTER -1 0 0 RAD 1 shiny
SPHERE CENTER 1.5 0.5 1 RAD 1 shiny
FCYLINDER BASE -2 -1 0 APEX 2 -1 0 RAD 0.2 shiny
TRI V0 -2 1 1 V1 2 1 1 V2 0 3 1 shiny
PLANE CENTER 0 -1.5 0 NORMAL 0 1 0 TEXTURE AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0
  OPACITY 1 COLOR 0.8 0.8 0.8 TEXFUNC 0
END_SCENE
"""


def fingerprint(package: str, extra=()) -> str:
    """Sizes and mtimes of the package's files and of ``extra`` paths, as one CRC."""
    h = 0
    for root, dirs, files in os.walk(package):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for f in sorted(files):
            if f.endswith((".pyc", ".pyo")):
                continue
            p = os.path.join(root, f)
            try:
                st = os.stat(p)
            except OSError:
                continue
            h = zlib.crc32(f"{p}\0{st.st_size}\0{st.st_mtime_ns}\n".encode("utf-8", "surrogateescape"), h)
    for p in extra:
        try:
            st = os.stat(p)
            h = zlib.crc32(f"{p}\0{st.st_size}\0{st.st_mtime_ns}\n".encode(), h)
        except OSError:
            h = zlib.crc32(f"{p}\0missing\n".encode(), h)
    return f"{h:08x}"


def _installs() -> list:
    """The RECORD files of the Mitsuba and Dr.Jit installs (rewritten by any pip install)."""
    from importlib import metadata
    out = []
    for dist in ("mitsuba", "drjit", "numpy"):
        try:
            files = metadata.distribution(dist).files or []
            out += [str(f.locate()) for f in files if f.name == "RECORD"]
        except metadata.PackageNotFoundError:
            pass
    return out


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


# --------------------------------------------------------------------------- start-up


class Server:
    def __init__(self, sock_path: str, package: str, ident: str):
        self.path = sock_path
        self.package = package
        self.ident = ident
        self.status_path = sock_path[:-len(".sock")] + ".status"
        self.started = time.time()
        self.requests = 0
        self.worker_cpu_s = 0.0      # user + system CPU of the workers that have exited
        self.workers = {}            # pid -> connection
        self.spare = None            # (pid, link) of a worker forked ahead of its request
        self.orphans = {}            # pid -> when its client went away
        self.declined = None         # reason every request runs in-process
        self.stopping = False
        self.last = time.monotonic()
        env = os.environ
        self.idle_s = float(env.get(C.ENV_IDLE) or IDLE_S)
        self.max_rss = float(env.get(C.ENV_MAX_RSS) or MAX_RSS_MB)
        self.threads = None
        self.extra = []
        self.print = lambda *a: print(time.strftime("%H:%M:%S"), *a, flush=True)

    def warm(self) -> None:
        """Import and warm the renderer; sets :attr:`declined` where that cannot be done
        faithfully for every client of this identity."""
        t0 = time.perf_counter()
        try:
            from . import cli, memory, render
            render.LEAN_START = True
            memory.return_freed_memory_promptly()
            said = io.StringIO()
            render.select_variant("llvm_ad_rgb", stream=said)   # before anything loads LLVM
            if said.getvalue():
                self.declined = "start-up warnings: " + said.getvalue().strip()
                return
            import drjit as dr
            self.threads = dr.thread_count()
            import tempfile
            with tempfile.TemporaryDirectory(prefix="t2mi-warm-") as d:
                for name, (w, h) in (("warm.dat", (16, 16)), ("warm2.dat", (24, 8))):
                    with open(os.path.join(d, name), "w") as fh:
                        fh.write(WARM_SCENE.format(w=w, h=h))
                scenes = [os.path.join(d, n) for n in ("warm.dat", "warm2.dat")]
                for ext, extra in ((".ppm", []), (".png", []), (".tga", ["-format", "TARGA"])):
                    rc = cli.main(scenes + ["-o", d + "/", "-V", "--no-progress"] + extra
                                  + (["-format", "PPM"] if ext == ".ppm" else []))
                    if rc != 0:
                        self.declined = f"the warm-up render failed (exit status {rc})"
                        return
            self.extra = _installs()
            dr.set_thread_count(0)       # no pool threads in the parent: see the docstring
        except BaseException as e:       # the in-process run will say what is wrong
            self.declined = f"start-up failed: {type(e).__name__}: {e}"
            return
        finally:
            import gc
            gc.collect()
            gc.freeze()                  # fewer copy-on-write pages in every worker
            self.print(f"warm in {time.perf_counter() - t0:.2f} s, rss {rss_mb():.0f} MB"
                       + (f"; declining: {self.declined}" if self.declined else ""))

    def listen(self, lock_fd) -> socket.socket:
        tmp = f"{self.path}.{os.getpid()}.tmp"
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        s.bind(tmp)
        os.chmod(tmp, 0o600)
        s.listen(64)
        os.rename(tmp, self.path)
        self.inode = os.stat(self.path).st_ino
        s.setblocking(False)
        if lock_fd is not None:
            os.close(lock_fd)            # clients waiting for the start may connect now
        try:
            os.unlink(self.path[:-len(".sock")] + ".failed")
        except FileNotFoundError:
            pass
        return s

    def unlisten(self, s) -> None:
        """Stop taking requests: the socket path goes (if it is still ours), queued
        connections are refused, the next client starts a new server."""
        try:
            if os.stat(self.path).st_ino == self.inode:
                os.unlink(self.path)
        except OSError:
            pass
        s.close()

    def write_status(self) -> None:
        st = {"pid": os.getpid(), "started": self.started, "requests": self.requests,
              "active": len(self.workers), "workers": sorted(self.workers), "rss_mb": rss_mb(), "idle_s": self.idle_s,
              "worker_cpu_s": self.worker_cpu_s,
              "package": self.package, "fingerprint": self.fp, "declined": self.declined}
        tmp = self.status_path + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(st, fh)
        os.replace(tmp, self.status_path)

    # ----------------------------------------------------------------------- the loop

    def serve(self, lock_fd=None) -> int:
        self.fp = fingerprint(self.package, self.extra)
        rd, wr = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        signal.set_wakeup_fd(wr)
        signal.signal(signal.SIGCHLD, lambda *a: None)
        signal.signal(signal.SIGTERM, self._stop)
        signal.signal(signal.SIGINT, self._stop)
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
        lsock = self.listen(lock_fd)
        self.last = time.monotonic()     # idle from now, not from before the warm-up
        self.write_status()
        self.print(f"listening on {self.path} (pid {os.getpid()}, fingerprint {self.fp})")
        poll = select.poll()
        poll.register(rd, select.POLLIN)
        poll.register(lsock, select.POLLIN)
        listening = True
        self.wake = (rd, wr)
        self.lsock = lsock
        while True:
            if self.stopping and listening:
                poll.unregister(lsock)
                self.unlisten(lsock)
                listening = False
            if not listening and self.spare is not None:
                self.spare[1].close()        # it sees the link close and exits
                self.spare = None
            if not listening and not self.workers:
                break
            if listening and self.spare is None and len(self.workers) < MAX_WORKERS:
                self._make_spare()
            now = time.monotonic()
            timeout = None
            if not self.workers:
                timeout = self.last + self.idle_s - now
                if timeout <= 0:
                    self.print(f"idle for {self.idle_s:.0f} s: exiting")
                    self.stopping = True
                    continue
            if self.orphans:
                first = min(t + GONE_GRACE_S if t > 0 else -t + KILL_GRACE_S
                            for t in self.orphans.values()) - now
                timeout = first if timeout is None else min(timeout, first)
            if listening and len(self.workers) >= MAX_WORKERS:
                poll.modify(lsock, 0)
            elif listening:
                poll.modify(lsock, select.POLLIN)
            events = poll.poll(None if timeout is None else max(0, int(timeout * 1000) + 1))
            for fd, ev in events:
                if fd == rd:
                    try:
                        while os.read(rd, 512):
                            pass
                    except BlockingIOError:
                        pass
                elif listening and fd == lsock.fileno():
                    self._accept(lsock, poll)
                else:
                    self._client_gone(fd, poll)
            self._reap(poll)
            self._kill_late()
        try:
            os.unlink(self.status_path)
        except OSError:
            pass
        self.print("stopped")
        return 0

    def _stop(self, *_):
        self.stopping = True

    def _accept(self, lsock, poll) -> None:
        while True:
            try:
                conn, _ = lsock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                if e.errno in (errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM):
                    return
                raise
            self.last = time.monotonic()
            if self.declined:
                _send(conn, b"D " + self.declined.encode("utf-8", "replace")[:2000] + b"\n")
                conn.close()
                continue
            fp = fingerprint(self.package, self.extra)
            if fp != self.fp:
                self.print(f"package changed ({self.fp} -> {fp}): restarting")
                _send(conn, b"R\n")
                conn.close()
                self.stopping = True
                return
            self.requests += 1
            pid = self._hand_to_spare(conn)
            if pid is None:
                sys.stdout.flush()
                sys.stderr.flush()
                pid = os.fork()
                if pid == 0:
                    _worker(conn, self)          # never returns
            self.workers[pid] = conn
            poll.register(conn, select.POLLRDHUP)
            _send(conn, b"P %d\n" % pid)
            try:
                self.write_status()
            except OSError:
                pass

    def _make_spare(self) -> None:
        sys.stdout.flush()
        sys.stderr.flush()
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        pid = os.fork()
        if pid == 0:
            mine.close()
            _spare(self, theirs)             # never returns
        theirs.close()
        self.spare = (pid, mine)

    def _hand_to_spare(self, conn):
        """The spare worker's pid once it holds ``conn``; None when there is none."""
        if self.spare is None:
            return None
        pid, link = self.spare
        self.spare = None
        try:
            link.sendmsg([b"c"], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, struct.pack("i", conn.fileno()))])
        except OSError:
            return None
        finally:
            link.close()
        return pid

    def _client_gone(self, fd, poll) -> None:
        for pid, conn in self.workers.items():
            if conn.fileno() == fd:
                poll.unregister(fd)
                self.orphans.setdefault(pid, time.monotonic())
                return

    def _reap(self, poll) -> None:
        while True:
            try:
                pid, status, usage = os.wait4(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            # the workers' CPU time, which no caller's getrusage sees (the bench's `sage` part)
            self.worker_cpu_s += usage.ru_utime + usage.ru_stime
            conn = self.workers.pop(pid, None)
            self.orphans.pop(pid, None)
            if self.spare is not None and self.spare[0] == pid:
                self.spare[1].close()            # it died unused; the loop makes another
                self.spare = None
            if conn is None:
                continue
            if os.WIFSIGNALED(status):
                _send(conn, b"K %d\n" % os.WTERMSIG(status))
            else:
                _send(conn, b"X %d\n" % os.WEXITSTATUS(status))
            try:
                poll.unregister(conn)
            except (KeyError, ValueError):
                pass
            conn.close()
            self.last = time.monotonic()
            rss = rss_mb()
            if rss > self.max_rss and not self.stopping:
                self.print(f"resident memory {rss:.0f} MB > {self.max_rss:.0f} MB: restarting")
                self.stopping = True
            try:
                self.write_status()
            except OSError:
                pass

    def _kill_late(self) -> None:
        """A worker whose client went away (killed, say) is interrupted as Ctrl-C would
        (no partial file), and killed if it is still there :data:`KILL_GRACE_S` later."""
        now = time.monotonic()
        for pid, t in list(self.orphans.items()):
            if t > 0 and now - t > GONE_GRACE_S:
                self.print(f"the client of worker {pid} went away: interrupting it")
                _kill(pid, signal.SIGINT)
                self.orphans[pid] = -now             # negative: interrupted at -t
            elif t < 0 and now + t > KILL_GRACE_S:
                _kill(pid, signal.SIGKILL)
                del self.orphans[pid]


def _send(conn, data: bytes) -> None:
    try:
        conn.send(data, socket.MSG_NOSIGNAL)
    except OSError:
        pass                              # the client is gone; nothing to tell


def _kill(pid: int, sig) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


# --------------------------------------------------------------------------- a worker


def _recv_request(conn):
    """(fields, fds) of one request (see :func:`tachyon2mi.client.request_fields`)."""
    conn.settimeout(30)
    fds = []
    data, anc, _, _ = conn.recvmsg(1 << 16, socket.CMSG_SPACE(16 * 4))
    for level, kind, raw in anc:
        if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
            fds += list(struct.unpack(f"{len(raw) // 4}i", raw[:len(raw) - len(raw) % 4]))
    if len(data) < 4:
        raise ValueError("short request")
    need, = struct.unpack_from("!I", data, 0)
    while len(data) < need + 4:
        chunk = conn.recv(min(1 << 20, need + 4 - len(data)))
        if not chunk:
            raise ValueError("truncated request")
        data += chunk
    return C.unpack(data[4:need + 4]), fds


def _stdio(fd: int, info: bytes, write: bool):
    """A text stream over ``fd`` as the client's Python had it (encoding, errors, buffering)."""
    if not info:
        return None
    enc, errs, lb, wt = info.decode().split("\t")
    raw = io.FileIO(fd, "w" if write else "r", closefd=False)
    buf = io.BufferedWriter(raw) if write else io.BufferedReader(raw)
    return io.TextIOWrapper(buf, encoding=enc, errors=errs, line_buffering=lb == "1",
                            write_through=wt == "1")


def _child(server: Server) -> None:
    """In a freshly forked child: drop the parent's descriptors and signal handlers, and
    start Dr.Jit's worker threads (see the module docstring)."""
    signal.set_wakeup_fd(-1)
    for fd in server.wake:
        os.close(fd)
    server.lsock.close()
    for other in server.workers.values():
        other.close()
    if server.spare is not None:
        server.spare[1].close()
    for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    import drjit as dr
    if server.threads:
        dr.set_thread_count(server.threads)


def _spare(server: Server, link) -> None:
    """A worker forked ahead of its request (the fork, ~10 ms for this parent, is then off
    a client's path): it waits for the parent to hand it a connection, or for the link to
    close (the server stops)."""
    try:
        _child(server)
        fds = []
        msg, anc, _, _ = link.recvmsg(16, socket.CMSG_SPACE(4))
        for level, kind, raw in anc:
            if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
                fds += list(struct.unpack(f"{len(raw) // 4}i", raw[:len(raw) - len(raw) % 4]))
        link.close()
        if not msg or len(fds) != 1:
            os._exit(0)
        conn = socket.socket(fileno=fds[0])
    except BaseException:
        os._exit(0)
    _worker(conn, server, ready=True)


def _worker(conn, server: Server, ready: bool = False) -> None:
    """The forked child: become the client's process and run the command line."""
    code = 70
    try:
        if not ready:
            _child(server)
        fields, fds = _recv_request(conn)
        if fields[0] != C.PROTOCOL or fields[1].decode("utf-8", "surrogateescape") != server.ident:
            _send(conn, b"E the server's identity or protocol differs from the client's\n")
            os._exit(0)
        present, ttys = fields[2].decode(), fields[3].decode()
        umask, infos = int(fields[4]), fields[6:9]
        nargs = int(fields[9])
        argv = [os.fsdecode(a) for a in fields[10:10 + nargs]]
        env = [e.split(b"=", 1) for e in fields[10 + nargs:]]
        if len(fds) != present.count("1") + 1:
            _send(conn, b"E the request's file descriptors are missing\n")
            os._exit(0)
        cwd = fds.pop()
        streams = iter(fds)
        for target, (here, tty) in enumerate(zip(present, ttys)):
            if here == "1":
                fd = next(streams)
                os.dup2(fd, target)
                os.close(fd)
                if os.isatty(target) != (tty == "1"):
                    _send(conn, b"E a terminal flag differs from the descriptor\n")
                    os._exit(0)
            else:
                try:
                    os.close(target)
                except OSError:
                    pass
        os.fchdir(cwd)
        os.close(cwd)
        os.umask(umask)
        os.environb.clear()
        os.environb.update({k: v for k, v in ((e[0], e[1]) for e in env if len(e) == 2)})
        sys.argv = argv
        sys.stdin = sys.__stdin__ = _stdio(0, infos[0], False)
        sys.stdout = sys.__stdout__ = _stdio(1, infos[1], True)
        sys.stderr = sys.__stderr__ = _stdio(2, infos[2], True)
        from . import cli

        def report(rc: int) -> None:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            _send(conn, b"X %d\n" % rc)
            os._exit(rc)
        try:
            cli.console_main(exit=report)
        except KeyboardInterrupt:         # before main() had its own handler in place
            sys.stderr.write("tachyon2mi: interrupted\n")
            sys.stderr.flush()
            report(130)
        report(0)
    except BaseException as e:
        try:
            _send(conn, f"E the worker failed before the command ran: {type(e).__name__}: {e}\n"
                  .encode("utf-8", "replace"))
        finally:
            os._exit(code)
    os._exit(code)


# --------------------------------------------------------------------------- entry point


def main(argv=None) -> int:
    """``--socket PATH [--lock-fd N] [--package DIR]`` (started by the client)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    opts = dict(zip(argv[::2], argv[1::2]))
    path = opts["--socket"]
    lock_fd = int(opts["--lock-fd"]) if "--lock-fd" in opts else None
    keep = {lock_fd} if lock_fd is not None else set()
    for fd in range(3, 256):              # nothing the client's caller left open
        if fd not in keep:
            try:
                os.close(fd)
            except OSError:
                pass
    os.chdir("/")
    package = os.path.dirname(os.path.abspath(__file__))
    if opts.get("--package", package) != package:
        print(f"imported {package}, expected {opts['--package']}", flush=True)
        return 1
    srv = Server(path, package, C.identity())
    srv.warm()
    return srv.serve(lock_fd)
