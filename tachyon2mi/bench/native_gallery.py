"""Gallery: Tachyon | faithful engine | native engine path traced, for real scenes.

``python -m tachyon2mi.bench.native_gallery [--width 320] [--spp 64] [--out docs/native_gallery]``
renders each scene of :data:`SCENES` three times through the command lines a user would type
(``tachyon-nox``; ``tachyon2mi``; ``tachyon2mi --engine mitsuba --integrator path --spp N``)
at ``-res`` width × (width scaled by the scene's aspect), times each process, and writes
``<out>/<scene>.png`` (the three side by side) and ``<out>.md`` (the table). All three
panels are written as Tachyon writes its images, linear values without the sRGB curve: the
native scene's lights are calibrated to give Tachyon's pixel values for direct light
(docs/native.md, Lights), and the curve on top would lift every mid-tone (0.2 -> 0.48).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

EXAMPLES = "/usr/share/doc/tachyon/examples/scenes"
SCENES = [
    ("corpus", "vmd_enantiomers_vmdscene.dat", "VMD: two molecules, fog"),
    ("corpus", "sage_g3d_torus_solids.dat", "Sage: triangle solids on a plane"),
    ("corpus", "sage_g3d_spheres_tube.dat", "Sage: spheres and a tube"),
    ("examples", "teapot.dat", "Tachyon example: STRI teapot, metal highlights"),
    ("examples", "room.dat", "Tachyon example: room of planes, boxes, rings"),
    ("examples", "sc98.dat", "Tachyon example: sc98"),
    ("examples", "dna.dat", "Tachyon example: 1904 spheres"),
    ("examples", "polycyl.dat", "Tachyon example: polycylinders"),
]


def _res(path, width):
    from ..parser import parse
    W, H = parse(path).resolution
    return width, max(1, round(width * H / W))


def _run(cmd, cwd):
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    return time.perf_counter() - t0, r


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.native_gallery")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--out", default="docs/native_gallery")
    ap.add_argument("--only", nargs="*", default=None)
    ap.add_argument("--corpus", default=None, help="the corpus folder (default: ../shared/corpus)")
    a = ap.parse_args(argv)
    from PIL import Image
    from .native_gradients import _cpu
    here = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    corpus = a.corpus or os.path.join(os.path.dirname(here), "shared", "corpus")
    os.makedirs(a.out, exist_ok=True)
    rows = []
    nox = shutil.which("tachyon-nox")
    for where, name, what in SCENES:
        if a.only and name not in a.only:
            continue
        path = os.path.join(corpus if where == "corpus" else EXAMPLES, name)
        if not os.path.exists(path):
            print(f"skip {name}: not found", file=sys.stderr)
            continue
        W, H = _res(path, a.width)
        tmp = tempfile.mkdtemp()
        cwd = os.path.dirname(path)
        times = {}
        panels = []
        if nox:
            t, r = _run([nox, path, "-res", str(W), str(H), "-format", "PPM", "-o", f"{tmp}/t.ppm"], cwd)
            times["tachyon"] = t
            panels.append(Image.open(f"{tmp}/t.ppm").convert("RGB") if os.path.exists(f"{tmp}/t.ppm")
                          else Image.new("RGB", (W, H)))
        base = [sys.executable, "-m", "tachyon2mi", path, "-res", str(W), str(H), "-V"]
        t, r = _run(base + ["-o", f"{tmp}/f.png"], cwd)
        times["faithful"] = t if r.returncode == 0 else None
        panels.append(Image.open(f"{tmp}/f.png").convert("RGB") if r.returncode == 0 else Image.new("RGB", (W, H)))
        t, r = _run(base + ["--engine", "mitsuba", "--integrator", "path", "--spp", str(a.spp),
                            "-o", f"{tmp}/p.png"], cwd)
        times["path"] = t if r.returncode == 0 else None
        if r.returncode != 0:
            print(f"{name}: native engine failed: {r.stderr.strip()[-300:]}", file=sys.stderr)
        panels.append(Image.open(f"{tmp}/p.png").convert("RGB") if r.returncode == 0 else Image.new("RGB", (W, H)))
        strip = Image.new("RGB", (W * len(panels) + 4 * (len(panels) - 1), H), (255, 255, 255))
        for k, im in enumerate(panels):
            strip.paste(im.resize((W, H)), (k * (W + 4), 0))
        png = os.path.join(a.out, os.path.splitext(name)[0] + ".png")
        strip.save(png)
        shutil.rmtree(tmp, ignore_errors=True)
        rows.append((name, what, W, H, times, png))
        fmt = lambda v: "failed" if v is None else f"{v:.1f} s"
        print(f"{name}: " + ", ".join(f"{k} {fmt(v)}" for k, v in times.items()), flush=True)
    cmd = "python -m tachyon2mi.bench.native_gallery " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [f"Command: `{cmd}`; CPU: {_cpu()} (shared with other work while it ran: the times are "
             "whole processes, start-up and JIT compilation included, and only indicative).",
             "", "Panels: tachyon-nox | tachyon2mi (faithful) | tachyon2mi --engine mitsuba --integrator path "
             f"--spp {a.spp} (all three linear, as Tachyon writes images).", ""]
    fmt = lambda v: "failed" if v is None else f"{v:.1f} s"
    for name, what, W, H, times, png in rows:
        rel = os.path.relpath(png, os.path.dirname(os.path.abspath(a.out + ".md")))
        lines += [f"### {name} ({W}×{H})", "", what + ". " + ", ".join(f"{k}: {fmt(v)}" for k, v in times.items()),
                  "", f"![{name}]({rel})", ""]
    with open(a.out + ".md", "w") as f:
        f.write("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
