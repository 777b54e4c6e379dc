"""Which pixels can see any geometry at all (the others are background, exactly).

A VMD or Sage export is mostly background: a molecule in a white frame covers a few per
cent of the pixels, yet every pixel gets ANTIALIASING + 1 camera rays. Every camera ray
of a pixel lands inside that pixel's jitter square (spec §5, §6.10: the lattice point
± ½ pixel), so a pixel whose square no object's screen footprint touches sees only the
background: its colour is the miss colour, whatever the samples. This module projects a
conservative footprint of every bounded surface — the bounding boxes of spheres, cylinders,
light spheres and volumes, the scene mesh's other faces — and rasterises their bounding
rectangles, one pixel wider on each side. (A ray that meets only a sphere's proxy misses:
the sphere's own box is enough, 8 corners where its proxy has 20 faces.)

It gives up (returns None: trace every pixel) where the miss colour is not one constant
or footprints are unbounded: planes and infinite cylinders, a gradient background, the
fisheye and depth-of-field cameras. A footprint reaching behind a perspective camera is
clipped at the near plane, not dropped.
"""
from __future__ import annotations

import warnings
from typing import Optional

import numpy as np

from .geometry import box_corners

MAX_POINTS = 12_000_000    # more: the projection would cost more than it saves


NEAR = 1e-9        # Tachyon counts hits beyond EPSILON = 1e-9 (spec §7.1)


def _nanbounds(X, Y):
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)      # all-NaN rows: wholly behind
        return np.nanmin(X, axis=1), np.nanmax(X, axis=1), np.nanmin(Y, axis=1), np.nanmax(Y, axis=1)


def _project_front(x, y, z):
    """Screen bounds (min and max of x/z, of y/z) of the part of each convex point set
    (N, K) in front of the camera (z ≥ NEAR): its points there, and where the segments
    between its points cross z = NEAR (a set reaching behind the camera is clipped, not
    dropped: rays leave the camera forwards only). Sets wholly behind get NaN (no footprint)."""
    front = z >= NEAR
    X = np.where(front, x / np.where(front, z, 1.0), np.nan)
    Y = np.where(front, y / np.where(front, z, 1.0), np.nan)
    bounds = list(_nanbounds(X, Y))
    # only the sets that straddle the near plane need the crossings
    cut = np.nonzero(front.any(axis=1) & ~front.all(axis=1))[0]
    if len(cut) == 0:
        return bounds
    x, y, z = x[cut], y[cut], z[cut]
    K = z.shape[1]
    cx, cy = [X[cut]], [Y[cut]]
    for i in range(K):
        for j in range(i + 1, K):
            zi, zj = z[:, i], z[:, j]
            cross = (zi - NEAR) * (zj - NEAR) < 0
            w = np.where(cross, (NEAR - zi) / np.where(cross, zj - zi, 1.0), 0.0)
            xi = x[:, i] + w * (x[:, j] - x[:, i])
            yi = y[:, i] + w * (y[:, j] - y[:, i])
            cx.append(np.where(cross, xi / NEAR, np.nan)[:, None])
            cy.append(np.where(cross, yi / NEAR, np.nan)[:, None])
    for b, v in zip(bounds, _nanbounds(np.concatenate(cx, axis=1), np.concatenate(cy, axis=1))):
        b[cut] = v
    return bounds


CHUNK = 1 << 17


def _add_footprints(mask, frame, x0, x1, y0, y1) -> bool:
    """Add screen rectangles (camera-plane bounds) to the difference array ``mask``;
    False where a bound is not finite (the caller then traces every pixel)."""
    W, H = frame.width, frame.height
    seen = ~np.isnan(x0)                       # perspective: not wholly behind
    if not seen.all():
        x0, x1, y0, y1 = x0[seen], x1[seen], y0[seen], y1[seen]
    if not all(np.isfinite(a).all() for a in (x0, x1, y0, y1)):
        return False
    # lattice coordinates of the footprint: sample screen point = l + x·dx (spec §5)
    u0 = (x0 - frame.left) / frame.dx
    u1 = (x1 - frame.left) / frame.dx
    v0 = (y0 - frame.bottom) / frame.dy
    v1 = (y1 - frame.bottom) / frame.dy
    # a pixel with lattice point X has samples in [X - ½, X + ½]; one more pixel of margin
    xa = np.clip(np.floor(u0 - 1.5), 1, W + 1).astype(np.int64)
    xb = np.clip(np.ceil(u1 + 1.5), 0, W).astype(np.int64)
    ya = np.clip(np.floor(v0 - 1.5), 1, H + 1).astype(np.int64)
    yb = np.clip(np.ceil(v1 + 1.5), 0, H).astype(np.int64)
    ok = (xa <= xb) & (ya <= yb)
    if not ok.all():
        xa, xb, ya, yb = xa[ok], xb[ok], ya[ok], yb[ok]
    xa -= 1                                    # 0-based, end exclusive
    ya -= 1
    S = W + 1
    ya *= S
    yb *= S
    # corners counted without weights: +1 at two corners, −1 at the other two
    mask += np.bincount(np.concatenate([ya + xa, yb + xb]), minlength=len(mask))
    mask -= np.bincount(np.concatenate([ya + xb, yb + xa]), minlength=len(mask))
    return True


