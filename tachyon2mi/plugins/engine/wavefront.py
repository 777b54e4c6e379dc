"""The wavefront scheduler and the image: a whole render under the JIT variants, breadth
first — every level of the ray tree one wavefront, one kernel a level.

Owns: :class:`Wavefront` — the pixels to trace (all, or the coverage mask's, in 4×4 tiles),
the per-render decisions read from the texture table as it is now (which children some
texture can spawn, how the image adds may be made, whether the shadow core is used,
whether every grid sphere is opaque), the camera rays, the loop over levels, and the
compaction of each level's children (evaluated once, compressed, concatenated);
:class:`ImageAdds` — where a level's colours and coverage counts go.
May not touch: what a level computes (:class:`~.level.WavefrontLevel`), how hits or shadows
are found. Timing: ``kernel_s`` is the time spent waiting for the levels' kernels.
"""
from __future__ import annotations

import time

import drjit as dr
import mitsuba as mi
import numpy as np

from ...compile.geometry import OPAQUE
from .. import backend
from ..backend import NOT
from ..tachyon_bsdf import MINCONTRIB
from ..tachyon_camera import primary_rays, tiled_pixels
from .common import NO_SPHERE, concat, take

# camera rays a batch (see Wavefront.batches)
BATCH_LANES = 1 << 20


def stored(state):
    """A level's child state without its float32 origin and direction (fields 1, 2)."""
    return tuple(None if i in (1, 2) else x for i, x in enumerate(state))


def restored(state):
    """The child state with its float32 origin and direction rounded from the double ones
    (fields 8, 9), lazily: the next level's kernel computes them."""
    st = list(state)
    st[1], st[2] = mi.Point3f(st[8]), mi.Vector3f(st[9])
    return tuple(st)


class ImageAdds:
    """A render's image (flat, H·W·3, samples summed, not divided) and per-pixel count of
    primary hits (alpha), and how levels add to them (``mode``: a ``dr.ReduceMode``)."""

    def __init__(self, image, coverage, mode=dr.ReduceMode.Auto):
        self.image = image
        self.coverage = coverage
        self.mode = mode

    def add(self, pix, value, active):
        if backend.scalar():
            if active:
                self.image[3 * pix:3 * pix + 3] += [value[0], value[1], value[2]]
            return
        for c in range(3):
            dr.scatter_reduce(dr.ReduceOp.Add, self.image, value[c], pix * 3 + c, active,
                              mode=self.mode)

    def count(self, found, pix, primary):
        if backend.scalar():
            self.coverage[pix] += 1.0 if (found and primary) else 0.0
        else:
            dr.scatter_reduce(dr.ReduceOp.Add, self.coverage, dr.select(found, 1.0, 0.0), pix, primary,
                              mode=self.mode)


