"""Deep ray trees against tachyon-nox: Sage's "cotangent spheres" docstring example
(``scenes/sage_cotangent_spheres.dat``: four mirror-glass spheres over a plane, 800×600,
ANTIALIASING 4, RAYDEPTH 12; docs/deep-rays.md), whole processes in interleaved pairs.

Each pair runs tachyon-nox (``-numthreads 2``) and then ours (``python -m tachyon2mi
SCENE --no-server --threads 2 --stats``); each process is timed by wall clock and by the
CPU seconds (user + sys) the kernel accounts to it (``os.wait4``), which other processes on
a shared machine disturb far less than the wall clock. Medians over the pairs; ``ratio``
is ours / Tachyon's. Ours runs once untimed first (Dr.Jit's kernel cache warm)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

from . import common as C

SCENE = Path(__file__).resolve().parents[2] / "scenes" / "sage_cotangent_spheres.dat"
COLS = [("scene", "scene", "{}"), ("pairs", "pairs", "{}"),
        ("Tachyon wall s", "tachyon_wall", "{:.2f}"), ("ours wall s", "ours_wall", "{:.2f}"),
        ("wall ratio", "wall_ratio", "{:.2f}"),
        ("Tachyon CPU s", "tachyon_cpu", "{:.2f}"), ("ours CPU s", "ours_cpu", "{:.2f}"),
        ("CPU ratio", "cpu_ratio", "{:.2f}"), ("ours render_s", "render_s", "{:.2f}"),
        ("ours peak MB", "ours_mb", "{:.0f}"), ("levels", "levels", "{}")]


def _timed(cmd, cwd, timeout) -> dict:
    """Wall and CPU seconds, peak resident MB and stderr of one process."""
    t = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        p = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=err)
        deadline = t + timeout
        while True:
            pid, status, ru = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                p.kill()
                pid, status, ru = os.wait4(p.pid, 0)
                raise RuntimeError(f"timed out after {timeout:.0f} s: {' '.join(cmd)}")
            time.sleep(0.02)
        wall = time.perf_counter() - t
        err.seek(0)
        text = err.read().decode(errors="replace")
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"exit {os.waitstatus_to_exitcode(status)}: {' '.join(cmd)}\n{text[-400:]}")
    return dict(wall=wall, cpu=ru.ru_utime + ru.ru_stime, mb=ru.ru_maxrss / 1024.0, stderr=text)


def _stats(text: str) -> dict:
    for line in reversed(text.splitlines()):
        if line.startswith("{") and "render_s" in line:
            return json.loads(line)
    return {}


def run(pairs: int = 3, scene: Path = SCENE, timeout: float = 600) -> List[dict]:
    work = C.Work(scene)
    try:
        out = os.path.join(work.dir, "x.ppm")
        tachyon = [C.TACHYON, work.ref_scene, "-format", "PPM", "-o", out, "-numthreads", "2"]
        ours = [sys.executable, "-m", "tachyon2mi", str(scene.resolve()), "-o", out, "-format", "PPM",
                "--stats", "--no-progress", "--no-server", "--threads", "2"]
        env_cwd = str(scene.resolve().parent)
        _timed(ours, env_cwd, timeout)                     # untimed: the kernel cache warm
        t_runs, o_runs = [], []
        for _ in range(pairs):
            t_runs.append(_timed(tachyon, work.ref_cwd, timeout))
            o_runs.append(_timed(ours, env_cwd, timeout))
    finally:
        work.close()
    st = _stats(o_runs[-1]["stderr"])
    med = lambda runs, k: C.median([r[k] for r in runs])
    row = dict(scene=scene.stem, pairs=pairs, tachyon_wall=med(t_runs, "wall"), ours_wall=med(o_runs, "wall"),
               tachyon_cpu=med(t_runs, "cpu"), ours_cpu=med(o_runs, "cpu"), ours_mb=med(o_runs, "mb"),
               render_s=C.median([_stats(r["stderr"]).get("render_s") for r in o_runs]),
               levels=st.get("levels"))
    row["wall_ratio"] = C.ratio(row["ours_wall"], row["tachyon_wall"])
    row["cpu_ratio"] = C.ratio(row["ours_cpu"], row["tachyon_cpu"])
    return [row]


def main(argv: Optional[list] = None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.deep_rays", description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--scene", type=Path, default=SCENE)
    a = p.parse_args(argv)
    from .startup import cpu
    print(f"{cpu()}; {C.load()}")
    print(C.markdown(run(a.pairs, a.scene), COLS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
