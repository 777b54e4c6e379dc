"""Tachyon's MIP pyramid and its image lookups (spec §8 "Image lookup").

Construction (numpy, once per image, by :func:`tachyon2mi.images.mipmap_levels`) and
lookup (Dr.Jit gathers on one flat
Float32 array holding every level, plus three small per-level tables so the level
can differ per lane).

Edge rule.  The bilinear lookup reads texel (ix, iy) and its +1 neighbours with
weights px = x − ix and py = y − iy.  At u = 1 (x = xres − 1 exactly) Tachyon reads
one texel past the row (or past the image for v = 1), but with weight exactly 0,
so the value is that of the last texel.  We clamp the +1 neighbour to the last
texel, which gives the same numbers without reading outside the image; a 1-texel
wide level uses its one texel on both sides, as Tachyon does.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..plugins.backend import gather
from ..images import mipmap_levels, stand_in


def _upload(T, values):
    """A host array as an evaluated (opaque) Dr.Jit array: created once, never traced."""
    if not dr.is_jit_v(T):                  # scalar variants gather from numpy
        return np.asarray(values)
    arr = T(values)
    dr.make_opaque(arr)
    return arr


# The pyramid itself is built by ``images.mipmap_levels`` (one implementation of spec §8's
# halving rule for the whole package); the stand-in for unreadable images comes from there too.
STANDIN_IMAGE = stand_in()
STANDIN_IMAGE.setflags(write=False)


class MipMap:
    """A 2-D pyramid uploaded once, looked up per lane with Tachyon's MIPMap rule."""

    def __init__(self, image: np.ndarray):
        pyramid = mipmap_levels(np.asarray(image, dtype=np.uint8))
        self.levels = len(pyramid)
        offsets, xs, ys, flat = [], [], [], []
        pos = 0
        for lvl in pyramid:
            offsets.append(pos)
            ys.append(lvl.shape[0])
            xs.append(lvl.shape[1])
            flat.append(lvl.reshape(-1))
            pos += lvl.size
        self.shapes = [(y, x) for y, x in zip(ys, xs)]
        self.data = _upload(mi.Float, np.concatenate(flat).astype(np.float32))   # integers 0…255
        self.offset = _upload(mi.UInt32, np.array(offsets, dtype=np.uint32))
        self.xres = _upload(mi.UInt32, np.array(xs, dtype=np.uint32))
        self.yres = _upload(mi.UInt32, np.array(ys, dtype=np.uint32))

    def bilinear(self, level, u, v, active):
        """Level ``level`` (mi.UInt32 per lane) at (u, v) ∈ [0,1]² (Float64): texel
        centres on the integer lattice, x = (xres−1)·u, y = (yres−1)·v, result / 255."""
        F64 = type(u)
        off = gather(mi.UInt32, self.offset, level, active)
        xr = gather(mi.UInt32, self.xres, level, active)
        yr = gather(mi.UInt32, self.yres, level, active)
        x = F64(xr - 1) * u
        y = F64(yr - 1) * v
        tx, ty = dr.trunc(x), dr.trunc(y)
        px, py = x - tx, y - ty
        ix, iy = mi.UInt32(tx), mi.UInt32(ty)
        ix1 = dr.minimum(ix + 1, xr - 1)          # edge rule (module docstring)
        iy1 = dr.minimum(iy + 1, yr - 1)

        def texel(cx, cy):
            base = off + (cy * xr + cx) * 3        # off counts uint8 values
            return [F64(gather(mi.Float, self.data, base + k, active)) for k in range(3)]

        t00, t10 = texel(ix, iy), texel(ix1, iy)
        t01, t11 = texel(ix, iy1), texel(ix1, iy1)
        out = []
        for k in range(3):
            a = t00[k] + px * (t10[k] - t00[k])
            b = t01[k] + px * (t11[k] - t01[k])
            out.append((a + py * (b - a)) * (1.0 / 255.0))
        return out

    def lookup(self, u, v, m, active):
        """Tachyon's MIPMap: black outside [0,1]² (NaN included); m clamped to [0,1];
        k = m·(levels − 0.9999); ⌊k⌋ < levels − 2 blends levels ⌊k⌋ and ⌊k⌋+1 by frac(k),
        otherwise the coarsest level alone (spec §8)."""
        inside = (u >= 0.0) & (u <= 1.0) & (v >= 0.0) & (v <= 1.0)
        active = active & inside
        k = dr.clip(m, 0.0, 1.0) * (self.levels - 0.9999)
        fl = dr.trunc(k)
        blend = fl < (self.levels - 2)
        first = dr.select(blend, mi.UInt32(fl), self.levels - 1)
        w = dr.select(blend, k - fl, 0.0)
        ca = self.bilinear(first, u, v, active)
        cb = self.bilinear(first + 1, u, v, active & blend)
        rgb = [dr.select(inside, a + w * (b - a), 0.0) for a, b in zip(ca, cb)]
        return mi.Color3f(*(mi.Float(c) for c in rgb))


class Volume:
    """A 3-D image (z, y, x, 3) looked up trilinearly at level 0 (no MIP; spec §8, TEXFUNC 10)."""

    def __init__(self, data: np.ndarray):
        data = np.ascontiguousarray(data, dtype=np.uint8)
        self.zres, self.yres, self.xres = data.shape[:3]
        self.data = _upload(mi.Float, data.reshape(-1).astype(np.float32))

    def lookup(self, u, v, w, active):
        inside = (u >= 0.0) & (u <= 1.0) & (v >= 0.0) & (v <= 1.0) & (w >= 0.0) & (w <= 1.0)
        active = active & inside
        F64 = type(u)
        coords = [(self.xres - 1) * u, (self.yres - 1) * v, (self.zres - 1) * w]
        res = (self.xres, self.yres, self.zres)
        lo, hi, frac = [], [], []
        for c, r in zip(coords, res):
            t = dr.trunc(c)
            i = mi.UInt32(t)
            lo.append(i)
            hi.append(dr.minimum(i + 1, r - 1))     # edge rule as in MipMap
            frac.append(c - t)

        def texel(ix, iy, iz):
            base = ((iz * self.yres + iy) * self.xres + ix) * 3
            return [F64(gather(mi.Float, self.data, base + k, active)) for k in range(3)]

        out = []
        corners = {}
        for dz in (0, 1):
            for dy in (0, 1):
                for dx in (0, 1):
                    corners[dx, dy, dz] = texel((lo, hi)[dx][0], (lo, hi)[dy][1], (lo, hi)[dz][2])
        fx, fy, fz = frac
        for k in range(3):
            def lx(dy, dz):
                a, b = corners[0, dy, dz][k], corners[1, dy, dz][k]
                return a + fx * (b - a)
            y0 = lx(0, 0) + fy * (lx(1, 0) - lx(0, 0))
            y1 = lx(0, 1) + fy * (lx(1, 1) - lx(0, 1))
            out.append(dr.select(inside, (y0 + fz * (y1 - y0)) * (1.0 / 255.0), 0.0))
        return mi.Color3f(*(mi.Float(c) for c in out))
