"""SCALARVOL on Dr.Jit/Mitsuba: Tachyon's voxel march (spec §9.2) and the Mitsuba medium.

:class:`VolumeMarch` is what the ``tachyon`` integrator calls. Everything works on
Dr.Jit arrays of any width. It does no ``dr.eval``, so it traces into the integrator's
wavefront kernels:

* :meth:`VolumeMarch.intersect_box` gives the slab interval ``[tn, tf]`` of the box;
* :meth:`VolumeMarch.first_hit` gives the surface hit Tachyon sees (the front face, or
  the back face for a ray that starts inside);
* :meth:`VolumeMarch.march` gives Tachyon's emission-like colour and accumulated opacity
  ``(col, sum)`` over ``[max(tn, 0), tf]``;
* :meth:`VolumeMarch.shade` combines the three for one wavefront;
* :meth:`VolumeMarch.shadow_blocked` is the shadow-ray test. The box blocks all direct
  light when transparent shadows are filtered.

How Tachyon composes a box hit, and so how the integrator uses it: each face hit is a
surface whose local colour is ``col`` (ambient 1, unlit). If ``sum < 1`` it adds
``Transmit(1 − sum)`` from the hit point: a straight child ray with weight ``1 − sum``
and depth − 1, or the *unscaled* background when depth ≤ 1. A primary ray from outside
hits the front face. Its child starts just inside the box, hits the back face and marches
the same segment again. That is Tachyon's double integration: col₁ + (1−s₁)·(col₂ +
(1−s₂)·behind), checked against tachyon-nox. Treating both faces as such surfaces gives
this result without special cases. Fog applies at each face hit with that ray's hit
distance.

Precision: Tachyon marches in double. Here the slab interval, the accumulated ``t`` and
the sample positions are Float64 (rays in Float32 are widened); the opacity sum and the
colour are Float32.

:func:`medium_dict` / :func:`box_shape_dict` build the same grid as a Mitsuba
``heterogeneous`` medium (``gridvolume``, numpy layout (Z, Y, X, 1)) inside a ``cube``
with a ``null`` BSDF. ``mi.traverse`` and ``volpath`` can then see it. The grid is
placed so that Mitsuba's ``nearest`` lookup picks the same voxel as Tachyon's
``trunc((X − 1.5)·p + 0.5)``.
"""
from __future__ import annotations

from typing import Optional

import drjit as dr
import mitsuba as mi
import numpy as np

from ..volumes import VolumeData
from .backend import NOT, column, gather

EPSILON_HIT = 1e-9          # Tachyon's hit epsilon (spec §6): hits need t > EPSILON


def _f64():
    """The Float64 / Array3f64 types of the active variant's backend."""
    if not dr.is_jit_v(mi.Float):
        return mi.Float64, mi.Vector3d
    if dr.backend_v(mi.Float) == dr.JitBackend.CUDA:
        import drjit.cuda.ad as m
    else:
        import drjit.llvm.ad as m
    return m.Float64, m.Array3f64


def heat(s):
    """Tachyon's VoxelColor (spec §9.2): s in [0, 1] → (r, g, b) as a Color3f."""
    s = dr.clip(s, 0.0, 1.0)
    r = dr.select(s < 0.25, 4.0 * s, 1.0)
    g = dr.select(s < 0.25, 0.0, dr.select(s < 0.75, 2.0 * (s - 0.25), 1.0))
    b = dr.select(s < 0.75, 0.0, 4.0 * (s - 0.75))
    return mi.Color3f(r, g, b)


