"""Tachyon's primary rays (spec §5), generated directly in Dr.Jit.

Mitsuba's sensors cannot express Tachyon's camera exactly (its half-pixel offset,
non-square pixels, off-centre frusta, the latitude/longitude "fisheye", the square
lens), so the integrator asks this module for rays instead of sampling a sensor.
All vectors are in the compiler's local frame (camera centre at the origin).
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np


@dataclass
class CameraFrame:
    """Host-side camera set-up, exactly as Tachyon computes it (float64)."""
    projection: str
    view: np.ndarray
    right: np.ndarray
    up: np.ndarray
    left: float
    rightb: float
    bottom: float
    top: float
    px: float
    py: float
    aperture: float
    width: int
    height: int

    @property
    def dx(self):
        return (self.rightb - self.left) / self.width

    @property
    def dy(self):
        return (self.top - self.bottom) / self.height


def _normalize(v):
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def camera_frame(camera, width: int, height: int) -> CameraFrame:
    """The frame of spec §5: right = up × view (Tachyon is left-handed), window from
    zoom/aspect or FRUSTUM. A degenerate UPDIR is replaced by a perpendicular one."""
    view = _normalize(camera.viewdir)
    updir = np.asarray(camera.updir, np.float64)
    right = np.cross(updir, view)
    if np.linalg.norm(right) < 1e-12 * max(np.linalg.norm(updir), 1e-300):
        # UPDIR parallel to VIEWDIR: any perpendicular up keeps the image defined
        alt = np.array([0.0, 1.0, 0.0]) if abs(view[1]) < 0.9 else np.array([0.0, 0.0, 1.0])
        right = np.cross(alt, view)
    right = _normalize(right)
    up = _normalize(np.cross(view, right))
    px = (width / height) / camera.aspect / camera.zoom
    py = 1.0 / camera.zoom
    if camera.frustum is not None:
        l, r, b, t = camera.frustum
    else:
        l, r, b, t = -px / 2, px / 2, -py / 2, py / 2
    return CameraFrame(camera.projection, view, right, up, l, r, b, t, px, py,
                       camera.aperture, width, height)


def _unit64(v):
    """v / |v| with a correctly rounded square root and division, as Tachyon's C code
    normalises (Dr.Jit's normalize multiplies by an approximate rsqrt, one ulp off: enough
    to move a hit off an exact tie of the BOX normal rule, spec §7.2)."""
    return v / dr.sqrt(dr.squared_norm(v))


def tiled_pixels(W: int, H: int, k):
    """The row-major index of the k-th pixel (Dr.Jit UInt32) in tile order: 4×4 tiles row by
    row over the largest part of the image that they fill, then the rest (a right-hand
    strip narrower than 4, then the bottom rows narrower than 4) row by row. A 16-lane
    packet of the LLVM backend then holds a square of neighbouring rays."""
    Wm, Hm = W // 4 * 4, H // 4 * 4
    nt = Wm * Hm
    t, w = k // 16, k % 16
    tw = max(Wm // 4, 1)
    in_tiles = (t // tw * 4 + w // 4) * W + (t % tw) * 4 + w % 4
    rest = dr.select(k >= nt, k - nt, 0)
    sw = max(W - Wm, 1)
    n_strip = Hm * (W - Wm)
    strip = (rest // sw) * W + Wm + rest % sw
    b = dr.select(rest >= n_strip, rest - n_strip, 0)
    bottom = (Hm + b // W) * W + b % W
    return dr.select(k < nt, in_tiles, dr.select(rest < n_strip, strip, bottom))


def primary_rays(cam: CameraFrame, spp: int, seed: int, sample_offset: int = 0, double: bool = False,
                 pixels=None):
    """Rays for every pixel and sample, pixel-major. Returns (pixel index, o, d), and with
    ``double=True`` also the Float64 origin and direction they were rounded from.

    Sample 0 of each pixel (when ``sample_offset`` is 0) sits on Tachyon's integer lattice
    point; the others are jittered uniformly in [-½, ½)² (spec §6.10). The rays are built in
    double, as Tachyon does: a float32 direction is off by ~1e-7 rad, which on a sky sphere of
    radius 2·10⁶ moves a texture lookup by a tenth of a world unit.

    ``pixels`` (row-major pixel indices, numpy or ``mi.UInt32``, in any order): rays for these
    pixels only, in that order; each sample keeps the jitter stream it has in the full image.
    """
    W, H = cam.width, cam.height
    n = W * H * spp
    if not dr.is_jit_v(mi.Float):
        return _scalar_rays(cam, spp, seed, sample_offset, double)
    if pixels is None:
        idx = dr.arange(mi.UInt32, n)
        pix = idx // spp
    else:
        if not isinstance(pixels, mi.UInt32):
            pixels = mi.UInt32(np.asarray(pixels, np.uint32))
        k = dr.arange(mi.UInt32, dr.width(pixels) * spp)
        pix = pixels if spp == 1 else dr.gather(mi.UInt32, pixels, k // spp)
        idx = pix * spp + (k - (k // spp) * spp)      # the sample's index in the full image
        n = dr.width(pixels) * spp
    s = idx - pix * spp + sample_offset
    col = pix % W
    row = pix // W
    F64 = mi.Float64
    x = F64(col + 1)
    y = F64(H - row)                      # Tachyon's y counts from the bottom
    # one PCG32 stream per ray; the seed and the pass (sample_offset) pick the state
    # opaque: a new seed or pass must not bake a new literal into (and recompile) the kernel
    state = dr.opaque(mi.UInt64, (0x853C49E6748FEA9B + 7919 * seed + 104729 * sample_offset) % 2 ** 64)
    if pixels is None:
        rng = mi.PCG32(size=n, initstate=state, initseq=mi.UInt64(idx))
    else:
        # the sized constructor adds the lane number to both arguments: lane k of a masked
        # set must get the stream of sample idx in the full image (state + idx, 2·idx)
        lane, g = mi.UInt64(dr.arange(mi.UInt32, n)), mi.UInt64(idx)
        rng = mi.PCG32(size=n, initstate=state + g - lane, initseq=g + g - lane)
    jitter = s > 0
    jx = dr.select(jitter, F64(rng.next_float32()) - 0.5, 0.0)
    jy = dr.select(jitter, F64(rng.next_float32()) - 0.5, 0.0)
    # the camera enters the kernel as opaque values, so that frames of a camera path or a
    # VMD movie reuse one compiled kernel
    f = lambda v: dr.opaque(F64, float(v))
    lens = None
    if cam.projection == "perspective_dof" and cam.aperture > 0:
        lens = (dr.select(jitter, F64(rng.next_float32()) - 0.5, 0.0),
                dr.select(jitter, F64(rng.next_float32()) - 0.5, 0.0))
    o, d = _ray(cam, x, y, jx, jy, lens, f, dr.zeros(mi.Point3d, n))
    o32, d32 = mi.Point3f(o), mi.Vector3f(d)
    if double:
        return pix, o32, d32, o, d
    return pix, o32, d32


def _scalar_rays(cam, spp, seed, sample_offset, double):
    from .backend import lane_pcg
    """The rays of :func:`primary_rays` one at a time (scalar variants), in the same order
    and with the same jitter streams (stream i of the seed's PCG32 state)."""
    W, H = cam.width, cam.height
    state = (0x853C49E6748FEA9B + 7919 * seed + 104729 * sample_offset) % 2 ** 64
    for i in range(W * H * spp):
        pix = i // spp
        s = i - pix * spp + sample_offset
        col, row = pix % W, pix // W
        jitter = s > 0
        rng = lane_pcg(state, 0, i)
        jx = rng.next_float32() - 0.5 if jitter else 0.0
        jy = rng.next_float32() - 0.5 if jitter else 0.0
        lens = None
        if cam.projection == "perspective_dof" and cam.aperture > 0:
            lens = ((rng.next_float32() - 0.5 if jitter else 0.0),
                    (rng.next_float32() - 0.5 if jitter else 0.0))
        o, d = _ray(cam, float(col + 1), float(H - row), jx, jy, lens, float, mi.Point3d(0.0))
        if double:
            yield pix, mi.Point3f(o), mi.Vector3f(d), o, d
        else:
            yield pix, mi.Point3f(o), mi.Vector3f(d)


def _ray(cam, x, y, jx, jy, lens, f, zero):
    """Origin and direction in double of the ray through lattice point (x, y) (Tachyon's
    1-based, bottom-up pixel coordinates) with jitter (jx, jy) and lens sample ``lens``
    (spec §5); ``f`` makes a camera constant (opaque under JIT)."""
    v3 = lambda a: mi.Vector3d(f(a[0]), f(a[1]), f(a[2]))
    sx = f(cam.left) + (x + jx) * f(cam.dx)
    sy = f(cam.bottom) + (y + jy) * f(cam.dy)
    V, R, U = v3(cam.view), v3(cam.right), v3(cam.up)
    proj = cam.projection
    if proj == "orthographic":
        o = mi.Point3d(R * sx + U * sy)
        d = mi.Vector3d(zero) + V
    elif proj == "fisheye":
        # latitude/longitude: θ horizontal, φ vertical, in radians (spec §5)
        ct, st = dr.cos(sx), dr.sin(sx)
        cp, sp = dr.cos(sy), dr.sin(sy)
        d = _unit64(cp * (ct * V + st * R) + sp * U)
        o = zero
    elif lens is not None:
        # focal plane at distance 1 (FOCALLENGTH is ignored, spec §3.2); rectangular lens
        lx, ly = lens
        o = mi.Point3d(R * (lx * f(cam.aperture * cam.px)) + U * (ly * f(cam.aperture * cam.py)))
        target = V + R * sx + U * sy
        d = _unit64(target - o)
    else:
        d = _unit64(V + R * sx + U * sy)
        o = zero
    return o, d


VARIANT = mi.variant()
