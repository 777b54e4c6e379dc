"""The compiler's precomputed neighbour lists, walked analytically: what a ray leaving a
sphere or cylinder A may meet before any proxy face, and where it leaves A's reach.

Owns: :class:`Neighbours` — the ``nb`` (rays leaving A), ``in`` (A's inner list) and
``jl`` (closest-hit jump) lists, and the reach sphere around A (``in_jump`` for shadow
rays, ``jl_jump`` for closest-hit searches).
May not touch: the mesh or the grid (the searches decide when to walk a list), shading.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ...compile.geometry import CYL_SELF, K_CYL, K_SPHERE
from ..backend import NOT, gather
from .common import NO_SPHERE, sphere_cr
from .primitives import Clipping, Primitives


class Neighbours:
    def __init__(self, tables: dict, prims: Primitives, clipping: Clipping):
        self.t = tables
        self.prims = prims
        self.clipping = clipping

    def first(self, o, d, self_id, active, best, kind, tex, clip, aux,
              ray_self=None, ray_out=None, table="nb", both_roots=False):
        """Test the neighbours (precomputed lists) of the sphere or cylinder ``self_id``
        analytically; keep the nearest hit before ``best``.

        Used where a ray leaves A (it may start inside the proxy of a neighbour B and meet
        B before any proxy face) and where the search accepted A's surface (a nearer one
        lies inside A's proxy). ``ray_self``/``ray_out``: the primitive the ray leaves and
        whether outward (its own-surface rules), where that is not ``self_id``. ``table``:
        ``nb`` (lists of rays leaving A) or ``in`` (inner lists, see the compiler).
        ``both_roots``: a far root counts where the near one is clipped away (shadows)."""
        T = self.t
        P = self.prims
        has = active & ((self_id >> 30) != 3) & ((self_id >> 30) != 1)   # spheres, cylinders
        is_cyl = (self_id & CYL_SELF) != 0
        u = dr.select(is_cyl, (self_id & ~mi.UInt32(CYL_SELF)) + T["nb_cyl_base"], self_id)
        j0 = gather(mi.UInt32, T[table + "_start"], u, has)
        j1 = gather(mi.UInt32, T[table + "_start"], u + 1, has)
        has_clip = bool(self.clipping)
        # only the kinds some list holds (compiler)
        has_cyl = T.get("list_cyls", True) and T.get("has_cyls", False)
        has_sph = T.get("list_spheres", True) and T.get("has_spheres", False)
        none = mi.UInt32(NO_SPHERE) if ray_self is None else ray_self
        out_ = mi.Bool(False) if ray_out is None else ray_out
        unclipped, clipped = self.clipping.unclipped, self.clipping.clipped

        def cond(j, best, kind, tex, clip, aux):
            return has & (j < j1)

        def body(j, best, kind, tex, clip, aux):
            m = has & (j < j1)
            e = gather(mi.UInt32, T[table + "_index"], j, m)
            bc = (e & CYL_SELF) != 0
            b = e & ~mi.UInt32(CYL_SELF)
            t = dr.full(mi.Float, dr.inf, dr.width(e))
            cl = dr.select(bc, gather(mi.Int32, T["cyl_clip"], b, m & bc),
                           gather(mi.Int32, T["sphere_clip"], b, m & NOT(bc)))
            if both_roots:
                t1 = dr.full(mi.Float, dr.inf, dr.width(e))
                if has_sph:
                    a0, a1 = P.sphere_t(o, d, b, none, out_, m & NOT(bc), both=True)
                    t, t1 = dr.select(m & NOT(bc), a0, t), dr.select(m & NOT(bc), a1, t1)
                if has_cyl:
                    a0, a1 = P.cyl_t(o, d, b, none, out_, m & bc, both=True)
                    t, t1 = dr.select(m & bc, a0, t), dr.select(m & bc, a1, t1)
                if has_clip:
                    t = unclipped(o, d, t, cl, m)
                    t1 = unclipped(o, d, t1, cl, m)
                t = dr.minimum(t, t1)
                ok = m & (t < best)
            else:
                if has_sph:
                    t = dr.select(m & NOT(bc), P.sphere_t(o, d, b, none, out_, m & NOT(bc)), t)
                if has_cyl:
                    t = dr.select(m & bc, P.cyl_t(o, d, b, none, out_, m & bc), t)
                ok = m & (t < best)
                if has_clip:
                    mc = ok & (cl >= 0)
                    ok &= NOT(mc & clipped(o + t * d, cl, mc))
            tx = dr.select(bc, gather(mi.UInt32, T["cyl_tex"], b, ok & bc),
                           gather(mi.UInt32, T["sphere_tex"], b, ok & NOT(bc)))
            best = dr.select(ok, t, best)
            kind = dr.select(ok, dr.select(bc, mi.UInt32(K_CYL), mi.UInt32(K_SPHERE)), kind)
            tex = dr.select(ok, tx, tex)
            clip = dr.select(ok, cl, clip)
            aux = dr.select(ok, b, aux)
            return j + 1, best, kind, tex, clip, aux

        _, best, kind, tex, clip, aux = dr.while_loop((mi.UInt32(j0), best, kind, tex, clip, aux),
                                                      cond, body, label="tachyon_neighbours")
        return best, kind, tex, clip, aux

    def reach_exit(self, o, d, self_sph, self_out, active, table="in_jump"):
        """(distance, eligible): where a ray leaving sphere A outward leaves the ball of A's
        proxy reach, for A flagged in ``table`` by the compiler (``in_jump``: shadow rays,
        ``jl_jump``: closest-hit searches)."""
        T = self.t
        sph = active & ((self_sph >> 30) == 0) & self_out
        A = dr.select(sph, self_sph, 0)
        sph &= gather(mi.UInt32, T[table], A, sph) != 0
        c = sphere_cr(T, A, sph)[0]
        R = gather(mi.Float, T["sphere_reach"], A, sph)
        f = o - c
        b = dr.dot(f, d)
        te = -b + dr.sqrt(dr.maximum(b * b - (dr.squared_norm(f) - R * R), 0.0))
        return te, sph & (te > 0)