class VolumeMarch:
    """Tachyon's march for one SCALARVOL, in the integrator's local frame.

    ``origin`` is the world position of the local frame's origin (the compiler's
    ``origin``). Rays given to the methods are in that local frame. ``density`` (a flat
    ``mi.Float`` of byte/255, x fastest) is public: it can be replaced, or made to
    require gradients.
    """

    def __init__(self, vol: VolumeData, origin=None):
        origin = np.zeros(3) if origin is None else np.asarray(origin, np.float64)
        self.vol = vol
        self.lo = np.asarray(vol.lo, np.float64) - origin
        self.hi = np.asarray(vol.hi, np.float64) - origin
        self.dim = tuple(int(v) for v in vol.dim)
        self.dt = float(vol.dt)
        self.k = float(vol.k)
        self.stand_in = bool(vol.stand_in)
        self.color = mi.Color3f(*[float(c) for c in vol.color])
        self.clip = int(vol.clip)
        if self.stand_in:
            self.density = column([0.0, 0.0], np.float32)
        else:
            self.density = column(vol.density(), np.float32)

    # ------------------------------------------------------------ box
    def slab64(self, o, d, active=True):
        """The slab interval in Float64: (ok, tn, tf), ok = the line meets the box.

        With Float64 rays (``Array3f64``) and Float64 child origins the march matches
        tachyon-nox exactly on engine.dat (see the report). Float32 rays are widened."""
        F64, V64 = _f64()
        o = V64(o)
        d = V64(d)
        tn = dr.full(F64, -dr.inf, dr.width(d))
        tf = dr.full(F64, dr.inf, dr.width(d))
        ok = mi.Bool(active)
        for a in range(3):
            lo, hi = float(self.lo[a]), float(self.hi[a])
            oa, da = o[a], d[a]
            par = da == 0.0
            ok &= NOT(par & ((oa < lo) | (oa > hi)))
            inv = 1.0 / dr.select(par, 1.0, da)
            t1 = (lo - oa) * inv
            t2 = (hi - oa) * inv
            tn = dr.select(par, tn, dr.maximum(tn, dr.minimum(t1, t2)))
            tf = dr.select(par, tf, dr.minimum(tf, dr.maximum(t1, t2)))
        ok &= tn <= tf
        return ok, tn, tf

    def intersect_box(self, o, d, active=True):
        """Slab interval of the box: (hit, tn, tf) as (Bool, Float, Float).

        ``hit`` means that the ray's line meets the box and that the box is not wholly
        behind the origin (tf > 0). ``tn`` is not clamped (it is negative when the
        origin is inside). Rays parallel to a slab are handled exactly (no inf·0).
        """
        ok, tn, tf = self.slab64(o, d, active)
        ok &= tf > 0.0
        return ok, mi.Float(tn), mi.Float(tf)

    def first_hit(self, o, d, active=True, eps: float = EPSILON_HIT, clipped=None):
        """The box surface Tachyon's closest-hit search finds: (hit, t) with t > eps.

        It is the front face (tn) for a ray from outside, the back face (tf) for a ray
        from inside. ``clipped(p, active) -> Bool`` (the box's clip group, spec §3.8)
        discards a face hit p on the clipped side: the search then takes the back face,
        or nothing. The march does not depend on which face was hit (it always runs over
        the ray's whole slab interval, :meth:`shade`), so a clip plane removes face
        hits, never part of the segment: tachyon-nox draws a box whose front face is
        clipped with one pass over the whole chord instead of two."""
        ok, tn, tf = self.slab64(o, d, active)
        if clipped is None:
            t = dr.select(tn > eps, tn, tf)
            ok &= t > eps
            return ok, mi.Float(t)
        o32, d32 = mi.Vector3f(o), mi.Vector3f(d)
        near = ok & (tn > eps)
        near &= NOT(clipped(o32 + mi.Float(tn) * d32, near))
        far = ok & (tf > eps)
        far &= NOT(clipped(o32 + mi.Float(tf) * d32, far))
        return near | far, mi.Float(dr.select(near, tn, tf))

    def shadow_blocked(self, o, d, dist, active=True, eps: float = EPSILON_HIT):
        """True where the shadow segment (eps, dist) crosses a face of the box.

        With Tachyon's shadow filtering on, such a ray carries 0 light: the box has
        opacity 1 and is not a shadow caster, so it filters by 1 − 1. With
        ``-shadow_filter_off`` the box is invisible to shadow rays, so do not call this.
        """
        ok, tn, tf = self.slab64(o, d, active)
        dist = type(tn)(dist)
        cross = ((tn > eps) & (tn < dist)) | ((tf > eps) & (tf < dist))
        return mi.Bool(ok & cross)

    # ------------------------------------------------------------ march
    def march(self, o, d, tn, tf, active=True):
        """Tachyon's march over [max(tn, 0), tf]: returns (col: Color3f, sum: Float).

        ``col`` is Σ k·s·VoxelColor(s) while the opacity sum stays below 1. ``sum`` is
        the accumulated opacity, set to 1 at the step that reaches 1; that step adds no
        colour. The caller adds ``Transmit(1 − sum)`` where ``sum < 1``. For the stand-in
        (missing or short file) the result is (COLOR, 1): an opaque flat box. Inactive
        lanes give (0, 0).
        """
        F64, V64 = _f64()
        n = dr.width(d)
        active = mi.Bool(active) & dr.full(mi.Bool, True, n)
        if self.stand_in:
            col = dr.select(active, self.color, mi.Color3f(0.0))
            return col, dr.select(active, mi.Float(1.0), mi.Float(0.0))
        o64 = V64(o)
        d64 = V64(d)
        tf = F64(tf)
        t = dr.maximum(F64(tn), 0.0)
        X, Y, Z = self.dim
        lo = [float(v) for v in self.lo]
        ext = [float(self.hi[a] - self.lo[a]) for a in range(3)]
        res = [float(X) - 1.5, float(Y) - 1.5, float(Z) - 1.5]
        dims = (X, Y, Z)
        dt, k = self.dt, mi.Float(self.k)
        density = self.density

        s = dr.zeros(mi.Float, n)
        col = dr.zeros(mi.Color3f, n)
        live = active & (t <= tf)

        def cond(t, s, col, live):
            return live

        def body(t, s, col, live):
            idx = mi.UInt32(0)
            stride = 1
            for a in range(3):
                # Tachyon: p = (o + t·d − MIN)/(MAX − MIN); voxel = trunc((X − 1.5)·p + 0.5)
                p = (o64[a] + t * d64[a] - lo[a]) / ext[a] if ext[a] != 0 else F64(0.0)
                i = mi.Int32(dr.trunc(res[a] * p + 0.5))
                i = dr.clip(i, 0, dims[a] - 1)
                idx = idx + mi.UInt32(i) * stride
                stride *= dims[a]
            v = gather(mi.Float, density, idx, live)
            ks = k * v
            ns = s + ks
            under = ns < 1.0
            col = dr.select(live & under, col + ks * heat(v), col)
            s = dr.select(live, dr.select(under, ns, 1.0), s)
            t = dr.select(live, t + dt, t)
            # once the sum is 1 no later step changes anything: stop there
            live = live & (t <= tf) & (s < 1.0)
            return t, s, col, live

        t, s, col, live = dr.while_loop((t, s, col, live), cond, body, label="tachyon_volume_march")
        return col, s

    def shade(self, o, d, active=True, eps: float = EPSILON_HIT):
        """One wavefront's box hits: (hit, t_hit, col, sum).

        ``t_hit`` is the face the ray hits (see :meth:`first_hit`). The march runs over
        this ray's own slab interval, so a child that starts on the front face marches
        the same segment again (Tachyon's double integration)."""
        ok, tn, tf = self.slab64(o, d, active)
        t = dr.select(tn > eps, tn, tf)
        ok &= t > eps
        col, s = self.march(o, d, tn, tf, ok)
        return ok, mi.Float(t), col, s


