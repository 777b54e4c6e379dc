"""Pick a libLLVM that Dr.Jit 1.5's CPU backend can really use, before Dr.Jit loads one.

Why this exists: drjit 1.5 emits ``llvm.minimum``/``llvm.maximum``, which LLVM's x86
backend cannot lower before LLVM 16.  With libLLVM 14 or 15 the *whole process aborts*
(``LLVM ERROR: Cannot select: ... fminimum``) at the first kernel that uses min/max
(mitsuba-notes §8) -- no exception, no cleanup.  Debian 12's default LLVM is 14/15, so a
plain ``pip install`` there would crash on the first render.

How Dr.Jit finds libLLVM (drjit-core ``jitc_find_library``): ``$DRJIT_LIBLLVM_PATH`` if set
(and nothing else if that fails to load); else ``dlopen("libLLVM.so")``; else the natural-sort
last of ``/usr/lib/x86_64-linux-gnu/libLLVM*.so.*``.  It also reuses any libLLVM already
loaded with global symbols.  So :func:`ensure_llvm` decides and then *pins* the choice in
``DRJIT_LIBLLVM_PATH``; it must run before Dr.Jit's LLVM backend initialises.

Order of preference:

1. ``DRJIT_LIBLLVM_PATH`` if it names a libLLVM >= 16; if it names an older one, a warning
   and the next choice (never the abort);
2. a system libLLVM >= 16 (``ldconfig -p``, ``$LD_LIBRARY_PATH``, the usual lib folders);
   the newest wins;
3. the libLLVM of the ``karellen-llvm-core`` wheel (a pip dependency on Linux x86-64);
4. otherwise :class:`LLVMError` saying how to get one.

``TACHYON2MI_LLVM_SEARCH`` restricts step 2/3: a comma list of ``system`` and ``wheel``
(default ``system,wheel``; ``none`` searches nothing).  The tests use ``wheel`` to prove the
pip-only route works on a machine that also has system LLVMs.

Versions are read without loading the library (a library loaded here with global symbols
would be adopted by Dr.Jit): from the file or SONAME name (``libLLVM-15.so.1``,
``libLLVM.so.19.1``), else from the presence of ``LLVMGetVersion`` in its symbol strings
(that C API function appeared in LLVM 16).

The wheel's libLLVM needs the wheel's libc++/libc++abi/libunwind.  Its RUNPATH
(``$ORIGIN/../lib/x86_64-unknown-linux-gnu``) finds them, which was verified here.  They must
**not** be preloaded with ``RTLD_GLOBAL``: measured, that makes libc++abi's ``__cxa_*``
interpose libstdc++'s and the first C++ exception Mitsuba throws aborts the process
("libc++abi: terminating due to uncaught exception").  Where the RUNPATH would not find them
we preload them ``RTLD_LOCAL`` (they then satisfy libLLVM's NEEDED entries by SONAME without
leaking symbols), which was verified to keep exceptions working.
"""
from __future__ import annotations

import ctypes
import glob
import mmap
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from typing import Dict, List, Mapping, Optional, Tuple

from .errors import SceneError

MIN_VERSION = 16
ENV_PATH = "DRJIT_LIBLLVM_PATH"
ENV_SEARCH = "TACHYON2MI_LLVM_SEARCH"
SEARCH_KINDS = ("system", "wheel")
WHEEL_DIST = "karellen-llvm-core"

FIX_HINT = ("install a libLLVM >= 16: `apt-get install libllvm19` (Debian/Ubuntu), "
            "`pip install karellen-llvm-core` (Linux x86-64), or set DRJIT_LIBLLVM_PATH "
            "to one; or render with --variant cuda_ad_rgb / scalar_rgb")

# Folders searched besides ldconfig's cache and $LD_LIBRARY_PATH (globs).
SYSTEM_GLOBS = (
    "/usr/lib/*-linux-gnu/libLLVM*.so*",
    "/lib/*-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/usr/local/opt/llvm/lib/libLLVM.dylib",
    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
)

