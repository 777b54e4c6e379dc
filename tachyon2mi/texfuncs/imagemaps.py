"""The image-mapped texture functions, TEXFUNC 7–10 (spec §8).

Each computes (u, v) from q = P − CENTER, applies SCALE and ROTATE (an offset, never a
rotation) with :func:`wrap`, and looks the image up with Tachyon's MIP rule.  COLOR is
ignored.  The MIP parameter m uses ``opticdist``, the ray's accumulated path length.

``image`` is the uint8 (rows, cols, 3) data with row 0 at v = 0 (the loader's job,
spec §8 "Image orientation"); an IMAGEDEF (z, y, x, 3) given to 7–9 uses its first
slice.  ``None`` gives Tachyon's 4×4 white stand-in.
"""
from __future__ import annotations

import drjit as dr
import numpy as np

from .base import TexFunc, TWO_PI, SPHERE_PI, f64, wrap
from .mipmap import MipMap, Volume, STANDIN_IMAGE
from .procedural import cyl_angle

# Tachyon's EPSILON (spec §12): keeps the 7/8 MIP denominator 8|q| + ε non-zero at CENTER.
MIP_EPSILON = 1e-9


def _as_2d(image):
    if image is None:
        return STANDIN_IMAGE
    image = np.asarray(image)
    image = image[0] if image.ndim == 4 else image
    if image.ndim != 3 or image.shape[2] != 3 or min(image.shape[:2]) < 1:
        raise ValueError(f"texture image must be (rows, cols, 3) uint8, got shape {image.shape}")
    return image


def _mip_matters(image, levels: int) -> bool:
    """Whether the MIP parameter can change a lookup: with ≤ 2 levels the coarsest
    level is always used (spec §8), and a uniform image has equal levels."""
    return levels > 2 and not (image == image[:1, :1]).all()


def _dominant(a: float, b: float) -> float:
    """S of spec §8: a if |a| > |b| else b."""
    return a if abs(a) > abs(b) else b


class _Image2D(TexFunc):
    """Shared part of 7/8/9: uv → wrap with SCALE/ROTATE → MIP lookup.

    ``uses_opticdist`` is False only where the MIP level cannot matter (≤ 2 levels or a
    uniform image, e.g. the white stand-in)."""

    def __init__(self, texture, image=None):
        super().__init__(texture, image)
        image = _as_2d(image)
        self.mip = MipMap(image)
        self.uses_opticdist = _mip_matters(image, self.mip.levels)
        self.mip_scale = abs(_dominant(self.scale[0], self.scale[1]))

    def uv(self, q):  # pragma: no cover - interface
        raise NotImplementedError

    def mip_param(self, q, opticdist):
        """m before clamping; 7 and 8 divide by 8|q| + ε (spec §8)."""
        qx, qy, qz = q
        return 0.05 * f64(opticdist) * self.mip_scale / (8.0 * dr.sqrt(qx * qx + qy * qy + qz * qz) + MIP_EPSILON)

    def eval(self, p, opticdist, color, active=True):
        q = self.local(p)
        u, v = self.uv(q)
        u = wrap(u * self.scale[0] + self.rotate[0])
        v = wrap(v * self.scale[1] + self.rotate[1])
        return self.mip.lookup(u, v, self.mip_param(q, opticdist), active)


class CylImage(_Image2D):
    """TEXFUNC 7: cylinder around world **Y**: u = cyl_angle(qx, qz), v = qy."""

    texfunc = 7

    def uv(self, q):
        qx, qy, qz = q
        return cyl_angle(qx, qz), qy


class SphereImage(_Image2D):
    """TEXFUNC 8: v = acos(−qy/|q|)/π (π as SPHERE_PI), u = acos((qx/|q|)/sin(πv))/2π for qz > 0, else 1 − that.
    An acos argument pushed past ±1 by rounding gives NaN and so black."""

    texfunc = 8

    def uv(self, q):
        qx, qy, qz = q
        r = dr.sqrt(qx * qx + qy * qy + qz * qz)
        phi = dr.acos(-qy / r)
        t = dr.acos((qx / r) / dr.sin(phi)) / TWO_PI
        return dr.select(qz > 0.0, t, 1.0 - t), phi / SPHERE_PI


class PlaneImage(_Image2D):
    """TEXFUNC 9: u = UAXIS·q, v = VAXIS·q (axes not normalised); m = 0.05·opticdist·|S|."""

    texfunc = 9

    def __init__(self, texture, image=None):
        super().__init__(texture, image)
        self.uaxis = tuple(float(c) for c in texture.uaxis)
        self.vaxis = tuple(float(c) for c in texture.vaxis)

    def uv(self, q):
        dot = lambda a: a[0] * q[0] + a[1] * q[1] + a[2] * q[2]
        return dot(self.uaxis), dot(self.vaxis)

    def mip_param(self, q, opticdist):
        return 0.05 * f64(opticdist) * self.mip_scale


class VolumeImage(TexFunc):
    """TEXFUNC 10: u, v, w from UAXIS/VAXIS/WAXIS with SCALE and ROTATE x/y/z, each wrapped.

    zres > 1: trilinear lookup, no MIP.  zres = 1: the 2-D MIP lookup of TEXFUNC 9 with
    m = 0.05·opticdist·|S|, S the largest |SCALE| component.
    """

    texfunc = 10

    def __init__(self, texture, image=None):
        super().__init__(texture, image)
        data = STANDIN_IMAGE[None] if image is None else np.asarray(image)
        if data.ndim == 3:
            data = data[None]
        self.axes = tuple(tuple(float(c) for c in a) for a in (texture.uaxis, texture.vaxis, texture.waxis))
        self.mip_scale = max(abs(s) for s in self.scale)
        if data.shape[0] > 1:
            self.volume, self.mip = Volume(data), None
        else:
            # zres = 1 adds nothing to the level count (bit length 1)
            self.volume, self.mip = None, MipMap(data[0])
        self.uses_opticdist = self.mip is not None and _mip_matters(data[0], self.mip.levels)

    def eval(self, p, opticdist, color, active=True):
        q = self.local(p)
        uvw = [wrap((a[0] * q[0] + a[1] * q[1] + a[2] * q[2]) * s + r)
               for a, s, r in zip(self.axes, self.scale, self.rotate)]
        if self.volume is not None:
            return self.volume.lookup(*uvw, active)
        m = 0.05 * f64(opticdist) * self.mip_scale
        return self.mip.lookup(uvw[0], uvw[1], m, active)
