"""Unbounded surfaces: Tachyon's planes and infinite cylinders, which no search structure
can hold, tested analytically on every ray (exact horizons, spec §7.2).

Owns: :class:`Analytic` (the planes' and cylinders' specs with their frame-dependent
offsets as opaque values) and the rule of which one a ray meets first.
May not touch: bounded primitives (the mesh, the sphere grid), shading, per-render state.
Kinds: a plane i is kind 100 + i, an infinite cylinder j is kind 100 + P + j; a ray
leaving one carries ``ANALYTIC_SELF | index`` as its self id.
"""
from __future__ import annotations

from typing import List

import drjit as dr
import mitsuba as mi

from ..backend import NOT, div
from .common import ANALYTIC_SELF, InfCylSpec, PlaneSpec, eps, opaque3, opaque_float, tube_roots, v3
from .primitives import Clipping


class Analytic:
    def __init__(self, planes: List[PlaneSpec], icyls: List[InfCylSpec], clipping: Clipping):
        self.planes = planes
        self.icyls = icyls
        self.clipping = clipping
        # the local frame follows the camera: planes' offsets and infinite cylinders'
        # centres change when it moves, so they are opaque (a camera path reuses the kernels)
        self.plane_dist = [opaque_float(pl.dist) for pl in planes]
        self.plane_dist64 = [dr.opaque(mi.Float64, float(pl.dist)) for pl in planes]
        self.icyl_center = [opaque3(mi.Vector3f, cy.center) for cy in icyls]

    def __bool__(self):
        return bool(self.planes or self.icyls)

    def nearest(self, o, d, tmax, active, self_id=None, self_out=None):
        """Nearest plane / infinite cylinder hit along (o, d) before ``tmax``.

        Returns (t, index): index -1 for none, 0..P-1 planes, P.. cylinders. A ray never
        meets the plane it leaves, nor the outside of the cylinder it leaves outward
        (``self_id`` = ANALYTIC_SELF | index), so those need no spawn offset."""
        n = dr.width(d)
        best_t = mi.Float(tmax) if isinstance(tmax, mi.Float) else dr.full(mi.Float, dr.inf, n)
        best_i = dr.full(mi.Int32, -1, n)
        # coincident copies of the surface a ray leaves must not catch it at t ≈ 0: float32
        # puts their roots within ~1e-7 of the origin where Tachyon's double puts them
        # below its EPSILON
        tmin = eps(o)
        clipped = self.clipping.clipped
        # reversed: on an exact tie the plane declared last wins, as in Tachyon
        for i, pl in reversed(list(enumerate(self.planes))):
            nrm = v3(pl.normal)
            den = dr.dot(nrm, d)
            t = div(self.plane_dist[i] - dr.dot(nrm, o), den)
            ok = active & (den != 0) & (t > tmin) & (t < best_t)
            if self_id is not None:
                ok &= self_id != (ANALYTIC_SELF | i)
            if pl.clip >= 0:
                ok &= NOT(clipped(o + t * d, mi.Int32(pl.clip), ok))
            best_t = dr.select(ok, t, best_t)
            best_i = dr.select(ok, i, best_i)
        P = len(self.planes)
        for j, cy in enumerate(self.icyls):
            t0, t1, hit = tube_roots(o - self.icyl_center[j], d, v3(cy.axis), cy.radius)
            base_ok = active & hit
            own = mi.Bool(False) if self_id is None else (self_id == (ANALYTIC_SELF | (P + j)))
            leaving = mi.Bool(False) if self_out is None else self_out
            for t, skip in ((t1, own & leaving), (t0, own)):   # t0 last: the nearer root wins
                ok = base_ok & (t > tmin) & (t < best_t) & NOT(skip)
                if cy.clip >= 0:
                    ok &= NOT(clipped(o + t * d, mi.Int32(cy.clip), ok))
                best_t = dr.select(ok, t, best_t)
                best_i = dr.select(ok, P + j, best_i)
        return best_t, best_i

    def take(self, ta, ia, active, t, kind, tex, clip):
        """Where :meth:`nearest` found the nearer hit (index ``ia``), take its distance,
        kind (100 + index), texture and clip group."""
        use = active & (ia >= 0)
        t = dr.select(use, ta, t)
        kind = dr.select(use, mi.UInt32(100) + mi.UInt32(ia), kind)
        for i, a in enumerate(list(self.planes) + list(self.icyls)):
            m = use & (ia == i)
            tex = dr.select(m, a.tex, tex)
            clip = dr.select(m, a.clip, clip)
        return use, t, kind, tex, clip