def build_marches(volumes, origin=None):
    """One :class:`VolumeMarch` per :class:`~tachyon2mi.volumes.VolumeData`."""
    return [VolumeMarch(v, origin) for v in volumes]


# --------------------------------------------------------------------------- Mitsuba medium

def grid_to_world(vol: VolumeData, origin=None) -> "mi.ScalarTransform4f":
    """``to_world`` of the ``gridvolume``. It maps the unit cube slightly beyond the box on
    each axis of more than one voxel, so that ``filter_type: nearest`` (voxel ⌊u·X⌋)
    selects Tachyon's voxel trunc((X − 1.5)·p + 0.5) at every point of the box."""
    origin = np.zeros(3) if origin is None else np.asarray(origin, np.float64)
    lo = np.asarray(vol.lo, np.float64) - origin
    ext = np.asarray(vol.hi, np.float64) - np.asarray(vol.lo, np.float64)
    g0 = lo.copy()
    gext = ext.copy()
    for a, n in enumerate(vol.dim):
        if n > 1:
            g0[a] = lo[a] - ext[a] * 0.5 / (n - 1.5)
            gext[a] = ext[a] * n / (n - 1.5)
    T = mi.ScalarTransform4f
    return T().translate([float(x) for x in g0]) @ T().scale([float(x) for x in gext])


