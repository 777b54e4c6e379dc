"""The walk through the compiler's sphere grid (``compile/sphere_grid.py``): the nearest
sphere along a ray, and the spheres' share of a shadow ray's answer.

Owns: :class:`SphereGridWalk` — the grid's frame as opaque values (frames whose grids
differ, a VMD movie, share the kernels), the 3-D DDA, the cell lists and the outliers,
and the per-render flag ``grid["opaque"]`` (every sphere opaque now; set by the
scheduler) that lets shadow rays skip textures.
May not touch: the mesh, analytic surfaces, lights or shading. Each listed sphere is
tested by :meth:`Primitives.sphere_t` with its own-surface rules, as a proxy would be.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ...compile.geometry import K_SPHERE, OPAQUE
from ..backend import NOT, gather, gather_pair
from .common import opaque3, slab_roots
from .primitives import Clipping, Primitives


def grid_frame(tables: dict):
    """The grid's frame and flags as the walk reads them, or None without a grid."""
    if "grid_range" not in tables:
        return None
    g = tables["grid_geometry"]
    opi = lambda x: dr.opaque(mi.Int32, int(x))
    return dict(lo=opaque3(mi.Point3f, g["lo"]), hi=opaque3(mi.Point3f, g["hi"]),
                h=opaque3(mi.Vector3f, g["cell"]), inv_h=opaque3(mi.Vector3f, 1.0 / g["cell"]),
                dims=[opi(v) for v in g["dims"]], nout=dr.opaque(mi.UInt32, int(g["outliers"])),
                has_outliers=int(g["outliers"]) > 0, alone=bool(g["alone"]),
                cells=int(g.get("entries", 1)) > 0,   # False: every sphere is an outlier
                textures=g["textures"], opaque=False)


