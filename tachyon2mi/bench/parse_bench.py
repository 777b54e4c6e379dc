"""Parse speed and memory: ``python -m tachyon2mi.bench.parse_bench [--n 1000000]``.

Generates the random-sphere scene (``scenes/gen_spheres.py``) in a temporary folder,
parses it in a fresh Python process (so the peak RSS is the parser's own), does the same
for the example ``balls.dat``, and runs ``tachyon-nox`` on the generated file for a
comparison of its parse time and peak memory.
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
print(json.dumps(dict(import_s=t1 - t0, parse_s=t2 - t1, cpu_s=cpu, objects=s.object_count(),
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="parser speed and memory")
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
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
