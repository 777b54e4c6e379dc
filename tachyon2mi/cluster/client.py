"""The client side of a cluster batch: one Dask task per frame, collected as they finish.

* ``--workers N``: a ``distributed.LocalCluster`` of N worker processes, one thread each
  (Dr.Jit runs its own threads inside a worker: ``cpu_count // N`` each unless
  ``--threads`` says otherwise), no memory limit of Dask's (``--max-memory`` is ours);
  ``--scheduler ADDRESS``: the cluster already running there.
* Frames are ordered by their *movie* (the file stem without its frame number, movies
  in order of first appearance, frames in order) and submitted with that priority.
  Dask queues them on the scheduler and hands each worker the next one when it has a
  free thread, so every worker takes consecutive frames of one movie -- one structure,
  its kernels compiled on the worker's first frame of it and reused after -- and a slow
  or newly joined worker simply takes fewer or more.  (Pinning contiguous runs to
  workers up front was not chosen: Dask then counts a worker's death against every
  frame queued on it, not only the one it was rendering.)
* A task raising is retried once (``retries=1``); a task whose worker died is
  rescheduled by Dask on another worker, once on a local cluster
  (``distributed.scheduler.allowed-failures`` = 1; an existing scheduler keeps its own
  setting, Dask's default is 3).  Dask counts a death against every task the worker
  held, queued or running; a frame it gives up on that was not running on two of the
  dead workers (the workers log each start, :data:`.worker.STARTED`) is submitted once
  more, so only a frame that kills its workers is reported as failed.  A local cluster
  hands a worker one frame at a time (``worker-saturation`` 1.0) where Dask queues.
* Images are written by the workers under a temporary name and renamed; temporaries
  left by a worker killed while writing are removed at the end of the batch.
"""
from __future__ import annotations

import glob
import os
import re
import sys
import time
import uuid
from contextlib import contextmanager
from typing import Dict, List, Optional, Sequence

from . import INSTALL_HINT
from .progress import BatchProgress, summary_line
from .worker import FrameJob, FrameResult, Output, render_frame

PROG = "tachyon2mi"
CONNECT_TIMEOUT = "10s"         # --scheduler: how long to try reaching it
_FRAME_NO = re.compile(r"[._-]?\d+$")


def movie_key(path: str) -> str:
    """The frames of one movie share this: the stem without its trailing frame number
    (``run1/dpp.0042.dat`` -> ``run1/dpp``)."""
    stem = os.path.splitext(path)[0]
    return _FRAME_NO.sub("", stem) or stem


def order_frames(jobs: Sequence[FrameJob]) -> List[FrameJob]:
    """Frames of one movie together, movies in order of first appearance, frames in order."""
    first: Dict[str, int] = {}
    for j in jobs:
        first.setdefault(movie_key(j.scene), len(first))
    return sorted(jobs, key=lambda j: (first[movie_key(j.scene)], j.index))


def temporaries(target: str) -> List[str]:
    """Temporary files the image writer makes for ``target`` (imageio.write_image)."""
    folder, name = os.path.split(os.path.abspath(target))
    return glob.glob(os.path.join(glob.escape(folder), "." + glob.escape(name) + ".*.tmp"))


def remove_temporaries(targets: Sequence[str]) -> int:
    n = 0
    for t in targets:
        for p in temporaries(t):
            try:
                os.unlink(p)
                n += 1
            except OSError:
                pass
    return n


def _json(obj: dict) -> str:
    """One ``--stats`` line, as the serial batch writes it (``cli._emit_stats``)."""
    import json
    return json.dumps(obj, default=str, separators=(",", ":"))


def _import_distributed():
    try:
        import distributed
        return distributed
    except ImportError:
        return None


def _error_text(job: FrameJob, exc: BaseException, starts: int = 0) -> str:
    """A frame whose task raised twice, or whose workers died: one line."""
    name = type(exc).__name__
    if name == "KilledWorker":
        return (f"{job.scene}: error: the worker rendering it died, {starts} times "
                "(not retried again)")
    if name in ("CancelledError", "FutureCancelledError"):
        return f"{job.scene}: error: cancelled before it was rendered (the scheduler lost it)"
    if isinstance(exc, OSError):
        where = exc.filename or job.scene
        return f"{where}: error: {exc.strerror or exc}"
    return f"{job.scene}: error: {name}: {exc} (failed twice)"


def _starts(client, job: FrameJob) -> int:
    """How many times ``job`` started on a worker (the workers' STARTED events)."""
    from .worker import STARTED
    mark = f"{job.batch}:{job.index}"
    try:
        return sum(1 for _, msg in client.get_events(STARTED) if msg == mark)
    except Exception:           # an old scheduler without events: trust Dask's count
        return 2


@contextmanager
def environ_kept():
    """Give ``os.environ`` back as it was: Dask's nannies set variables in it before they
    start a worker (MALLOC_TRIM_THRESHOLD_, OMP_NUM_THREADS=1, PYTHONHASHSEED, ...) and
    leave them, and later child processes of this one would inherit them."""
    saved = dict(os.environ)
    try:
        yield
    finally:
        if dict(os.environ) != saved:
            os.environ.clear()
            os.environ.update(saved)


def local_cluster(workers: int):
    """The ``--workers`` cluster: ``workers`` processes of one Dask thread, no Dask memory
    limit, a death retried once, one frame handed to a worker at a time."""
    import dask
    import distributed
    import logging
    with dask.config.set({"distributed.scheduler.allowed-failures": 1,
                          "distributed.scheduler.worker-saturation": 1.0}):
        # CRITICAL: the scheduler's own report of a killed task is ours to print
        return distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, memory_limit=0,
                                        silence_logs=logging.CRITICAL)


