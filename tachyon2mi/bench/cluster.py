"""``python -m tachyon2mi.bench --parts cluster``: a movie batch serial, on local Dask
workers and as one tachyon-nox process per frame, in one run; then what the measured
costs predict for bigger clusters.

Measured (each a whole command, wall clock, the frames from ``scenes/gen_frames.py``):

* ``serial``: ``python -m tachyon2mi FRAMES -o DIR/ -format PPM --threads 2``;
* ``workers``: the same with ``--workers W`` (a local cluster, its start included;
  each worker's Dr.Jit gets ``cpu_count // W`` threads);
* ``tachyon-nox``: a loop of ``tachyon-nox FRAME -format PPM -numthreads 2``, one
  process per frame.

The serial and cluster images are compared byte for byte.  The scheduler's cost per
task ``s`` is measured with no-op tasks on a local cluster (their count divided into
the wall time of submitting and collecting them, as the batch client does).

The scaling model: a batch of n frames on W workers, each as fast as one worker here,
takes ``T(W) = t0 + c + max(ceil(n / W) * f, n * s)``, where ``f`` is the per-frame time
of a warm worker (mean ``frame_s`` of the local cluster's frames after each worker's
first), ``c`` the extra time of a worker's first frame (its compile), ``t0`` the start
(the local run's wall time less its frames' share) and ``n * s`` the scheduler's floor
(one scheduler handles every task).  It leaves out what this machine cannot show: the
shared file system's bandwidth, job queue waits and workers joining late.
"""
from __future__ import annotations

import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

from . import common as C
from .frames import _frames_module, parse_stats

DOC = C.REPO / "docs" / "cluster.md"
BEGIN = "<!-- bench:cluster begin (python -m tachyon2mi.bench --parts cluster writes this) -->"
END = "<!-- bench:cluster end -->"
SCALE = (1, 2, 8, 64, 512)
MOVIES = (200, 10_000)


def cpu_line() -> str:
    """The CPU model, its count and SIMD width (one reader for every bench: docs_tables.machine)."""
    from .. import docs_tables
    return docs_tables.machine().describe()


def _noop(i):
    return i


def scheduler_overhead(workers: int = 2, tasks: int = 2000) -> dict:
    """Seconds per task of submitting and collecting no-op tasks on a local cluster, and
    the round trip of one task."""
    import distributed
    from ..cluster.client import environ_kept, local_cluster
    with environ_kept():
        return _overhead(distributed, local_cluster(workers), tasks)


def _overhead(distributed, lc, tasks: int) -> dict:
    try:
        with distributed.Client(lc) as client:
            client.submit(_noop, -1, pure=False).result()          # warm
            t = time.perf_counter()
            for _ in range(20):
                client.submit(_noop, 0, pure=False).result()
            round_trip = (time.perf_counter() - t) / 20
            t = time.perf_counter()
            futs = [client.submit(_noop, i, pure=False, retries=1, priority=-i) for i in range(tasks)]
            for f in distributed.as_completed(futs):
                f.result()
                f.release()
            per_task = (time.perf_counter() - t) / tasks
    finally:
        lc.close()
    return dict(tasks=tasks, per_task_s=per_task, round_trip_s=round_trip)


def _run(cmd: List[str], timeout: float) -> tuple:
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=C.conf._package_env(), timeout=timeout)
    return time.perf_counter() - t, p


def predict(n: int, w: int, f: float, c: float, t0: float, s: float) -> float:
    return t0 + c + max(math.ceil(n / w) * f, n * s)


