"""The hit's local geometry: from a closest hit (kind, aux index, uv, distance) to the point
on the surface and its normals, in float32 and in double.

Owns: :class:`SurfaceGeometry` — the double-precision refinement of the hit distance
(spheres, boxes, planes: Tachyon computes in double), the shading normal of every kind
(facing the ray; STRI/VCSTRI per spec §7.3 and the normal fix-up setting), the geometric
normal that offsets spawned rays, and the outward normal the self-hit rules use.
May not touch: the searches, lights, textures or the image; it only reads tables.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ...compile.geometry import K_BOX, K_CYL, K_RING, K_SPHERE, K_STRI, K_TRI, K_VCSTRI
from ..backend import NOT, div, gather
from .analytic import Analytic
from .common import slab_roots, sphere_roots, v3


class SurfaceGeometry:
    def __init__(self, tables: dict, analytic: Analytic, settings):
        self.t = tables
        self.analytic = analytic
        self.settings = settings

    def refine_t(self, o64, d64, t, kind, aux, found):
        """The hit distance in double for spheres and planes (Tachyon computes in double; a
        sky sphere of radius 2·10⁶ needs it for its texture), the float32 one elsewhere."""
        t64 = mi.Float64(t)
        if self.t.get("has_spheres", False):
            m = found & (kind == K_SPHERE)
            c = gather(mi.Point3d, self.t["sphere_center64"], aux, m)
            r = gather(mi.Float64, self.t["sphere_radius64"], aux, m)
            r0, r1, disc = sphere_roots(o64 - c, d64, r)
            tt = mi.Float64(t)
            # the root the float32 search chose
            pick = dr.select(dr.abs(r0 - tt) <= dr.abs(r1 - tt), r0, r1)
            t64 = dr.select(m & (disc >= 0), pick, t64)
        if self.t.get("has_boxes", False):
            m = found & (kind == K_BOX)
            lo = gather(mi.Point3d, self.t["box_min64"], aux, m)
            hi = gather(mi.Point3d, self.t["box_max64"], aux, m)
            t_near, t_far, hit = slab_roots(o64, d64, lo, hi)
            tt = mi.Float64(t)
            pick = dr.select(dr.abs(t_near - tt) <= dr.abs(t_far - tt), t_near, t_far)
            t64 = dr.select(m & hit, pick, t64)
        for i, pl in enumerate(self.analytic.planes):
            m = found & (kind == 100 + i)
            nrm = mi.Vector3d(*[float(x) for x in pl.normal])
            t64 = dr.select(m, div(self.analytic.plane_dist64[i] - dr.dot(nrm, o64), dr.dot(nrm, d64)), t64)
        return t64

    def at(self, p64, d, uv, kind, aux, active):
        """Hit point, shading normal N (facing the ray, or per §7.3 for STRI), the geometric
        normal Ng facing the ray (used to offset spawned rays), the outward normal of a
        sphere or cylinder, and the hit point and shading normal in double (spheres are
        snapped and shaded in double: see :meth:`refine_t`)."""
        p = mi.Point3f(p64)
        n = dr.width(d)
        N64 = None
        N = dr.zeros(mi.Vector3f, n)
        Ng = dr.zeros(mi.Vector3f, n)
        out = dr.zeros(mi.Vector3f, n)           # outward sphere normal (self-hit rules)
        T = self.t
        if T.get("has_spheres", False):
            m = active & (kind == K_SPHERE)
            c64 = gather(mi.Point3d, T["sphere_center64"], aux, m)
            rad64 = gather(mi.Float64, T["sphere_radius64"], aux, m)
            v64 = (p64 - c64) / dr.sqrt(dr.squared_norm(p64 - c64))
            v = mi.Vector3f(v64)
            N = dr.select(m, v, N)
            out = dr.select(m, v, out)
            # on the sphere exactly, in double
            p64 = dr.select(m, c64 + v64 * rad64, p64)
            p = mi.Point3f(p64)
            d64 = mi.Vector3d(d)
            N64 = (m, dr.select(dr.dot(v64, d64) > 0, -v64, v64))
        if T.get("has_tris", False):
            m = active & ((kind == K_TRI) | (kind == K_STRI) | (kind == K_VCSTRI))
            g = gather(mi.Vector3f, T["tri_ng"], aux, m)
            Ng = dr.select(m, g, Ng)
            N = dr.select(m, g, N)
            ms = m & (kind != K_TRI)
            n0 = gather(mi.Vector3f, T["tri_n"], aux * 3 + 0, ms)
            n1 = gather(mi.Vector3f, T["tri_n"], aux * 3 + 1, ms)
            n2 = gather(mi.Vector3f, T["tri_n"], aux * 3 + 2, ms)
            b1, b2 = uv.x, uv.y
            ni = n0 * (1.0 - b1 - b2) + n1 * b1 + n2 * b2
            ln = dr.norm(ni)
            ni = dr.select(ln > 0, div(ni, ln), g)
            fix = self.settings.normal_fixup
            if fix == "flip":
                neg = dr.dot(g, d) < 0
            elif fix == "guess":
                neg = dr.dot(ni, d) > 0
            else:
                neg = dr.dot(g, d) > 0
            ni = dr.select(neg, -ni, ni)
            N = dr.select(ms, ni, N)
        if T.get("has_cyls", False):
            m = active & (kind == K_CYL)
            b = gather(mi.Point3f, T["cyl_base"], aux, m)
            a = gather(mi.Vector3f, T["cyl_axis"], aux, m)
            q = p - b
            v = dr.normalize(q - dr.dot(q, a) * a)
            N = dr.select(m, v, N)
            out = dr.select(m, v, out)
        if T.get("has_boxes", False):
            m = active & (kind == K_BOX)
            lo = gather(mi.Point3d, T["box_min64"], aux, m)
            hi = gather(mi.Point3d, T["box_max64"], aux, m)
            q = p64 - 0.5 * (lo + hi)
            aq = dr.abs(q)
            mx = dr.maximum(aq.x, dr.maximum(aq.y, aq.z))
            # the axis of the largest component of p - centre (diagonal on exact ties, §7.2);
            # in double, where the ties along the faces' diagonals fall as in Tachyon
            v = mi.Vector3f(mi.Vector3d(dr.select(aq.x == mx, dr.sign(q.x), 0.0),
                                        dr.select(aq.y == mx, dr.sign(q.y), 0.0),
                                        dr.select(aq.z == mx, dr.sign(q.z), 0.0)))
            N = dr.select(m, dr.normalize(v), N)
            out = dr.select(m, dr.normalize(v), out)
        if T.get("has_rings", False):
            m = active & (kind == K_RING)
            v = gather(mi.Vector3f, T["ring_normal"], aux, m)
            N = dr.select(m, v, N)
        A = self.analytic
        P = len(A.planes)
        for i, pl in enumerate(A.planes):
            m = active & (kind == 100 + i)
            N = dr.select(m, v3(pl.normal), N)
        for j, cy in enumerate(A.icyls):
            m = active & (kind == 100 + P + j)
            a = v3(cy.axis)
            q = p - A.icyl_center[j]
            v = dr.normalize(q - dr.dot(q, a) * a)
            N = dr.select(m, v, N)
            out = dr.select(m, v, out)
        is_tri = (kind == K_TRI) | (kind == K_STRI) | (kind == K_VCSTRI)
        # every surface is two-sided: face the ray (STRI keeps the §7.3 rule)
        N = dr.select(NOT((kind == K_STRI) | (kind == K_VCSTRI)) & (dr.dot(N, d) > 0), -N, N)
        Ng = dr.select(is_tri, Ng, N)
        Ng = dr.select(dr.dot(Ng, d) > 0, -Ng, Ng)
        N64f = mi.Vector3d(N)
        if N64 is not None:
            N64f = dr.select(N64[0], N64[1], N64f)
        return p, N, Ng, out, p64, N64f