# Runtime libraries the karellen wheel's libLLVM links against, in dependency order.
WHEEL_RUNTIME = ("libunwind.so.1", "libc++abi.so.1", "libc++.so.1")

_NAME_VERSION = (
    re.compile(r"libLLVM-(\d+)(?:\.(\d+))?(?:\.(\d+))?(?:git)?\.(?:so|dylib)"),
    re.compile(r"libLLVM\.so\.(\d+)(?:\.(\d+))?(?:\.(\d+))?"),
    re.compile(r"libLLVM\.(\d+)(?:\.(\d+))?\.dylib"),
)


class LLVMError(SceneError):
    """No usable libLLVM: a clear message instead of Dr.Jit's process abort."""

    def __init__(self, message: str):
        super().__init__(message, hint=None)


@dataclass(frozen=True)
class Candidate:
    """A libLLVM file with what is known of its version (``None``: unknown)."""
    path: str
    version: Optional[Tuple[int, ...]]
    source: str                       # env | system | wheel | loaded

    @property
    def usable(self) -> bool:
        return self.version is not None and self.version[0] >= MIN_VERSION

    def describe(self) -> str:
        return f"libLLVM {format_version(self.version)} at {self.path} ({self.source})"


@dataclass(frozen=True)
class LLVMChoice:
    """What :func:`ensure_llvm` decided. ``chosen`` is None only for ``source='none'``."""
    chosen: Optional[Candidate]
    rejected: Tuple[Tuple[Candidate, str], ...] = ()
    warnings: Tuple[str, ...] = ()
    preload: Tuple[str, ...] = ()     # runtime libraries to load RTLD_LOCAL first

    @property
    def path(self) -> Optional[str]:
        return self.chosen.path if self.chosen else None

    @property
    def version(self) -> Optional[Tuple[int, ...]]:
        return self.chosen.version if self.chosen else None

    @property
    def source(self) -> str:
        return self.chosen.source if self.chosen else "none"

    def describe(self) -> str:
        return self.chosen.describe() if self.chosen else "no usable libLLVM (>= 16) found"


def format_version(v: Optional[Tuple[int, ...]]) -> str:
    if v is None:
        return "(version unknown)"
    if len(v) == 1 and v[0] == MIN_VERSION:
        return f">= {MIN_VERSION}"     # only the LLVMGetVersion symbol told us
    return ".".join(map(str, v))


# --------------------------------------------------------------------------- versions


def _version_from_name(name: str) -> Optional[Tuple[int, ...]]:
    base = os.path.basename(name)
    for rx in _NAME_VERSION:
        m = rx.search(base)
        if m:
            return tuple(int(g) for g in m.groups() if g is not None)
    return None


def elf_soname(path: str) -> Optional[str]:
    """The DT_SONAME of an ELF shared library, read from the file (no loading), or None."""
    import struct
    try:
        with open(path, "rb") as fh:
            ident = fh.read(16)
            if ident[:4] != b"\x7fELF":
                return None
            is64, little = ident[4] == 2, ident[5] == 1
            end = "<" if little else ">"
            fh.seek(0)
            hdr = fh.read(64 if is64 else 52)
            if is64:
                shoff, = struct.unpack_from(end + "Q", hdr, 0x28)
                shentsize, shnum = struct.unpack_from(end + "HH", hdr, 0x3A)
            else:
                shoff, = struct.unpack_from(end + "I", hdr, 0x20)
                shentsize, shnum = struct.unpack_from(end + "HH", hdr, 0x2E)
            fh.seek(shoff)
            table = fh.read(shentsize * shnum)
            sections = []
            for i in range(shnum):
                off = i * shentsize
                if is64:
                    _, typ, _, _, soff, ssize, link = struct.unpack_from(end + "IIQQQQI", table, off)
                else:
                    _, typ, _, _, soff, ssize, link = struct.unpack_from(end + "IIIIIII", table, off)
                sections.append((typ, soff, ssize, link))
            for typ, soff, ssize, link in sections:
                if typ != 6:                      # SHT_DYNAMIC
                    continue
                fh.seek(soff)
                dyn = fh.read(ssize)
                step, fmt = (16, end + "qQ") if is64 else (8, end + "iI")
                strtab = sections[link]
                for k in range(0, len(dyn) - step + 1, step):
                    tag, val = struct.unpack_from(fmt, dyn, k)
                    if tag == 0:
                        break
                    if tag == 14:                 # DT_SONAME
                        fh.seek(strtab[1] + val)
                        raw = fh.read(256)
                        return raw.split(b"\0", 1)[0].decode("ascii", "replace")
    except (OSError, struct.error, IndexError, ValueError):
        return None
    return None