def density_grid(vol: VolumeData) -> np.ndarray:
    """The voxel values s = byte/255 as float32 with numpy shape (Z, Y, X, 1)."""
    if vol.stand_in:
        return np.ones((1, 1, 1, 1), np.float32)
    return np.ascontiguousarray(vol.density()[..., None])


def heat_grid(vol: VolumeData) -> np.ndarray:
    """VoxelColor(s) per voxel, float32 (Z, Y, X, 3); the stand-in gives its COLOR."""
    from ..volumes import heat_ramp
    if vol.stand_in:
        return np.asarray(vol.color, np.float32).reshape(1, 1, 1, 3)
    lut = heat_ramp(np.arange(256) / 255.0).astype(np.float32)
    return np.ascontiguousarray(lut[vol.data])


def medium_dict(vol: VolumeData, origin=None, *, sigma_scale: Optional[float] = None,
                albedo=None) -> dict:
    """A Mitsuba ``heterogeneous`` medium for ``vol``.

    sigma_t = s · ``sigma_scale``. The default is OPACITY / |MAX − MIN|: Tachyon's
    opacity per world unit, k/dt, for a voxel of value 1. ``albedo`` is a float, or
    ``"heat"`` for the VoxelColor ramp as an RGB grid. Without it the albedo is 0, a
    purely absorbing medium. The stand-in is a dense uniform medium.
    """
    to_world = grid_to_world(vol, origin)
    if sigma_scale is None:
        diag = float(np.linalg.norm(np.asarray(vol.hi) - np.asarray(vol.lo)))
        sigma_scale = float(vol.opacity) / diag if diag > 0 else 0.0
        if vol.stand_in:
            sigma_scale = 1e4 / max(diag, 1e-30)
    med = {"type": "heterogeneous",
           "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(density_grid(vol)),
                       "filter_type": "nearest", "to_world": to_world},
           "scale": float(sigma_scale)}
    if isinstance(albedo, str) and albedo == "heat":
        med["albedo"] = {"type": "gridvolume", "grid": mi.VolumeGrid(heat_grid(vol)),
                         "filter_type": "nearest", "to_world": to_world}
    else:
        med["albedo"] = float(0.0 if albedo is None else albedo)
    return med


def box_shape_dict(vol: VolumeData, origin=None, medium=None) -> dict:
    """A ``cube`` over the SCALARVOL box with a ``null`` BSDF and ``medium`` inside."""
    origin = np.zeros(3) if origin is None else np.asarray(origin, np.float64)
    lo = np.asarray(vol.lo, np.float64) - origin
    hi = np.asarray(vol.hi, np.float64) - origin
    c = (lo + hi) / 2
    h = np.maximum(np.abs(hi - lo) / 2, 1e-12)
    T = mi.ScalarTransform4f
    shape = {"type": "cube",
             "to_world": T().translate([float(x) for x in c]) @ T().scale([float(x) for x in h]),
             "bsdf": {"type": "null"}}
    if medium is not None:
        shape["interior"] = medium
    return shape


VARIANT = mi.variant()