def pixel_mask(frame, built, scene, origin, n_unbounded: int) -> Optional[np.ndarray]:
    """(H, W) bool: True where a pixel may see geometry; None to trace everything."""
    s = scene.settings
    proj = frame.projection
    if proj == "perspective_dof" and frame.aperture <= 0:
        proj = "perspective"                 # no lens: plain perspective rays (spec §5)
    if n_unbounded or s.gradient is not None or proj not in ("perspective", "orthographic"):
        return None
    groups = []                              # (N, K, 3) point sets, local frame
    m = built.mesh
    if m is not None and len(m.other_tris):
        # sphere and cylinder proxies are replaced by their primitives' boxes (below)
        groups.append(m.other_tris.astype(np.float64))
    R, U, V = (np.asarray(a, np.float64) for a in (frame.right, frame.up, frame.view))
    W, H = frame.width, frame.height
    mask = np.zeros((H + 1) * (W + 1), np.int64)     # a difference array over lattice (x, y)
    # drawn spheres and lights' RAD spheres alike, a chunk at a time (10⁶ spheres' float64
    # temporaries at once were ~0.25 GB, the peak of the whole compile)
    sph = np.r_[built.opaque_spheres, built.single_spheres].astype(np.int64)
    c_all = np.concatenate([built.sphere_center[sph].astype(np.float64),
                            np.array([lc for lc, _, _ in built.light_spheres], np.float64).reshape(-1, 3)])
    r_all = np.r_[built.sphere_radius[sph].astype(np.float64),
                  np.array([rad for _, rad, _ in built.light_spheres], np.float64)]
    for k in range(0, len(r_all), CHUNK):
        c = c_all[k:k + CHUNK]
        r = r_all[k:k + CHUNK]
        ac = np.abs(c)                       # a row's largest |coordinate|, column-wise (a
        big = np.maximum(np.maximum(ac[:, 0], ac[:, 1]), ac[:, 2])    # reduce over rows of 3 is slow)
        r = r * (1 + 1e-5) + 1e-6 * (1 + big)
        # in camera coordinates a sphere lies in the box centre ± r; wholly in front, that
        # box's screen bounds are at its corners (x/z is monotonic in x and in z there)
        xc, yc, zc = c @ R, c @ U, c @ V
        if proj == "perspective":
            front = zc - r >= NEAR
            if front.all():
                zn, zf, xf, yf, rf = zc - r, zc + r, xc, yc, r
            else:
                zn, zf = (zc - r)[front], (zc + r)[front]
                xf, yf, rf = xc[front], yc[front], r[front]
            xl, xh, yl, yh = xf - rf, xf + rf, yf - rf, yf + rf
            if not _add_footprints(mask, frame, np.minimum(xl / zn, xl / zf), np.maximum(xh / zn, xh / zf),
                                   np.minimum(yl / zn, yl / zf), np.maximum(yh / zn, yh / zf)):
                return None
            rest = ~front                    # reaching behind the camera: clipped as sets
            if np.any(rest):
                groups.append(box_corners(c[rest] - r[rest, None], c[rest] + r[rest, None]))
        elif not _add_footprints(mask, frame, xc - r, xc + r, yc - r, yc + r):
            return None
    if len(built.cyl_base):
        # a capless cylinder's box: its axis segment widened by r·sqrt(1 − a_k²) per axis
        b0 = built.cyl_base.astype(np.float64)
        a = built.cyl_axis.astype(np.float64)
        b1 = b0 + built.cyl_len.astype(np.float64)[:, None] * a
        w = built.cyl_rad.astype(np.float64)[:, None] * np.sqrt(np.clip(1.0 - a * a, 0.0, 1.0))
        w = w * (1 + 1e-5) + 1e-6 * (1 + np.abs(b0).max(axis=1, keepdims=True) + np.abs(b1).max(axis=1, keepdims=True))
        groups.append(box_corners(np.minimum(b0, b1) - w, np.maximum(b0, b1) + w))
    if sum(g.shape[0] * g.shape[1] for g in groups) > MAX_POINTS:
        return None
    for v in scene.geometry.volumes:
        lo = np.minimum(v.min, v.max) - origin
        hi = np.maximum(v.min, v.max) - origin
        groups.append(box_corners(np.asarray(lo, np.float64)[None], np.asarray(hi, np.float64)[None]))
    for pts in groups:
        x, y, z = pts @ R, pts @ U, pts @ V
        if proj == "perspective":
            bounds = _project_front(x, y, z)
        else:
            bounds = (x.min(axis=1), x.max(axis=1), y.min(axis=1), y.max(axis=1))
        if not _add_footprints(mask, frame, *bounds):
            return None
    mask = mask.reshape(H + 1, W + 1)
    cover = np.cumsum(np.cumsum(mask, axis=0), axis=1)[:H, :W] > 0   # [y-1, x-1]
    # lattice y counts from the bottom (row = H - y)
    return cover[::-1].copy()