def _open(distributed, workers: Optional[int], scheduler: Optional[str], threads: Optional[int]):
    """(client, cluster or None, Dr.Jit threads per worker or None)."""
    if scheduler:
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as e:
            from ..errors import SceneError
            raise SceneError(f"cannot reach the Dask scheduler at {scheduler}: {e}") from None
        return client, None, threads
    per_worker = threads or max(1, (os.cpu_count() or 1) // workers)
    cluster = local_cluster(workers)
    return distributed.Client(cluster), cluster, per_worker


def run_batch(*args, **kwargs) -> int:
    """Render ``scenes`` to ``outs`` on a Dask cluster; the exit status (0, or 1 when a
    frame failed).  ``spec`` is the command line's ``OutputSpec``, ``ov`` and ``opts`` its
    ``Overrides`` and ``RenderOptions``.  The process environment is left as it was."""
    with environ_kept():
        return _run_batch(*args, **kwargs)


def _run_batch(scenes: Sequence[str], outs: Sequence[str], spec, ov, opts, *, workers: Optional[int],
               scheduler: Optional[str], stats: bool, verbose: Optional[bool], skipped: int = 0,
               stream=None) -> int:
    import dataclasses
    stream = stream or sys.stderr
    distributed = _import_distributed()
    flag = "--scheduler" if scheduler else "--workers"
    if distributed is None:
        stream.write(f"{PROG}: error: {flag} needs dask.distributed: {INSTALL_HINT}\n")
        return 1
    from ..cli import format_of
    cwd = os.getcwd()
    token = uuid.uuid4().hex[:8]

    def output(o):                     # the format as the serial batch picks it for o
        return Output(format_of(o, spec), spec.bits, spec.post, spec.gamma, spec.srgb, spec.alpha,
                      spec.save)
    jobs = [FrameJob(k, os.path.abspath(s), os.path.abspath(o), output(o), ov, opts, cwd, stats, token,
                     bool(verbose)) for k, (s, o) in enumerate(zip(scenes, outs))]
    t0 = time.perf_counter()
    client, cluster, threads = _open(distributed, workers, scheduler, opts.threads)
    if threads != opts.threads:
        jobs = [dataclasses.replace(j, options=dataclasses.replace(j.options, threads=threads))
                for j in jobs]
    total = len(jobs) + skipped
    bar = BatchProgress(total, opts.progress, stream, done=skipped)
    failed: List[str] = []
    results: List[FrameResult] = []
    futures = []
    n_workers = workers
    try:
        by_key = {}
        resubmitted = set()

        def submit(job, pos, tag=""):
            key = f"tachyon2mi-frame-{token}-{job.index}{tag}"
            fut = client.submit(render_frame, job, key=key, pure=False, retries=1, priority=-pos)
            by_key[key] = job
            futures.append(fut)
            return fut

        for pos, job in enumerate(order_frames(jobs)):
            submit(job, pos)
        done = 0
        pending = distributed.as_completed(list(futures))
        for fut in pending:
            job = by_key[fut.key]
            if fut.status == "finished":
                res = fut.result()
            else:
                try:
                    exc = fut.exception()
                except BaseException as e:       # cancelled
                    exc = e
                killed = type(exc).__name__ == "KilledWorker"
                starts = _starts(client, job) if killed else 0
                if killed and job.index not in resubmitted and starts < 2:
                    # charged for deaths of workers it was only queued on: once more
                    resubmitted.add(job.index)
                    fut.release()
                    pending.add(submit(job, -1, "-again"))
                    continue
                res = FrameResult(job.index, job.scene, job.out, error=_error_text(job, exc, starts))
            fut.release()
            done += 1
            results.append(res)
            if res.log:
                bar.write(res.log)
            if res.error:
                failed.append(job.scene)
                bar.write(res.error)
            else:
                if stats:
                    s = dict(res.stats, frame_s=res.frame_s, frame=f"{done + skipped}/{total}")
                    bar.write(_json({"target": job.out, **s}))
                if verbose is not False:
                    what = job.out if spec.save else "(not saved)"
                    bar.write(f"{job.scene} -> {what} ({res.frame_s:.2f} s, {res.worker})")
            bar.step(bool(res.error))
    except KeyboardInterrupt:
        for f in futures:
            f.cancel()
        raise
    finally:
        bar.close()
        try:
            if scheduler:
                try:
                    n_workers = len(client.scheduler_info(n_workers=-1)["workers"])
                except Exception:             # the scheduler is gone: say so below
                    n_workers = None
            client.close()
            if cluster is not None:
                cluster.close()
        finally:
            remove_temporaries([j.out for j in jobs])
    seconds = time.perf_counter() - t0
    if stats:
        times = [r.frame_s for r in results if not r.error]
        stream.write(_json({"target": "batch", "frames": len(jobs), "failed": len(failed), "skipped": skipped,
                     "workers": n_workers, "total_s": seconds,
                     "frames_per_s": (len(jobs) - len(failed)) / seconds if seconds > 0 else None,
                     "frame_mean_s": sum(times) / len(times) if times else None}) + "\n")
    stream.write(summary_line(PROG, len(jobs), len(failed), skipped, seconds, n_workers) + "\n")
    if failed:
        stream.write(f"{PROG}: {len(failed)} of {total} frames failed: {', '.join(failed)}\n")
    stream.flush()
    return 1 if failed else 0
