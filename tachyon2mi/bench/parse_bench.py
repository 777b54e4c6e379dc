"""Parse speed and memory: ``python -m tachyon2mi.bench.parse_bench [--n 1000000]``.

Generates the random-sphere scene (``scenes/gen_spheres.py``) in a temporary folder,
parses it in a fresh Python process (so the peak RSS is the parser's own), does the same
for the example ``balls.dat``, and runs ``tachyon-nox`` on the generated file for a
comparison of its parse time and peak memory.  :func:`run` is the ``parse`` part of
``python -m tachyon2mi.bench``: a table of MB/s per file whose header names the CPU
model and its SIMD width (:func:`cpu_header`).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BALLS = Path("/usr/share/doc/tachyon/examples/scenes/balls.dat")

_CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from tachyon2mi.parser import parse
t1 = time.perf_counter()
r0 = resource.getrusage(resource.RUSAGE_SELF)
s = parse(sys.argv[1])
r1 = resource.getrusage(resource.RUSAGE_SELF)
t2 = time.perf_counter()
cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
import dataclasses, numpy as np
arrays = 0
for f in dataclasses.fields(s.geometry):
    part = getattr(s.geometry, f.name)
    if dataclasses.is_dataclass(part):
        for g in dataclasses.fields(part):
            v = getattr(part, g.name)
            vs = [getattr(v, h.name) for h in dataclasses.fields(v)] if dataclasses.is_dataclass(v) else [v]
            arrays += sum(x.nbytes for x in vs if isinstance(x, np.ndarray))
print(json.dumps(dict(import_s=t1 - t0, parse_s=t2 - t1, cpu_s=cpu, objects=s.object_count(),
                      arrays_mb=arrays / 1e6,
                      rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)))
"""


def parse_in_child(path: Path) -> dict:
    """Parse ``path`` in a fresh interpreter; also the whole-process wall time."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _CHILD, str(path)], capture_output=True,
                         text=True, env=env, check=True).stdout
    wall = time.perf_counter() - t
    d = json.loads(out.strip().splitlines()[-1])
    d["process_s"] = wall
    return d


_TACHYON_CHILD = r"""
import json, resource, subprocess, sys, time
t = time.perf_counter()
r = subprocess.run(sys.argv[1:], capture_output=True, text=True)
wall = time.perf_counter() - t
print(json.dumps(dict(wall=wall, out=r.stdout,
                      rss_mb=resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024)))
