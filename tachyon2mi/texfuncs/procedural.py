"""The procedural texture functions, TEXFUNC 1–6 (spec §8).

All arithmetic is Float64; integer steps of Tachyon (``(int)`` casts, ``%``) become
``dr.trunc`` and :func:`c_mod`, keeping the sign rules of C.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

from .. import noise
from ..plugins.backend import float_bits
from .base import TexFunc, TWO_PI, c_mod, f64, odd_even_colour


class Checker3D(TexFunc):
    """TEXFUNC 1: 1/3-unit 3-D checker, mirror-symmetric about CENTER.

    bit_k = ⌊3|q_k| + ½⌋ mod 2; odd sum → (1, 0.2, 0), even → (0, 0.2, 1).
    ROTATE, SCALE and COLOR are ignored.
    """

    texfunc = 1

    def eval(self, p, opticdist, color, active=True):
        bits = [c_mod(dr.trunc(3.0 * dr.abs(q) + 0.5), 2.0) for q in self.local(p)]
        return odd_even_colour(c_mod(bits[0] + bits[1] + bits[2], 2.0) == 1.0)


class Grit(TexFunc):
    """TEXFUNC 2: C = COLOR·(0.8 + 0.2·u), u uniform on {0, 1/4096, …, 4095/4096}.

    Tachyon draws libc ``rand() % 4096`` at every evaluation, so its grit is not
    reproducible even run to run.  We match the *distribution*: u is the top 12 bits
    of an integer hash of the bit patterns of the (float32) hit point and a per-render
    seed.  The seed is an opaque Dr.Jit variable (a kernel parameter, so changing it
    with :meth:`set_seed` between passes does not recompile).  The hash is the
    "lowbias32" mixer (xor-shift / multiply), applied once per coordinate.
    """

    texfunc = 2

    def __init__(self, texture, image=None):
        super().__init__(texture, image)
        self.set_seed(0)

    def set_seed(self, seed: int) -> None:
        """Select the grit pattern (e.g. per render pass)."""
        self.seed = dr.opaque(mi.UInt32, int(seed) & 0xFFFFFFFF)

    @staticmethod
    def _mix(h):
        h = h ^ (h >> 16)
        # the masks keep Python ints (scalar variants) at 32 bits, as UInt32 wraps
        h = (h * 0x7FEB352D) & 0xFFFFFFFF
        h = h ^ (h >> 15)
        h = (h * 0x846CA68B) & 0xFFFFFFFF
        return h ^ (h >> 16)

    def uniform(self, p):
        """The 12-bit uniform u of :class:`Grit` at point ``p`` (mi.Float)."""
        h = self._mix(self.seed ^ 0x9E3779B9)
        for c in (p.x, p.y, p.z):
            h = self._mix(h ^ float_bits(c))
        return mi.Float(h >> 20) * (1.0 / 4096.0)

    def eval(self, p, opticdist, color, active=True):
        return mi.Color3f(color) * (0.8 + 0.2 * self.uniform(p))


class Marble(TexFunc):
    """TEXFUNC 3: marble from the absolute P (CENTER, ROTATE, SCALE, COLOR ignored).

    s = Px + 0.0006·Noise(P); s ← s·(trunc(s) % 25); i = clamp(0.1·|s − 10 − 20·(0.05·trunc(s))|, 0, 1);
    C = ((1 + sin 6.28i)/2, (1 + sin 16.28i)/2, (1 + cos 30.28i)/2).
    """

    texfunc = 3

    def eval(self, p, opticdist, color, active=True):
        x, y, z = f64(p.x), f64(p.y), f64(p.z)
        s = x + 0.0006 * noise.noise_dr(x, y, z, active)
        s = s * c_mod(dr.trunc(s), 25.0)
        i = dr.clip(0.1 * dr.abs(s - 10.0 - 20.0 * (0.05 * dr.trunc(s))), 0.0, 1.0)
        return mi.Color3f((1.0 + dr.sin(6.28 * i)) * 0.5,
                          (1.0 + dr.sin(16.28 * i)) * 0.5,
                          (1.0 + dr.cos(30.28 * i)) * 0.5)


class Wood(TexFunc):
    """TEXFUNC 4: rings around the Y axis.

    w = q/SCALE; ρ = √(wx² + wz²) + 3·sin(20·atan(wx/wz) + wy/150) (angle π/2 when wz = 0);
    g = trunc(ρ + ½) % 60 (C remainder); C = (0.8, 1, 0.2) if g < 40 else black.
    """

    texfunc = 4

    def eval(self, p, opticdist, color, active=True):
        qx, qy, qz = self.local(p)
        wx, wy, wz = qx / self.scale[0], qy / self.scale[1], qz / self.scale[2]
        angle = dr.select(wz == 0.0, math.pi / 2, dr.atan(wx / wz))
        rho = dr.sqrt(wx * wx + wz * wz) + 3.0 * dr.sin(20.0 * angle + wy / 150.0)
        grain = c_mod(dr.trunc(rho + 0.5), 60.0)
        lit = grain < 40.0
        return mi.Color3f(dr.select(lit, 0.8, 0.0), dr.select(lit, 1.0, 0.0), dr.select(lit, 0.2, 0.0))


class GradientNoise(TexFunc):
    """TEXFUNC 5: C = COLOR·clamp(Noise(q), 0.01, 1).

    Noise is an integer 0…11999, so this is COLOR except 0.01·COLOR where the noise is 0.
    """

    texfunc = 5

    def eval(self, p, opticdist, color, active=True):
        qx, qy, qz = self.local(p)
        f = dr.clip(noise.noise_dr(qx, qy, qz, active), 0.01, 1.0)
        return mi.Color3f(color) * mi.Float(f)


def cyl_angle(a, b):
    """Tachyon's angle coordinate u ∈ [0, 1) of the vector (a, b) (``coordsys.c``):
    acos(a/√(a² + b²))/2π, or 1 minus that when b < 0.  NaN at a = b = 0."""
    t = dr.acos(a / dr.sqrt(a * a + b * b)) / TWO_PI
    return dr.select(b < 0.0, 1.0 - t, t)


class CylChecker(TexFunc):
    """TEXFUNC 6: checker in cylinder coordinates of q around the Z axis.

    u = cyl_angle(qx, qy), v = qz; cell = (trunc(|u|·18) % 2 + trunc(|v|·10) % 2) % 2.
    On the axis u is NaN; C's int cast of NaN gives an even number, so that bit is 0.
    """

    texfunc = 6

    def eval(self, p, opticdist, color, active=True):
        qx, qy, qz = self.local(p)
        u = cyl_angle(qx, qy)
        bu = c_mod(dr.trunc(dr.abs(u) * 18.0), 2.0)
        bu = dr.select(dr.isnan(bu), 0.0, bu)
        bv = c_mod(dr.trunc(dr.abs(qz) * 10.0), 2.0)
        return odd_even_colour(c_mod(bu + bv, 2.0) == 1.0)
