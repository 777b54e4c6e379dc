"""The texture-function base class and the small Dr.Jit helpers every TEXFUNC shares."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

# Tachyon's angle constants, as measured against tachyon-nox (tests/test_texfuncs.py):
# * 2π is slightly *above* 2·acos(−1): on the qy = 0, qx < 0 ray TEXFUNC 6 renders the
#   even colour, i.e. acos(−1)/TWO_PI·18 < 9.  6.28318530718 reproduces that and is
#   indistinguishable from 2π everywhere else.
# * The spherical map (TEXFUNC 8) divides its polar angle by 3.1415926, not π: with
#   SCALEy = 10^6 the render matches this constant and is far off with π.
TWO_PI = 6.28318530718
SPHERE_PI = 3.1415926


def f64(v):
    """A mi.Float-like value as the matching double-precision Dr.Jit type."""
    if not dr.is_jit_v(mi.Float):
        return float(v)
    return dr.float64_array_t(mi.Float)(v)


def c_mod(t, n):
    """C's ``%`` for integer-valued floating ``t`` (the sign follows ``t``).

    Done in floating point so that huge coordinates never overflow an int cast.
    """
    return t - n * dr.trunc(t / n)


def wrap(u):
    """spec §8: u minus its integer part (truncated toward zero), plus 1 if negative."""
    u = u - dr.trunc(u)
    return dr.select(u < 0, u + 1.0, u)


def odd_even_colour(odd):
    """The two fixed colours of the checkers (TEXFUNC 1 and 6)."""
    return mi.Color3f(dr.select(odd, 1.0, 0.0), 0.2, dr.select(odd, 0.0, 1.0))


class TexFunc:
    """Base: one texture's colour function.  Subclasses set the class attributes and
    implement :meth:`eval`."""

    texfunc = 0
    is_constant = False
    uses_opticdist = False

    def __init__(self, texture, image=None):
        self.center = tuple(float(c) for c in texture.center)
        self.rotate = tuple(float(c) for c in texture.rotate)
        self.scale = tuple(float(c) for c in texture.scale)

    def local(self, p):
        """q = P − CENTER as three Float64 arrays."""
        return (f64(p.x) - self.center[0], f64(p.y) - self.center[1], f64(p.z) - self.center[2])

    def eval(self, p, opticdist, color, active=True):  # pragma: no cover - interface
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(texfunc={self.texfunc})"


class Constant(TexFunc):
    """TEXFUNC 0 (and any unlisted number): C = COLOR."""

    is_constant = True

    def eval(self, p, opticdist, color, active=True):
        return mi.Color3f(color)
