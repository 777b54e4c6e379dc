"""Whether shadow rays may start with the shadow core's any-hit query
(:mod:`tachyon2mi.compile.shadow_core`) this render.

Owns: :class:`ShadowCoreGate` — the core and its Embree scene, the probe that decides once
per structure whether the core pays (its verdicts memoised across frames of one structure
in ``CORE_VERDICTS``), the checks that keep it exact when the API changes textures or moves
lights, and the per-render flag ``now`` that :class:`~.shadows.ShadowQuery` reads.
May not touch: the shadow search itself or the image; the verdict decides speed only.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ...compile.geometry import OPAQUE
from ..tachyon_camera import primary_rays
from .common import eps, segment

# the share of probed shadow rays the core must block for it to be used (forced on, scenes
# probed at 0–38 % rendered 2–14 % slower — dna, 820spheres, smallballs, trypsin, the VMD
# exports — and lattice.dat, probed at 67 %, 16–20 % faster)
CORE_MIN_BLOCKED = 0.5
CORE_VERDICTS = {}         # (width, height, lights, core faces) -> the probe's verdict


class ShadowCoreGate:
    def __init__(self, cam):
        self.cam = cam
        self.core = None                        # compile.shadow_core.ShadowCore, or None
        self.scene = None                       # its Embree scene (mi.Scene)
        self.reach = None
        self.pays = None                        # the probe's verdict (first render)
        self.now = False                        # whether this render's shadow rays use it
        self.probe = None                       # (blocked, tested) of this structure's probe
        self._lights_at_attach = []

    def attach(self, core, core_scene, light_positions):
        """Attach the shadow core (:mod:`tachyon2mi.compile.shadow_core`), made for the point
        lights at ``light_positions``."""
        self.core, self.scene = core, core_scene
        self.reach = dr.opaque(mi.Float, 2.0 * float(core.extent))
        self.pays = None
        self._lights_at_attach = light_positions

    def usable(self, opac, lights) -> bool:
        """Whether this render's shadow rays may start with the core's any-hit query: where
        the first render's probe found it pays, and only while its solids are opaque
        (``opac``: the opacity column now) and no light sits inside one (the API can change
        either). ``lights``: the :class:`~.lights.Lights` room."""
        core = self.core
        if core is None or self.scene is None or not lights.specs:
            return False
        if self.pays is None:
            # frames of one structure (a VMD movie, a -camfile path) share the first one's
            # verdict: a verdict that flipped between frames would compile the render's
            # kernels again (the verdict decides speed only, never the image)
            key = (self.cam.width, self.cam.height, len(lights.specs), len(core.faces))
            verdict = CORE_VERDICTS.get(key)
            if verdict is None:
                verdict = self._probe(lights)
                if len(CORE_VERDICTS) > 64:
                    CORE_VERDICTS.clear()
                CORE_VERDICTS[key] = verdict
            self.pays = verdict
        if not self.pays:
            return False
        if not np.all(opac[core.textures] >= OPAQUE):
            return False
        now = lights.point_positions()
        if any(not np.array_equal(a, b) for a, b in zip(now, self._lights_at_attach)):
            from ...compile.shadow_core import light_inside
            if any(light_inside(q, core) for q in now):
                return False
        return True

    def _probe(self, lights) -> bool:
        """Does the core pay? A shadow ray it does not stop costs one more (empty) traversal,
        so it pays where most shadow rays are blocked (lattice.dat: 75 % of them). Estimated
        on ~4096 camera rays into the core itself, each first hit lit by every light, through
        the core: the share of those shadow rays it blocks, against CORE_MIN_BLOCKED."""
        cam = self.cam
        W, H = cam.width, cam.height
        step = max(1, int(math.sqrt(W * H / 4096.0)))
        xs = np.arange(step // 2, W, step)
        ys = np.arange(step // 2, H, step)
        pix = (ys[:, None] * W + xs[None, :]).ravel().astype(np.uint32)
        _, o, d = primary_rays(cam, 1, 0, 0, pixels=pix)
        si = self.scene.ray_intersect(mi.Ray3f(o, d))
        hit = si.is_valid()
        n = dr.select(dr.dot(si.n, d) > 0, -si.n, si.n)
        x = si.p + n * eps(si.p)
        # every light's shadow ray in one kernel, counted per lane, summed once
        tested = dr.zeros(mi.UInt32, dr.width(d))
        blocked = dr.zeros(mi.UInt32, dr.width(d))
        for i in range(len(lights.specs)):
            _, L, dist, _ = lights.light_at(i, x)
            lit = hit & (dr.dot(n, L) > 0)
            b = lit & self.scene.ray_test(segment(x, L, dist * (1.0 - 1e-5)), lit)
            tested += dr.select(lit, 1, 0)
            blocked += dr.select(b, 1, 0)
        dr.eval(tested, blocked)
        tested, blocked = int(np.sum(np.array(tested))), int(np.sum(np.array(blocked)))
        self.probe = (blocked, tested)
        return tested > 0 and blocked >= CORE_MIN_BLOCKED * tested
