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

Cost: O(m·n).  The order of the cells is built with numpy; the heights are then set
one cell at a time in plain Python floats, because whether a visit draws a random
number depends on the heights already set (the "0.0 is unset" quirk), so the draws
cannot be reordered.  160×160 (island.dat) takes ~20 ms of CPU.
"""
from __future__ import annotations

import math
import sys

import numpy as np

from .noise import LCG_MULTIPLIER


# Cells handed to the height loop at a time: bounds the Python lists the loop walks
# (about 11 objects a cell) whatever the landscape's size.
CHUNK = 1 << 14


def subdividing_cells(m: int, n: int) -> np.ndarray:
    """``(x1, y1, x2, y2)`` int64, shape (4, K): every cell that the §9.1 recursion
    subdivides (one of its sides at least 2 wide), in the recursion's (pre-)order.

    Built level by level with numpy: the children of a cell are TL, TR, BR, BL (spec
    §9.1's call order), each level's cells come four to a parent, and a cell's place in
    the pre-order is its parent's place + 1 + the sizes of the subtrees of its earlier
    siblings.  Only the *order* of the visits is structural; whether a visit draws a
    random number depends on the heights (a height clamped to 0 counts as unset), which
    is why :func:`scape_heights` still walks the cells one by one."""
    levels = []                          # per depth: (subdivides? over all cells, x1, y1, x2, y2 of those that do)
    x1, y1 = np.zeros(1, np.int64), np.zeros(1, np.int64)
    x2, y2 = np.full(1, m - 1, np.int64), np.full(1, n - 1, np.int64)
    while x1.size:
        splits = (x2 - x1 >= 2) | (y2 - y1 >= 2)
        x1, y1, x2, y2 = x1[splits], y1[splits], x2[splits], y2[splits]
        levels.append((splits, x1, y1, x2, y2))
        x, y = (x1 + x2) // 2, (y1 + y2) // 2
        x1, y1, x2, y2 = (np.stack(c, axis=1).ravel() for c in
                          ((x1, x, x, x1), (y1, y1, y, y), (x, x2, x2, x), (y, y, y2, y2)))
    # subtree sizes (counted in subdividing cells), deepest level first
    sizes = [np.zeros(0, np.int64)] * len(levels)
    below = None                         # the child level's sizes over all its cells
    for d in range(len(levels) - 1, -1, -1):
        splits = levels[d][0]
        size = np.ones(int(splits.sum()), np.int64)
        if below is not None:
            size += below.reshape(-1, 4).sum(axis=1)
        sizes[d] = size
        below = np.zeros(splits.size, np.int64)
        below[splits] = size
    out = np.empty((4, int(sizes[0].sum())), np.int64)
    place = np.zeros(sizes[0].size, np.int64)
    for d, (_, *corners) in enumerate(levels):
        out[:, place] = corners
        if d + 1 < len(levels):
            splits = levels[d + 1][0]
            child = np.zeros(splits.size, np.int64)
            child[splits] = sizes[d + 1]
            child = child.reshape(-1, 4)
            place = (place[:, None] + 1 + np.cumsum(child, axis=1) - child).ravel()[splits]
    return out


def scape_heights(m: int, n: int, wx: float, wy: float) -> np.ndarray:
    """The height field, shape (n, m) indexed [j, i] (double precision, ≥ 0).

    The cells come in the recursion's order from :func:`subdividing_cells`, with every
    index and edge length precomputed in numpy; the loop then does §9.1's four
    ``adjust`` calls and the centre of each cell with the generator inlined.  Every
    operation and its order are those of the recursion (``tests/test_scape.py`` holds
    the literal transcription and compares the bits)."""
    field = [0.0] * (m * n)                 # index x + y·m; 0.0 also means "unset"
    mult, mask = LCG_MULTIPLIER, 0xFFFFFFFF
    state = (m * n) & mask                  # the LCG of noise.py, inlined: same steps
    top = float(m + n)
    diag = math.sqrt(wx * wx + wy * wy) / 16.0

    for p in (0, m - 1, (n - 1) * m, (n - 1) * m + m - 1):   # corner order of spec §9.1
        state = (mult * state) & mask
        field[p] = state / 4294967296.0

    cells = subdividing_cells(m, n)
    for k in range(0, cells.shape[1], CHUNK):
        x1, y1, x2, y2 = cells[:, k:k + CHUNK]
        x, y = (x1 + x2) // 2, (y1 + y2) // 2
        # §9.1's distance term, per edge: (|xa − xb|/m)·wx + (|ya − yb|/n)·wy
        across = (np.abs(x1 - x2) / m) * wx + (np.abs(y1 - y1) / n) * wy     # top, bottom
        down = (np.abs(x2 - x2) / m) * wx + (np.abs(y1 - y2) / n) * wy       # right, left
        cols = [x1 + y1 * m, x2 + y1 * m, x1 + y2 * m, x2 + y2 * m,         # corners
                x + y1 * m, x2 + y * m, x + y2 * m, x1 + y * m, x + y * m,   # T, R, B, L, centre
                across, down]
        for q11, q21, q12, q22, pt, pr, pb, pl, c, dh, dv in zip(*(a.tolist() for a in cols)):
            # adjust() four times: draw only where the height is unset (0.0), clamp to [0, m+n]
            # (written as two ifs, which give what min(max(h, 0.0), top) gives, −0.0 included)
            if field[pt] == 0.0:                                             # top
                state = (mult * state) & mask
                h = (field[q11] + field[q21]) / 2.0 + ((state / 4294967296.0 - 0.5) * dh / 4.0) * diag
                if h < 0.0:
                    h = 0.0
                if h > top:
                    h = top
                field[pt] = h
            if field[pr] == 0.0:                                             # right
                state = (mult * state) & mask
                h = (field[q21] + field[q22]) / 2.0 + ((state / 4294967296.0 - 0.5) * dv / 4.0) * diag
                if h < 0.0:
                    h = 0.0
                if h > top:
                    h = top
                field[pr] = h
            if field[pb] == 0.0:                                             # bottom
                state = (mult * state) & mask
                h = (field[q12] + field[q22]) / 2.0 + ((state / 4294967296.0 - 0.5) * dh / 4.0) * diag
                if h < 0.0:
                    h = 0.0
                if h > top:
                    h = top
                field[pb] = h
            if field[pl] == 0.0:                                             # left
                state = (mult * state) & mask
                h = (field[q11] + field[q12]) / 2.0 + ((state / 4294967296.0 - 0.5) * dv / 4.0) * diag
                if h < 0.0:
                    h = 0.0
                if h > top:
                    h = top
                field[pl] = h
            if field[c] == 0.0:                 # the centre draws no random number
                field[c] = (field[q11] + field[q21] + field[q12] + field[q22]) / 4.0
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


if __name__ == "__main__":          # python -m tachyon2mi.scape [M N [SCALE]]: time one landscape
    import time
    from .model import Scape
    m, n = (int(a) for a in sys.argv[1:3]) if len(sys.argv) > 2 else (160, 160)
    w = float(sys.argv[3]) if len(sys.argv) > 3 else 1000.0
    t0, c0 = time.perf_counter(), time.process_time()
    v, nrm, fc = scape_mesh(Scape(res=(m, n), scale=(w, w), center=(0.0, 0.0, 0.0), texture=0))
    print(f"{m}x{n} SCALE {w:g}: {len(v)} vertices, {len(fc)} faces in "
          f"{time.process_time() - c0:.3f} s CPU ({time.perf_counter() - t0:.3f} s wall)")