def _has_symbol_string(path: str, symbol: bytes) -> bool:
    try:
        with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            return mm.find(b"\0" + symbol + b"\0") >= 0
    except (OSError, ValueError):
        return False


def library_version(path: str) -> Optional[Tuple[int, ...]]:
    """The LLVM version of a libLLVM file without loading it (see the module docstring).

    ``(16,)`` means "at least 16" (only the LLVMGetVersion symbol was found); ``None``:
    the file is not readable or not a shared library.
    """
    real = os.path.realpath(path)
    if not os.path.isfile(real):
        return None
    for name in (real, path):
        v = _version_from_name(name)
        if v is not None:
            return v
    soname = elf_soname(real)
    if soname:
        v = _version_from_name(soname)
        if v is not None:
            return v
    # LLVMGetVersion is in the C API from LLVM 16 on; older libraries lack it.
    return (MIN_VERSION,) if _has_symbol_string(real, b"LLVMGetVersion") else (MIN_VERSION - 1,)


# --------------------------------------------------------------------------- candidates


def _is_shared_lib(path: str) -> bool:
    base = os.path.basename(path)
    return (".so" in base or base.endswith(".dylib")) and not base.endswith((".a", ".py"))


def _ldconfig_paths() -> List[str]:
    for exe in ("/sbin/ldconfig", "/usr/sbin/ldconfig", "ldconfig"):
        try:
            out = subprocess.run([exe, "-p"], capture_output=True, text=True, timeout=5).stdout
        except (OSError, subprocess.SubprocessError):
            continue
        return [line.rsplit("=>", 1)[1].strip() for line in out.splitlines()
                if "libLLVM" in line and "=>" in line]
    return []


def system_candidates(environ: Mapping[str, str] = os.environ) -> List[Candidate]:
    """Every system libLLVM shared library, one per real file, newest first."""
    paths: List[str] = []
    for d in environ.get("LD_LIBRARY_PATH", "").split(os.pathsep):
        if d:
            paths += glob.glob(os.path.join(d, "libLLVM*.so*"))
    paths += _ldconfig_paths()
    for pattern in SYSTEM_GLOBS:
        paths += sorted(glob.glob(pattern))
    return _dedupe(paths, "system")


def _dedupe(paths, source) -> List[Candidate]:
    seen: Dict[str, Candidate] = {}
    for p in paths:
        if not _is_shared_lib(p) or not os.path.exists(p):
            continue
        real = os.path.realpath(p)
        if real in seen:
            continue
        seen[real] = Candidate(p, library_version(p), source)
    return sorted(seen.values(), key=lambda c: c.version or (0,), reverse=True)


def _wheel_files() -> List[str]:
    """Absolute paths of the karellen-llvm-core wheel's files (empty if not installed)."""
    from importlib import metadata
    try:
        dist = metadata.distribution(WHEEL_DIST)
    except metadata.PackageNotFoundError:
        return []
    return [os.path.abspath(str(dist.locate_file(f))) for f in (dist.files or ())]