class SphereGridWalk:
    def __init__(self, grid: dict, tables: dict, prims: Primitives, clipping: Clipping, bsdf):
        self.grid = grid
        self.t = tables
        self.prims = prims
        self.clipping = clipping
        self.bsdf = bsdf

    def enter(self, o, d, tmax, active):
        """Where (o, d) enters the sphere grid: the walk's state (cell per axis, the
        distance at which the ray leaves it along each axis, live) and the constants of the
        walk (step per axis, distance per cell per axis)."""
        G = self.grid
        lo, hi, h, inv_h, dims = G["lo"], G["hi"], G["h"], G["inv_h"], G["dims"]
        t_near, t_far, ok = slab_roots(o, d, lo, hi)
        tn = dr.maximum(t_near, 0.0)
        live = active & ok & (tn <= dr.minimum(t_far, tmax))
        q = o + d * tn
        cell, tnext, step, tdel = [], [], [], []
        for a in range(3):
            c = dr.clip(mi.Int32(dr.floor((q[a] - lo[a]) * inv_h[a])), 0, dims[a] - 1)
            pos, zero = d[a] > 0, d[a] == 0
            edge = lo[a] + h[a] * mi.Float(c + dr.select(pos, 1, 0))
            den = dr.select(zero, 1.0, d[a])
            cell.append(c)
            tnext.append(dr.select(zero, dr.inf, (edge - o[a]) / den))
            step.append(dr.select(pos, mi.Int32(1), mi.Int32(-1)))
            tdel.append(dr.select(zero, dr.inf, h[a] / dr.abs(den)))
        return cell, tnext, live, step, tdel

    def next(self, cell, tnext, step, tdel):
        """The cell after this one: (cell, tnext, this cell's exit distance, inside)."""
        dims = self.grid["dims"]
        tx, ty, tz = tnext
        exit_t = dr.minimum(tx, dr.minimum(ty, tz))
        ax = (tx <= ty) & (tx <= tz)
        ay = NOT(ax) & (ty <= tz)
        az = NOT(ax) & NOT(ay)
        cell = [c + dr.select(m, s, 0) for c, m, s in zip(cell, (ax, ay, az), step)]
        tnext = [dr.select(m, t + dt, t) for t, m, dt in zip(tnext, (ax, ay, az), tdel)]
        inside = mi.Bool(True)
        for c, n in zip(cell, dims):
            inside &= (c >= 0) & (c < n)
        return cell, tnext, exit_t, inside

    def cell_range(self, cell, live):
        """The cell's list as a range of ``grid_index`` (empty where not ``live``)."""
        dims = self.grid["dims"]
        c = mi.UInt32((cell[2] * dims[1] + cell[1]) * dims[0] + cell[0])
        s0, s1 = gather_pair(mi.UInt32, self.t["grid_range"], c, live)
        return s0, dr.select(live, s1, s0)

    @staticmethod
    def each(table, j0, j1, go, test, state, label):
        """``state = test(k, m, *state)`` for each entry k = table[j], j0 ≤ j < j1, of the
        lanes where ``go(*state)`` holds (a cell's spheres, or the outliers)."""
        def cond(j, *st):
            return go(*st) & (j < j1)

        def body(j, *st):
            m = go(*st) & (j < j1)
            return (j + 1, *test(gather(mi.UInt32, table, j, m), m, *st))
        return dr.while_loop((mi.UInt32(j0), *state), cond, body, label=label)[1:]

    def closest(self, o, d, self_sph, self_out, active):
        """The nearest sphere along (o, d) through the grid: (t, kind, tex, clip, aux).
        Each listed sphere is tested as through a proxy (:meth:`Primitives.sphere_t`, its
        own-surface rules; on an exact tie the sphere declared last wins); the walk stops in
        the first cell whose far side lies beyond the nearest hit."""
        n = dr.width(d)
        T = self.t
        has_clip = bool(self.clipping)
        sphere_t, unclipped = self.prims.sphere_t, self.clipping.unclipped

        def test(k, m, best, aux):
            if has_clip:
                # the near root, or the far one where the near one is clipped away (§3.8)
                a, b = sphere_t(o, d, k, self_sph, self_out, m, both=True)
                cl = gather(mi.Int32, T["sphere_clip"], k, m)
                t = dr.minimum(unclipped(o, d, a, cl, m), unclipped(o, d, b, cl, m))
            else:
                t = sphere_t(o, d, k, self_sph, self_out, m)
            acc = m & ((t < best) | ((t == best) & (t < dr.inf) & (k > aux)))
            return dr.select(acc, t, best), dr.select(acc, k, aux)

        best = dr.full(mi.Float, dr.inf, n)
        aux = dr.zeros(mi.UInt32, n)
        if self.grid.get("has_outliers"):
            best, aux = self.each(T["grid_outliers"], dr.zeros(mi.UInt32, n), self.grid["nout"],
                                  lambda best, aux: active, test, (best, aux),
                                  "tachyon_grid_outliers")
        if not self.grid["cells"]:
            return self._closest_found(best, aux)
        cell, tnext, live, step, tdel = self.enter(o, d, dr.inf, active)

        def cond(cx, cy, cz, tx, ty, tz, live, best, aux):
            return live

        def body(cx, cy, cz, tx, ty, tz, live, best, aux):
            j0, j1 = self.cell_range((cx, cy, cz), live)
            best, aux = self.each(T["grid_index"], j0, j1, lambda best, aux: mi.Bool(True),
                                  test, (best, aux), "tachyon_grid_cell")
            (cx, cy, cz), (tx, ty, tz), exit_t, inside = self.next(
                (cx, cy, cz), (tx, ty, tz), step, tdel)
            live = live & inside & (best > exit_t)
            return cx, cy, cz, tx, ty, tz, live, best, aux

        state = (*cell, *tnext, live, best, aux)
        *_, best, aux = dr.while_loop(state, cond, body, label="tachyon_grid")
        return self._closest_found(best, aux)

    def _closest_found(self, best, aux):
        T = self.t
        found = best < dr.inf
        kind = dr.select(found, mi.UInt32(K_SPHERE), mi.UInt32(0))
        tex = gather(mi.UInt32, T["sphere_tex"], aux, found)
        clip = dr.select(found, gather(mi.Int32, T["sphere_clip"], aux, found), -1)
        return best, kind, tex, clip, aux

    def shadow(self, p, L, dist, self_sph, self_out, active, filtering):
        """(blocked, attenuation) of the spheres along the shadow ray p + t·L, 0 < t < dist,
        through the grid: an opaque sphere with a root in range blocks; with filtering, each
        root of a transparent one multiplies by 1 − opacity (counted in the one cell whose
        stretch of the ray holds it: a sphere is listed in several)."""
        n = dr.width(p)
        T = self.t
        opac = self.bsdf.opacity
        has_filter = T.get("has_sphere_filter", False)
        has_clip = bool(self.clipping)
        sphere_t, unclipped = self.prims.sphere_t, self.clipping.unclipped

        def test_opaque(k, m, lo_t, hi_t, blocked, atten):
            t = sphere_t(p, L, k, self_sph, self_out, m)
            return blocked | (m & (t < dist)), atten

        def test_any(k, m, lo_t, hi_t, blocked, atten):
            a, b = sphere_t(p, L, k, self_sph, self_out, m, both=True)
            op = gather(mi.Float, opac, gather(mi.UInt32, T["sphere_tex"], k, m), m)
            solid = op >= OPAQUE
            near = dr.minimum(a, b)
            if has_clip:
                # an opaque sphere blocks where a crossing before the light is not clipped
                # away; a transparent one filters at every crossing (the opacity test comes
                # before the clip test, spec §3.8)
                cl = gather(mi.Int32, T["sphere_clip"], k, m)
                near = dr.minimum(unclipped(p, L, a, cl, m & solid),
                                  unclipped(p, L, b, cl, m & solid))
            blocked = blocked | (m & solid & (near < dist))
            if filtering:
                f = 1.0 - op
                if has_filter:
                    f = f * gather(mi.Float, T["sphere_filter"], k, m)
                for r in (a, b):
                    cross = m & NOT(solid) & (r < dist) & (r >= lo_t) & (r < hi_t)
                    atten = dr.select(cross, atten * f, atten)
            return blocked, atten
        test = test_opaque if self.grid["opaque"] and not has_clip else test_any

        blocked = dr.zeros(mi.Bool, n)
        atten = dr.full(mi.Float, 1.0, n)
        if self.grid.get("has_outliers"):
            blocked, atten = self.each(
                T["grid_outliers"], dr.zeros(mi.UInt32, n), self.grid["nout"],
                lambda blocked, atten: active & NOT(blocked),
                lambda k, m, blocked, atten: test(k, m, -dr.inf, dr.inf, blocked, atten),
                (blocked, atten), "tachyon_grid_shadow_outliers")
        if not self.grid["cells"]:
            return blocked, atten
        cell, tnext, live, step, tdel = self.enter(p, L, dist, active & NOT(blocked))

        def cond(cx, cy, cz, tx, ty, tz, t_in, live, blocked, atten):
            return live

        def body(cx, cy, cz, tx, ty, tz, t_in, live, blocked, atten):
            j0, j1 = self.cell_range((cx, cy, cz), live)
            (nx, ny, nz), (ux, uy, uz), exit_t, inside = self.next(
                (cx, cy, cz), (tx, ty, tz), step, tdel)
            more = inside & (exit_t < dist)
            # the last cell's stretch runs on to the end (rounding at the grid's far side)
            t_out = dr.select(more, exit_t, dr.inf)

            blocked, atten = self.each(
                T["grid_index"], j0, j1, lambda blocked, atten: NOT(blocked),
                lambda k, m, blocked, atten: test(k, m, t_in, t_out, blocked, atten),
                (blocked, atten), "tachyon_grid_shadow_cell")
            live = live & more & NOT(blocked)
            return nx, ny, nz, ux, uy, uz, exit_t, live, blocked, atten

        state = (*cell, *tnext, dr.full(mi.Float, -dr.inf, n), live, blocked, atten)
        *_, blocked, atten = dr.while_loop(state, cond, body, label="tachyon_grid_shadow")
        return blocked, atten
