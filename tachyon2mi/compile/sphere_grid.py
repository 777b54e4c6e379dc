"""A uniform grid of the spheres, through which the CPU variants find them.

The integrator walks this grid cell by cell along each ray (a 3-D DDA) and tests the spheres
listed in each cell exactly, as Tachyon's own grid does, instead of searching Embree's BVH of
sphere proxies; whatever else the scene has (triangles, capless cylinders, rings, boxes,
height fields) stays in Embree's mesh and is searched beside it. Nothing is
inexact about the grid: a sphere is listed in every cell its box, widened by
``MARGIN`` of a cell, overlaps, so a ray finds every sphere it meets even where float32
rounding of the walk misses the corner of a cell; a closest-hit search stops in the first
cell whose far side lies beyond the nearest hit found so far; a shadow ray stops at the
first opaque sphere. What it saves: the BVH build (balls.dat: 105 ms of the compile for its
147,620 proxy faces, 10⁶ spheres 2.7 s for 8·10⁶) and, where spheres are dense, most of the
traversal (a camera ray into 10⁶ spheres crosses ~5 cells; through the BVH it met 2.7
proxies before the right sphere).

Clip groups apply as on the proxies' path (the near root, or the far one where the near
one is clipped away). Spheres far larger than the rest (``OUTLIER_RADIUS`` × the median
radius: a sky dome around small atoms) or far from them (beyond their bulk's box by its own
size: a stray atom) would make every cell huge; up to ``MAX_OUTLIERS`` of them are kept out
of the grid and tested by every ray, more send the spheres back to their proxies. Up to
``FEW_SPHERES`` spheres get no cells at all: every ray tests each of them (docs/deep-rays.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

# cells per sphere: fine where that does not split the spheres much more than one cell per
# sphere does (in-process A/B, K = 1/2/8/16/32 cells per sphere: balls 183/156/135/137/145 ms,
# 820spheres 119/103/87/89/98, dna 69/58/47/45/44; but lattice.dat, a regular 9³ lattice, 241 ms
# at 1 — one cell per atom — and 288 at 8, where each atom straddles 8 cells)
FINE_CELLS_PER_SPHERE = 8
COARSE_CELLS_PER_SPHERE = 1
MAX_SPLIT = 4                 # fine lists may hold this many times the coarse ones' entries
FINE_CELLS_MAX = 1 << 20      # beyond this many cells, 2 per sphere (10⁶ random spheres: the
CELLS_PER_SPHERE = 2          # fine grid builds 1.4 s longer for a 15 % faster render)
MAX_CELLS = 1 << 24
MARGIN = 0.01                 # of a cell: the walk's float32 rounding stays far below (~0.003)
SLACK = 4e-5                  # × the largest distance involved: float32 walk rounding
MAX_SLACK = 0.25              # of a cell: beyond, the spheres keep their proxies
OUTLIER_RADIUS = 64.0         # × the median radius
FAR_MIN_SPHERES = 64          # below, a grid stretched by a far sphere still costs little
FAR_QUANTILE = 5.0            # % of the spheres left out of the bulk's box (see _far_ones)
FAR_REACH = 1.0               # × that box: spheres farther out are tested by every ray
MAX_OUTLIERS = 16
FEW_SPHERES = 8               # up to this many spheres: no cells, every ray tests them all
CHUNK = 1 << 20                # entries counted at a time


@dataclass(frozen=True)
class SphereGrid:
    lo: np.ndarray            # (3,) float64, local frame: the grid's lower corner
    cell: np.ndarray          # (3,) cell size
    dims: np.ndarray          # (3,) int64 cells per axis
    start: np.ndarray         # (cells + 1,) uint32: cell c lists index[start[c]:start[c+1]]
    index: np.ndarray         # (entries,) uint32 sphere indices
    outliers: np.ndarray      # (K,) uint32 sphere indices tested by every ray


def eligible(scene) -> Optional[str]:
    """None where the grid can replace the proxies, else why not (for the stats)."""
    if len(scene.geometry.spheres) == 0:
        return "no spheres"
    return None


def _dims(ext: np.ndarray, target: float) -> np.ndarray:
    """Cells per axis, about ``target`` in all, as cubic as the box allows (an axis thinner
    than a cell gets one and the others share the count)."""
    ext = np.maximum(ext, 1e-30)
    free = np.ones(3, bool)
    dims = np.ones(3, np.int64)
    for _ in range(3):
        k = int(free.sum())
        if k == 0:
            break
        h = (np.prod(ext[free]) / max(target, 1.0)) ** (1.0 / k)
        dims = np.where(free, np.maximum(1, np.ceil(ext / h)).astype(np.int64), dims)
        thin = free & (dims == 1)
        if not thin.any():
            break
        free &= ~thin
    return dims


def _far_ones(C, r):
    """(a mask of the spheres for the grid, a mask of the few far from all the others, the
    (2, 3) box of them all or None where not computed), or Nones where too many lie far
    out for a grid to serve (the proxies then do). ``C`` is (3, n): the centres axis by
    axis. One atom 10⁴ away would stretch the grid over 10⁴ and put every other sphere in
    one cell (the minimal-model bench's far clipped sphere made balls.dat 137× slower)."""
    n = len(r)
    if n < FAR_MIN_SPHERES:
        return np.ones(n, bool), np.zeros(n, bool), None
    # the box of the bulk: per axis, without the k most extreme spheres on either side
    # (more than MAX_OUTLIERS of them, so that too many far ones show as too many)
    k = min(n // 8, max(MAX_OUTLIERS + 1, int(n * FAR_QUANTILE / 100.0)))
    out = np.zeros(n, bool)
    box = []                                   # the box of them all, by the way
    for x in C:
        low, high = x - r, x + r
        box.append((low.min(), high.max()))
        lo = np.partition(low, k)[k]
        hi = -np.partition(-high, k)[k]
        ext = max(hi - lo, 1e-30)
        out |= (high < lo - FAR_REACH * ext) | (low > hi + FAR_REACH * ext)
    nout = int(np.count_nonzero(out))
    if nout > MAX_OUTLIERS:
        return None, None, None
    return ~out, out, np.array(box).T


def build(center: np.ndarray, radius: np.ndarray, ids: np.ndarray) -> Optional[SphereGrid]:
    """The grid of the spheres ``ids`` (indices into ``center``/``radius``, local frame),
    or None where float32 cannot walk it (cells smaller than the rounding of distances
    from the camera: a tiny cluster seen from very far). Its arithmetic runs in float64
    on the centres axis by axis (contiguous), a whole axis at a time."""
    ids = np.asarray(ids, np.int64)
    if len(ids) <= FEW_SPHERES:
        # a handful of spheres: testing each is cheaper than walking cells that list them
        # again and again (Sage's four cotangent mirror spheres, RAYDEPTH 12: shadow rays
        # crossed a 4³ grid cell by cell; all four as outliers, 2.1× less CPU per render)
        return SphereGrid(np.zeros(3), np.ones(3), np.ones(3, np.int64), np.zeros(2, np.uint32),
                          np.zeros(0, np.uint32), ids.astype(np.uint32))
    r_all = radius[ids].astype(np.float64)
    big = np.zeros(len(ids), bool)
    if len(ids) > MAX_OUTLIERS:
        med = float(np.partition(r_all, len(r_all) // 2)[len(r_all) // 2])
        big = r_all > OUTLIER_RADIUS * med
        if big.sum() > MAX_OUTLIERS:
            big[:] = False
    if big.any():
        ids_big, ids, r = ids[big], ids[~big], r_all[~big]
    else:
        ids_big, r = ids[:0], r_all
    del r_all
    C = np.ascontiguousarray(center[ids].T, dtype=np.float64)       # (3, n)
    keep, far, box = _far_ones(C, r)
    if keep is None:
        return None
    if far.any():
        ids, far, C, r = ids[keep], ids[far], C[:, keep], r[keep]
        box = None
    else:
        far = ids[:0]
    outliers = np.r_[ids_big, far].astype(np.uint32)
    if len(outliers) > MAX_OUTLIERS:
        return None
    if len(ids) == 0:
        z = np.zeros(3)
        return SphereGrid(z, np.ones(3), np.ones(3, np.int64), np.zeros(2, np.uint32),
                          np.zeros(0, np.uint32), outliers)
    if box is None:
        box = np.array([[(x - r).min() for x in C], [(x + r).max() for x in C]])
    lo, hi = box
    ext = hi - lo
    # the walk runs in float32 in the camera's frame: its cell changes can come late or
    # early by a few ulps of the distances involved (up to the grid's far corner), and by
    # the steps' rounding; spheres are listed that much wider
    slack = SLACK * (np.abs(np.r_[lo, hi]).max() + np.linalg.norm(ext))

    def layout(target):
        dims = _dims(ext, min(target, MAX_CELLS))
        h = np.maximum(ext, 1e-30) / dims
        a = np.empty((3, len(r)), np.int32)
        span = np.empty((3, len(r)), np.int32)
        for k, x in enumerate(C):
            pad = r + MARGIN * h[k] + slack
            a[k] = np.clip(np.floor((x - pad - lo[k]) / h[k]), 0, dims[k] - 1)
            span[k] = np.clip(np.floor((x + pad - lo[k]) / h[k]), 0, dims[k] - 1)
            span[k] -= a[k] - 1
        cnt = span[0].astype(np.int64) * span[1] * span[2]
        return dims, h, a, span, cnt

    n = len(ids)
    if FINE_CELLS_PER_SPHERE * n <= FINE_CELLS_MAX:
        fine = layout(FINE_CELLS_PER_SPHERE * n)
        coarse = layout(COARSE_CELLS_PER_SPHERE * n)
        dims, h, a, span, cnt = fine if fine[4].sum() <= MAX_SPLIT * coarse[4].sum() else coarse
    else:
        dims, h, a, span, cnt = layout(CELLS_PER_SPHERE * n)
    if slack > MAX_SLACK * h.min():
        return None
    del C, r
    ncell = int(np.prod(dims))
    return SphereGrid(lo=lo, cell=h, dims=dims, **_lists(ids, a, span, int(cnt.sum()), dims, ncell),
                      outliers=outliers)


def _lists(ids, a, span, total, dims, ncell) -> dict:
    """``start`` and ``index``: every sphere listed in each cell of its box ``a`` +
    [0, ``span``) (both (3, n)), within a cell in ascending order of position in ``ids``.
    One entry per (cell, sphere) pair, made a box offset at a time (spans are a few cells per
    axis), packed as cell · 2³² + sphere into one uint64 and sorted as plain numbers: the
    order a stable sort by cell gives, at the cost of numpy's vectorised sort (10⁶ spheres,
    5.9·10⁶ entries: 0.12 s of CPU against 1.1 s for a stable argsort of the cells)."""
    n = len(ids)
    # the low word orders a cell's spheres: their indices where ``ids`` ascends (the usual
    # case), else their positions in ``ids``, mapped back after the sort
    direct = n < 2 or bool(np.all(ids[1:] > ids[:-1]))
    base = (a[2].astype(np.int64) * int(dims[1]) + a[1]) * int(dims[0]) + a[0]
    key = np.empty(total, np.uint64)
    head = key[:n]
    np.left_shift(base, 32, out=head, casting="unsafe")
    del base
    head |= (ids if direct else np.arange(n)).astype(np.uint64)
    at = n
    rows_z = np.arange(n)
    for dz in range(int(span[2].max())):
        if dz:
            rows_z = rows_z[span[2][rows_z] > dz]
        rows_y = rows_z
        for dy in range(int(span[1][rows_z].max(initial=1))):
            if dy:
                rows_y = rows_y[span[1][rows_y] > dy]
            rows_x = rows_y
            for dx in range(int(span[0][rows_y].max(initial=1))):
                if dx:
                    rows_x = rows_x[span[0][rows_x] > dx]
                if dx or dy or dz:
                    seg = key[at:at + len(rows_x)]
                    np.take(head, rows_x, out=seg)
                    seg += np.uint64(((dz * int(dims[1]) + dy) * int(dims[0]) + dx) << 32)
                    at += len(rows_x)
    assert at == total
    del rows_x, rows_y, rows_z, head
    key.sort()
    count = np.zeros(ncell, np.int64)
    for k in range(0, total, CHUNK):          # a chunk at a time: no second copy of the keys
        count += np.bincount(key[k:k + CHUNK] >> np.uint64(32), minlength=ncell)
    start = np.zeros(ncell + 1, np.int64)
    np.cumsum(count, out=start[1:])
    del count
    index = key.astype(np.uint32)           # the low word
    del key
    if not direct:
        index = ids[index].astype(np.uint32)
    return dict(start=start.astype(np.uint32), index=index)
