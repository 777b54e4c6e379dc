"""Make N distinct frames of one scene by jittering its atoms (a stand-in for an MD trajectory).

    python scenes/gen_frames.py ../shared/corpus/vmd_gammps_DPP.dat --n 50 -o frames/ --seed 1

Every ``SPHERE ... CENTER x y z`` (any case, any whitespace between the words, as VMD
writes ``Sphere \\n  Center x y z``) gets its three numbers moved by a uniform random
amount in [-jitter, +jitter] (scene units; ``--jitter``, default 0.004).  Only those
numbers change: every other byte of the file -- comments, whitespace, textures,
camera, lights, other primitives -- is copied unchanged, so all frames have the same
structure.  The frames are written as ``DIR/STEM.0000.dat`` ... (deterministic for a
given ``--seed``).
"""
from __future__ import annotations

import argparse
import os
import random
import re
import sys

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
# "Sphere" then "Center" as the next word, then three numbers; whitespace kept as is.
SPHERE_CENTER = re.compile(
    rf"(\bSPHERE\s+CENTER\s+)({_NUM})(\s+)({_NUM})(\s+)({_NUM})(?![\w.])", re.IGNORECASE)


def jitter_text(text: str, rng: random.Random, amount: float) -> tuple:
    """(new text, number of spheres moved)."""
    count = 0

    def move(m):
        nonlocal count
        count += 1
        xs = [float(m.group(i)) + rng.uniform(-amount, amount) for i in (2, 4, 6)]
        return (m.group(1) + f"{xs[0]:.6g}" + m.group(3) + f"{xs[1]:.6g}" + m.group(5)
                + f"{xs[2]:.6g}")

    return SPHERE_CENTER.sub(move, text), count


def write_frames(src: str, n: int, out_dir: str, seed: int = 0, amount: float = 0.004) -> list:
    """Write ``n`` jittered copies of ``src`` into ``out_dir``; returns their paths."""
    with open(src, newline="") as fh:
        text = fh.read()
    os.makedirs(out_dir, exist_ok=True)
    stem = os.path.splitext(os.path.basename(src))[0]
    rng = random.Random(seed)
    paths = []
    for k in range(n):
        new, count = jitter_text(text, rng, amount)
        if count == 0:
            raise ValueError(f"{src}: no 'SPHERE CENTER x y z' found to jitter")
        p = os.path.join(out_dir, f"{stem}.{k:04d}.dat")
        with open(p, "w", newline="") as fh:
            fh.write(new)
        paths.append(p)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", help="the scene to copy (e.g. ../shared/corpus/vmd_gammps_DPP.dat)")
    ap.add_argument("--n", type=int, default=50, help="number of frames (default 50)")
    ap.add_argument("-o", "--output", default="frames", help="output folder (default frames/)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jitter", type=float, default=0.004,
                    help="largest move per coordinate, scene units (default 0.004)")
    a = ap.parse_args(argv)
    try:
        paths = write_frames(a.src, a.n, a.output, a.seed, a.jitter)
    except (OSError, ValueError) as e:
        print(f"gen_frames: error: {e}", file=sys.stderr)
        return 1
    print(f"wrote {len(paths)} frames to {a.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
