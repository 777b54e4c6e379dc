"""Bounded primitives, one at a time: which primitive a mesh hit stands for, the exact
distances to the sphere, cylinder or box behind a proxy face, ring holes and clip planes.

Owns: :class:`Clipping` (the clip groups of spec §3.8, their offsets opaque so that a
camera path reuses the kernels) and :class:`Primitives` (the compiler's primitive tables
read per hit: kind, texture, clip group, aux index; the exact root tests with their
own-surface rules).
May not touch: any search (no traversal, no loop over hits: the closest-hit and shadow
searches call these tests), shading, or per-render state.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ...compile.geometry import CYL_SELF, K_BOX, K_CYL, K_RING, K_SPHERE
from .. import backend
from ..backend import NOT, gather
from .common import (FLAT_SELF, NO_SPHERE, opaque_float, slab_roots, sphere_cr, sphere_roots,
                     tube_roots)


class Clipping:
    """The clip groups (spec §3.8): per group a (k, 4) list of planes a·x + b·y + c·z > d
    that cut away what lies on their positive side, in the local frame."""

    def __init__(self, clip_planes: list):
        self.planes = clip_planes
        self.d = [[opaque_float(d) for (_, _, _, d) in group] for group in clip_planes]

    def __bool__(self):
        return len(self.planes) > 0

    def clipped(self, p, clip, active):
        """True where the hit lies on the clipped side of a plane of its group (§3.8)."""
        out = dr.zeros(mi.Bool, dr.width(p))
        for k, planes in enumerate(self.planes):
            m = active & (clip == k)
            for (a, b, c, _), d in zip(planes, self.d[k]):
                out |= m & (a * p.x + b * p.y + c * p.z > d)
        return out

    def unclipped(self, o, d, t, cl, m):
        """t, or inf where the point o + t·d is clipped away (spec §3.8)."""
        if not self.planes:
            return t
        mc = m & (cl >= 0) & (t < dr.inf)
        return dr.select(mc & self.clipped(o + t * d, cl, mc), dr.inf, t)


class Primitives:
    """The compiler's primitive tables (``tables``: see compile_scene) and the exact tests
    of the primitives that the mesh holds only as proxies."""

    def __init__(self, tables: dict):
        self.t = tables

    def lookup(self, pi, valid):
        """(kind, texture, clip group, aux index, global id) of a preliminary mesh hit."""
        base = backend.shape_base(pi.shape, self.t["shape_base"], self.t.get("shape_base_by_name"), valid)
        g = base + pi.prim_index
        kind = gather(mi.UInt32, self.t["kind"], g, valid)
        tex = gather(mi.UInt32, self.t["tex"], g, valid)
        clip = gather(mi.Int32, self.t["clip"], g, valid)
        aux = gather(mi.UInt32, self.t["aux"], g, valid)
        return kind, tex, clip, aux, g

    def ring_reject(self, p, kind, aux, m):
        """True where a ring's face is hit in its hole or outside its outer radius."""
        m = m & (kind == K_RING)
        if not self.t.get("has_rings", False):
            return dr.zeros(mi.Bool, dr.width(p))
        c = gather(mi.Point3f, self.t["ring_center"], aux, m)
        r = dr.norm(p - c)
        lo = gather(mi.Float, self.t["ring_inner"], aux, m)
        hi = gather(mi.Float, self.t["ring_outer"], aux, m)
        return m & ((r <= lo) | (r >= hi))

    def sphere_t(self, o, d, aux, self_sph, self_out, m, both=False):
        """Exact ray/sphere distance along the original ray (robust form: the
        perpendicular offset, not the raw discriminant). A ray leaving its own sphere
        outward cannot meet it again; one entering it meets only the far side."""
        c, r = sphere_cr(self.t, aux, m)
        ta, tb, disc = sphere_roots(o - c, d, r)
        t0 = dr.minimum(ta, tb)
        t1 = dr.maximum(ta, tb)
        own = aux == self_sph
        tiny = 1e-6 * r
        # a tangent ray (disc = 0) misses, as in Tachyon's sphere test (measured on an exactly
        # tangent camera ray: the shape test and tachyon-nox both miss it)
        ok = m & (disc > 0)
        n0 = ok & (t0 > tiny) & NOT(own)
        n1 = ok & (t1 > tiny) & NOT(own & self_out)
        if both:
            return dr.select(n0, t0, dr.inf), dr.select(n1, t1, dr.inf)
        return dr.select(n0, t0, dr.select(n1, t1, dr.inf))

    def cyl_t(self, o, d, aux, self_id, self_out, m, both=False):
        """Exact distance to a capless FCYLINDER along the original ray (spec §7.2: a hit
        counts only if 0 < (p − base)·â < |apex − base|), robust to far origins."""
        b = gather(mi.Point3f, self.t["cyl_base"], aux, m)
        a = gather(mi.Vector3f, self.t["cyl_axis"], aux, m)
        ln = gather(mi.Float, self.t["cyl_len"], aux, m)
        r = gather(mi.Float, self.t["cyl_rad"], aux, m)
        oc = o - b
        t0, t1, hit = tube_roots(oc, d, a, r)
        h0 = dr.dot(oc + t0 * d, a)
        h1 = dr.dot(oc + t1 * d, a)
        in0 = (h0 > 0) & (h0 < ln)
        in1 = (h1 > 0) & (h1 < ln)
        own = (aux | CYL_SELF) == self_id
        tiny = 1e-6 * r
        ok0 = in0 & (t0 > tiny) & NOT(own)
        ok1 = in1 & (t1 > tiny) & NOT(own & self_out)
        ok = m & hit
        if both:
            return dr.select(ok & ok0, t0, dr.inf), dr.select(ok & ok1, t1, dr.inf)
        return dr.select(ok & ok0, t0, dr.select(ok & ok1, t1, dr.inf))

    def box_t(self, o, d, aux, self_id, self_out, m, both=False, ray64=None):
        """Exact distances to a BOX behind a face of its (slightly padded) proxy, by the
        slab test in double. A ray leaving its own box outward cannot meet it again; one
        leaving it inward meets only the far side (a box is convex). Boxes are proxied so
        that rays running exactly along an edge, which slip between the triangles of a
        mesh box, hit as they do in Tachyon's slab test. ``ray64``: the same ray in double
        (a ray that grazes an edge hits or misses by the last bit of its direction)."""
        lo = gather(mi.Point3d, self.t["box_min64"], aux, m)
        hi = gather(mi.Point3d, self.t["box_max64"], aux, m)
        o64, d64 = ray64 if ray64 is not None else (mi.Point3d(o), mi.Vector3d(d))
        t0, t1, hit = slab_roots(o64, d64, lo, hi)
        t0, t1 = mi.Float(t0), mi.Float(t1)
        flat_self = ((self_id >> 30) == 3) & (self_id != NO_SPHERE)
        g0 = self_id & ~mi.UInt32(FLAT_SELF)
        mo = m & flat_self
        own = mo & (gather(mi.UInt32, self.t["kind"], g0, mo) == K_BOX) \
            & (gather(mi.UInt32, self.t["aux"], g0, mo) == aux)
        size = dr.max(hi - lo)
        tiny = 1e-7 * mi.Float(size)
        # leaving outward: through a face it lies on (Tachyon's normal is diagonal on edges,
        # so the face test is made here, not with the shading normal)
        tol = 1e-6 * (size + dr.max(dr.abs(o64)))
        leaving = mi.Bool(False)
        for a in range(3):
            leaving |= ((dr.abs(o64[a] - lo[a]) <= tol) & (d64[a] < 0)) | \
                       ((dr.abs(o64[a] - hi[a]) <= tol) & (d64[a] > 0))
        ok = m & hit
        n0 = ok & (t0 > tiny) & NOT(own)
        n1 = ok & (t1 > tiny) & NOT(own & leaving)
        if both:
            return dr.select(n0, t0, dr.inf), dr.select(n1, t1, dr.inf)
        return dr.select(n0, t0, dr.select(n1, t1, dr.inf))

    def proxy_roots(self, o, d, k, ax, self_id, self_out, valid, ray64=None):
        """(near, far) exact distances of the sphere / cylinder / box behind a proxy face."""
        t0 = dr.full(mi.Float, dr.inf, dr.width(d))
        t1 = dr.full(mi.Float, dr.inf, dr.width(d))
        if self.t.get("has_spheres", False):
            m = valid & (k == K_SPHERE)
            a, b = self.sphere_t(o, d, ax, self_id, self_out, m, both=True)
            t0, t1 = dr.select(m, a, t0), dr.select(m, b, t1)
        if self.t.get("has_cyls", False):
            m = valid & (k == K_CYL)
            a, b = self.cyl_t(o, d, ax, self_id, self_out, m, both=True)
            t0, t1 = dr.select(m, a, t0), dr.select(m, b, t1)
        if self.t.get("has_boxes", False):
            m = valid & (k == K_BOX)
            a, b = self.box_t(o, d, ax, self_id, self_out, m, both=True, ray64=ray64)
            t0, t1 = dr.select(m, a, t0), dr.select(m, b, t1)
        return t0, t1
