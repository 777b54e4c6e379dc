"""Direct light at a shaded point (spec §6.1–§6.3, §6.6): each light's colour, direction,
distance, attenuation and spotlight factor, the diffuse sum, the highlights, and the
ambient-occlusion term added to it.

Owns: :class:`Lights` — the light specs with their frame-dependent colours and positions
as opaque values (the API changes them in place: ``mi.set_property``), the light scale,
the highlight models (phong, blinn, blinn_fast, null) and the symbolic loop over lights.
May not touch: the searches (shadow rays go through :class:`~.shadows.ShadowQuery`),
textures, fog or the image.
"""
from __future__ import annotations

from typing import List

import drjit as dr
import mitsuba as mi
import numpy as np

from .. import backend
from ..backend import div
from ..tachyon_bsdf import MINCONTRIB
from .common import LightSpec, opaque3, opaque_float, v3


class Lights:
    def __init__(self, specs: List[LightSpec], settings, shadows):
        self.specs = specs
        self.settings = settings
        self.shadows = shadows
        self.color = [opaque3(mi.Color3f, l.color) for l in specs]
        self.pos = [opaque3(mi.Vector3f, l.position) for l in specs]
        self.scale = opaque_float(settings.light_scale)
        self.ao = None                          # an object with evaluate(...) (compiler)

    def point_positions(self):
        """The point and spot lights' current local positions (the API may move them)."""
        return [np.array([float(dr.slice(self.pos[i][k])) for k in range(3)], np.float64)
                for i, l in enumerate(self.specs) if l.kind == "point"]

    def highlight(self, N, L, d, e):
        mode = self.settings.highlight
        if mode == "null":
            return mi.Float(0.0)
        if mode == "phong":
            R = dr.normalize(2.0 * dr.dot(N, L) * N - L)
            x = -dr.dot(d, R)
            return dr.select(x > 0, dr.power(dr.maximum(x, 1e-30), e), 0.0)
        H = L - d
        nh = dr.dot(N, H)
        h = div(nh, dr.norm(H))
        if mode == "blinn_fast":
            return dr.select(h > 0, div(h, e - e * h + h), 0.0)
        return dr.select(nh > MINCONTRIB, dr.power(dr.maximum(h, 1e-30), e), 0.0)

    def light_at(self, li, p, pick=None):
        """(colour, unit direction toward it, distance, attenuation × spot factor) of light
        ``li`` at p (spec §6.2). ``li`` a Python int: that light's own code. With ``pick``
        (a function of per-light values → the current light's, see :meth:`_loop`),
        ``li`` is the list of lights and the code covers every kind among them."""
        n = dr.width(p)
        lights = [self.specs[li]] if pick is None else self.specs
        one = (lambda vals: vals[0]) if pick is None else pick
        idx = [li] if pick is None else range(len(lights))
        lc = one([self.color[i] for i in idx])
        pos = one([self.pos[i] for i in idx])
        kinds = {l.kind for l in lights}
        if kinds == {"directional"}:
            return lc, dr.zeros(mi.Vector3f, n) - dr.normalize(pos), mi.Float(dr.inf), mi.Float(1.0)
        Lv = pos - p
        ln = dr.norm(Lv)
        L = div(Lv, ln)
        dist = ln + 1e-9
        att = mi.Float(1.0)
        if any(l.atten is not None for l in lights):
            k = [l.atten if l.atten is not None else (1.0, 0.0, 0.0) for l in lights]
            kc, kl, kq = (one([mi.Float(a[j]) for a in k]) for j in range(3))
            a_ = div(1.0, kc + (kl + kq * dist) * dist)
            att = a_ if pick is None else dr.select(one([mi.Bool(l.atten is not None) for l in lights]), a_, att)
        if any(l.spot_dir is not None for l in lights):
            sp = [l for l in lights if l.spot_dir is not None][0]
            # unit in double, then rounded: a literal's dr.normalize would be folded while
            # tracing in one form and computed in the kernel in the other (1 ulp apart)
            unit = lambda v: np.asarray(v, np.float64) / np.linalg.norm(np.asarray(v, np.float64))
            sd = one([v3(unit(l.spot_dir if l.spot_dir is not None else sp.spot_dir)) for l in lights])
            s0 = one([mi.Float(l.spot_start if l.spot_dir is not None else sp.spot_start) for l in lights])
            s1 = one([mi.Float(l.spot_end if l.spot_dir is not None else sp.spot_end) for l in lights])
            # 1 / width in double, then rounded: the same number whichever form runs (a
            # division by a literal and by a selected value may round apart)
            inv_w = one([mi.Float(1.0 / (l.spot_end - l.spot_start) if l.spot_dir is not None and
                                  l.spot_end != l.spot_start else 1.0) for l in lights])
            gam = dr.acos(dr.clip(-dr.dot(sd, L), -1.0, 1.0))
            flat = one([mi.Bool(l.spot_dir is not None and l.spot_end == l.spot_start) for l in lights])
            ramp = dr.select(flat, 0.0, 1.0 - (gam - s0) * inv_w)
            spot = dr.select(gam <= s0, 1.0, dr.select(gam > s1, 0.0, ramp))
            has = one([mi.Bool(l.spot_dir is not None) for l in lights])
            att = dr.select(has, att * spot, att)
        if "directional" in kinds:
            is_dir = one([mi.Bool(l.kind == "directional") for l in lights])
            L = dr.select(is_dir, dr.zeros(mi.Vector3f, n) - dr.normalize(pos), L)
            ln = dr.select(is_dir, dr.inf, ln)
            att = dr.select(is_dir, 1.0, att)
        return lc, L, ln, att

    def _one(self, scene, sh, D, Ph, lc, L, dist, att):
        """Add one light's diffuse term and highlight (``sh``: the shading inputs)."""
        p, N, Ng, d, C, gate, want_ph, metal, e, phong, shadows, self_sph, out, exact_self = sh
        I = self.scale * dr.dot(N, L) * att
        lit = gate & (I > MINCONTRIB)
        if shadows:
            vis, filt = self.shadows.trace(scene, p, Ng, L, dist, self_sph, dr.dot(out, L) > 0, lit,
                                           exact_self)
            lit = vis
            I = I * filt
        D = dr.select(lit, D + lc * I, D)
        if self.settings.highlight == "null":
            # no highlight: Ph stays the literal 0 (a loop variable that never changes must
            # not look as if it did)
            return D, Ph
        h = self.scale * self.highlight(N, L, d, e)
        ph_col = dr.select(metal, C, lc)
        Ph = dr.select(lit & want_ph, Ph + h * phong * ph_col, Ph)
        return D, Ph

    def _loop(self, scene, sh, D, Ph):
        """Every light in one symbolic loop: its body, the shadow search above all, is traced
        and compiled once instead of once per light (lattice.dat's six lights had made each
        level's kernel 6362 operations and cost ~7 ms of tracing a level). The lights keep
        their order, so the sums are those of the unrolled form."""
        nl = len(self.specs)

        def cond(li, D, Ph):
            return li < nl

        def body(li, D, Ph):
            def pick(vals):
                r = vals[-1]
                for j in range(len(vals) - 2, -1, -1):
                    r = dr.select(li == j, vals[j], r)
                return r
            lc, L, dist, att = self.light_at(None, sh[0], pick)
            D, Ph = self._one(scene, sh, D, Ph, lc, L, dist, att)
            return li + 1, D, Ph

        _, D, Ph = dr.while_loop((mi.UInt32(0), D, Ph), cond, body, label="tachyon_lights")
        return D, Ph

    def direct(self, scene, p, N, Ng, d, C, row, self_sph, out, active, rng=None, exact_self=False):
        """Σ over lights of the diffuse term D and the highlight Ph (spec §6.1–§6.3)."""
        n = dr.width(p)
        D = dr.zeros(mi.Color3f, n)
        Ph = dr.zeros(mi.Color3f, n)
        kd, phong, e = row["diffuse"], row["phong"], row["phong_size"]
        gate = active & ((kd > MINCONTRIB) | (phong > MINCONTRIB))
        want_ph = gate & (phong > MINCONTRIB)
        metal = row["metal"] > 0.5
        shadows = self.settings.shader_mode == "full"
        sh = (p, N, Ng, d, C, gate, want_ph, metal, e, phong, shadows, self_sph, out, exact_self)
        if len(self.specs) > 1 and not backend.scalar() and dr.flag(dr.JitFlag.SymbolicLoops):
            D, Ph = self._loop(scene, sh, D, Ph)
        else:
            for li in range(len(self.specs)):
                lc, L, dist, att = self.light_at(li, p)
                D, Ph = self._one(scene, sh, D, Ph, lc, L, dist, att)
        if self.ao is not None and shadows:
            # ambient occlusion adds to D, so Kd, C and the outline scale it (spec §6.6)
            D = D + self.ao.evaluate(self.shadows, scene, p, N, Ng, self_sph, out, rng, gate)
        return D, Ph
