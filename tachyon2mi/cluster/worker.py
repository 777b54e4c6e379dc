"""What a Dask worker runs: one frame of a batch, parsed, rendered and written exactly as
the serial batch (``cli._render_one``) does, so the image is the same to the bit.

A worker process keeps one :class:`_WorkerState` for its whole life (the module-level
``_STATE``): Dr.Jit's kernel cache lives in the process, so the first frame of a
structure compiles its kernels and the worker's later frames of that structure reuse
them (``--stats`` reports the counts per frame, as the serial batch does).

Errors of the frame itself (a bad scene file, a missing image map, a refused output)
come back as a :class:`FrameResult` with the ``file:line:col: error:`` text, so Dask does
not retry what would fail again; anything else (a shared file system hiccup, a bug)
is raised, and Dask retries the frame once before the client reports it.
"""
from __future__ import annotations

import io
import os
import socket
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Optional

from ..errors import RenderSink, SceneError
from ..options import RenderOptions
from ..overrides import Overrides

# Test hook: "NAME:MARKER[,NAME:MARKER...]" makes the worker process exit abruptly
# (os._exit) after it rendered, before it wrote, the scene whose file is named NAME:
# once, creating MARKER, when MARKER does not exist yet; every time when MARKER is
# empty.  tests/test_cluster.py kills workers mid-frame with it.
DIE_HOOK = "TACHYON2MI_TEST_WORKER_EXIT"


@dataclass(frozen=True)
class Output:
    """How the image is written (the fields of ``cli.OutputSpec`` the writer needs)."""
    fmt: Optional[str]
    bits: int
    post: str
    gamma: Optional[float]
    srgb: bool
    alpha: bool
    save: bool


@dataclass(frozen=True)
class FrameJob:
    """One frame: absolute paths, so that a worker on another machine (sharing this file
    system) finds the same files; ``cwd`` is the client's folder, the data-file search's
    second place (cli help: next to the scene, then the current folder)."""
    index: int
    scene: str
    out: str
    output: Output
    overrides: Overrides
    options: RenderOptions
    cwd: str
    stats: bool = False
    batch: str = ""                      # the batch's token, for the STARTED events
    loud: bool = False                   # +V: the renderer's quiet notes too (errors.RenderSink)


# Each frame logs "BATCH:INDEX" under this topic when it starts on a worker, so the client
# can tell a frame that was rendering when its worker died from one merely queued there
# (Dask counts a death against both).
STARTED = "tachyon2mi-frame-started"


@dataclass(frozen=True)
class FrameResult:
    index: int
    scene: str
    out: str
    error: Optional[str] = None          # "file:line:col: error: ..." when the frame failed
    log: str = ""                        # warnings the frame printed
    frame_s: float = 0.0
    worker: str = ""                     # host:pid
    stats: dict = field(default_factory=dict)


class _WorkerState:
    """Per worker process: the kernel-history bookkeeping of the serial batch (so --stats
    counts each frame's compiled and cached kernels) and the frames rendered so far."""

    def __init__(self):
        from .. import memory
        from ..cli import _Batch
        memory.return_freed_memory_promptly()       # as the command line does
        self.batch = _Batch(1, "off", True, stream=io.StringIO())
        self.frames = 0
        self.name = f"{socket.gethostname()}:{os.getpid()}"


_STATE: Optional[_WorkerState] = None
# One frame at a time per process, whatever the worker's thread count: a frame changes
# the process's folder and reads Dr.Jit's process-wide kernel history, and Dr.Jit
# spreads one frame over the cores already (run workers with one thread: --nthreads 1).
_ONE_AT_A_TIME = threading.Lock()


def state() -> _WorkerState:
    global _STATE
    if _STATE is None:
        _STATE = _WorkerState()
    return _STATE


@contextmanager
def _in_folder(path: str):
    """Run in the client's folder when this machine has it (data files may resolve there)."""
    old = os.getcwd()
    moved = False
    if path and os.path.isdir(path):
        os.chdir(path)
        moved = True
    try:
        yield
    finally:
        if moved:
            os.chdir(old)


def _die_if_asked(scene: str) -> None:
    for entry in filter(None, os.environ.get(DIE_HOOK, "").split(",")):
        name, _, marker = entry.partition(":")
        if os.path.basename(scene) != name:
            continue
        if marker:
            if os.path.exists(marker):
                continue
            with open(marker, "w") as fh:
                fh.write(f"{os.getpid()}\n")
        os._exit(75)


def render_frame(job: FrameJob) -> FrameResult:
    """Render one frame (a Dask task).  Frame errors are returned, others raised."""
    with _ONE_AT_A_TIME:
        return _render(job)


def _announce(job: FrameJob) -> None:
    try:
        from distributed import get_worker
        get_worker().log_event(STARTED, f"{job.batch}:{job.index}")
    except (ImportError, ValueError):          # not on a Dask worker
        pass


def _render(job: FrameJob) -> FrameResult:
    _announce(job)
    from .. import memory
    from ..imageio import write_image
    from ..overrides import frames
    from ..parser import parse
    from ..render import render
    st = state()
    log = io.StringIO()
    sink = RenderSink(echo=log, loud=job.loud)
    opts = replace(job.options, progress="off")
    out = job.output
    t0 = time.perf_counter()
    stats: dict = {}
    try:
        with _in_folder(job.cwd):
            if job.stats:
                st.batch.start_history(render, opts)
                st.batch.kernels()                   # drop what ran before this frame
            with memory.cap(opts.max_memory):
                scene = parse(job.scene, warn=sink)
            (sc,) = frames(scene, job.overrides)     # -camfile batches are refused earlier
            parse_s = time.perf_counter() - t0
            memory.check_scene(sc, opts)
            result = render(sc, opts, warn=sink, stream=log)
            _die_if_asked(job.scene)
            tw = time.perf_counter()
            if out.save:
                alpha = result.alpha if out.alpha else None
                if out.alpha and alpha is None:
                    log.write("tachyon2mi: warning: the renderer gave no alpha channel; writing none\n")
                write_image(job.out, result.image, out.fmt, bits=out.bits, srgb=out.srgb,
                            alpha=alpha, post=out.post, gamma=out.gamma, protect=job.scene)
            now = time.perf_counter()
    except (SceneError, ValueError, MemoryError) as e:
        # the frame's own fault: the same again elsewhere would fail the same way
        text = e.format() if isinstance(e, SceneError) else (
            f"{job.scene}: error: out of memory" if isinstance(e, MemoryError)
            else f"{job.scene}: error: {e}")
        return FrameResult(job.index, job.scene, job.out, error=text, log=log.getvalue(),
                           frame_s=time.perf_counter() - t0, worker=st.name)
    st.frames += 1
    if job.stats:
        stats = dict(getattr(result, "stats", {}) or {})
        stats.setdefault("parse_s", parse_s)
        stats.setdefault("write_s", now - tw)
        kern = st.batch.kernels()
        if kern is not None:
            stats["kernels"] = kern
            stats["kernel_cache"] = ("none" if str(stats.get("variant", "")).startswith("scalar")
                                     else "cold" if kern["compiled"] else "warm")
        stats["worker"] = st.name
        stats["worker_frame"] = st.frames
    return FrameResult(job.index, job.scene, job.out, log=log.getvalue(), frame_s=now - t0,
                       worker=st.name, stats=stats)
