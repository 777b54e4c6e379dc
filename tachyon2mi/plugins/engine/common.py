"""What every room of the ``tachyon`` engine shares: the self-id encoding, the spawn
epsilon, the specs the compiler hands over, and the exact root solvers.

Owns: constants that encode "which surface does this ray leave" (``NO_SPHERE``,
``ANALYTIC_SELF``, ``FLAT_SELF``), the search limits, the relative spawn epsilon
(:func:`eps`), the small Dr.Jit helpers (:func:`segment`, :func:`take`, :func:`concat`,
:func:`v3`) and the closed-form line/sphere, line/tube and slab roots.
May not touch: tables, scene state or any per-render flag — everything here is a pure
function of its arguments, usable in float32 and float64 and under the scalar variant.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import drjit as dr
import mitsuba as mi
import numpy as np

from ..backend import NOT, div, gather

FHUGE = 1e18                   # Tachyon's "infinite" distance for missed rays (fog)
PI_TACHYON = 3.1415926         # the constant Tachyon's spotlights convert degrees with (spec §6.2)
NO_SPHERE = 0xFFFFFFFF         # "this ray does not start on a sphere"
ANALYTIC_SELF = 0x40000000     # self ids of planes / infinite cylinders carry this bit
FLAT_SELF = 0xC0000000         # self ids of mesh triangles (global primitive id | this)
MAX_SKIPS = 64                 # rejected hits (clip planes, ring holes) a ray may pass
# relative epsilon for spawning rays: float32 needs far more than Tachyon's 1e-9
EPS_SCALE = 2.0 ** -19


@dataclass
class LightSpec:
    kind: str                  # point | directional
    position: np.ndarray       # local frame (point) or unit travel direction (directional)
    color: np.ndarray
    atten: Optional[tuple]
    spot_dir: Optional[np.ndarray]
    spot_start: float          # radians
    spot_end: float


@dataclass
class PlaneSpec:
    normal: np.ndarray         # unit
    dist: float                # n·x = dist in the local frame
    tex: int
    clip: int


@dataclass
class InfCylSpec:
    center: np.ndarray
    axis: np.ndarray           # unit
    radius: float
    tex: int
    clip: int


def eps(p):
    """The spawn offset at p: relative to its largest coordinate (float32 needs it)."""
    return (1.0 + dr.max(dr.abs(p))) * EPS_SCALE


def segment(o, d, maxt):
    """The ray o + t·d, 0 < t < maxt. (``mi.Ray3f(o, d, x)`` would set the ray's *time* to x
    and leave maxt infinite: its three-argument overload is (o, d, time).)"""
    return mi.Ray3f(mi.Ray3f(o, d), maxt)


def take(x, idx):
    """x[idx] for flat and 3-vector Dr.Jit arrays (gather needs flat sources)."""
    if dr.depth_v(x) > 1:
        return type(x)(*[gather(type(x[k]), x[k], idx) for k in range(len(x))])
    return gather(type(x), x, idx)


def concat(a, b):
    if dr.depth_v(a) > 1:
        return type(a)(*[dr.concat([a[k], b[k]]) for k in range(len(a))])
    return dr.concat([a, b])


def v3(a):
    return mi.Vector3f(*[float(x) for x in a])


def opaque_float(x):
    """A value that changes between frames enters the kernels as an opaque variable, not
    as a literal, so that a new value does not recompile anything."""
    return dr.opaque(mi.Float, float(x))


def opaque3(T, a):
    return T(opaque_float(a[0]), opaque_float(a[1]), opaque_float(a[2]))


def sphere_cr(tables, k, active):
    """Sphere k's centre (Point3f) and radius from the packed ``sphere_cr`` column (x y z r
    per sphere): one aligned 16-byte read per lane, which Dr.Jit emits as a packet load
    and transpose instead of four gathers."""
    v = gather(mi.Vector4f, tables["sphere_cr"], k, active)
    return mi.Point3f(v.x, v.y, v.z), v.w


def sphere_roots(f, d, r):
    """Both distances where the line (centre + f) + t·d, |d| = 1, meets a sphere of radius r,
    and the discriminant (< 0: no hit). The perpendicular offset l is well conditioned where
    b² − c cancels (small spheres seen from far); the second root comes from c/q.
    Works in float32 and float64 alike."""
    b = -dr.dot(f, d)
    l = f + b * d
    disc = r * r - dr.squared_norm(l)
    q = b + dr.copysign(dr.sqrt(dr.maximum(disc, 0.0)), b)
    return div(dr.squared_norm(f) - r * r, q), q, disc


def tube_roots(oc, d, a, r):
    """Distances where the line oc + t·d meets the infinite tube of radius r around the unit
    axis a through the origin: (t0, t1, hit). Solved from the closest approach to the axis,
    not from the raw discriminant, which cancels catastrophically in float32 far away."""
    dp = d - dr.dot(d, a) * a
    op = oc - dr.dot(oc, a) * a
    A = dr.squared_norm(dp)
    tc = div(-dr.dot(op, dp), A)
    l = op + tc * dp
    disc = r * r - dr.squared_norm(l)
    half = dr.sqrt(div(dr.maximum(disc, 0.0), A))
    return tc - half, tc + half, (disc >= 0) & (A > 0)


def slab_roots(o, d, lo, hi):
    """Tachyon's BOX slab test (spec §7.2): (t_near, t_far, hit) of the line o + t·d against
    the box [lo, hi]. A direction component that is exactly 0 keeps the line inside that
    slab if lo ≤ o ≤ hi (so a ray running exactly along a face or an edge hits, as in
    Tachyon), and makes it miss otherwise. Works in float32 and float64 alike."""
    t_near, t_far, ok = None, None, None
    for a in range(3):
        da, oa = d[a], o[a]
        zero = da == 0
        den = dr.select(zero, 1.0, da)
        t1, t2 = (lo[a] - oa) / den, (hi[a] - oa) / den
        tn = dr.select(zero, -dr.inf, dr.minimum(t1, t2))
        tf = dr.select(zero, dr.inf, dr.maximum(t1, t2))
        inside = NOT(zero) | ((oa >= lo[a]) & (oa <= hi[a]))
        t_near = tn if t_near is None else dr.maximum(t_near, tn)
        t_far = tf if t_far is None else dr.minimum(t_far, tf)
        ok = inside if ok is None else ok & inside
    # a line through an edge has t_near = t_far up to rounding, which decides between hit
    # and miss by the last bit; Tachyon hits these: count a tie within 1e-12 as a hit
    return t_near, t_far, ok & (t_near <= t_far + 1e-12 * dr.abs(t_far))
