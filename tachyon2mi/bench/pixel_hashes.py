"""Bit-identity of the rendered pixels: SHA-256 of every example and corpus scene's float image.

A change meant to make the render faster and leave every pixel as it was is checked by
writing the hashes before it and comparing after::

    python -m tachyon2mi.bench.pixel_hashes --write before.tsv
    python -m tachyon2mi.bench.pixel_hashes --check before.tsv

Each scene is parsed and rendered in this one process at its own settings (resolution,
ANTIALIASING + 1 samples, seed 0: what ``--parts scenes`` of the bench and the image
tests use), and the hash is of the linear float32 image before any quantisation, so a
change of one unit in the last place shows.  One thread by default: with two, scenes
whose lanes add to one pixel (several samples a pixel, or a mirror and a transparent
child of one ray) differ by 1–3 ulp from run to run, because Dr.Jit's per-thread
partial images are summed in whatever order the threads finish.  The heavy scenes
(``--small``, default ``sc98ao,dnadof``: ambient occlusion and depth of field, minutes at
their own sample counts) run at 96x72 with their own samples.  Each line also gives the
render call's wall and CPU seconds (user + system of this process, all threads; the
scene's compile included), which are what to compare on a loaded machine.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

EXAMPLES = Path("/usr/share/doc/tachyon/examples/scenes")
SMALL_RES = (96, 72)


def corpus_dir() -> Optional[Path]:
    """The shared corpus beside the checkout (../shared/corpus), or /work/shared/corpus."""
    here = Path(__file__).resolve().parents[2]
    for d in (here.parent / "shared" / "corpus", Path("/work/shared/corpus")):
        if d.is_dir():
            return d
    return None


def scene_paths(only: Optional[List[str]] = None) -> List[Path]:
    out = sorted(EXAMPLES.glob("*.dat")) if EXAMPLES.is_dir() else []
    c = corpus_dir()
    if c is not None:
        out += sorted(c.glob("*.dat"))
    if only:
        out = [p for p in out if p.stem in only]
    return out


def pixel_digest(img) -> str:
    """SHA-256 of a float image's shape and its little-endian float32 values."""
    return hashlib.sha256(str(img.shape).encode() + img.astype("<f4").tobytes()).hexdigest()


def render_hash(path: Path, small: bool, threads: int = 1) -> dict:
    """Render one scene in this process; its pixel hash and the render call's times."""
    from ..errors import WarningSink
    from ..options import RenderOptions
    from ..overrides import Overrides, apply
    from ..parser import parse
    from ..render import render
    cwd = os.getcwd()
    os.chdir(path.parent)              # scenes name their textures relative to themselves
    try:
        scene = parse(str(path), warn=WarningSink())
        if small:                      # as -res X Y would
            scene = apply(scene, Overrides(res=SMALL_RES))
        c0, t0 = os.times(), time.perf_counter()
        res = render(scene, RenderOptions(threads=threads, progress="off", seed=0),
                     warn=WarningSink())
        c1, t1 = os.times(), time.perf_counter()
    finally:
        os.chdir(cwd)
    img = res.image
    return {"scene": path.stem, "sha256": pixel_digest(img), "image": img, "wall_s": t1 - t0,
            "cpu_s": (c1.user - c0.user) + (c1.system - c0.system),
            "render_s": res.stats.get("render_s"), "small": small}


def read_tsv(path: str) -> Dict[str, str]:
    rows = {}
    for line in Path(path).read_text().splitlines():
        if line and not line.startswith("#"):
            f = line.split("\t")
            rows[f[0]] = f[1]
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.pixel_hashes", description=__doc__.split("\n")[0])
    ap.add_argument("--write", metavar="TSV", help="write scene, sha256, times to TSV (and each image to TSV.d/)")
    ap.add_argument("--check", metavar="TSV", help="compare with the hashes in TSV (and, where one differs, "
                    "the image in TSV.d/); exit 1 on a difference")
    ap.add_argument("--scenes", help="comma-separated scene names (default: all)")
    ap.add_argument("--small", default="sc98ao,dnadof", help=f"scenes rendered at {SMALL_RES[0]}x{SMALL_RES[1]}")
    ap.add_argument("--threads", type=int, default=1, help="Dr.Jit threads (default 1: deterministic sums)")
    a = ap.parse_args(argv)
    only = a.scenes.split(",") if a.scenes else None
    small = set(filter(None, a.small.split(",")))
    want = read_tsv(a.check) if a.check else {}
    ref_dir = Path(a.check + ".d") if a.check else None
    if a.write:
        Path(a.write + ".d").mkdir(exist_ok=True)
    rows, bad = [], []
    for p in scene_paths(only):
        try:
            r = render_hash(p, p.stem in small, a.threads)
        except Exception as e:        # a scene that fails to render is reported, not hashed
            r = {"scene": p.stem, "sha256": f"error:{type(e).__name__}:{str(e)[:60]}", "wall_s": 0.0, "cpu_s": 0.0,
                 "render_s": None, "small": p.stem in small}
        verdict = ""
        if a.check:
            verdict = "same" if want.get(r["scene"]) == r["sha256"] else \
                ("new" if r["scene"] not in want else "DIFFERENT")
            ref = ref_dir / (r["scene"] + ".npy")
            if verdict == "DIFFERENT" and "image" in r and ref.is_file():
                import numpy as np
                old = np.load(ref)
                if old.shape != r["image"].shape:
                    verdict += f" shape {old.shape} -> {r['image'].shape}"
                else:
                    d = np.abs(old.astype(np.float64) - r["image"])
                    verdict = (f"DIFFERENT max|d| {d.max():.3g}, {np.count_nonzero(d)} values differ"
                               if d.any() else "same values, another hash (written by another version?)")
            if verdict.startswith("DIFFERENT"):
                bad.append(r["scene"])
        print(f"{r['scene']:28s} {r['sha256'][:16]} wall {r['wall_s']:7.3f} cpu {r['cpu_s']:7.3f} render_s {r['render_s'] or 0:7.3f} {verdict}",
              flush=True)
        if a.write and "image" in r:
            import numpy as np
            np.save(Path(a.write + ".d") / (r["scene"] + ".npy"), r.pop("image"))
        r.pop("image", None)
        rows.append(r)
    if a.write:
        tmp = a.write + ".tmp"
        with open(tmp, "w") as f:
            f.write("# scene\tsha256\twall_s\tcpu_s\tsmall\n")
            for r in rows:
                f.write(f"{r['scene']}\t{r['sha256']}\t{r['wall_s']:.4f}\t{r['cpu_s']:.4f}\t{int(r['small'])}\n")
        os.replace(tmp, a.write)
    if bad:
        print(f"{len(bad)} scene(s) changed: {', '.join(bad)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
