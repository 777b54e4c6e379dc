"""CPU seconds of the compile steps that grow with the sphere count: the sphere grid
(:mod:`tachyon2mi.compile.sphere_grid`) and the pixel mask (:mod:`tachyon2mi.compile.coverage`).

``python -m tachyon2mi.bench.compile_phase SCENE [--repeat N]`` parses the scene once,
builds its geometry, then times each step N times in this process (``time.process_time``:
user + sys CPU of this process, which says more than the wall clock on a shared machine)
and prints the medians, with the CPU model and its SIMD width.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def measure(path: str, repeat: int = 3) -> dict:
    import mitsuba as mi
    if not mi.variant():
        mi.set_variant("llvm_ad_rgb")
    from ..compile import _analytic, _scapes
    from ..compile import coverage, geometry, materials, sphere_grid
    from ..parser import parse
    from ..plugins.tachyon_camera import camera_frame
    scene = parse(path)
    table = materials.build_table(scene.textures)
    W, H = scene.resolution
    frame = camera_frame(scene.camera, W, H)
    built = geometry.build(scene, table.opacity, frame.py / H, scene.camera.projection == "orthographic",
                           sphere_grid=True, extra_triangles=_scapes(scene))
    ids = np.r_[built.opaque_spheres, built.single_spheres].astype(np.int64)
    planes, icyls = _analytic(scene, built.origin)
    grid_s, mask_s = [], []
    grid = mask = None
    for _ in range(repeat):
        t = time.process_time()
        grid = sphere_grid.build(built.sphere_center, built.sphere_radius, ids)
        grid_s.append(time.process_time() - t)
        t = time.process_time()
        mask = coverage.pixel_mask(frame, built, scene, built.origin, len(planes) + len(icyls))
        mask_s.append(time.process_time() - t)
    return dict(spheres=len(ids), grid_cpu_s=statistics.median(grid_s), mask_cpu_s=statistics.median(mask_s),
                entries=None if grid is None else len(grid.index),
                cells=None if grid is None else int(np.prod(grid.dims)),
                traced=None if mask is None else int(mask.sum()))


TARGET_S = 0.5               # grid + mask of 10⁶ spheres (issue 19, item 3)
COLS = [("spheres", "spheres", "{}"), ("grid CPU s", "grid_cpu_s", "{:.3f}"),
        ("mask CPU s", "mask_cpu_s", "{:.3f}"), ("together s", "total_cpu_s", "{:.3f}"),
        ("≤ 0.5 s", "meets", "{}"), ("grid entries", "entries", "{}"), ("cells", "cells", "{}"),
        ("pixels to trace", "traced", "{}")]


def run(n: int = 1_000_000, seed: int = 1, repeat: int = 3, out=None) -> list:
    """The ``compile`` part of ``python -m tachyon2mi.bench``: the generated n-sphere file
    (``scenes/gen_spheres.py``), measured by this module in a fresh process."""
    import json
    import os
    import subprocess
    import sys
    import tempfile
    from pathlib import Path
    from .parse_bench import REPO
    sys.path.insert(0, str(REPO / "scenes"))
    import gen_spheres                                  # noqa: E402
    with tempfile.TemporaryDirectory() as d:
        big = Path(d) / f"spheres_{n}.dat"
        with open(big, "w") as fh:
            gen_spheres.write(fh, n, seed)
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        code = ("import json, sys; from tachyon2mi.bench.compile_phase import measure; "
                "print(json.dumps(measure(sys.argv[1], int(sys.argv[2]))))")
        r = subprocess.run([sys.executable, "-c", code, str(big), str(repeat)], capture_output=True,
                           text=True, env=env, check=True)
    d = json.loads(r.stdout.strip().splitlines()[-1])
    d["total_cpu_s"] = d["grid_cpu_s"] + d["mask_cpu_s"]
    d["meets"] = "yes" if d["total_cpu_s"] <= TARGET_S else "no"
    rows = [d]
    if out is not None:
        from .common import write_table
        write_table(rows, out, "compile")
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.compile_phase", description=__doc__.split("\n\n")[0])
    p.add_argument("scene")
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args(argv)
    from .parse_bench import cpu_header
    d = measure(a.scene, a.repeat)
    print(f"{cpu_header()}; median of {a.repeat}")
    print(f"spheres {d['spheres']}: grid {d['grid_cpu_s']:.3f} s CPU ({d['entries']} entries in {d['cells']} cells), "
          f"mask {d['mask_cpu_s']:.3f} s CPU ({d['traced']} pixels to trace), "
          f"together {d['grid_cpu_s'] + d['mask_cpu_s']:.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
