"""Scene generators for the scaling benchmark: N random cylinders (FCYLINDER) or N
random triangles (TRI) in a box, with the camera and lights of ``scenes/gen_spheres.py``.
Deterministic for a given seed."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def _header():
    sys.path.insert(0, str(REPO / "scenes"))
    try:
        import gen_spheres
    finally:
        sys.path.pop(0)
    return gen_spheres


def write_spheres(fh, n: int, seed: int = 1) -> None:
    _header().write(fh, n, seed)


def _write_scene(fh, n: int, seed: int, chunk: int, statements) -> None:
    """The benchmark header and textures, then ``statements(rng, m)`` (text for m random
    primitives) chunk by chunk, so a million primitives never sit in memory as text."""
    g = _header()
    rng = np.random.default_rng(seed)
    fh.write(g.HEADER)
    fh.write(g.texdefs(8, rng))
    for start in range(0, n, chunk):
        fh.write(statements(rng, min(chunk, n - start)))
    fh.write("END_SCENE\n")


def _cylinders(rng, m: int) -> str:
    a = rng.uniform(-1.0, 1.0, size=(m, 3))
    d = rng.normal(size=(m, 3))
    d *= (rng.uniform(0.01, 0.05, size=m) / np.linalg.norm(d, axis=1))[:, None]
    b = a + d
    r = rng.uniform(0.001, 0.004, size=m)
    t = rng.integers(0, 8, size=m)
    return "".join(
        f"FCYLINDER BASE {x:.5f} {y:.5f} {z:.5f} APEX {u:.5f} {v:.5f} {w:.5f} RAD {rad:.5f} tex{ti}\n"
        for (x, y, z), (u, v, w), rad, ti in zip(a.tolist(), b.tolist(), r.tolist(), t.tolist()))


def _triangles(rng, m: int) -> str:
    c = rng.uniform(-1.0, 1.0, size=(m, 1, 3))
    v = c + rng.uniform(-0.01, 0.01, size=(m, 3, 3))
    t = rng.integers(0, 8, size=m)
    return "".join(
        "TRI V0 {:.5f} {:.5f} {:.5f} V1 {:.5f} {:.5f} {:.5f} V2 {:.5f} {:.5f} {:.5f} tex{}\n".format(
            *p[0], *p[1], *p[2], ti) for p, ti in zip(v.tolist(), t.tolist()))


def write_cylinders(fh, n: int, seed: int = 1, chunk: int = 100_000) -> None:
    _write_scene(fh, n, seed, chunk, _cylinders)


def write_triangles(fh, n: int, seed: int = 1, chunk: int = 100_000) -> None:
    _write_scene(fh, n, seed, chunk, _triangles)


WRITERS = {"spheres": write_spheres, "cylinders": write_cylinders, "triangles": write_triangles}