class Wavefront:
    def __init__(self, *, level, cam, raydepth, trans_budget, bsdf, backdrop, lights, core_gate, grid, volumes):
        self.level = level
        self.cam = cam
        self.raydepth = raydepth
        self.trans_budget = trans_budget
        self.bsdf = bsdf
        self.backdrop = backdrop
        self.lights = lights
        self.core_gate = core_gate
        self.grid = grid                        # the sphere grid's dict, or None
        self.volumes = volumes
        self.branches = (True, True)            # children a level may spawn (this render)
        self.add_mode = dr.ReduceMode.Auto      # how a level adds to the image (this render)
        self.kernel_s = 0.0
        self.coverage = None
        self.last_levels = 0
        self.last_traced = None

    # ------------------------------------------------------------ per-render decisions
    def texture_columns(self):
        """The texture table's specular and opacity columns as they are now (read at every
        render: the API may change either)."""
        self.bsdf.sync()
        rows = self.bsdf.rows                   # (the table may end in a pad row)
        return (np.array(dr.detach(self.bsdf.specular))[:rows],
                np.array(dr.detach(self.bsdf.opacity))[:rows])

    def branches_used(self, spec, opac):
        """(mirror, straight-through): whether any ray can spawn that child (a texture at 0
        spawns no child, so its gradient was 0 there already)."""
        # the same tests as the level's want_r and (want_t | skip)
        return (bool(np.any(spec > MINCONTRIB)), bool(np.any(opac < 1.0)) or bool(self.volumes))

    def add_mode_for(self, spp):
        """How a level's colours are added to the image. With one camera ray a pixel and at
        most one child a ray, no two lanes of a level add to one pixel: the adds need neither
        atomics nor the per-thread image copies that Dr.Jit's default mode makes, clears and
        sums at every level (balls.dat: 3 ms of 165). Otherwise two lanes may meet (a
        pixel's samples are neighbours; a mirror and a straight-through child of one ray)."""
        if spp == 1 and sum(self.branches) <= 1:
            return dr.ReduceMode.NoConflicts
        return dr.ReduceMode.Auto

    # ------------------------------------------------------------ which pixels
    def _mask_array(self, mask):
        """``pixel_mask`` as an ``mi.Bool`` (made once per mask)."""
        hit = getattr(self, "_mask_cache", None)
        if hit is not None and hit[0] is mask:
            return hit[1]
        m = mi.Bool(np.ascontiguousarray(np.asarray(mask, bool).ravel()))
        self._mask_cache = (mask, m)
        return m

    def trace_order(self, W, H, mask):
        """The pixels to trace (all, or those of ``mask``) in 4×4 tiles
        (:func:`~.tachyon_camera.tiled_pixels`), as row-major indices (``mi.UInt32``): each
        16-lane packet then holds a square of neighbouring rays, whose camera, mirror and
        shadow rays (toward one light) stay close together through Embree's packet
        traversal, not a strip of one row (kernels: lattice −7 %, dna −5 %, balls −3 %).
        Samples keep their jitter streams (``primary_rays``). Made once per mask."""
        hit = getattr(self, "_order_cache", None)
        if hit is not None and hit[0] is mask and hit[1] == (W, H):
            return hit[2]
        k = dr.arange(mi.UInt32, W * H)
        if mask is None:
            out = tiled_pixels(W, H, k)
        else:
            m = self._mask_array(mask)
            out = tiled_pixels(W, H, dr.compress(dr.gather(mi.Bool, m, tiled_pixels(W, H, k))))
        dr.eval(out)
        self._order_cache = (mask, (W, H), out)
        return out

    # ------------------------------------------------------------ the render
    def render(self, scene, seed, spp, sample_offset, mask):
        """Sum of the samples' colours per pixel (not yet divided), as a flat Float (H·W·3)."""
        cam = self.cam
        W, H = cam.width, cam.height
        self.coverage = dr.zeros(mi.Float, W * H)
        self.kernel_s = 0.0                     # time spent waiting for the levels' kernels
        if mask is None:
            image = dr.zeros(mi.Float, W * H * 3)
        else:
            # pixels that no geometry's footprint touches are background (compile.coverage)
            tot = self.backdrop.fill(spp)
            # per channel in the kernel: the pixel's mask entry and its channel from the index
            # (3·W·H host-made bools and channel numbers were ~18 MB a render at 1024²)
            k = dr.arange(mi.UInt32, W * H * 3)
            px = k // 3
            chan = k - px * 3
            skip = NOT(dr.gather(mi.Bool, self._mask_array(mask), px))
            image = dr.select(skip, dr.select(chan == 0, tot.x, dr.select(chan == 1, tot.y, tot.z)), 0.0)
            # evaluated now: the first scatter into a lazy image would evaluate it then, and
            # with it every pending side effect — the coverage count, i.e. the whole closest-hit
            # search, which the level's kernel would then run a second time (dna: 170 → 125 ms)
            dr.eval(image)
            self.last_traced = int(np.count_nonzero(mask))
            if self.last_traced == 0:
                self.last_levels = 0
                return image
        spec, opac = self.texture_columns()
        self.branches = self.branches_used(spec, opac)
        self.add_mode = self.add_mode_for(spp)
        self.core_gate.now = self.core_gate.usable(opac, self.lights)
        if self.grid is not None:
            # every sphere opaque now (the API may change that): shadow rays only ask whether
            # some sphere has a root before the light, without reading textures
            self.grid["opaque"] = bool(np.all(opac[self.grid["textures"]] >= OPAQUE))
        out = ImageAdds(image, self.coverage, self.add_mode)
        pixels = self.trace_order(W, H, mask)
        self.last_levels = 0
        for part in self.batches(pixels, spp):
            self.last_levels = max(self.last_levels, self.trace(scene, out, part, spp, seed, sample_offset))
        return out.image

    def batches(self, pixels, spp):
        """The pixels to trace in batches of whole pixels (every sample and every child of a
        pixel in one batch), each traced to the end of its tree before the next starts.
        Deep trees multiply the rays: one wavefront for Sage's cotangent spheres (800×600,
        5 spp, RAYDEPTH 12) grew to 9·10⁶ rays a level and 3.7 GB; batches of
        ``BATCH_LANES`` camera rays keep every level's arrays small and their memory reused.
        A pixel's adds come in the order they come in one wavefront (level by level, its
        lanes in the same relative order); only where several lanes of one 8-wide packet add
        to one pixel, which Dr.Jit sums first, may a batch group them differently after the
        first level (last bits of the float image, as racing threads do already). Renders
        of up to ``BATCH_LANES`` camera rays are one batch. Not batched: renders with
        ambient occlusion, whose random streams are numbered by a ray's lane in its whole
        level."""
        n = dr.width(pixels)
        per = max(16, BATCH_LANES // max(spp, 1) // 16 * 16)   # whole 4×4 tiles
        if n * spp <= BATCH_LANES or self.lights.ao is not None:
            yield pixels
            return
        for a in range(0, n, per):
            part = dr.gather(mi.UInt32, pixels, dr.arange(mi.UInt32, a, min(a + per, n)))
            dr.eval(part)
            yield part

    def trace(self, scene, out, pixels, spp, seed, sample_offset):
        """Trace the camera rays of ``pixels`` and every level of their trees into ``out``;
        returns the number of levels."""
        pix, o, d, o64, d64 = primary_rays(self.cam, spp, seed, sample_offset, double=True, pixels=pixels)
        n = dr.width(d)
        state = (dr.full(mi.Float, 1.0, n), o, d, dr.full(mi.Int32, self.raydepth, n),
                 dr.full(mi.Int32, self.trans_budget, n), dr.zeros(mi.Float, n),
                 dr.full(mi.UInt32, NO_SPHERE, n), dr.zeros(mi.Bool, n), o64, d64, pix)
        primary = True
        levels = 0
        seed_key = int(seed) * 7919 + int(sample_offset)
        while state is not None:
            fields = self.level(scene, state, mi.Bool(primary), out, levels, seed_key)
            state = None if fields is None else self.children(out, fields)
            primary = False
            levels += 1
            dr.eval(out.image, out.coverage)
            if state is not None:
                dr.eval(stored(state))
        return levels

    def children(self, out, fields):
        """The next wavefront from a level's (mask, state) pairs, or None."""
        # only the branches some texture can take (no mirror branch without a reflective
        # texture, no straight-through one without a transparent texture or a volume); the
        # float32 origin and direction are not stored but rounded again from the double ones
        # where the next level reads them, and the weight is one number, not a grey colour:
        # a level's kernel wrote 54 words a lane, an opaque scene's now 19 (less memory to
        # fault in and to move)
        fields = [mf for mf, need in zip(fields, self.branches) if need]
        # one kernel for the whole level: evaluating the masks alone would make every
        # later gather re-run the intersection and shading from scratch
        tk = time.perf_counter()
        dr.eval(out.image, [m for m, _ in fields], [stored(f) for _, f in fields])
        dr.sync_thread()
        self.kernel_s += time.perf_counter() - tk
        kids = []
        for m, f in fields:
            idx = dr.compress(m)
            if dr.width(idx) == 0:
                continue
            kids.append(tuple(None if x is None else take(x, idx) for x in stored(f)))
        if not kids:
            return None
        if len(kids) == 1:
            return restored(kids[0])
        return restored(tuple(None if a is None else concat(a, b) for a, b in zip(*kids)))
