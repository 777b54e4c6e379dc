"""Many capless cylinders whose ends are hidden (VMD's bonds) as one ``linearcurve`` per texture.

Tachyon's FCYLINDER is capless; Mitsuba's ``linearcurve`` segment is a capsule (a cylinder
with a ball of its radius at each end). The two draw the same nearest hit for every ray
that starts outside the solids when each end's ball lies inside an opaque solid already in
the scene. Which ends qualify (:func:`hidden_ends`):

* the ball B(end, r) lies inside an opaque SPHERE (|end − centre| + r ≤ R): a bond ending
  at an atom's centre, the atom's radius at least the bond's;
* or the end meets the end of another opaque cylinder of the same radius that continues
  along the same line and whose far end lies inside an opaque sphere (VMD's two half-bonds
  of two colours meeting at the midpoint): the ball then lies in that cylinder's solid
  and the ball at its far end (any point of the ball beyond the far end is within r of it).

Measured (``python -m tachyon2mi.bench.native_cylinders``, docs/native-sensors.md, "Many
cylinders"): in that layout the curve is exact where Mitsuba's own ``cylinder`` is not
(100 % of body hits within 1e-3 r up to 10⁴ radii away, against 66 % for ``cylinder``) and
renders 10⁴ bonds in 0.75 s against 18 s. Cylinders that do not qualify (an end in the
open, a transparent cylinder or atom: curves cull back faces) stay one ``cylinder`` each.

The curve is built from control-point buffers (Mitsuba reads curves only from a file: a
two-point seed file is loaded and its buffers replaced), so its entry is made at load time
(:func:`curve_shape`) and written as a text file for XML export (:func:`write_curve_file`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Relative tolerance of "same point", "same radius" and "same line" for half-bonds.
JOIN_TOL = 1e-5


@dataclass(frozen=True)
class BondCurve:
    """The cylinders of one texture drawn as one curve: ``index`` into the scene's
    cylinders, segment j of the curve = cylinder ``index[j]``."""
    texture: int
    index: np.ndarray


def _inside_sphere(points, radii, centres, sradii):
    """For each point p (with ball radius r): is B(p, r) inside one of the spheres?
    A hashed grid of cell size max(R) keeps it O(N) for atom-like layouts."""
    n = len(points)
    out = np.zeros(n, bool)
    if n == 0 or len(centres) == 0:
        return out
    h = float(sradii.max())
    cell = lambda x: np.floor(x / h).astype(np.int64)
    key = lambda c: (c[:, 0] * 73856093) ^ (c[:, 1] * 19349663) ^ (c[:, 2] * 83492791)
    sk = key(cell(centres))
    order = np.argsort(sk, kind="stable")
    sk = sk[order]
    pc = cell(points)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                k = key(pc + np.array([dx, dy, dz]))
                lo, hi = np.searchsorted(sk, k, "left"), np.searchsorted(sk, k, "right")
                cnt = hi - lo
                if not cnt.any():
                    continue
                pi = np.repeat(np.arange(n), cnt)
                si = order[np.repeat(lo, cnt) + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))]
                d = np.linalg.norm(points[pi] - centres[si], axis=1)
                ok = d + radii[pi] <= sradii[si] * (1 + 1e-6)      # equal: licorice, the ball is the atom
                out[pi[ok]] = True
    return out


def hidden_ends(base, apex, radius, opaque, centres, sradii, sopaque):
    """(n, 2) booleans: is the ball at each end (base, apex) of each cylinder hidden (module
    docstring)? ``opaque``: the cylinders' textures are opaque; ``sopaque``: the spheres'."""
    base, apex = np.asarray(base, np.float64), np.asarray(apex, np.float64)
    r = np.asarray(radius, np.float64)
    n = len(r)
    ok_s = np.asarray(sopaque, bool) & (np.asarray(sradii) > 0)
    c, R = np.asarray(centres, np.float64)[ok_s], np.asarray(sradii, np.float64)[ok_s]
    ends = np.stack([base, apex], 1)                        # (n, 2, 3)
    sphere = _inside_sphere(ends.reshape(-1, 3), np.repeat(r, 2), c, R).reshape(n, 2)
    sphere &= np.asarray(opaque, bool)[:, None]
    hidden = sphere.copy()
    # half-bonds: end e of i meets end f of j, same radius, j continuing i's line, and j's
    # other end (1 - f) inside a sphere
    L = np.linalg.norm(apex - base, axis=1)
    good = np.asarray(opaque, bool) & (r > 0) & (L > 0)
    if good.sum() > 1:
        ax = (apex - base) / np.maximum(L, 1e-300)[:, None]
        scale = float(np.abs(ends[good]).max()) + float(r[good].max())
        q = np.round(ends / (scale * JOIN_TOL)).astype(np.int64)    # quantised end points
        keys = {}
        for i in np.nonzero(good)[0]:
            for e in (0, 1):
                keys.setdefault(tuple(q[i, e]), []).append((i, e))
        for group in keys.values():
            if len(group) != 2:
                continue
            (i, e), (j, f) = group
            # direction in which each end's ball pokes out (past the apex: +axis, past the
            # base: -axis); j continues i's line when the two point against each other
            out_i = ax[i] if e else -ax[i]
            out_j = ax[j] if f else -ax[j]
            if abs(r[i] - r[j]) > JOIN_TOL * r[i] or abs(float(out_i @ out_j) + 1) > JOIN_TOL:
                continue
            if sphere[j, 1 - f]:
                hidden[i, e] = True
            if sphere[i, 1 - e]:
                hidden[j, f] = True
    return hidden


def plan(scene) -> list:
    """The :class:`BondCurve` groups of a model (cylinders with both ends hidden)."""
    g = scene.geometry
    cyl, sph = g.cylinders, g.spheres
    n = len(cyl)
    if n == 0 or len(sph) == 0:
        return []
    op = lambda tex: np.array([scene.textures[int(t)].opacity >= 1.0 for t in tex], bool)
    h = hidden_ends(cyl.base, cyl.apex, cyl.radius, op(cyl.texture), sph.center, sph.radius, op(sph.texture))
    ok = h.all(1) & (np.asarray(cyl.radius) > 0) & (np.linalg.norm(cyl.apex - cyl.base, axis=1) > 0)
    tex = np.asarray(cyl.texture, np.int64)
    return [BondCurve(int(t), np.nonzero(ok & (tex == t))[0]) for t in np.unique(tex[ok])]


def control_points(base, apex, radius) -> np.ndarray:
    """(2n, 4) float32: x, y, z, radius of each segment's two ends."""
    n = len(radius)
    cp = np.empty((2 * n, 4), np.float32)
    cp[0::2, :3], cp[1::2, :3] = base, apex
    cp[:, 3] = np.repeat(np.asarray(radius, np.float32), 2)
    return cp


def curve_shape(base, apex, radius, bsdf):
    """A loaded ``linearcurve`` holding one segment per cylinder, with ``bsdf`` (an object)."""
    import mitsuba as mi
    from .spheres import fill_curve, seed_file
    shape = mi.load_dict({"type": "linearcurve", "filename": seed_file(), "bsdf": bsdf})
    return fill_curve(shape, control_points(base, apex, radius), len(radius))


def write_curve_file(path, base, apex, radius) -> None:
    """The segments as Mitsuba's ``linearcurve`` text file (a blank line between curves)."""
    from .spheres import write_segments
    write_segments(path, control_points(base, apex, radius))