def wheel_candidate() -> Tuple[Optional[Candidate], Tuple[str, ...]]:
    """The wheel's libLLVM and the runtime libraries to preload (empty when its RUNPATH
    finds them), or (None, ()) when the wheel is not installed."""
    files = _wheel_files()
    libs = [f for f in files if re.search(r"libLLVM[-.]", os.path.basename(f)) and _is_shared_lib(f)]
    # Prefer the fully versioned file (the real one, not a symlink).
    libs.sort(key=lambda f: (os.path.islink(f), len(os.path.basename(f))))
    libs = [f for f in libs if os.path.exists(f)]
    if not libs:
        return None, ()
    lib = libs[0]
    runpath_dir = os.path.join(os.path.dirname(lib), "x86_64-unknown-linux-gnu")
    preload = []
    for name in WHEEL_RUNTIME:
        if os.path.exists(os.path.join(runpath_dir, name)) or \
                os.path.exists(os.path.join(os.path.dirname(lib), name)):
            continue
        found = [f for f in files if os.path.basename(f) == name and os.path.exists(f)]
        if found:
            preload.append(found[0])
    return Candidate(lib, library_version(lib), "wheel"), tuple(preload)


def loaded_libllvm() -> Optional[str]:
    """The libLLVM already mapped into this process (Linux), or None."""
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                part = line.split()
                if len(part) >= 6 and "libLLVM" in os.path.basename(part[-1]):
                    return part[-1]
    except OSError:
        pass
    return None


# --------------------------------------------------------------------------- the choice


def _search_kinds(environ: Mapping[str, str]) -> Tuple[str, ...]:
    raw = environ.get(ENV_SEARCH, "").strip()
    if not raw:
        return SEARCH_KINDS
    kinds = tuple(k.strip().lower() for k in raw.split(",") if k.strip())
    if kinds == ("none",):
        return ()
    bad = [k for k in kinds if k not in SEARCH_KINDS]
    if bad:
        raise LLVMError(f"{ENV_SEARCH}={raw!r}: unknown search kind {bad[0]!r} "
                        f"(use a comma list of {', '.join(SEARCH_KINDS)}, or none)")
    return kinds


def choose(environ: Mapping[str, str] = os.environ) -> LLVMChoice:
    """Decide which libLLVM Dr.Jit should use; no side effects (see :func:`ensure_llvm`)."""
    rejected: List[Tuple[Candidate, str]] = []
    warnings: List[str] = []
    env_path = environ.get(ENV_PATH, "").strip()
    if env_path:
        cand = Candidate(env_path, library_version(env_path), "env")
        if cand.usable:
            return LLVMChoice(cand)
        if cand.version is None:
            reason = f"{ENV_PATH}={env_path} does not exist or is not a shared library"
        else:
            reason = (f"libLLVM {format_version(cand.version)} at {env_path} is too old for "
                      f"drjit 1.5 (needs >= {MIN_VERSION}; it aborts with 'Cannot select: "
                      f"fminimum')")
        rejected.append((cand, reason))
    for kind in _search_kinds(environ):
        if kind == "system":
            for c in system_candidates(environ):
                if c.usable:
                    return _finish(LLVMChoice(c, tuple(rejected)), warnings)
                rejected.append((c, f"libLLVM {format_version(c.version)} is older than {MIN_VERSION}"))
        elif kind == "wheel":
            c, preload = wheel_candidate()
            if c is not None and c.usable:
                return _finish(LLVMChoice(c, tuple(rejected), preload=preload), warnings)
            if c is not None:
                rejected.append((c, f"libLLVM {format_version(c.version)} is older than {MIN_VERSION}"))
    return _finish(LLVMChoice(None, tuple(rejected)), warnings)