def run(src: Path, n: int = 200, workers: int = 2, out: Optional[Path] = None,
        timeout: float = 3600, seed: int = 1) -> dict:
    gf = _frames_module()
    with tempfile.TemporaryDirectory(prefix="t2mi-cluster-") as d:
        paths = gf.write_frames(str(src), n, d + "/in", seed)
        base = [sys.executable, "-m", "tachyon2mi", *paths, "-format", "PPM", "--stats", "--no-progress", "-V"]
        serial_s, ps = _run(base + ["-o", d + "/serial/", "--threads", "2"], timeout)
        cluster_s, pc = _run(base + ["-o", d + "/cluster/", "--workers", str(workers)], timeout)
        tach = []
        t = time.perf_counter()
        for path in paths:
            w = C.Work(Path(path))
            try:
                tach.append(w.tachyon((), timeout).wall_s)
            finally:
                w.close()
        tachyon_s = time.perf_counter() - t
        names = sorted(os.listdir(d + "/serial"))
        same = sum(Path(d, "serial", k).read_bytes() == Path(d, "cluster", k).read_bytes()
                   for k in names if Path(d, "cluster", k).exists())
    frames = [b for b in parse_stats(pc.stderr) if b.get("target") != "batch"]
    warm = [b["frame_s"] for b in frames if b.get("worker_frame", 1) > 1]
    cold = [b["frame_s"] for b in frames if b.get("worker_frame") == 1]
    serial_frames = [b for b in parse_stats(ps.stderr) if b.get("target") != "batch"]
    over = scheduler_overhead(workers)
    f = statistics.mean(warm) if warm else float("nan")
    c = max(0.0, (statistics.mean(cold) if cold else f) - f)
    t0 = max(0.0, cluster_s - c - math.ceil(n / workers) * f)
    rows = [dict(run="serial batch (1 process, --threads 2)", wall_s=serial_s, fps=n / serial_s,
                 exit=ps.returncode),
            dict(run=f"--workers {workers} (local Dask cluster)", wall_s=cluster_s, fps=n / cluster_s,
                 exit=pc.returncode),
            dict(run="tachyon-nox, one process per frame (-numthreads 2)", wall_s=tachyon_s,
                 fps=n / tachyon_s, exit=0)]
    for r in rows:
        r["vs_tachyon"] = r["fps"] / (n / tachyon_s)
    model = []
    for m in MOVIES:
        for w in SCALE:
            T = predict(m, w, f, c, t0, over["per_task_s"])
            model.append(dict(frames=m, workers=w, wall_s=T, fps=m / T,
                              bound="scheduler" if m * over["per_task_s"] > math.ceil(m / w) * f else "workers",
                              efficiency=(m * f / w) / T))
    summary = dict(frames=n, workers=workers, identical=same, compared=len(names),
                   serial_later_frame_mean_s=statistics.mean(b["frame_s"] for b in serial_frames[1:])
                   if len(serial_frames) > 1 else None,
                   worker_warm_frame_mean_s=f, worker_first_frame_extra_s=c, start_s=t0,
                   warm_frames_compiled=sum((b.get("kernels") or {}).get("compiled", 0) for b in frames
                                            if b.get("worker_frame", 1) > 1),
                   tachyon_process_mean_s=statistics.mean(tach), **{f"scheduler_{k}": v for k, v in over.items()})
    C.write_table(rows, out, "cluster")
    C.write_table(model, out, "cluster_model")
    if out:
        C.write_table([summary], out, "cluster_summary")
    return dict(rows=rows, model=model, summary=summary)


def markdown(res: dict, src: Path) -> str:
    s = res["summary"]
    n, w = s["frames"], s["workers"]
    head = (f"Produced by `python -m tachyon2mi.bench --parts cluster` ({n} frames of {src.name} from "
            f"`scenes/gen_frames.py`, seed 1, at the scene's resolution) on {cpu_line()}; {C.load()} "
            f"when the table was written.  The machine was shared with other jobs while it ran, so "
            f"the times are noisy; the three runs are one after another in the same period.\n\n")
    t1 = C.markdown(res["rows"], [("run", "run", "{}"), ("wall s", "wall_s", "{:.1f}"),
                                  ("frames/s", "fps", "{:.2f}"), ("× tachyon-nox", "vs_tachyon", "{:.2f}"),
                                  ("exit", "exit", "{}")])
    facts = (f"\n\nImages of the serial batch and of `--workers {w}` byte-identical: {s['identical']} of "
             f"{s['compared']}.  Kernels compiled by the workers' frames after their first: "
             f"{s['warm_frames_compiled']}.  Per frame: serial batch {C.fmt(s['serial_later_frame_mean_s'])} s "
             f"(after the first), a warm worker {C.fmt(s['worker_warm_frame_mean_s'])} s "
             f"({os.cpu_count() // w} Dr.Jit thread{'s' if os.cpu_count() // w != 1 else ''} each), "
             f"a worker's first frame {C.fmt(s['worker_first_frame_extra_s'])} s more, tachyon-nox "
             f"{C.fmt(s['tachyon_process_mean_s'])} s a process.  Dask's cost per task "
             f"(no-op tasks, {s['scheduler_tasks']} submitted and collected): "
             f"{s['scheduler_per_task_s'] * 1e3:.2f} ms; one task's round trip "
             f"{s['scheduler_round_trip_s'] * 1e3:.1f} ms.\n\n")
    model = ("Predicted by `T(W) = t0 + c + max(ceil(n/W)·f, n·s)` with the figures above "
             f"(f = {C.fmt(s['worker_warm_frame_mean_s'])} s, c = {C.fmt(s['worker_first_frame_extra_s'])} s, "
             f"t0 = {C.fmt(s['start_s'])} s, s = {s['scheduler_per_task_s'] * 1e3:.2f} ms), every worker as fast "
             "as one of the local workers, the file system never the bottleneck "
             "(efficiency: n·f/W over T):\n\n")
    t2 = C.markdown(res["model"], [("frames", "frames", "{}"), ("workers", "workers", "{}"),
                                   ("predicted s", "wall_s", "{:.1f}"), ("frames/s", "fps", "{:.1f}"),
                                   ("efficiency", "efficiency", "{:.2f}"), ("bound by", "bound", "{}")])
    return head + t1 + facts + model + t2


def write_doc(text: str, doc: Path = DOC) -> None:
    """Put ``text`` between the markers of ``doc`` (appended with them when absent)."""
    old = doc.read_text() if doc.exists() else ""
    block = f"{BEGIN}\n{text}\n{END}"
    if BEGIN in old and END in old:
        new = re.sub(re.escape(BEGIN) + r".*?" + re.escape(END), lambda _: block, old, flags=re.S)
    else:
        new = old.rstrip("\n") + "\n\n## Measured\n\n" + block + "\n"
    tmp = doc.with_suffix(".md.tmp")
    tmp.write_text(new)
    os.replace(tmp, doc)