"""


def tachyon(path: Path) -> dict:
    """tachyon-nox on ``path`` at 512x512 without AA: wall time, its parse time, peak RSS.

    It runs under a fresh Python wrapper so that RUSAGE_CHILDREN holds only Tachyon.
    """
    exe = shutil.which("tachyon-nox")
    if exe is None:
        return {}
    cmd = [sys.executable, "-c", _TACHYON_CHILD, exe, path.name, "-res", "512", "512",
           "-aasamples", "0", "-format", "PPM", "-o", str(path.parent / "x.ppm")]
    d = json.loads(subprocess.run(cmd, cwd=path.parent, capture_output=True, text=True,
                                  check=True).stdout)
    m = re.search(r"Scene Parsing Time:\s+([\d.]+)", d["out"])
    n = re.search(r"Scene contains (\d+) objects", d["out"])
    return dict(process_s=d["wall"], parse_s=float(m.group(1)) if m else None,
                objects=int(n.group(1)) if n else None, rss_mb=d["rss_mb"])


def cpu_header() -> str:
    """The CPU model, its count and SIMD width (docs_tables.machine)."""
    from .. import docs_tables
    return docs_tables.machine().describe()


COLS = [("file", "file", "{}"), ("MB", "mb", "{:.1f}"), ("objects", "objects", "{}"),
        ("parse s", "parse_s", "{:.3f}"), ("MB/s", "mb_s", "{:.0f}"),
        ("CPU s", "cpu_s", "{:.3f}"), ("MB/s of CPU", "mb_cpu_s", "{:.0f}"),
        ("peak RSS MB", "rss_mb", "{:.0f}"), ("arrays MB", "arrays_mb", "{:.0f}"),
        ("tachyon-nox parse s", "tachyon_parse_s", "{}"),
        ("tachyon-nox peak RSS MB", "tachyon_rss_mb", "{}")]


def _row(path: Path, runs: list, ref: dict) -> dict:
    med = lambda k: sorted(r[k] for r in runs)[len(runs) // 2]      # noqa: E731
    mb = path.stat().st_size / 1e6
    parse_s, cpu_s = med("parse_s"), med("cpu_s")
    return dict(file=path.name, mb=mb, objects=runs[0]["objects"], parse_s=parse_s,
                mb_s=mb / parse_s, cpu_s=cpu_s, mb_cpu_s=mb / cpu_s, rss_mb=med("rss_mb"),
                arrays_mb=runs[0]["arrays_mb"], tachyon_parse_s=ref.get("parse_s") or "-",
                tachyon_rss_mb=round(ref["rss_mb"]) if ref.get("rss_mb") else "-")


def run(n: int = 1_000_000, seed: int = 1, repeat: int = 3, out=None) -> list:
    """Rows of :data:`COLS`: the generated n-sphere file and balls.dat, each parsed
    ``repeat`` times in fresh processes (medians), tachyon-nox once on the big file."""
    sys.path.insert(0, str(REPO / "scenes"))
    import gen_spheres                                  # noqa: E402
    rows = []
    with tempfile.TemporaryDirectory() as d:
        big = Path(d) / f"spheres_{n}.dat"
        with open(big, "w") as fh:
            gen_spheres.write(fh, n, seed)
        rows.append(_row(big, [parse_in_child(big) for _ in range(repeat)], tachyon(big)))
    if BALLS.exists():
        rows.append(_row(BALLS, [parse_in_child(BALLS) for _ in range(repeat)], {}))
    if out is not None:
        from .common import write_table
        write_table(rows, out, "parse")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="parser speed and memory")
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--table", action="store_true",
                    help="only the bench table (MB/s, medians of --repeat fresh processes)")
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    if a.table:
        from .common import markdown
        print(f"Parsing ({cpu_header()}; median of {a.repeat} fresh processes)\n")
        print(markdown(run(a.n, a.seed, a.repeat), COLS))
        return 0
    sys.path.insert(0, str(REPO / "scenes"))
    import gen_spheres                                  # noqa: E402
    with tempfile.TemporaryDirectory() as d:
        big = Path(d) / f"spheres_{a.n}.dat"
        t = time.perf_counter()
        with open(big, "w") as fh:
            gen_spheres.write(fh, a.n, a.seed)
        print(f"generated {big.name}: {big.stat().st_size / 1e6:.1f} MB in "
              f"{time.perf_counter() - t:.1f} s")
        ours = parse_in_child(big)
        print(f"tachyon2mi  {a.n} spheres: parse {ours['parse_s']:.2f} s "
              f"(CPU {ours['cpu_s']:.2f} s), process "
              f"{ours['process_s']:.2f} s, peak RSS {ours['rss_mb']:.0f} MB, "
              f"{ours['objects']} objects")
        ref = tachyon(big)
        if ref:
            print(f"tachyon-nox {a.n} spheres: parse {ref['parse_s']} s, process "
                  f"{ref['process_s']:.2f} s (incl. 512x512 render), peak RSS "
                  f"{ref['rss_mb']:.0f} MB, {ref['objects']} objects")
            if ref.get("parse_s"):
                print(f"ratio ours/tachyon: parse {ours['parse_s'] / ref['parse_s']:.2f}x, "
                      f"peak RSS {ours['rss_mb'] / ref['rss_mb']:.2f}x")
    if BALLS.exists():
        b = parse_in_child(BALLS)
        print(f"tachyon2mi  balls.dat: parse {b['parse_s']:.3f} s, whole process "
              f"{b['process_s']:.3f} s, peak RSS {b['rss_mb']:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