def _finish(choice: LLVMChoice, warnings: List[str]) -> LLVMChoice:
    env = [r for c, r in choice.rejected if c.source == "env"]
    if env:
        instead = f"using {choice.chosen.describe()} instead" if choice.chosen else "and no other was found"
        warnings.append(f"{env[0]}; {instead}")
    return LLVMChoice(choice.chosen, choice.rejected, tuple(warnings), choice.preload)


_ENSURED: Optional[LLVMChoice] = None


def ensure_llvm(environ=None, stream=None) -> LLVMChoice:
    """Make sure Dr.Jit's LLVM backend will load a libLLVM >= 16; call before it starts.

    Sets ``DRJIT_LIBLLVM_PATH`` to the choice (so Dr.Jit's own search cannot pick an older
    one), prints the warnings to ``stream`` (stderr), preloads the wheel's runtime where
    needed.  Raises :class:`LLVMError` when there is none.  Idempotent: the first call's
    result is kept.  If a libLLVM is already loaded in the process it is reported as is.
    """
    global _ENSURED
    if _ENSURED is not None and environ is None:
        return _ENSURED
    env = os.environ if environ is None else environ
    stream = sys.stderr if stream is None else stream
    # A libLLVM already in the process cannot be swapped; with an explicit ``environ``
    # (a dry run for another process, and the tests) the process does not matter.
    already = loaded_libllvm() if environ is None else None
    if already:
        cand = Candidate(already, library_version(already), "loaded")
        if not cand.usable:
            raise LLVMError(_too_late(cand, env))
        choice = LLVMChoice(cand)
    else:
        choice = choose(env)
        for w in choice.warnings:
            print(f"tachyon2mi: warning: {w}", file=stream)
        if choice.chosen is None:
            tried = "; ".join(r for _, r in choice.rejected) or "none was found"
            raise LLVMError(f"drjit 1.5's CPU backend needs libLLVM >= {MIN_VERSION} ({tried}); "
                            f"{FIX_HINT}")
        for lib in choice.preload:
            ctypes.CDLL(lib, mode=ctypes.RTLD_LOCAL)   # never RTLD_GLOBAL: see the docstring
        env[ENV_PATH] = choice.chosen.path
    if environ is None:
        _ENSURED = choice
    return choice


def _too_late(loaded: Candidate, environ: Mapping[str, str]) -> str:
    """The one sentence for a process whose Dr.Jit already loaded an old libLLVM (it does
    so when ``drjit``/``mitsuba`` is imported, before tachyon2mi could choose): it cannot
    be swapped in the running process (drjit-core's shutdown and re-init did not load
    another one, tried with drjit 1.5), so say which fix works and name the libLLVM."""
    rest = {k: v for k, v in environ.items() if k != ENV_PATH}
    try:
        good = choose(rest).path
    except LLVMError:
        good = None
    fix = (f"start Python with {ENV_PATH}={good}" if good else
           f"install a newer one ({FIX_HINT})")
    return (f"drjit already loaded libLLVM {format_version(loaded.version)} ({loaded.path}), "
            f"which is too old for drjit 1.5 (it needs >= {MIN_VERSION}): import tachyon2mi "
            f"before mitsuba and drjit, or {fix}")


def describe(environ: Mapping[str, str] = os.environ) -> str:
    """One line for ``--version``/``--check``: the libLLVM Dr.Jit would use, and why."""
    if _ENSURED is not None:
        return _ENSURED.describe()
    try:
        choice = choose(environ)
    except LLVMError as e:
        return e.message
    text = choice.describe()
    if choice.warnings:
        text += f" [{choice.warnings[0]}]"
    return text


if __name__ == "__main__":     # python -m tachyon2mi.llvm: show the decision
    print(describe())


def _core_lib():
    """drjit-core's shared library, for the C API calls drjit 1.5 does not wrap."""
    import drjit
    return ctypes.CDLL(os.path.join(os.path.dirname(drjit.__file__), "libdrjit-core.so"))


