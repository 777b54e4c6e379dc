"""SCAPE: Tachyon's midpoint-displacement landscape as a triangle mesh (spec §9.1).

:func:`scape_mesh` reproduces ``rt_landscape`` exactly: the same random stream, the
same draw order, the same double-precision arithmetic, and the same quirks:

* "0.0" marks a height as unset, so a height clamped to exactly 0 can be set again
  later (and draws another random number);
* the normal of vertex (0, 0) is never written by Tachyon (uninitialised memory,
  zero in practice) and is returned as (0, 0, 0).  **The compiler must handle that
  zero normal** (e.g. fall back to the face normal for the two triangles that use
  vertex 0), since normalising it gives NaN.

The landscape lies in the X–Z plane with heights along +Y above CENTER.y.
Vertex (i, j) (i along X, 0…m−1; j along Z, 0…n−1) has index j·m + i.  The
winding (a, a+m+1, a+1), (a, a+m, a+m+1) makes every geometric normal +Y.

Cost: the recursion visits each cell of the quadtree once, O(m·n) with plain
Python floats; 160×160 (island.dat) takes well under a second.
"""
from __future__ import annotations

import math
import sys

import numpy as np

from .noise import LCG


def scape_heights(m: int, n: int, wx: float, wy: float) -> np.ndarray:
    """The height field, shape (n, m) indexed [j, i] (double precision, ≥ 0)."""
    field = [0.0] * (m * n)                 # index x + y·m; 0.0 also means "unset"
    rand = LCG(m * n)
    top = float(m + n)
    diag = math.sqrt(wx * wx + wy * wy) / 16.0

    for p in (0, m - 1, (n - 1) * m, (n - 1) * m + m - 1):   # corner order of spec §9.1
        field[p] = rand()

    def adjust(xa, ya, x, y, xb, yb):
        p = x + y * m
        if field[p] != 0.0:
            return
        dist = (abs(xa - xb) / m) * wx + (abs(ya - yb) / n) * wy
        h = (field[xa + ya * m] + field[xb + yb * m]) / 2.0 + ((rand() - 0.5) * dist / 4.0) * diag
        field[p] = min(max(h, 0.0), top)

    # An explicit stack in the recursion's order (depth ~ log2 of the size, but the
    # stack keeps Python's recursion limit out of the picture).
    stack = [(0, 0, m - 1, n - 1)]
    while stack:
        x1, y1, x2, y2 = stack.pop()
        if x2 - x1 < 2 and y2 - y1 < 2:
            continue
        x, y = (x1 + x2) // 2, (y1 + y2) // 2
        adjust(x1, y1, x, y1, x2, y1)       # top
        adjust(x2, y1, x2, y, x2, y2)       # right
        adjust(x1, y2, x, y2, x2, y2)       # bottom
        adjust(x1, y1, x1, y, x1, y2)       # left
        c = x + y * m
        if field[c] == 0.0:                 # the centre draws no random number
            field[c] = (field[x1 + y1 * m] + field[x2 + y1 * m]
                        + field[x1 + y2 * m] + field[x2 + y2 * m]) / 4.0
        # pushed in reverse so that they pop in Tachyon's order
        stack.append((x1, y, x, y2))
        stack.append((x, y, x2, y2))
        stack.append((x, y1, x2, y))
        stack.append((x1, y1, x, y))
    return np.array(field, dtype=np.float64).reshape(n, m)


def scape_mesh(scape):
    """``(vertices (N,3) float64, normals (N,3) float64, faces (M,3) int64)`` of a
    :class:`tachyon2mi.model.Scape`.  N = m·n, M = 2·(m−1)·(n−1).  See the module
    docstring for the layout, the winding and the zero normal of vertex 0."""
    m, n = (int(r) for r in scape.res)
    wx, wy = (float(s) for s in scape.scale)
    cx, cy, cz = (float(c) for c in scape.center)
    if m < 2 or n < 2:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    f = scape_heights(m, n, wx, wy)                       # [j, i]
    dx, dz = wx / (m - 1), wy / (n - 1)
    i = np.arange(m, dtype=np.float64)
    j = np.arange(n, dtype=np.float64)
    verts = np.empty((n, m, 3))
    verts[..., 0] = (cx - wx / 2.0) + i[None, :] * dx
    verts[..., 1] = cy + f
    verts[..., 2] = (cz - wy / 2.0) + j[:, None] * dz

    normals = np.zeros((n, m, 3))
    normals[..., 1] = 1.0                                  # border points: +Y
    if m > 2 and n > 2:
        gx = -(f[1:-1, 2:] - f[1:-1, :-2]) / (2.0 * dx)
        gz = -(f[2:, 1:-1] - f[:-2, 1:-1]) / (2.0 * dz)
        length = np.sqrt(gx * gx + 1.0 + gz * gz)
        normals[1:-1, 1:-1, 0] = gx / length
        normals[1:-1, 1:-1, 1] = 1.0 / length
        normals[1:-1, 1:-1, 2] = gz / length
    normals[0, 0] = 0.0                                    # never written by Tachyon

    a = (np.arange(n - 1)[:, None] * m + np.arange(m - 1)[None, :]).reshape(-1)
    faces = np.empty((2 * a.size, 3), dtype=np.int64)
    faces[0::2] = np.stack([a, a + m + 1, a + 1], axis=1)
    faces[1::2] = np.stack([a, a + m, a + m + 1], axis=1)
    return verts.reshape(-1, 3), normals.reshape(-1, 3), faces


if __name__ == "__main__":          # python -m tachyon2mi.scape M N: time one landscape
    import time
    from .model import Scape
    m, n = (int(a) for a in sys.argv[1:3]) if len(sys.argv) > 2 else (160, 160)
    t0 = time.perf_counter()
    v, nrm, fc = scape_mesh(Scape(res=(m, n), scale=(1000.0, 1000.0), center=(0.0, 0.0, 0.0), texture=0))
    print(f"{m}x{n}: {len(v)} vertices, {len(fc)} faces in {time.perf_counter() - t0:.3f} s")
