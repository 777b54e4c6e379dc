"""A SCALARVOL in a clip group (spec §3.8, §9.2) as a cut Mitsuba medium.

The native scene draws a SCALARVOL as a ``heterogeneous`` medium (σ_t over a nearest
``gridvolume``) inside a null-BSDF ``cube``. A ``mask`` cannot cut a medium, and Mitsuba
3.9 has no ``register_volume``, so a Python volume could neither be loaded by name nor
exported. The clip is baked into the σ_t grid instead: a cell whose centre lies on the
clipped side (a·p > d for any plane) gets density 0. Every medium interaction (the
scattering and absorption points, the medium's "hits") then lies inside the planes, as
the clip groups' surface hits do.

Resolution: the cells are Tachyon's voxels (the grid of
:func:`~tachyon2mi.plugins.tachyon_volume.grid_to_world`), split ``f`` times along each
axis that a plane's normal has a component on. Where every plane is axis-aligned and lies
on a cell boundary, ``f`` = 1 and the cut is exact. Otherwise ``f`` is the largest of
2…``MAX_SPLIT`` that keeps the grid within ``MAX_CELLS``, and the cut surface lies within
½·Σₐ |nₐ|·hₐ/fₐ of the plane (n the unit normal, hₐ the voxel size; :func:`cut_error`).
Only σ_t is split: the albedo grid stays at voxel resolution, since it matters only where
σ_t > 0 and a split cell keeps its voxel's value.

Tachyon itself does something else (measured with tachyon-nox, docs/native-features.md):
its clip planes discard the box's *face* hits, and the march over the whole chord does not
depend on which face was hit. So a ray whose entry or exit point is kept sees the whole
chord, and a ray with both clipped sees none. The two agree where the plane is seen edge-on
(its normal perpendicular to the rays).
"""
from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np

MAX_SPLIT = 8                 # at most 8 cells a voxel along an axis
MAX_CELLS = 1 << 24           # 16.8 M float32 cells (64 MiB) for the split σ_t grid


def _cell_grid(vol) -> Tuple[np.ndarray, np.ndarray]:
    """(g0, gext): the σ_t grid's unit cube in world space (as ``grid_to_world``)."""
    lo = np.asarray(vol.lo, np.float64)
    ext = np.asarray(vol.hi, np.float64) - lo
    g0, gext = lo.copy(), ext.copy()
    for a, n in enumerate(vol.dim):
        if n > 1:
            g0[a] = lo[a] - ext[a] * 0.5 / (n - 1.5)
            gext[a] = ext[a] * n / (n - 1.5)
    return g0, gext


def _on_boundary(plane, g0, gext, dims) -> bool:
    """True when ``plane`` is axis-aligned and lies on a voxel boundary of the grid."""
    n = np.asarray(plane[:3], np.float64)
    axes = np.nonzero(n)[0]
    if len(axes) != 1:
        return False
    a = int(axes[0])
    x = plane[3] / n[a]                     # the plane is x_a = d / n_a
    u = (x - g0[a]) / gext[a] * dims[a]     # in cells
    return abs(u - round(u)) <= 1e-9 * max(1.0, abs(u))


def split_factors(vol, planes: Sequence[Sequence[float]]) -> Tuple[int, int, int]:
    """Cells a voxel along (x, y, z) for the cut (see the module docstring)."""
    dims = [int(v) for v in vol.dim]
    g0, gext = _cell_grid(vol)
    if all(_on_boundary(p, g0, gext, dims) for p in planes):
        return (1, 1, 1)
    used = [any(abs(float(p[a])) > 0 for p in planes) and dims[a] > 1 for a in range(3)]
    cells = float(np.prod(dims))
    f = 1
    for cand in range(MAX_SPLIT, 1, -1):
        if cells * cand ** sum(used) <= MAX_CELLS:
            f = cand
            break
    return tuple(f if u else 1 for u in used)


def cut_error(vol, planes, factors) -> float:
    """The largest distance from a plane to the cut the split grid draws (world units):
    ½·Σₐ |nₐ|·hₐ/fₐ per plane (0 for axis-aligned planes on cell boundaries)."""
    dims = [int(v) for v in vol.dim]
    g0, gext = _cell_grid(vol)
    if tuple(factors) == (1, 1, 1) and all(_on_boundary(p, g0, gext, dims) for p in planes):
        return 0.0
    h = gext / np.asarray(dims, np.float64) / np.asarray(factors, np.float64)
    out = 0.0
    for p in planes:
        n = np.asarray(p[:3], np.float64)
        n = n / max(np.linalg.norm(n), 1e-300)
        out = max(out, 0.5 * float(np.abs(n) @ h))
    return out


def clipped_density(vol, planes) -> Tuple[np.ndarray, Tuple[int, int, int]]:
    """The σ_t grid (numpy (Z·fz, Y·fy, X·fx, 1), float32) with the clipped cells 0, and
    the split factors (fx, fy, fz)."""
    from ..plugins.tachyon_volume import density_grid
    fx, fy, fz = split_factors(vol, planes)
    g = density_grid(vol)
    if vol.stand_in:       # one uniform cell: spread over the declared voxels so the split works
        X, Y, Z = (int(v) for v in vol.dim)
        g = np.broadcast_to(g, (Z, Y, X, 1))
    g = np.repeat(np.repeat(np.repeat(g, fz, 0), fy, 1), fx, 2)
    Z, Y, X = g.shape[:3]
    g0, gext = _cell_grid(vol)
    cx = g0[0] + (np.arange(X) + 0.5) / X * gext[0]
    cy = g0[1] + (np.arange(Y) + 0.5) / Y * gext[1]
    cz = g0[2] + (np.arange(Z) + 0.5) / Z * gext[2]
    keep = np.ones((Z, Y, X), bool)
    for a, b, c, d in planes:
        keep &= (a * cx[None, None, :] + b * cy[None, :, None] + c * cz[:, None, None]) <= d
    return np.ascontiguousarray(np.where(keep[..., None], g, 0.0).astype(np.float32)), (fx, fy, fz)


def clip_medium(med: dict, vol, planes) -> dict:
    """``med`` (:func:`~tachyon2mi.plugins.tachyon_volume.medium_dict`) with its σ_t grid
    cut to the inside of ``planes``."""
    import mitsuba as mi
    grid, _ = clipped_density(vol, planes)
    sigma = dict(med["sigma_t"])
    sigma["grid"] = mi.VolumeGrid(grid)
    return {**med, "sigma_t": sigma}
