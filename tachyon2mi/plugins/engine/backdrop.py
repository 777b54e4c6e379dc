"""What a ray sees where it meets nothing, and how distance fades what it meets: the
background (flat or gradient), fog (spec §6.7), and the colour of pixels never traced.

Owns: :class:`Backdrop` — the background and fog colours and the fog density as opaque
values (differentiable, and changed by the API without recompiling), the fog factor of a
distance, the miss colour, and the background fill of untraced pixels.
May not touch: the searches, lights or the ray tree.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from .common import FHUGE, opaque3, opaque_float, v3


class Backdrop:
    def __init__(self, settings, origin):
        self.settings = settings
        self.background = opaque3(mi.Color3f, settings.background)
        self.fog_color = opaque3(mi.Color3f, settings.fog.color)
        self.fog_density = opaque_float(settings.fog.density)
        # the local frame's origin follows the camera (sky_ortho_plane gradients read it)
        self.origin32 = opaque3(mi.Vector3f, origin)

    def background_of(self, o, d):
        g = self.settings.gradient
        if g is None:
            return dr.zeros(mi.Color3f, dr.width(d)) + self.background
        U = v3(g.updir)
        if g.kind == "sky_ortho_plane":
            x = dr.dot(o + self.origin32, U)
        else:
            x = dr.dot(d, U)
        v = dr.clip((x - g.bottomval) / (g.topval - g.bottomval), 0.0, 1.0)
        return v * mi.Color3f(*g.topcolor) + (1.0 - v) * mi.Color3f(*g.bottomcolor)

    def fog_factor(self, r):
        f = self.settings.fog
        if f.mode == "linear":
            x = (f.end - r) / (f.end - f.start) if f.end != f.start else dr.select(r < f.end, 1.0, 0.0)
        elif f.mode == "exp":
            x = dr.exp(-self.fog_density * (r - f.start))
        elif f.mode == "exp2":
            e = self.fog_density * (r - f.start)
            x = dr.exp(-e * e)
        else:
            return None
        return dr.clip(x, 0.0, 1.0)

    def miss_color(self, bg):
        """The colour of a ray that meets nothing, from its background ``bg`` (spec §6.7:
        non-VMD fog blends in the fog colour at infinite distance)."""
        S = self.settings
        if S.fog.mode != "off" and not S.fog_vmd and S.shader_mode != "low":
            f_inf = self.fog_factor(mi.Float(FHUGE))
            return f_inf * bg + (1.0 - f_inf) * self.fog_color
        return bg

    def fill(self, spp):
        """What ``spp`` samples that all miss add to a pixel (a Color3f of width 1): the same
        float32 sum the traced samples would make (its addends are equal, so their order is
        not), in Dr.Jit so that gradients reach the background and fog colours."""
        if self.settings.shader_mode == "lowest":
            return dr.zeros(mi.Color3f, 1)
        c = self.miss_color(dr.zeros(mi.Color3f, 1) + self.background)
        total = dr.zeros(mi.Color3f, 1)
        for _ in range(int(spp)):
            total = total + c
        dr.eval(total)              # its own tiny kernel: spp additions, not per pixel
        return total
