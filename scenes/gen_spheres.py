"""Write a large random Tachyon scene: N spheres in a box, a few TEXDEF textures,
a camera and lights.  Deterministic for a given seed (used by the parse benchmark).

    python scenes/gen_spheres.py --n 1000000 --seed 1 -o big.dat
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

HEADER = """BEGIN_SCENE
  RESOLUTION 512 512
CAMERA
  ZOOM 1.0
  ASPECTRATIO 1.0
  ANTIALIASING 0
  RAYDEPTH 4
  CENTER 0.0 0.0 -3.0
  VIEWDIR 0.0 0.0 1.0
  UPDIR 0.0 1.0 0.0
END_CAMERA
BACKGROUND 0.1 0.1 0.2
LIGHT CENTER 4 4 -6 RAD 0.1 COLOR 0.8 0.8 0.8
LIGHT CENTER -4 2 -6 RAD 0.1 COLOR 0.4 0.4 0.5
DIRECTIONAL_LIGHT DIRECTION 0 -1 1 COLOR 0.3 0.3 0.3
"""


def texdefs(k: int, rng: np.random.Generator) -> str:
    lines = []
    for t in range(k):
        r, g, b = rng.random(3)
        lines.append(f"TEXDEF tex{t} AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0.0 OPACITY 1.0\n"
                     f"  PHONG PLASTIC 0.4 PHONG_SIZE 30\n"
                     f"  COLOR {r:.4f} {g:.4f} {b:.4f} TEXFUNC 0\n")
    return "".join(lines)


def write(out, n: int, seed: int, ntex: int = 8, chunk: int = 100_000) -> None:
    """Stream the scene to ``out`` (a text file object), ``chunk`` spheres at a time."""
    rng = np.random.default_rng(seed)
    out.write(HEADER)
    out.write(texdefs(ntex, rng))
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        c = rng.uniform(-1.0, 1.0, size=(m, 3))
        r = rng.uniform(0.001, 0.01, size=m)
        t = rng.integers(0, ntex, size=m)
        out.write("".join(
            f"SPHERE CENTER {x:.5f} {y:.5f} {z:.5f} RAD {rad:.5f} tex{ti}\n"
            for (x, y, z), rad, ti in zip(c.tolist(), r.tolist(), t.tolist())))
    out.write("END_SCENE\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="number of spheres")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--textures", type=int, default=8)
    ap.add_argument("-o", "--output", default="-", help="output file ('-': stdout)")
    a = ap.parse_args(argv)
    if a.output == "-":
        write(sys.stdout, a.n, a.seed, a.textures)
    else:
        with open(a.output, "w") as fh:
            write(fh, a.n, a.seed, a.textures)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
