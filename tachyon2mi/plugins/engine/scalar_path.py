"""The render under a scalar variant (``--variant scalar_rgb``, a debugging aid): each
camera ray's tree walked depth first, one ray at a time, through the same
:class:`~.level.WavefrontLevel` as the JIT variants (a flat numpy image).

Owns: :class:`ScalarPath` — the per-ray stack, the progress callback, the coverage count.
May not touch: what a level computes. The ambient-occlusion streams are seeded per ray,
not per wavefront lane, so AO noise differs from the JIT variants; everything else is the
same arithmetic.
"""
from __future__ import annotations

import mitsuba as mi
import numpy as np

from ..tachyon_camera import primary_rays
from .common import NO_SPHERE
from .wavefront import ImageAdds


class ScalarPath:
    def __init__(self, *, level, cam, raydepth, trans_budget):
        self.level = level
        self.cam = cam
        self.raydepth = raydepth
        self.trans_budget = trans_budget
        self.kernel_s = 0.0
        self.coverage = None
        self.last_levels = 0

    def render(self, scene, seed, spp, sample_offset, progress_hook=None):
        cam = self.cam
        image = np.zeros(cam.width * cam.height * 3, np.float64)
        self.coverage = np.zeros(cam.width * cam.height, np.float64)
        out = ImageAdds(image, self.coverage)
        self.kernel_s = 0.0
        seed_key = int(seed) * 7919 + int(sample_offset)
        deepest = 0
        total = cam.width * cam.height * spp
        for lane, (pix, o, d, o64, d64) in enumerate(primary_rays(cam, spp, seed, sample_offset, double=True)):
            if progress_hook is not None and lane % 256 == 0:
                progress_hook(lane / total)
            stack = [(0, (mi.Float(1.0), o, d, self.raydepth, self.trans_budget, 0.0, NO_SPHERE, False,
                          o64, d64, pix))]
            while stack:
                lvl, rays = stack.pop()
                fields = self.level(scene, rays, lvl == 0, out, lvl, seed_key, lane)
                kids = None if fields is None else [f for m, f in fields if m]
                deepest = max(deepest, lvl + 1)
                for k in reversed(kids or []):
                    stack.append((lvl + 1, k))
        self.last_levels = deepest
        return image