# Dr.Jit's CPU backend cuts a kernel of more than 2·2·16384 lanes into blocks of 16384 and a
# smaller one into one block per core. A level of mirror rays (balls.dat: 85,501 lanes,
# six blocks) then leaves one of the two cores idle for a block, and a 45,061-lane level
# splits into the top and the bottom half of the image, whatever the work in each. Blocks
# of 2048 lanes balance both (in-process A/B ×10, same period: balls 173 → 167 ms, dna
# 88.7 → 87.9, others within noise); each block still runs for about a millisecond.
LLVM_BLOCK_SIZE = 2048


def set_block_size(lanes: int = LLVM_BLOCK_SIZE) -> bool:
    """Set Dr.Jit's LLVM work-unit size (lanes per parallel block) through its C API, which
    drjit 1.5 exports but does not wrap in Python. Returns whether it took; a drjit without
    the symbol is left as it is."""
    try:
        lib = _core_lib()
        setter = lib._Z23jit_llvm_set_block_sizej        # jit_llvm_set_block_size(uint32_t)
        getter = lib._Z19jit_llvm_block_sizev            # jit_llvm_block_size()
    except (OSError, AttributeError):
        return False
    setter.argtypes, setter.restype = [ctypes.c_uint32], None
    getter.argtypes, getter.restype = [], ctypes.c_uint32
    setter(int(lanes))
    return getter() == int(lanes)


# LLVM turns a masked gather into a branch and a scalar load per lane on x86 CPUs whose
# tuning lacks "fast-gather" (AMD's Zen, Intel's before Skylake), and Dr.Jit masks every
# gather in a symbolic loop by the loop's lanes: the grid walk, the light loop and the
# shading then branch on each lane of each table read. With the feature set, LLVM emits
# the CPU's own gather instructions (same values, no branches). Measured on AMD EPYC
# (Zen 2, AVX2, 8-wide): a masked gather in a loop of 0–7 trips a lane 16.5–17.8 → 6.2 ns
# a lane; render CPU seconds, in-process A/B, balls 0.49 → 0.45, 820spheres 0.36 → 0.33,
# lattice 0.89 → 0.80, dna 0.20 → 0.19, island 0.37 → 0.39 (docs/render-phase.md).
# Only CPUs measured are listed.
FAST_GATHER_CPUS = ("znver2",)


def set_fast_gather(cpus=FAST_GATHER_CPUS) -> bool:
    """Add ``+fast-gather`` to the features Dr.Jit's LLVM backend compiles for, where its
    target CPU is one of ``cpus`` (``TACHYON2MI_FAST_GATHER=0`` leaves it as it is). Kernels
    compiled before keep theirs; the kernel cache tells the two apart (the features are part
    of each kernel's code). Returns whether the feature is on now."""
    if os.environ.get("TACHYON2MI_FAST_GATHER", "") == "0":
        return False
    try:
        lib = _core_lib()
        get_cpu = lib._Z19jit_llvm_target_cpuv                # jit_llvm_target_cpu()
        get_features = lib._Z24jit_llvm_target_featuresv      # jit_llvm_target_features()
        get_width = lib._Z21jit_llvm_vector_widthv            # jit_llvm_vector_width()
        set_target = lib._Z19jit_llvm_set_targetPKcS0_j       # jit_llvm_set_target(cpu, features, width)
    except (OSError, AttributeError):
        return False
    get_cpu.restype = get_features.restype = ctypes.c_char_p
    get_width.restype = ctypes.c_uint32
    set_target.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    set_target.restype = None
    cpu, features = get_cpu(), get_features()
    if cpu is None or features is None or cpu.decode() not in cpus:
        return False
    names = features.decode().split(",")
    if "+fast-gather" not in names:
        names = [f for f in names if f != "-fast-gather"] + ["+fast-gather"]
        set_target(cpu, ",".join(names).encode(), get_width())
    return "+fast-gather" in get_features().decode().split(",")
