"""Scaling with the number of primitives: parse time, ``render_s`` and peak memory of
one fresh process per size, for us and for tachyon-nox (2 threads).

Sizes: spheres 10^3..10^6 (``scenes/gen_spheres.py``), cylinders 10^3..10^5 and
triangles 10^3..10^6 (:mod:`tachyon2mi.bench.gen`); ``--max-n`` caps them.  Our child
process parses, renders at ``--scaling-res`` (default 256x256, 1 sample per pixel) and
reports ``ru_maxrss``; Tachyon runs under a small Python wrapper so that
``RUSAGE_CHILDREN`` holds Tachyon alone, and its own "Scene Parsing Time" and
"Ray Tracing Time" are read from its output.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

from . import common as C
from . import gen
from .parse_bench import _TACHYON_CHILD

SIZES = {"spheres": [10 ** 3, 10 ** 4, 10 ** 5, 10 ** 6],
         "cylinders": [10 ** 3, 10 ** 4, 10 ** 5],
         "triangles": [10 ** 3, 10 ** 4, 10 ** 5, 10 ** 6]}

_OURS_CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from tachyon2mi.parser import parse
from tachyon2mi.render import render
from tachyon2mi.options import RenderOptions
from tachyon2mi.overrides import Overrides, apply
t1 = time.perf_counter()
s = parse(sys.argv[1])
t2 = time.perf_counter()
rss_parse = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
W, H = int(sys.argv[2]), int(sys.argv[3])
s = apply(s, Overrides(res=(W, H)))
r = render(s, RenderOptions(spp=1, threads=2, progress="off"))
t3 = time.perf_counter()
print(json.dumps(dict(import_s=t1 - t0, parse_s=t2 - t1, compile_s=r.stats.get("compile_s"),
                      render_s=r.stats.get("render_s"), render_call_s=t3 - t2,
                      rss_parse_mb=rss_parse,
                      rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)))
"""


def ours(path: Path, res: tuple, timeout: float) -> dict:
    t = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-c", _OURS_CHILD, str(path), str(res[0]), str(res[1])],
                           capture_output=True, text=True, env=C.conf._package_env(), timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:g} s"}
    wall = time.perf_counter() - t
    if p.returncode != 0:
        return {"error": (p.stderr or p.stdout).strip().splitlines()[-1:] or ["?"]}
    d = json.loads(p.stdout.strip().splitlines()[-1])
    d["process_s"] = wall
    return d


def tachyon(path: Path, res: tuple, timeout: float) -> dict:
    cmd = [sys.executable, "-c", _TACHYON_CHILD, C.TACHYON, path.name, "-res", str(res[0]), str(res[1]),
           "-aasamples", "0", "-numthreads", "2", "-format", "PPM", "-o", str(path.parent / "t.ppm")]
    try:
        p = subprocess.run(cmd, cwd=path.parent, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:g} s"}
    d = json.loads(p.stdout)
    t = C.tachyon_times(d["out"])
    return dict(process_s=d["wall"], parse_s=t["parse_s"], preprocess_s=t["preprocess_s"],
                render_s=t["trace_s"], rss_mb=d["rss_mb"])


def run(kinds: List[str], max_n: int, res: tuple, out: Optional[Path], timeout: float = 900) -> List[dict]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="t2mi-scale-") as d:
        for kind in kinds:
            for i, n in enumerate([n for n in SIZES[kind] if n <= max_n]):
                path = Path(d) / f"{kind}_{n}.dat"
                with open(path, "w") as fh:
                    gen.WRITERS[kind](fh, n)
                if i == 0:
                    ours(path, res, timeout)          # warm the kernel cache (not recorded)
                o, t = ours(path, res, timeout), tachyon(path, res, timeout)
                row = dict(kind=kind, n=n, mb=path.stat().st_size / 1e6,
                           ours_parse_s=o.get("parse_s"), ours_compile_s=o.get("compile_s"),
                           ours_render_s=o.get("render_s"), ours_process_s=o.get("process_s"),
                           ours_rss_mb=o.get("rss_mb"), ours_error=o.get("error"),
                           tachyon_parse_s=t.get("parse_s"), tachyon_preprocess_s=t.get("preprocess_s"),
                           tachyon_render_s=t.get("render_s"),
                           tachyon_process_s=t.get("process_s"), tachyon_rss_mb=t.get("rss_mb"),
                           tachyon_error=t.get("error"))
                row["parse_ratio"] = C.ratio(row["ours_parse_s"], row["tachyon_parse_s"])
                row["render_ratio"] = C.ratio(row["ours_render_s"], row["tachyon_render_s"])
                row["rss_ratio"] = C.ratio(row["ours_rss_mb"], row["tachyon_rss_mb"])
                rows.append(row)
                print("  " + "  ".join(f"{k}={C.fmt(v)}" for k, v in row.items() if v is not None),
                      flush=True)
                path.unlink()
    C.write_table(rows, out, "scaling")
    _charts(rows, out)
    return rows


COLS = [("kind", "kind", "{}"), ("N", "n", "{}"), ("ours parse s", "ours_parse_s", "{:.3f}"),
        ("Tachyon parse s", "tachyon_parse_s", "{:.3f}"), ("parse ratio", "parse_ratio", "{:.1f}"),
        ("ours compile s", "ours_compile_s", "{:.3f}"),
        ("Tachyon preprocess s", "tachyon_preprocess_s", "{:.3f}"),
        ("ours render_s", "ours_render_s", "{:.3f}"), ("Tachyon trace s", "tachyon_render_s", "{:.3f}"),
        ("render ratio", "render_ratio", "{:.1f}"), ("ours RSS MB", "ours_rss_mb", "{:.0f}"),
        ("Tachyon RSS MB", "tachyon_rss_mb", "{:.0f}"), ("RSS ratio", "rss_ratio", "{:.1f}"),
        ("ours process s", "ours_process_s", "{:.2f}"), ("Tachyon process s", "tachyon_process_s", "{:.2f}")]


def _charts(rows, out):
    plt = C.pyplot() if out else None
    if plt is None or not rows:
        return
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, (what, label) in zip(axes, (("parse_s", "parse s"), ("render_s", "render s (256², 1 spp)"),
                                        ("rss_mb", "peak RSS MB"))):
        for kind in dict.fromkeys(r["kind"] for r in rows):
            rs = [r for r in rows if r["kind"] == kind]
            for who, style in (("ours", "o-"), ("tachyon", "x--")):
                pts = [(r["n"], r[f"{who}_{what}"]) for r in rs if r.get(f"{who}_{what}")]
                if pts:
                    ax.plot(*zip(*pts), style, label=f"{'tachyon2mi' if who == 'ours' else 'tachyon-nox'} {kind}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("primitives")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=6)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    C.chart_note(fig, C.machine_line())
    fig.savefig(out / "scaling.png", dpi=110)
    plt.close(fig)
