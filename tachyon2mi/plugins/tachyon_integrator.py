"""The ``tachyon`` integrator: Tachyon's Whitted-style shading (spec §6) on Mitsuba.

It traces Tachyon's whole ray tree breadth first: every level is one wavefront of
rays; each hit adds its local colour to its pixel and spawns a mirror and/or a
straight-through child (spec §6.1 ``Reflect``/``Transmit``), so a surface that is both
reflective and transparent is exact, not sampled. 1 spp is deterministic.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import List, Optional

import drjit as dr
import mitsuba as mi
import numpy as np

from ..compile.geometry import (CYL_SELF, K_BOX, K_CYL, K_LIGHT, K_RING, K_SPHERE, K_STRI, K_TRI,
                                K_VCSTRI, OPAQUE)
from . import backend
from .backend import NOT, div, gather
from .tachyon_bsdf import MINCONTRIB
from .tachyon_camera import CameraFrame, primary_rays, tiled_pixels

FHUGE = 1e18                   # Tachyon's "infinite" distance for missed rays (fog)
PI_TACHYON = 3.1415926         # the constant Tachyon's spotlights convert degrees with (spec §6.2)
NO_SPHERE = 0xFFFFFFFF         # "this ray does not start on a sphere"
ANALYTIC_SELF = 0x40000000     # self ids of planes / infinite cylinders carry this bit
FLAT_SELF = 0xC0000000         # self ids of mesh triangles (global primitive id | this)
MAX_SKIPS = 64                 # rejected hits (clip planes, ring holes) a ray may pass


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


def _segment(o, d, maxt):
    """The ray o + t·d, 0 < t < maxt. (``mi.Ray3f(o, d, x)`` would set the ray's *time* to x
    and leave maxt infinite: its three-argument overload is (o, d, time).)"""
    return mi.Ray3f(mi.Ray3f(o, d), maxt)


def _take(x, idx):
    """x[idx] for flat and 3-vector Dr.Jit arrays (gather needs flat sources)."""
    if dr.depth_v(x) > 1:
        return type(x)(*[gather(type(x[k]), x[k], idx) for k in range(len(x))])
    return gather(type(x), x, idx)


def _sphere_roots(f, d, r):
    """Both distances where the line (centre + f) + t·d, |d| = 1, meets a sphere of radius r,
    and the discriminant (< 0: no hit). The perpendicular offset l is well conditioned where
    b² − c cancels (small spheres seen from far); the second root comes from c/q.
    Works in float32 and float64 alike."""
    b = -dr.dot(f, d)
    l = f + b * d
    disc = r * r - dr.squared_norm(l)
    q = b + dr.copysign(dr.sqrt(dr.maximum(disc, 0.0)), b)
    return div(dr.squared_norm(f) - r * r, q), q, disc


def _tube_roots(oc, d, a, r):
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


def _slab_roots(o, d, lo, hi):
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


# the share of probed shadow rays the core must block for it to be used (forced on, scenes
# probed at 0–38 % rendered 2–14 % slower — dna, 820spheres, smallballs, trypsin, the VMD
# exports — and lattice.dat, probed at 67 %, 16–20 % faster)
CORE_MIN_BLOCKED = 0.5
_CORE_VERDICTS = {}        # (width, height, lights, core faces) -> the probe's verdict


def _stored(state):
    """A level's child state without its float32 origin and direction (fields 1, 2)."""
    return tuple(None if i in (1, 2) else x for i, x in enumerate(state))


def _restored(state):
    """The child state with its float32 origin and direction rounded from the double ones
    (fields 8, 9), lazily: the next level's kernel computes them."""
    st = list(state)
    st[1], st[2] = mi.Point3f(st[8]), mi.Vector3f(st[9])
    return tuple(st)


def _concat(a, b):
    if dr.depth_v(a) > 1:
        return type(a)(*[dr.concat([a[k], b[k]]) for k in range(len(a))])
    return dr.concat([a, b])


def _v3(a):
    return mi.Vector3f(*[float(x) for x in a])


class TachyonIntegrator(mi.CppADIntegrator):
    r"""
    .. _integrator-tachyon:

    Tachyon (:monosp:`tachyon`)
    ---------------------------

    Reproduces Tachyon 0.99's renderer: every light at every hit without falloff
    (unless ATTENUATION), transparent shadow filtering, the MINCONTRIB gates, mirror and
    straight-through rays (both where a surface needs both), RAYDEPTH truncation that
    returns the background, SHADER_MODE FULL/MEDIUM/LOW/LOWEST, fog per ray segment and
    gradient backgrounds; primary rays follow Tachyon's camera exactly.

    It is built by :func:`tachyon2mi.compile.compile_scene` (it needs the compiled
    primitive tables), not from a dictionary. ``mi.render(scene, params)`` works and is
    differentiable with respect to the texture table and the light colours (naive AD:
    the ray tree is shallow).

    Spheres are found through the compiler's sphere grid (``compile/sphere_grid.py``: a DDA
    walk, each listed sphere intersected exactly) under the CPU variants, through proxy
    polyhedra in the one Embree mesh otherwise; everything else bounded is in that mesh.

    Parameters (set by the compiler):

    * ``weight_cutoff`` — a branch of the ray tree whose accumulated weight is below
      this is pruned (default 0.05/255). Pruned branches add up: on a RAYDEPTH 50 cluster
      of mirror-glass spheres 0.5/255 cost mae 1.03/255, the default about 0.5/255; scenes
      whose trees end early (all the examples, VMD exports) are unaffected.
    """

    def __init__(self, props=None):
        mi.CppADIntegrator.__init__(self, props if props is not None else mi.Properties())
        self.weight_cutoff = 0.05 / 255

    # ------------------------------------------------------------ set-up
    def setup(self, *, bsdf, cam: CameraFrame, raydepth: int, spp: int, settings, lights: List[LightSpec],
              planes: List[PlaneSpec], icyls: List[InfCylSpec], clip_planes: list, origin: np.ndarray,
              tables: dict, light_spheres: list, volumes=()):
        self.bsdf = bsdf
        self.cam = cam
        self.raydepth = int(raydepth)
        self.spp = int(spp)
        self.settings = settings
        self.lights = lights
        self.planes = planes
        self.icyls = icyls
        self.clip_planes = clip_planes          # list (per group) of (k,4) arrays, local frame
        self.origin = np.asarray(origin, np.float64)
        self.t = tables                         # Dr.Jit arrays (see compile_scene)
        self.light_spheres = light_spheres
        self.volumes = list(volumes)
        # relative epsilon for spawning rays: float32 needs far more than Tachyon's 1e-9
        self.eps_scale = 2.0 ** -19
        # values that change between frames enter the kernels as opaque variables, not as
        # literals, so a new light colour or position does not recompile anything
        op = lambda x: dr.opaque(mi.Float, float(x))
        op3 = lambda T, a: T(op(a[0]), op(a[1]), op(a[2]))
        self.light_color = [op3(mi.Color3f, l.color) for l in lights]
        self.light_pos = [op3(mi.Vector3f, l.position) for l in lights]
        self.light_sphere_geo = [(op3(mi.Point3f, c), op(r)) for (c, r, _) in light_spheres]
        self.light_scale = op(settings.light_scale)
        self.background = op3(mi.Color3f, settings.background)
        self.fog_color = op3(mi.Color3f, settings.fog.color)
        self.fog_density = op(settings.fog.density)
        # the local frame follows the camera: everything expressed in it (the frame's
        # origin, planes' offsets, infinite cylinders' centres, clip planes) changes when
        # the camera moves, so it is opaque too, and a camera path reuses the kernels
        op64 = lambda x: dr.opaque(mi.Float64, float(x))
        self.origin64 = mi.Vector3d(op64(self.origin[0]), op64(self.origin[1]), op64(self.origin[2]))
        self.origin32 = op3(mi.Vector3f, self.origin)
        self.plane_dist = [op(pl.dist) for pl in planes]
        self.plane_dist64 = [op64(pl.dist) for pl in planes]
        self.icyl_center = [op3(mi.Vector3f, cy.center) for cy in icyls]
        self.clip_d = [[op(d) for (_, _, _, d) in group] for group in clip_planes]
        self.grid = None
        if "grid_start" in tables:
            # the sphere grid (compile/sphere_grid.py); its frame enters as opaque values, so
            # frames whose grids differ (a VMD movie) share the kernels
            g = tables["grid_geometry"]
            opi = lambda x: dr.opaque(mi.Int32, int(x))
            self.grid = dict(lo=op3(mi.Point3f, g["lo"]), hi=op3(mi.Point3f, g["hi"]),
                             h=op3(mi.Vector3f, g["cell"]), inv_h=op3(mi.Vector3f, 1.0 / g["cell"]),
                             dims=[opi(v) for v in g["dims"]], nout=dr.opaque(mi.UInt32, int(g["outliers"])),
                             has_outliers=int(g["outliers"]) > 0, alone=bool(g["alone"]),
                             textures=g["textures"], opaque=False)
        self.ao = None                          # set by the compiler: an object with evaluate(...)
        self._coverage = None                   # per-pixel primary-hit count of the last render
        self._branches = (True, True)           # children a level may spawn (render_image)
        self._add_mode = dr.ReduceMode.Auto     # how a level adds to the image (render_image)
        self.core = None                        # compile.shadow_core.ShadowCore, or None
        self.core_scene = None                  # its Embree scene (mi.Scene)
        self._core_pays = None                  # the probe's verdict (first render)
        self._core_now = False                  # whether this render's shadow rays use it
        self._level = 0
        self._seed = 0

    # ------------------------------------------------------------ helpers
    def _eps(self, p):
        return (1.0 + dr.max(dr.abs(p))) * self.eps_scale

    def _clipped(self, p, clip, active):
        """True where the hit lies on the clipped side of a plane of its group (§3.8)."""
        out = dr.zeros(mi.Bool, dr.width(p))
        for k, planes in enumerate(self.clip_planes):
            m = active & (clip == k)
            for (a, b, c, _), d in zip(planes, self.clip_d[k]):
                out |= m & (a * p.x + b * p.y + c * p.z > d)
        return out

    def _analytic(self, o, d, tmax, active, self_id=None, self_out=None):
        """Nearest plane / infinite cylinder hit along (o, d) before ``tmax``.

        Returns (t, index): index -1 for none, 0..P-1 planes, P.. cylinders. A ray never
        meets the plane it leaves, nor the outside of the cylinder it leaves outward
        (``self_id`` = ANALYTIC_SELF | index), so those need no spawn offset."""
        n = dr.width(d)
        best_t = mi.Float(tmax) if isinstance(tmax, mi.Float) else dr.full(mi.Float, dr.inf, n)
        best_i = dr.full(mi.Int32, -1, n)
        # coincident copies of the surface a ray leaves must not catch it at t ≈ 0: float32
        # puts their roots within ~1e-7 of the origin where Tachyon's double puts them
        # below its EPSILON
        tmin = self._eps(o)
        # reversed: on an exact tie the plane declared last wins, as in Tachyon
        for i, pl in reversed(list(enumerate(self.planes))):
            nrm = _v3(pl.normal)
            den = dr.dot(nrm, d)
            t = div(self.plane_dist[i] - dr.dot(nrm, o), den)
            ok = active & (den != 0) & (t > tmin) & (t < best_t)
            if self_id is not None:
                ok &= self_id != (ANALYTIC_SELF | i)
            if pl.clip >= 0:
                ok &= NOT(self._clipped(o + t * d, mi.Int32(pl.clip), ok))
            best_t = dr.select(ok, t, best_t)
            best_i = dr.select(ok, i, best_i)
        P = len(self.planes)
        for j, cy in enumerate(self.icyls):
            t0, t1, hit = _tube_roots(o - self.icyl_center[j], d, _v3(cy.axis), cy.radius)
            base_ok = active & hit
            own = mi.Bool(False) if self_id is None else (self_id == (ANALYTIC_SELF | (P + j)))
            leaving = mi.Bool(False) if self_out is None else self_out
            for t, skip in ((t1, own & leaving), (t0, own)):   # t0 last: the nearer root wins
                ok = base_ok & (t > tmin) & (t < best_t) & NOT(skip)
                if cy.clip >= 0:
                    ok &= NOT(self._clipped(o + t * d, mi.Int32(cy.clip), ok))
                best_t = dr.select(ok, t, best_t)
                best_i = dr.select(ok, P + j, best_i)
        return best_t, best_i

    def _take_analytic(self, ta, ia, active, t, kind, tex, clip):
        """Where :meth:`_analytic` found the nearer hit (index ``ia``), take its distance,
        kind (100 + index), texture and clip group."""
        use = active & (ia >= 0)
        t = dr.select(use, ta, t)
        kind = dr.select(use, mi.UInt32(100) + mi.UInt32(ia), kind)
        for i, a in enumerate(list(self.planes) + list(self.icyls)):
            m = use & (ia == i)
            tex = dr.select(m, a.tex, tex)
            clip = dr.select(m, a.clip, clip)
        return use, t, kind, tex, clip

    def _prim(self, pi, valid):
        base = backend.shape_base(pi.shape, self.t["shape_base"], self.t.get("shape_base_by_name"), valid)
        g = base + pi.prim_index
        kind = gather(mi.UInt32, self.t["kind"], g, valid)
        tex = gather(mi.UInt32, self.t["tex"], g, valid)
        clip = gather(mi.Int32, self.t["clip"], g, valid)
        aux = gather(mi.UInt32, self.t["aux"], g, valid)
        return kind, tex, clip, aux, g

    def _ring_reject(self, p, kind, aux, m):
        m = m & (kind == K_RING)
        if not self.t.get("has_rings", False):
            return dr.zeros(mi.Bool, dr.width(p))
        c = gather(mi.Point3f, self.t["ring_center"], aux, m)
        r = dr.norm(p - c)
        lo = gather(mi.Float, self.t["ring_inner"], aux, m)
        hi = gather(mi.Float, self.t["ring_outer"], aux, m)
        return m & ((r <= lo) | (r >= hi))

    # ------------------------------------------------------------ closest hit
    def _sphere_t(self, o, d, aux, self_sph, self_out, m, both=False):
        """Exact ray/sphere distance along the original ray (robust form: the
        perpendicular offset, not the raw discriminant). A ray leaving its own sphere
        outward cannot meet it again; one entering it meets only the far side."""
        c = gather(mi.Point3f, self.t["sphere_center"], aux, m)
        r = gather(mi.Float, self.t["sphere_radius"], aux, m)
        ta, tb, disc = _sphere_roots(o - c, d, r)
        t0 = dr.minimum(ta, tb)
        t1 = dr.maximum(ta, tb)
        own = aux == self_sph
        tiny = 1e-6 * r
        # a tangent ray (disc = 0) misses, as in Tachyon's sphere test (measured on an exactly
        # tangent camera ray: the shape test and tachyon-nox both miss it)
        ok = m & (disc > 0)
        n0 = ok & (t0 > tiny) & NOT(own)
        n1 = ok & (t1 > tiny) & NOT(own & self_out)
        if both:
            return dr.select(n0, t0, dr.inf), dr.select(n1, t1, dr.inf)
        return dr.select(n0, t0, dr.select(n1, t1, dr.inf))

    def _cyl_t(self, o, d, aux, self_id, self_out, m, both=False):
        """Exact distance to a capless FCYLINDER along the original ray (spec §7.2: a hit
        counts only if 0 < (p − base)·â < |apex − base|), robust to far origins."""
        b = gather(mi.Point3f, self.t["cyl_base"], aux, m)
        a = gather(mi.Vector3f, self.t["cyl_axis"], aux, m)
        ln = gather(mi.Float, self.t["cyl_len"], aux, m)
        r = gather(mi.Float, self.t["cyl_rad"], aux, m)
        oc = o - b
        t0, t1, hit = _tube_roots(oc, d, a, r)
        h0 = dr.dot(oc + t0 * d, a)
        h1 = dr.dot(oc + t1 * d, a)
        in0 = (h0 > 0) & (h0 < ln)
        in1 = (h1 > 0) & (h1 < ln)
        own = (aux | CYL_SELF) == self_id
        tiny = 1e-6 * r
        ok0 = in0 & (t0 > tiny) & NOT(own)
        ok1 = in1 & (t1 > tiny) & NOT(own & self_out)
        ok = m & hit
        if both:
            return dr.select(ok & ok0, t0, dr.inf), dr.select(ok & ok1, t1, dr.inf)
        return dr.select(ok & ok0, t0, dr.select(ok & ok1, t1, dr.inf))

    def _box_t(self, o, d, aux, self_id, self_out, m, both=False, ray64=None):
        """Exact distances to a BOX behind a face of its (slightly padded) proxy, by the
        slab test in double. A ray leaving its own box outward cannot meet it again; one
        leaving it inward meets only the far side (a box is convex). Boxes are proxied so
        that rays running exactly along an edge, which slip between the triangles of a
        mesh box, hit as they do in Tachyon's slab test. ``ray64``: the same ray in double
        (a ray that grazes an edge hits or misses by the last bit of its direction)."""
        lo = gather(mi.Point3d, self.t["box_min64"], aux, m)
        hi = gather(mi.Point3d, self.t["box_max64"], aux, m)
        o64, d64 = ray64 if ray64 is not None else (mi.Point3d(o), mi.Vector3d(d))
        t0, t1, hit = _slab_roots(o64, d64, lo, hi)
        t0, t1 = mi.Float(t0), mi.Float(t1)
        flat_self = ((self_id >> 30) == 3) & (self_id != NO_SPHERE)
        g0 = self_id & ~mi.UInt32(FLAT_SELF)
        mo = m & flat_self
        own = mo & (gather(mi.UInt32, self.t["kind"], g0, mo) == K_BOX) \
            & (gather(mi.UInt32, self.t["aux"], g0, mo) == aux)
        size = dr.max(hi - lo)
        tiny = 1e-7 * mi.Float(size)
        # leaving outward: through a face it lies on (Tachyon's normal is diagonal on edges,
        # so the face test is made here, not with the shading normal)
        tol = 1e-6 * (size + dr.max(dr.abs(o64)))
        leaving = mi.Bool(False)
        for a in range(3):
            leaving |= ((dr.abs(o64[a] - lo[a]) <= tol) & (d64[a] < 0)) | \
                       ((dr.abs(o64[a] - hi[a]) <= tol) & (d64[a] > 0))
        ok = m & hit
        n0 = ok & (t0 > tiny) & NOT(own)
        n1 = ok & (t1 > tiny) & NOT(own & leaving)
        if both:
            return dr.select(n0, t0, dr.inf), dr.select(n1, t1, dr.inf)
        return dr.select(n0, t0, dr.select(n1, t1, dr.inf))

    def _proxy_roots(self, o, d, k, ax, self_id, self_out, valid, ray64=None):
        """(near, far) exact distances of the sphere / cylinder / box behind a proxy face."""
        t0 = dr.full(mi.Float, dr.inf, dr.width(d))
        t1 = dr.full(mi.Float, dr.inf, dr.width(d))
        if self.t.get("has_spheres", False):
            m = valid & (k == K_SPHERE)
            a, b = self._sphere_t(o, d, ax, self_id, self_out, m, both=True)
            t0, t1 = dr.select(m, a, t0), dr.select(m, b, t1)
        if self.t.get("has_cyls", False):
            m = valid & (k == K_CYL)
            a, b = self._cyl_t(o, d, ax, self_id, self_out, m, both=True)
            t0, t1 = dr.select(m, a, t0), dr.select(m, b, t1)
        if self.t.get("has_boxes", False):
            m = valid & (k == K_BOX)
            a, b = self._box_t(o, d, ax, self_id, self_out, m, both=True, ray64=ray64)
            t0, t1 = dr.select(m, a, t0), dr.select(m, b, t1)
        return t0, t1

    def _unclipped(self, o, d, t, cl, m):
        """t, or inf where the point o + t·d is clipped away (spec §3.8)."""
        if not self.clip_planes:
            return t
        mc = m & (cl >= 0) & (t < dr.inf)
        return dr.select(mc & self._clipped(o + t * d, cl, mc), dr.inf, t)

    def _neighbours_first(self, o, d, self_id, active, best, kind, tex, clip, aux,
                          ray_self=None, ray_out=None, table="nb", both_roots=False):
        """Test the neighbours (precomputed lists) of the sphere or cylinder ``self_id``
        analytically; keep the nearest hit before ``best``.

        Used where a ray leaves A (it may start inside the proxy of a neighbour B and meet
        B before any proxy face) and where the search accepted A's surface (a nearer one
        lies inside A's proxy). ``ray_self``/``ray_out``: the primitive the ray leaves and
        whether outward (its own-surface rules), where that is not ``self_id``. ``table``:
        ``nb`` (lists of rays leaving A) or ``in`` (inner lists, see the compiler).
        ``both_roots``: a far root counts where the near one is clipped away (shadows)."""
        T = self.t
        has = active & ((self_id >> 30) != 3) & ((self_id >> 30) != 1)   # spheres, cylinders
        is_cyl = (self_id & CYL_SELF) != 0
        u = dr.select(is_cyl, (self_id & ~mi.UInt32(CYL_SELF)) + T["nb_cyl_base"], self_id)
        j0 = gather(mi.UInt32, T[table + "_start"], u, has)
        j1 = gather(mi.UInt32, T[table + "_start"], u + 1, has)
        has_clip = len(self.clip_planes) > 0
        # only the kinds some list holds (compiler)
        has_cyl = T.get("list_cyls", True) and T.get("has_cyls", False)
        has_sph = T.get("list_spheres", True) and T.get("has_spheres", False)
        none = mi.UInt32(NO_SPHERE) if ray_self is None else ray_self
        out_ = mi.Bool(False) if ray_out is None else ray_out

        def cond(j, best, kind, tex, clip, aux):
            return has & (j < j1)

        def body(j, best, kind, tex, clip, aux):
            m = has & (j < j1)
            e = gather(mi.UInt32, T[table + "_index"], j, m)
            bc = (e & CYL_SELF) != 0
            b = e & ~mi.UInt32(CYL_SELF)
            t = dr.full(mi.Float, dr.inf, dr.width(e))
            cl = dr.select(bc, gather(mi.Int32, T["cyl_clip"], b, m & bc),
                           gather(mi.Int32, T["sphere_clip"], b, m & NOT(bc)))
            if both_roots:
                t1 = dr.full(mi.Float, dr.inf, dr.width(e))
                if has_sph:
                    a0, a1 = self._sphere_t(o, d, b, none, out_, m & NOT(bc), both=True)
                    t, t1 = dr.select(m & NOT(bc), a0, t), dr.select(m & NOT(bc), a1, t1)
                if has_cyl:
                    a0, a1 = self._cyl_t(o, d, b, none, out_, m & bc, both=True)
                    t, t1 = dr.select(m & bc, a0, t), dr.select(m & bc, a1, t1)
                if has_clip:
                    t = self._unclipped(o, d, t, cl, m)
                    t1 = self._unclipped(o, d, t1, cl, m)
                t = dr.minimum(t, t1)
                ok = m & (t < best)
            else:
                if has_sph:
                    t = dr.select(m & NOT(bc), self._sphere_t(o, d, b, none, out_, m & NOT(bc)), t)
                if has_cyl:
                    t = dr.select(m & bc, self._cyl_t(o, d, b, none, out_, m & bc), t)
                ok = m & (t < best)
                if has_clip:
                    mc = ok & (cl >= 0)
                    ok &= NOT(mc & self._clipped(o + t * d, cl, mc))
            tx = dr.select(bc, gather(mi.UInt32, T["cyl_tex"], b, ok & bc),
                           gather(mi.UInt32, T["sphere_tex"], b, ok & NOT(bc)))
            best = dr.select(ok, t, best)
            kind = dr.select(ok, dr.select(bc, mi.UInt32(K_CYL), mi.UInt32(K_SPHERE)), kind)
            tex = dr.select(ok, tx, tex)
            clip = dr.select(ok, cl, clip)
            aux = dr.select(ok, b, aux)
            return j + 1, best, kind, tex, clip, aux

        _, best, kind, tex, clip, aux = dr.while_loop((mi.UInt32(j0), best, kind, tex, clip, aux),
                                                      cond, body, label="tachyon_neighbours")
        return best, kind, tex, clip, aux

    def closest_hit(self, scene, o, d, self_sph, self_out, active, ray64=None):
        """Nearest accepted hit along (o, d) (spec §7).

        Mesh hits are exact except sphere proxies, which are refined analytically; the
        search goes on behind proxies (a nearer sphere may hide behind the next face)
        and behind rejected hits (clip planes, ring holes; spec §3.8, §7.2)."""
        n = dr.width(d)
        if self.grid is not None:
            t_hit, kind, tex, clip, aux = self._grid_closest(o, d, self_sph, self_out, active)
            prim, uv = dr.zeros(mi.UInt32, n), dr.zeros(mi.Point2f, n)
            found = t_hit < dr.inf
            if not self.grid["alone"]:
                if self.t.get("has_inner", False):
                    # the sphere's inner list: a bond whose far end lies inside it can be
                    # entered through its open end where it meets its other half (VMD's
                    # half-bonds) and show no proxy face to the ray at all; the proxies'
                    # search catches it in the list of the sphere it then stops on
                    t_hit, kind, tex, clip, aux = self._neighbours_first(
                        o, d, aux, found, t_hit, kind, tex, clip, aux, self_sph, self_out, table="in")
                # the rest of the bounded geometry, in the mesh, searched as if alone: bounded
                # by the sphere found, the search could miss a proxy it entered at a face it
                # skipped as coincident with another's (its other faces lie beyond the bound;
                # a VMD bond joint, measured) — the nearer of the two wins; on an exact tie
                # between two of a kind (a ray through the joint of two half-bonds) the one
                # declared last, as in the mesh's own search
                mt, prim, uv, mk, mtex, mclip, maux, mfound = self._mesh_closest(
                    scene, o, d, self_sph, self_out, active, ray64)
                use = mfound & ((mt < t_hit) | ((mt == t_hit) & (mk == kind) & (maux > aux)))
                t_hit = dr.select(use, mt, t_hit)
                kind = dr.select(use, mk, kind)
                tex = dr.select(use, mtex, tex)
                clip = dr.select(use, mclip, clip)
                aux = dr.select(use, maux, aux)
                found = found | use
        else:
            t_hit, prim, uv, kind, tex, clip, aux, found = self._mesh_closest(
                scene, o, d, self_sph, self_out, active, ray64)
        return self._closest_rest(o, d, active, self_sph, self_out, t_hit, prim, uv, kind, tex, aux, found)

    # ------------------------------------------------------------ the sphere grid
    def _grid_enter(self, o, d, tmax, active):
        """Where (o, d) enters the sphere grid (compile/sphere_grid.py): the walk's state
        (cell per axis, the distance at which the ray leaves it along each axis, live)
        and the constants of the walk (step per axis, distance per cell per axis)."""
        G = self.grid
        lo, hi, h, inv_h, dims = G["lo"], G["hi"], G["h"], G["inv_h"], G["dims"]
        t_near, t_far, ok = _slab_roots(o, d, lo, hi)
        tn = dr.maximum(t_near, 0.0)
        live = active & ok & (tn <= dr.minimum(t_far, tmax))
        q = o + d * tn
        cell, tnext, step, tdel = [], [], [], []
        for a in range(3):
            c = dr.clip(mi.Int32(dr.floor((q[a] - lo[a]) * inv_h[a])), 0, dims[a] - 1)
            pos, zero = d[a] > 0, d[a] == 0
            edge = lo[a] + h[a] * mi.Float(c + dr.select(pos, 1, 0))
            den = dr.select(zero, 1.0, d[a])
            cell.append(c)
            tnext.append(dr.select(zero, dr.inf, (edge - o[a]) / den))
            step.append(dr.select(pos, mi.Int32(1), mi.Int32(-1)))
            tdel.append(dr.select(zero, dr.inf, h[a] / dr.abs(den)))
        return cell, tnext, live, step, tdel

    def _grid_next(self, cell, tnext, step, tdel):
        """The cell after this one: (cell, tnext, this cell's exit distance, inside)."""
        dims = self.grid["dims"]
        tx, ty, tz = tnext
        exit_t = dr.minimum(tx, dr.minimum(ty, tz))
        ax = (tx <= ty) & (tx <= tz)
        ay = NOT(ax) & (ty <= tz)
        az = NOT(ax) & NOT(ay)
        cell = [c + dr.select(m, s, 0) for c, m, s in zip(cell, (ax, ay, az), step)]
        tnext = [dr.select(m, t + dt, t) for t, m, dt in zip(tnext, (ax, ay, az), tdel)]
        inside = mi.Bool(True)
        for c, n in zip(cell, dims):
            inside &= (c >= 0) & (c < n)
        return cell, tnext, exit_t, inside

    def _grid_cell_range(self, cell, live):
        """The cell's list as a range of ``grid_index`` (empty where not ``live``)."""
        dims = self.grid["dims"]
        c = mi.UInt32((cell[2] * dims[1] + cell[1]) * dims[0] + cell[0])
        s0 = gather(mi.UInt32, self.t["grid_start"], c, live)
        s1 = gather(mi.UInt32, self.t["grid_start"], c + 1, live)
        return s0, dr.select(live, s1, s0)

    def _grid_list(self, table, j0, j1, go, test, state, label):
        """``state = test(k, m, *state)`` for each entry k = table[j], j0 ≤ j < j1, of the
        lanes where ``go(*state)`` holds (a cell's spheres, or the outliers)."""
        def cond(j, *st):
            return go(*st) & (j < j1)

        def body(j, *st):
            m = go(*st) & (j < j1)
            return (j + 1, *test(gather(mi.UInt32, table, j, m), m, *st))
        return dr.while_loop((mi.UInt32(j0), *state), cond, body, label=label)[1:]

    def _grid_closest(self, o, d, self_sph, self_out, active):
        """The nearest sphere along (o, d) through the grid: (t, kind, tex, clip, aux).
        Each listed sphere is tested as through a proxy (:meth:`_sphere_t`, its own-surface
        rules; on an exact tie the sphere declared last wins); the walk stops in the first
        cell whose far side lies beyond the nearest hit."""
        n = dr.width(d)
        T = self.t
        has_clip = len(self.clip_planes) > 0

        def test(k, m, best, aux):
            if has_clip:
                # the near root, or the far one where the near one is clipped away (§3.8)
                a, b = self._sphere_t(o, d, k, self_sph, self_out, m, both=True)
                cl = gather(mi.Int32, T["sphere_clip"], k, m)
                t = dr.minimum(self._unclipped(o, d, a, cl, m), self._unclipped(o, d, b, cl, m))
            else:
                t = self._sphere_t(o, d, k, self_sph, self_out, m)
            acc = m & ((t < best) | ((t == best) & (t < dr.inf) & (k > aux)))
            return dr.select(acc, t, best), dr.select(acc, k, aux)

        best = dr.full(mi.Float, dr.inf, n)
        aux = dr.zeros(mi.UInt32, n)
        if self.grid.get("has_outliers"):
            best, aux = self._grid_list(T["grid_outliers"], dr.zeros(mi.UInt32, n), self.grid["nout"],
                                        lambda best, aux: active, test, (best, aux),
                                        "tachyon_grid_outliers")
        cell, tnext, live, step, tdel = self._grid_enter(o, d, dr.inf, active)

        def cond(cx, cy, cz, tx, ty, tz, live, best, aux):
            return live

        def body(cx, cy, cz, tx, ty, tz, live, best, aux):
            j0, j1 = self._grid_cell_range((cx, cy, cz), live)
            best, aux = self._grid_list(T["grid_index"], j0, j1, lambda best, aux: mi.Bool(True),
                                        test, (best, aux), "tachyon_grid_cell")
            (cx, cy, cz), (tx, ty, tz), exit_t, inside = self._grid_next(
                (cx, cy, cz), (tx, ty, tz), step, tdel)
            live = live & inside & (best > exit_t)
            return cx, cy, cz, tx, ty, tz, live, best, aux

        state = (*cell, *tnext, live, best, aux)
        *_, best, aux = dr.while_loop(state, cond, body, label="tachyon_grid")
        found = best < dr.inf
        kind = dr.select(found, mi.UInt32(K_SPHERE), mi.UInt32(0))
        tex = gather(mi.UInt32, T["sphere_tex"], aux, found)
        clip = dr.select(found, gather(mi.Int32, T["sphere_clip"], aux, found), -1)
        return best, kind, tex, clip, aux

    def _grid_shadow(self, p, L, dist, self_sph, self_out, active, filtering):
        """(blocked, attenuation) of the spheres along the shadow ray p + t·L, 0 < t < dist,
        through the grid: an opaque sphere with a root in range blocks; with filtering, each
        root of a transparent one multiplies by 1 − opacity (counted in the one cell whose
        stretch of the ray holds it: a sphere is listed in several)."""
        n = dr.width(p)
        T = self.t
        opac = self.bsdf.opacity
        has_filter = T.get("has_sphere_filter", False)
        has_clip = len(self.clip_planes) > 0

        def test_opaque(k, m, lo_t, hi_t, blocked, atten):
            t = self._sphere_t(p, L, k, self_sph, self_out, m)
            return blocked | (m & (t < dist)), atten

        def test_any(k, m, lo_t, hi_t, blocked, atten):
            a, b = self._sphere_t(p, L, k, self_sph, self_out, m, both=True)
            op = gather(mi.Float, opac, gather(mi.UInt32, T["sphere_tex"], k, m), m)
            solid = op >= OPAQUE
            near = dr.minimum(a, b)
            if has_clip:
                # an opaque sphere blocks where a crossing before the light is not clipped
                # away; a transparent one filters at every crossing (the opacity test comes
                # before the clip test, spec §3.8)
                cl = gather(mi.Int32, T["sphere_clip"], k, m)
                near = dr.minimum(self._unclipped(p, L, a, cl, m & solid),
                                  self._unclipped(p, L, b, cl, m & solid))
            blocked = blocked | (m & solid & (near < dist))
            if filtering:
                f = 1.0 - op
                if has_filter:
                    f = f * gather(mi.Float, T["sphere_filter"], k, m)
                for r in (a, b):
                    cross = m & NOT(solid) & (r < dist) & (r >= lo_t) & (r < hi_t)
                    atten = dr.select(cross, atten * f, atten)
            return blocked, atten
        test = test_opaque if self.grid["opaque"] and not has_clip else test_any

        blocked = dr.zeros(mi.Bool, n)
        atten = dr.full(mi.Float, 1.0, n)
        if self.grid.get("has_outliers"):
            blocked, atten = self._grid_list(
                T["grid_outliers"], dr.zeros(mi.UInt32, n), self.grid["nout"],
                lambda blocked, atten: active & NOT(blocked),
                lambda k, m, blocked, atten: test(k, m, -dr.inf, dr.inf, blocked, atten),
                (blocked, atten), "tachyon_grid_shadow_outliers")
        cell, tnext, live, step, tdel = self._grid_enter(p, L, dist, active & NOT(blocked))

        def cond(cx, cy, cz, tx, ty, tz, t_in, live, blocked, atten):
            return live

        def body(cx, cy, cz, tx, ty, tz, t_in, live, blocked, atten):
            j0, j1 = self._grid_cell_range((cx, cy, cz), live)
            (nx, ny, nz), (ux, uy, uz), exit_t, inside = self._grid_next(
                (cx, cy, cz), (tx, ty, tz), step, tdel)
            more = inside & (exit_t < dist)
            # the last cell's stretch runs on to the end (rounding at the grid's far side)
            t_out = dr.select(more, exit_t, dr.inf)

            blocked, atten = self._grid_list(
                T["grid_index"], j0, j1, lambda blocked, atten: NOT(blocked),
                lambda k, m, blocked, atten: test(k, m, t_in, t_out, blocked, atten),
                (blocked, atten), "tachyon_grid_shadow_cell")
            live = live & more & NOT(blocked)
            return nx, ny, nz, ux, uy, uz, exit_t, live, blocked, atten

        state = (*cell, *tnext, dr.full(mi.Float, -dr.inf, n), live, blocked, atten)
        *_, blocked, atten = dr.while_loop(state, cond, body, label="tachyon_grid_shadow")
        return blocked, atten

    def _mesh_closest(self, scene, o, d, self_sph, self_out, active, ray64):
        """The nearest hit among the mesh's primitives (proxies refined; see closest_hit)."""
        n = dr.width(d)
        has_clip = len(self.clip_planes) > 0
        has_sph = self.t.get("has_spheres", False)
        has_cyl = self.t.get("has_cyls", False)
        has_box = self.t.get("has_boxes", False)
        starts_on_flat = ((self_sph >> 30) == 3) & (self_sph != NO_SPHERE)
        T = self.t
        has_stop = T.get("has_in_stop", False)
        nb_cyl = T.get("nb_cyl_base", 0)

        def cond(oc, tacc, live, best, prim, uv, kind, tex, clip, aux, it):
            return live

        def body(oc, tacc, live, best, prim, uv, kind, tex, clip, aux, it):
            pi = scene.ray_intersect_preliminary(_segment(oc, d, dr.maximum(best - tacc, 0.0)),
                                                 coherent=False, active=live)
            valid = live & pi.is_valid() & (tacc + pi.t < best)
            k, tx, cl, ax, gid = self._prim(pi, valid)
            t_abs = tacc + pi.t
            p = oc + pi.t * d
            prox = valid & ((k == K_SPHERE) | (k == K_CYL) | (k == K_BOX))
            exact = valid & NOT(prox)
            t_cand = t_abs
            if has_sph or has_cyl or has_box:
                # near root, or the far one where the near one is clipped away (see inside)
                r0, r1 = self._proxy_roots(o, d, k, ax, self_sph, self_out, prox, ray64)
                r0 = self._unclipped(o, d, r0, cl, prox)
                r1 = self._unclipped(o, d, r1, cl, prox)
                t_cand = dr.select(prox, dr.minimum(r0, r1), t_cand)
            q = o + t_cand * d
            reject = self._ring_reject(p, k, ax, exact)
            # a ray never meets the flat primitive it leaves (no spawn offset needed)
            reject |= exact & ((gid | FLAT_SELF) == self_sph)
            # ... nor a coplanar neighbour at t ≈ 0 (a BOX face's other triangle): Tachyon
            # ignores hits closer than its EPSILON, float32 needs a relative one
            reject |= exact & starts_on_flat & (t_abs < self._eps(o))
            if has_clip:
                mc = exact & (cl >= 0)
                reject |= mc & self._clipped(q, cl, mc)
            # on an exact tie between coincident spheres / cylinders the one declared last
            # wins, as in Tachyon (its object list runs in reverse order)
            tie = prox & (t_cand == best) & (t_cand < dr.inf) & (k == kind) & (ax > aux)
            acc = valid & NOT(reject) & ((t_cand < best) | tie)
            best = dr.select(acc, t_cand, best)
            prim = dr.select(acc, gid, prim)
            uv = dr.select(acc, pi.prim_uv, uv)
            kind = dr.select(acc, k, kind)
            tex = dr.select(acc, tx, tex)
            clip = dr.select(acc, cl, clip)
            aux = dr.select(acc, ax, aux)
            # an accepted exact surface is the nearest thing left; so is an accepted sphere or
            # cylinder whose proxy holds nothing but listed neighbours (tested after the
            # loop); anything else: go on
            done = exact
            if has_stop:
                sc = prox & ((k == K_SPHERE) | (k == K_CYL))
                u = dr.select(k == K_CYL, ax + nb_cyl, ax)
                done = done | (sc & (gather(mi.UInt32, T["in_stop"], u, acc & sc) != 0))
            step = self._eps(p)
            cont = valid & NOT(acc & done) & (it < MAX_SKIPS)
            oc = dr.select(cont, p + d * step, oc)
            tacc = dr.select(cont, t_abs + step, tacc)
            return oc, tacc, cont, best, prim, uv, kind, tex, clip, aux, it + 1

        best0 = dr.full(mi.Float, dr.inf, n)
        kind0 = dr.zeros(mi.UInt32, n)
        tex0 = dr.zeros(mi.UInt32, n)
        clip0 = dr.full(mi.Int32, -1, n)
        aux0 = dr.zeros(mi.UInt32, n)
        oc0, tacc0, live0 = mi.Point3f(o), dr.zeros(mi.Float, n), mi.Bool(active)
        jump = dr.zeros(mi.Bool, n)
        if T.get("has_jl_jump", False):
            # a ray leaving an opaque sphere outward starts at the edge of its reach (as
            # shadow rays do, see _shadow_jump): what lies before, and every sphere whose
            # proxy it may start in, is in the proxy-overlap list (compiler: jl_jump); the
            # nearest of those is the search's first bound
            te, jump = self._reach_exit(o, d, self_sph, self_out, active, table="jl_jump")
            best0, kind0, tex0, clip0, aux0 = self._neighbours_first(
                o, d, self_sph, jump, best0, kind0, tex0, clip0, aux0,
                self_sph, self_out, table="jl")
            near = jump & (best0 < te)           # the nearest surface: nothing to search
            live0 &= NOT(near)
            oc0 = dr.select(jump & NOT(near), o + d * te, oc0)
            tacc0 = dr.select(jump & NOT(near), te, tacc0)
        if self.t.get("has_neighbours", False):
            best0, kind0, tex0, clip0, aux0 = self._neighbours_first(
                o, d, self_sph, active & NOT(jump), best0, kind0, tex0, clip0, aux0)
        state = (oc0, tacc0, live0,
                 best0, dr.zeros(mi.UInt32, n), dr.zeros(mi.Point2f, n),
                 kind0, tex0, clip0, aux0, dr.zeros(mi.UInt32, n))
        state = dr.while_loop(state, cond, body, label="tachyon_closest")
        _, _, _, t_hit, prim, uv, kind, tex, clip, aux, _ = state
        found = t_hit < dr.inf
        if has_stop and T.get("has_inner", False):
            # the search stopped on a sphere / cylinder: a nearer surface can only be one
            # of its listed neighbours
            sc = found & ((kind == K_SPHERE) | (kind == K_CYL))
            u = dr.select(kind == K_CYL, aux + nb_cyl, aux)
            post = sc & (gather(mi.UInt32, T["in_stop"], u, sc) != 0)
            owner = dr.select(kind == K_CYL, aux | CYL_SELF, aux)
            t_hit, kind, tex, clip, aux = self._neighbours_first(
                o, d, owner, post, t_hit, kind, tex, clip, aux, self_sph, self_out, table="in")
        return t_hit, prim, uv, kind, tex, clip, aux, found

    def _closest_rest(self, o, d, active, self_sph, self_out, t_hit, prim, uv, kind, tex, aux, found):
        """What no search structure holds: lights' RAD spheres, planes, infinite cylinders
        and volume boxes, tested analytically against the nearest hit so far."""
        clip = dr.full(mi.Int32, -1, dr.width(d))
        # lights' RAD spheres: few, tested analytically (a Mitsuba sphere shape costs every
        # traversal that passes near it, and a shadow ray, which ends at the light's centre
        # inside its sphere, would meet it once more)
        for j, (lc, lr) in enumerate(self.light_sphere_geo):
            f = o - lc
            b = -dr.dot(f, d)
            disc = lr * lr - dr.squared_norm(f + b * d)
            tl = b - dr.sqrt(dr.maximum(disc, 0.0))
            # not seen from inside (as in Tachyon: its light spheres are drawn from outside)
            ok = active & (disc > 0) & (dr.squared_norm(f) >= lr * lr) & (tl > 0) & (tl < t_hit)
            t_hit = dr.select(ok, tl, t_hit)
            kind = dr.select(ok, mi.UInt32(K_LIGHT), kind)
            tex = dr.select(ok, mi.UInt32(0), tex)
            aux = dr.select(ok, mi.UInt32(j), aux)
            found = found | ok
        # analytic planes and infinite cylinders (exact horizons, spec §7.2)
        if self.planes or self.icyls:
            ta, ia = self._analytic(o, d, t_hit, active, self_sph, self_out)
            use_a, t_hit, kind, tex, clip = self._take_analytic(ta, ia, active, t_hit, kind, tex, clip)
            found = found | use_a
        # SCALARVOL boxes: analytic slabs (spec §9.2); kinds 200 + i
        for i, vm in enumerate(self.volumes):
            vh, vt = vm.first_hit(o, d, active)
            use = active & vh & (vt < t_hit)
            found = found | use
            t_hit = dr.select(use, vt, t_hit)
            kind = dr.select(use, mi.UInt32(200 + i), kind)
        self._hit_g = prim
        return found & active, t_hit, uv, kind, tex, aux

    # ------------------------------------------------------------ normals
    def surface(self, p64, d, uv, kind, aux, active):
        """Hit point, shading normal N (facing the ray, or per §7.3 for STRI), the geometric
        normal Ng facing the ray (used to offset spawned rays), the outward normal of a
        sphere or cylinder, and the hit point and shading normal in double (spheres are
        snapped and shaded in double: see :meth:`refine_t`)."""
        p = mi.Point3f(p64)
        n = dr.width(d)
        N64 = None
        N = dr.zeros(mi.Vector3f, n)
        Ng = dr.zeros(mi.Vector3f, n)
        out = dr.zeros(mi.Vector3f, n)           # outward sphere normal (self-hit rules)
        T = self.t
        if T.get("has_spheres", False):
            m = active & (kind == K_SPHERE)
            c64 = gather(mi.Point3d, T["sphere_center64"], aux, m)
            rad64 = gather(mi.Float64, T["sphere_radius64"], aux, m)
            v64 = (p64 - c64) / dr.sqrt(dr.squared_norm(p64 - c64))
            v = mi.Vector3f(v64)
            N = dr.select(m, v, N)
            out = dr.select(m, v, out)
            # on the sphere exactly, in double
            p64 = dr.select(m, c64 + v64 * rad64, p64)
            p = mi.Point3f(p64)
            d64 = mi.Vector3d(d)
            N64 = (m, dr.select(dr.dot(v64, d64) > 0, -v64, v64))
        if T.get("has_tris", False):
            m = active & ((kind == K_TRI) | (kind == K_STRI) | (kind == K_VCSTRI))
            g = gather(mi.Vector3f, T["tri_ng"], aux, m)
            Ng = dr.select(m, g, Ng)
            N = dr.select(m, g, N)
            ms = m & (kind != K_TRI)
            n0 = gather(mi.Vector3f, T["tri_n"], aux * 3 + 0, ms)
            n1 = gather(mi.Vector3f, T["tri_n"], aux * 3 + 1, ms)
            n2 = gather(mi.Vector3f, T["tri_n"], aux * 3 + 2, ms)
            b1, b2 = uv.x, uv.y
            ni = n0 * (1.0 - b1 - b2) + n1 * b1 + n2 * b2
            ln = dr.norm(ni)
            ni = dr.select(ln > 0, div(ni, ln), g)
            fix = self.settings.normal_fixup
            if fix == "flip":
                neg = dr.dot(g, d) < 0
            elif fix == "guess":
                neg = dr.dot(ni, d) > 0
            else:
                neg = dr.dot(g, d) > 0
            ni = dr.select(neg, -ni, ni)
            N = dr.select(ms, ni, N)
        if T.get("has_cyls", False):
            m = active & (kind == K_CYL)
            b = gather(mi.Point3f, T["cyl_base"], aux, m)
            a = gather(mi.Vector3f, T["cyl_axis"], aux, m)
            q = p - b
            v = dr.normalize(q - dr.dot(q, a) * a)
            N = dr.select(m, v, N)
            out = dr.select(m, v, out)
        if T.get("has_boxes", False):
            m = active & (kind == K_BOX)
            lo = gather(mi.Point3d, T["box_min64"], aux, m)
            hi = gather(mi.Point3d, T["box_max64"], aux, m)
            q = p64 - 0.5 * (lo + hi)
            aq = dr.abs(q)
            mx = dr.maximum(aq.x, dr.maximum(aq.y, aq.z))
            # the axis of the largest component of p - centre (diagonal on exact ties, §7.2);
            # in double, where the ties along the faces' diagonals fall as in Tachyon
            v = mi.Vector3f(mi.Vector3d(dr.select(aq.x == mx, dr.sign(q.x), 0.0),
                                        dr.select(aq.y == mx, dr.sign(q.y), 0.0),
                                        dr.select(aq.z == mx, dr.sign(q.z), 0.0)))
            N = dr.select(m, dr.normalize(v), N)
            out = dr.select(m, dr.normalize(v), out)
        if T.get("has_rings", False):
            m = active & (kind == K_RING)
            v = gather(mi.Vector3f, T["ring_normal"], aux, m)
            N = dr.select(m, v, N)
        P = len(self.planes)
        for i, pl in enumerate(self.planes):
            m = active & (kind == 100 + i)
            N = dr.select(m, _v3(pl.normal), N)
        for j, cy in enumerate(self.icyls):
            m = active & (kind == 100 + P + j)
            a = _v3(cy.axis)
            q = p - self.icyl_center[j]
            v = dr.normalize(q - dr.dot(q, a) * a)
            N = dr.select(m, v, N)
            out = dr.select(m, v, out)
        is_tri = (kind == K_TRI) | (kind == K_STRI) | (kind == K_VCSTRI)
        # every surface is two-sided: face the ray (STRI keeps the §7.3 rule)
        N = dr.select(NOT((kind == K_STRI) | (kind == K_VCSTRI)) & (dr.dot(N, d) > 0), -N, N)
        Ng = dr.select(is_tri, Ng, N)
        Ng = dr.select(dr.dot(Ng, d) > 0, -Ng, Ng)
        N64f = mi.Vector3d(N)
        if N64 is not None:
            N64f = dr.select(N64[0], N64[1], N64f)
        return p, N, Ng, out, p64, N64f

    # ------------------------------------------------------------ shadows
    def shadow(self, scene, p, Ng, L, dist, self_sph, self_out, active, exact_self=False):
        """(visible, filter) for a shadow ray from p toward a light (spec §6.1, §6.5):
        opaque hits block, transparent ones multiply by (1 - opacity) at every crossing,
        light spheres are ignored (they are not in the Mitsuba scene)."""
        n = dr.width(p)
        filtering = bool(self.settings.shadow_filter)
        side = dr.sign(dr.dot(Ng, L))
        # a shadow ray leaving a sphere starts a spawn offset off it all the same: a sphere
        # that is an exact Mitsuba shape (big or transparent ones) would meet it again at
        # t ≈ 0 about half the time, one more traversal (820spheres: 1.44 → 1.12 traversals
        # per shadow ray); proxied spheres mostly jump past their proxy anyway
        on_sphere = ((self_sph >> 30) == 0) & (self_sph != NO_SPHERE)
        o0 = p + Ng * (side * dr.select(exact_self & NOT(on_sphere), 0.0, self._eps(p)))
        opac = self.bsdf.opacity
        has_clip = len(self.clip_planes) > 0
        has_sph = self.t.get("has_spheres", False)
        has_cyl = self.t.get("has_cyls", False)
        has_box = self.t.get("has_boxes", False)
        starts_on_flat = ((self_sph >> 30) == 3) & (self_sph != NO_SPHERE)
        grid = self.grid is not None
        alone = grid and self.grid["alone"]       # nothing but spheres in bounded geometry
        if grid:
            # the spheres through their grid; what remains for the loop below is the mesh's
            # (none where spheres are alone) and the analytic surfaces
            g_blocked, g_atten = self._grid_shadow(p, L, dist, self_sph, self_out, active, filtering)
            if alone and not (self.planes or self.icyls or self.volumes):
                return active & NOT(g_blocked), g_atten
            has_sph = False

        def cond(o, tacc, atten, blocked, live, it, last_k, last_ax, last_root):
            return live

        def body(o, tacc, atten, blocked, live, it, last_k, last_ax, last_root):
            if alone:                    # (the Mitsuba scene holds no shapes)
                valid = dr.zeros(mi.Bool, n)
                t = dr.full(mi.Float, dr.inf, n)
                k, tx = dr.full(mi.UInt32, K_LIGHT, n), dr.zeros(mi.UInt32, n)
                cl, ax, gid = dr.full(mi.Int32, -1, n), dr.zeros(mi.UInt32, n), dr.zeros(mi.UInt32, n)
            else:
                pi = scene.ray_intersect_preliminary(_segment(o, L, dr.maximum(dist - tacc, 0.0)),
                                                     coherent=False, active=live)
                valid = live & pi.is_valid()
                t = dr.select(valid, pi.t, dr.inf)
                k, tx, cl, ax, gid = self._prim(pi, valid)
            flat_k = (k != K_SPHERE) & (k != K_CYL) & (k != K_BOX)
            own_flat = valid & ((gid | FLAT_SELF) == self_sph) & flat_k
            # coplanar neighbours at t ≈ 0 (see closest_hit)
            own_flat |= valid & flat_k & starts_on_flat & (tacc + t < self._eps(p))
            if self.planes or self.icyls:
                ta, ia = self._analytic(o, L, dr.minimum(t, dist - tacc), live, self_sph, self_out)
                use_a, t, k, tx, cl = self._take_analytic(ta, ia, live, t, k, tx, cl)
                valid = valid | use_a
            valid &= tacc + t < dist
            q = o + t * L
            prox = valid & ((k == K_SPHERE) | (k == K_CYL) | (k == K_BOX))
            real = valid & NOT(prox)
            prox_open = dr.zeros(mi.Bool, n)
            if has_sph or has_cyl or has_box:
                # a proxy face: does the ray really cross this sphere / cylinder before the
                # light, and is some crossing not clipped away?
                r0, r1 = self._proxy_roots(p, L, k, ax, self_sph, self_out, prox)
                real |= prox & (dr.minimum(r0, r1) < dist)
                u0 = self._unclipped(p, L, r0, cl, prox)
                u1 = self._unclipped(p, L, r1, cl, prox)
                prox_open = prox & NOT(dr.minimum(u0, u1) < dist)
                q = dr.select(prox, p + dr.minimum(r0, r1) * L, q)
                # which crossing this face stands for; a grazing ray's next search can meet
                # the same surface again a step on (Mitsuba's sphere, measured on transtest:
                # one exit counted three times), and a crossing filters once
                root = dr.select(dr.abs(tacc + t - r1) < dr.abs(tacc + t - r0), mi.UInt32(1), mi.UInt32(0))
                again = prox & (k == last_k) & (ax == last_ax) & (root == last_root)
                real &= NOT(again)
                seen = prox & real
                last_k = dr.select(seen, k, last_k)
                last_ax = dr.select(seen, ax, last_ax)
                last_root = dr.select(seen, root, last_root)
            op = gather(mi.Float, opac, tx, real)
            hole = self._ring_reject(q, k, ax, real & (k < 100))
            clipped = dr.zeros(mi.Bool, n)
            if has_clip:
                clipped = real & NOT(prox) & (cl >= 0) & self._clipped(q, cl, real & NOT(prox) & (cl >= 0))
                clipped |= real & prox_open
            passing = hole | (own_flat & (k < 100))
            opaque = real & NOT(passing) & (op >= OPAQUE)
            blocked = blocked | (opaque & NOT(clipped))
            if filtering:
                # a volume box blocks all direct light behind it (spec §9.2)
                for vm in self.volumes:
                    blocked = blocked | (live & vm.shadow_blocked(o, L, dist - tacc, live))
            transp = real & NOT(passing) & (op < OPAQUE)
            if filtering:
                # the opacity test comes before the clip test (spec §3.8 quirk)
                atten = dr.select(transp, atten * (1.0 - op), atten)
                if self.t.get("has_dup_filter", False):
                    # identical transparent copies dropped by the compiler filter here too
                    mt = transp & (k < 100)
                    atten = dr.select(mt, atten * gather(mi.Float, self.t["dup_filter"], gid, mt), atten)
            pf = o + t * L
            step = self._eps(pf)
            live = valid & NOT(blocked) & (it < 4 * MAX_SKIPS)
            o = dr.select(live, pf + L * step, o)
            tacc = dr.select(live, tacc + t + step, tacc)
            return o, tacc, atten, blocked, live, it + 1, last_k, last_ax, last_root

        tacc0 = dr.zeros(mi.Float, n)
        blocked0 = g_blocked if grid else dr.zeros(mi.Bool, n)
        if self._core_now:
            # a ray that passes a point inside an opaque solid is blocked (compile/shadow_core):
            # one any-hit query instead of the face-by-face search; only from origins within
            # twice the extent the core's margins were made for (a plane's point near the
            # horizon, 10⁵ away, rounds by more than they allow)
            near = active & NOT(blocked0) & (dr.max(dr.abs(o0)) <= self.core_reach)
            blocked0 = blocked0 | (near & self.core_scene.ray_test(_segment(o0, L, dist * (1.0 - 1e-5)), near))
        search = active & NOT(blocked0)
        if self.t.get("has_in_jump", False) and not self.volumes:
            o0, tacc0, jumped = self._shadow_jump(p, L, dist, self_sph, self_out, search, o0)
            blocked0 |= jumped
        none = dr.full(mi.UInt32, 0xFFFFFFFF, n)
        state = (mi.Point3f(o0), tacc0, g_atten if grid else dr.full(mi.Float, 1.0, n), blocked0,
                 search & NOT(blocked0), dr.zeros(mi.UInt32, n), none, none, none)
        _, _, atten, blocked, *_ = dr.while_loop(state, cond, body, label="tachyon_shadow")
        return active & NOT(blocked), atten

    def _reach_exit(self, o, d, self_sph, self_out, active, table="in_jump"):
        """(distance, eligible): where a ray leaving sphere A outward leaves the ball of A's
        proxy reach, for A flagged in ``table`` by the compiler (``in_jump``: shadow rays,
        ``jl_jump``: closest-hit searches)."""
        T = self.t
        sph = active & ((self_sph >> 30) == 0) & self_out
        A = dr.select(sph, self_sph, 0)
        sph &= gather(mi.UInt32, T[table], A, sph) != 0
        c = gather(mi.Point3f, T["sphere_center"], A, sph)
        R = gather(mi.Float, T["sphere_reach"], A, sph)
        f = o - c
        b = dr.dot(f, d)
        te = -b + dr.sqrt(dr.maximum(b * b - (dr.squared_norm(f) - R * R), 0.0))
        return te, sph & (te > 0)

    def _shadow_jump(self, p, L, dist, self_sph, self_out, active, o0):
        """Start a shadow ray that leaves an opaque sphere A outward at the edge of A's reach
        (its proxy's bounding sphere) instead of on A: the first traversal would only find
        A's own proxy face. Every surface the skipped segment can meet is in A's inner list
        (compiler: ``in_jump``), tested here analytically (all of them cast shadows), and no
        plane or infinite cylinder may cross it (else the ray starts on A as usual).
        Returns (origin, distance travelled, blocked)."""
        te, jump = self._reach_exit(p, L, self_sph, self_out, active)
        jump &= te < dist
        if self.planes or self.icyls:
            ta, ia = self._analytic(p, L, te, jump, self_sph, self_out)
            jump &= ia < 0
        # A's listed neighbours over (0, te): the nearest root that is not clipped away
        t_hit, _, _, _, _ = self._neighbours_first(
            p, L, self_sph, jump, te, dr.zeros(mi.UInt32, dr.width(p)), dr.zeros(mi.UInt32, dr.width(p)),
            dr.full(mi.Int32, -1, dr.width(p)), dr.zeros(mi.UInt32, dr.width(p)),
            self_sph, self_out, table="in", both_roots=True)
        blocked = jump & (t_hit < te)
        o = dr.select(jump & NOT(blocked), p + L * te, o0)
        return o, dr.select(jump, te, 0.0), blocked

    # ------------------------------------------------------------ background, fog
    def background_of(self, o, d):
        g = self.settings.gradient
        if g is None:
            return dr.zeros(mi.Color3f, dr.width(d)) + self.background
        U = _v3(g.updir)
        if g.kind == "sky_ortho_plane":
            x = dr.dot(o + self.origin32, U)
        else:
            x = dr.dot(d, U)
        v = dr.clip((x - g.bottomval) / (g.topval - g.bottomval), 0.0, 1.0)
        return v * mi.Color3f(*g.topcolor) + (1.0 - v) * mi.Color3f(*g.bottomcolor)

    def fog_factor(self, r):
        f = self.settings.fog
        if f.mode == "linear":
            x = (f.end - r) / (f.end - f.start) if f.end != f.start else dr.select(r < f.end, 1.0, 0.0)
        elif f.mode == "exp":
            x = dr.exp(-self.fog_density * (r - f.start))
        elif f.mode == "exp2":
            e = self.fog_density * (r - f.start)
            x = dr.exp(-e * e)
        else:
            return None
        return dr.clip(x, 0.0, 1.0)

    def miss_color(self, bg):
        """The colour of a ray that meets nothing, from its background ``bg`` (spec §6.7:
        non-VMD fog blends in the fog colour at infinite distance)."""
        S = self.settings
        if S.fog.mode != "off" and not S.fog_vmd and S.shader_mode != "low":
            f_inf = self.fog_factor(mi.Float(FHUGE))
            return f_inf * bg + (1.0 - f_inf) * self.fog_color
        return bg

    def _background_fill(self, spp):
        """What ``spp`` samples that all miss add to a pixel (a Color3f of width 1): the same
        float32 sum the traced samples would make (its addends are equal, so their order is
        not), in Dr.Jit so that gradients reach the background and fog colours."""
        if self.settings.shader_mode == "lowest":
            return dr.zeros(mi.Color3f, 1)
        c = self.miss_color(dr.zeros(mi.Color3f, 1) + self.background)
        total = dr.zeros(mi.Color3f, 1)
        for _ in range(int(spp)):
            total = total + c
        dr.eval(total)              # its own tiny kernel: spp additions, not per pixel
        return total

    # ------------------------------------------------------------ shading
    def highlight(self, N, L, d, e):
        mode = self.settings.highlight
        if mode == "null":
            return mi.Float(0.0)
        if mode == "phong":
            R = dr.normalize(2.0 * dr.dot(N, L) * N - L)
            x = -dr.dot(d, R)
            return dr.select(x > 0, dr.power(dr.maximum(x, 1e-30), e), 0.0)
        H = L - d
        nh = dr.dot(N, H)
        h = div(nh, dr.norm(H))
        if mode == "blinn_fast":
            return dr.select(h > 0, div(h, e - e * h + h), 0.0)
        return dr.select(nh > MINCONTRIB, dr.power(dr.maximum(h, 1e-30), e), 0.0)

    def _light_at(self, li, p, pick=None):
        """(colour, unit direction toward it, distance, attenuation × spot factor) of light
        ``li`` at p (spec §6.2). ``li`` a Python int: that light's own code. With ``pick``
        (a function of per-light values → the current light's, see :meth:`_lights_loop`),
        ``li`` is the list of lights and the code covers every kind among them."""
        n = dr.width(p)
        lights = [self.lights[li]] if pick is None else self.lights
        one = (lambda vals: vals[0]) if pick is None else pick
        idx = [li] if pick is None else range(len(lights))
        lc = one([self.light_color[i] for i in idx])
        pos = one([self.light_pos[i] for i in idx])
        kinds = {l.kind for l in lights}
        if kinds == {"directional"}:
            return lc, dr.zeros(mi.Vector3f, n) - dr.normalize(pos), mi.Float(dr.inf), mi.Float(1.0)
        Lv = pos - p
        ln = dr.norm(Lv)
        L = div(Lv, ln)
        dist = ln + 1e-9
        att = mi.Float(1.0)
        if any(l.atten is not None for l in lights):
            k = [l.atten if l.atten is not None else (1.0, 0.0, 0.0) for l in lights]
            kc, kl, kq = (one([mi.Float(a[j]) for a in k]) for j in range(3))
            a_ = div(1.0, kc + (kl + kq * dist) * dist)
            att = a_ if pick is None else dr.select(one([mi.Bool(l.atten is not None) for l in lights]), a_, att)
        if any(l.spot_dir is not None for l in lights):
            sp = [l for l in lights if l.spot_dir is not None][0]
            # unit in double, then rounded: a literal's dr.normalize would be folded while
            # tracing in one form and computed in the kernel in the other (1 ulp apart)
            unit = lambda v: np.asarray(v, np.float64) / np.linalg.norm(np.asarray(v, np.float64))
            sd = one([_v3(unit(l.spot_dir if l.spot_dir is not None else sp.spot_dir)) for l in lights])
            s0 = one([mi.Float(l.spot_start if l.spot_dir is not None else sp.spot_start) for l in lights])
            s1 = one([mi.Float(l.spot_end if l.spot_dir is not None else sp.spot_end) for l in lights])
            # 1 / width in double, then rounded: the same number whichever form runs (a
            # division by a literal and by a selected value may round apart)
            inv_w = one([mi.Float(1.0 / (l.spot_end - l.spot_start) if l.spot_dir is not None and
                                  l.spot_end != l.spot_start else 1.0) for l in lights])
            gam = dr.acos(dr.clip(-dr.dot(sd, L), -1.0, 1.0))
            flat = one([mi.Bool(l.spot_dir is not None and l.spot_end == l.spot_start) for l in lights])
            ramp = dr.select(flat, 0.0, 1.0 - (gam - s0) * inv_w)
            spot = dr.select(gam <= s0, 1.0, dr.select(gam > s1, 0.0, ramp))
            has = one([mi.Bool(l.spot_dir is not None) for l in lights])
            att = dr.select(has, att * spot, att)
        if "directional" in kinds:
            is_dir = one([mi.Bool(l.kind == "directional") for l in lights])
            L = dr.select(is_dir, dr.zeros(mi.Vector3f, n) - dr.normalize(pos), L)
            ln = dr.select(is_dir, dr.inf, ln)
            att = dr.select(is_dir, 1.0, att)
        return lc, L, ln, att

    def _one_light(self, scene, sh, D, Ph, lc, L, dist, att):
        """Add one light's diffuse term and highlight (``sh``: the shading inputs)."""
        p, N, Ng, d, C, gate, want_ph, metal, e, phong, shadows, self_sph, out, exact_self = sh
        I = self.light_scale * dr.dot(N, L) * att
        lit = gate & (I > MINCONTRIB)
        if shadows:
            vis, filt = self.shadow(scene, p, Ng, L, dist, self_sph, dr.dot(out, L) > 0, lit,
                                    exact_self)
            lit = vis
            I = I * filt
        D = dr.select(lit, D + lc * I, D)
        if self.settings.highlight == "null":
            # no highlight: Ph stays the literal 0 (a loop variable that never changes must
            # not look as if it did)
            return D, Ph
        h = self.light_scale * self.highlight(N, L, d, e)
        ph_col = dr.select(metal, C, lc)
        Ph = dr.select(lit & want_ph, Ph + h * phong * ph_col, Ph)
        return D, Ph

    def _lights_loop(self, scene, sh, D, Ph):
        """Every light in one symbolic loop: its body, the shadow search above all, is traced
        and compiled once instead of once per light (lattice.dat's six lights had made each
        level's kernel 6362 operations and cost ~7 ms of tracing a level). The lights keep
        their order, so the sums are those of the unrolled form."""
        nl = len(self.lights)

        def cond(li, D, Ph):
            return li < nl

        def body(li, D, Ph):
            def pick(vals):
                r = vals[-1]
                for j in range(len(vals) - 2, -1, -1):
                    r = dr.select(li == j, vals[j], r)
                return r
            lc, L, dist, att = self._light_at(None, sh[0], pick)
            D, Ph = self._one_light(scene, sh, D, Ph, lc, L, dist, att)
            return li + 1, D, Ph

        _, D, Ph = dr.while_loop((mi.UInt32(0), D, Ph), cond, body, label="tachyon_lights")
        return D, Ph

    def direct(self, scene, p, N, Ng, d, C, row, self_sph, out, active, rng=None, exact_self=False):
        """Σ over lights of the diffuse term D and the highlight Ph (spec §6.1–§6.3)."""
        n = dr.width(p)
        D = dr.zeros(mi.Color3f, n)
        Ph = dr.zeros(mi.Color3f, n)
        kd, phong, e = row["diffuse"], row["phong"], row["phong_size"]
        gate = active & ((kd > MINCONTRIB) | (phong > MINCONTRIB))
        want_ph = gate & (phong > MINCONTRIB)
        metal = row["metal"] > 0.5
        shadows = self.settings.shader_mode == "full"
        sh = (p, N, Ng, d, C, gate, want_ph, metal, e, phong, shadows, self_sph, out, exact_self)
        if len(self.lights) > 1 and not backend.scalar() and dr.flag(dr.JitFlag.SymbolicLoops):
            D, Ph = self._lights_loop(scene, sh, D, Ph)
        else:
            for li in range(len(self.lights)):
                lc, L, dist, att = self._light_at(li, p)
                D, Ph = self._one_light(scene, sh, D, Ph, lc, L, dist, att)
        if self.ao is not None and shadows:
            # ambient occlusion adds to D, so Kd, C and the outline scale it (spec §6.6)
            D = D + self.ao.evaluate(self, scene, p, N, Ng, self_sph, out, rng, gate)
        return D, Ph

    # ------------------------------------------------------------ one wavefront level
    def refine_t(self, o64, d64, t, kind, aux, found):
        """The hit distance in double for spheres and planes (Tachyon computes in double; a
        sky sphere of radius 2·10⁶ needs it for its texture), the float32 one elsewhere."""
        t64 = mi.Float64(t)
        if self.t.get("has_spheres", False):
            m = found & (kind == K_SPHERE)
            c = gather(mi.Point3d, self.t["sphere_center64"], aux, m)
            r = gather(mi.Float64, self.t["sphere_radius64"], aux, m)
            r0, r1, disc = _sphere_roots(o64 - c, d64, r)
            tt = mi.Float64(t)
            # the root the float32 search chose
            pick = dr.select(dr.abs(r0 - tt) <= dr.abs(r1 - tt), r0, r1)
            t64 = dr.select(m & (disc >= 0), pick, t64)
        if self.t.get("has_boxes", False):
            m = found & (kind == K_BOX)
            lo = gather(mi.Point3d, self.t["box_min64"], aux, m)
            hi = gather(mi.Point3d, self.t["box_max64"], aux, m)
            t_near, t_far, hit = _slab_roots(o64, d64, lo, hi)
            tt = mi.Float64(t)
            pick = dr.select(dr.abs(t_near - tt) <= dr.abs(t_far - tt), t_near, t_far)
            t64 = dr.select(m & hit, pick, t64)
        for i, pl in enumerate(self.planes):
            m = found & (kind == 100 + i)
            nrm = mi.Vector3d(*[float(x) for x in pl.normal])
            t64 = dr.select(m, div(self.plane_dist64[i] - dr.dot(nrm, o64), dr.dot(nrm, d64)), t64)
        return t64

    def level(self, scene, w, o, d, depth, tc, optic, ssph, sout, o64, d64, primary, image, pix):
        """Shade one wavefront; returns the children's state (or None)."""
        S = self.settings
        n = dr.width(d)
        active = dr.full(mi.Bool, True, n)
        found, t, uv, kind, tex, aux = self.closest_hit(scene, o, d, ssph, sout, active, (o64, d64))
        miss = NOT(found)
        if self._coverage is not None:
            # alpha: the share of a pixel's primary rays that hit something
            if backend.scalar():
                self._coverage[pix] += 1.0 if (found and primary) else 0.0
            else:
                dr.scatter_reduce(dr.ReduceOp.Add, self._coverage, dr.select(found, 1.0, 0.0), pix, primary,
                                  mode=self._add_mode)
        L = dr.zeros(mi.Color3f, n)

        mode = S.shader_mode
        if mode == "lowest":
            L = dr.select(found, mi.Color3f(1.0), mi.Color3f(0.0))
            self._add(image, pix, w * L, active)
            return None

        bg = self.background_of(o, d)
        fog_on = S.fog.mode != "off"
        miss_col = self.miss_color(bg)
        L = dr.select(miss, miss_col, L)

        hit = found
        t64 = self.refine_t(o64, d64, t, kind, aux, hit)
        p, N, Ng, out, p64, N64 = self.surface(o64 + t64 * d64, d, uv, kind, aux, hit)
        my_sph = dr.select(kind == K_SPHERE, aux,
                           dr.select(kind == K_CYL, aux | CYL_SELF, mi.UInt32(NO_SPHERE)))
        is_analytic = (kind >= 100) & (kind < 200)
        my_sph = dr.select(is_analytic, (kind - 100) | ANALYTIC_SELF, my_sph)
        is_flat = (kind == K_TRI) | (kind == K_STRI) | (kind == K_VCSTRI) | (kind == K_BOX) | (kind == K_RING)
        my_sph = dr.select(hit & is_flat, self._hit_g | FLAT_SELF, my_sph)
        row = self.bsdf.row(tex, hit)
        is_light = hit & (kind == K_LIGHT)
        if self.light_spheres:
            lcol = gather(mi.Color3f, self.t["light_sphere_color"], aux, is_light)
            L = dr.select(is_light, lcol, L)
        surf = hit & NOT(is_light)
        is_vol = hit & (kind >= 200)
        vcol = dr.zeros(mi.Color3f, n)
        vsum = dr.zeros(mi.Float, n)
        if self.volumes:
            surf &= NOT(is_vol)
            for i, vm in enumerate(self.volumes):
                m = is_vol & (kind == 200 + i)
                _, _, col, sm = vm.shade(o, d, m)
                vcol = dr.select(m, col, vcol)
                vsum = dr.select(m, sm, vsum)

        # texture colour (spec §8); VCSTRI colours replace it
        slot = gather(mi.UInt32, self.t["slot"], tex, surf)
        C = self.bsdf.texture_color(tex, slot, p64 + self.origin64,
                                    optic + t, row["color"], surf)
        if self.t.get("has_vcstri", False):
            mv = surf & (kind == K_VCSTRI)
            c0 = gather(mi.Color3f, self.t["tri_c"], aux * 3 + 0, mv)
            c1 = gather(mi.Color3f, self.t["tri_c"], aux * 3 + 1, mv)
            c2 = gather(mi.Color3f, self.t["tri_c"], aux * 3 + 2, mv)
            C = dr.select(mv, c0 * (1.0 - uv.x - uv.y) + c1 * uv.x + c2 * uv.y, C)

        if mode == "low":
            L = dr.select(surf, C, L)
            self._add(image, pix, w * L, active)
            return None

        opac = row["opacity"]
        skip = surf & (opac < 1.0) & (tc < 1)        # transparency budget spent: pass through
        shade = surf & NOT(skip)

        state = dr.opaque(mi.UInt64, (0x2545F4914F6CDD1D + 65537 * self._level + 1000003 * self._seed) % 2 ** 64)
        rng = backend.rng(n, state, self._lane if backend.scalar() else 0)
        # opaque spheres and cylinders are found through proxies and exclude themselves
        # analytically, so rays leaving them need no offset (an offset perturbs deep mirror
        # chains far more than float32 rounding); Mitsuba's own sphere shapes keep one
        exact_self = (my_sph != NO_SPHERE) & (row["opacity"] >= OPAQUE)
        exact_self |= is_analytic | is_flat
        D, Ph = self.direct(scene, p, N, Ng, d, C, row, my_sph, out, shade, rng, exact_self)
        ndd = dr.dot(N, d)
        o_fac = mi.Float(1.0)
        if self.t.get("has_outline", False):
            q = 1.0 - ndd * ndd
            edge = 1.0 - dr.power(dr.maximum(q, 0.0), (1.0 - row["outline_width"]) * 32.0)
            o_fac = dr.select(row["outline"] > 0, (1.0 - row["outline"]) + edge * row["outline"], 1.0)
        c_loc = C * (row["diffuse"] * o_fac * D + row["ambient"]) + Ph

        ks = row["specular"]
        want_r = shade & (ks > MINCONTRIB)
        want_t = shade & (opac < 1.0 - MINCONTRIB)
        alpha = opac
        r3d = S.trans_raster3d
        if r3d or self.t.get("has_r3d", False):
            a3 = 0.25 * dr.square(1.0 + dr.cos(math.pi * (1.0 - opac) * ndd))
            use = (row["r3d"] > 0.5) if not r3d else mi.Bool(True)
            alpha = dr.select(use, a3, opac)
        vmd = dr.select(want_t, alpha, 1.0) if S.trans_vmd else mi.Float(1.0)

        # fog for this segment (spec §6.7): local + children are blended with the fog colour
        f = mi.Float(1.0)
        if fog_on:
            r = t
            if S.fog_vmd:
                r = dr.select(primary, t * dr.dot(d, _v3(self.cam.view)), t)
            f = self.fog_factor(r)
            L = dr.select(shade | is_vol, (1.0 - f) * self.fog_color, L)
        L = dr.select(shade, L + f * vmd * c_loc, L)
        if self.volumes:
            # the march's colour, then what is behind with weight 1 - sum (spec §9.2)
            L = dr.select(is_vol, L + f * vcol, L)

        last = depth <= 1
        w_r = f * vmd * ks
        w_t = f * (1.0 - alpha)
        w_t = dr.select(skip, 1.0, w_t)
        do_t = want_t | skip
        if self.volumes:
            do_t = do_t | (is_vol & (vsum < 1.0))
            w_t = dr.select(is_vol, f * (1.0 - vsum), w_t)
        # truncated branches return the unscaled background (spec §6.1) — of the ray that
        # hit this surface, not of the child it would have spawned (checked with tachyon-nox
        # on gradient backgrounds)
        trunc = dr.zeros(mi.Color3f, n)
        bg_in = bg
        trunc = dr.select(want_r & last, trunc + f * vmd * bg_in, trunc)
        wt_trunc = dr.select(skip, 1.0, f)
        trunc = dr.select(do_t & last, trunc + wt_trunc * bg_in, trunc)
        L = L + trunc
        self._add(image, pix, w * L, active)

        # children
        cut = self.weight_cutoff
        # (a ray's weight is one number: every factor of it is grey, spec §6.1)
        spawn_r = want_r & NOT(last) & (w * w_r >= cut)
        spawn_t = do_t & NOT(last) & (w * w_t >= cut)
        eps = mi.Float64(dr.select(exact_self, 0.0, self._eps(p)))
        Ng64 = mi.Vector3d(Ng)
        # children in double (the float32 rays for the BVH are rounded from them)
        R64 = d64 - 2.0 * dr.dot(d64, N64) * N64
        o_r64 = p64 + Ng64 * eps
        o_t64 = p64 - Ng64 * eps
        if self.volumes:
            o_t64 = dr.select(is_vol, p64 + d64 * eps, o_t64)
        kids = []
        branches = ((spawn_r, o_r64, R64, w * w_r, tc), (spawn_t, o_t64, d64, w * w_t, tc - 1))
        fields = [(m, (ww, mi.Point3f(oo), mi.Vector3f(dd), depth - 1, tcc, optic + t, my_sph,
                       dr.dot(out, mi.Vector3f(dd)) > 0, oo, dd, pix))
                  for m, oo, dd, ww, tcc in branches]
        if backend.scalar():
            return [f for m, f in fields if m]
        # only the branches some texture can take (no mirror branch without a reflective
        # texture, no straight-through one without a transparent texture or a volume); the
        # float32 origin and direction are not stored but rounded again from the double ones
        # where the next level reads them, and the weight is one number, not a grey colour:
        # a level's kernel wrote 54 words a lane, an opaque scene's now 19 (less memory to
        # fault in and to move)
        fields = [mf for mf, need in zip(fields, self._branches) if need]
        # one kernel for the whole level: evaluating the masks alone would make every
        # later gather re-run the intersection and shading from scratch
        tk = time.perf_counter()
        dr.eval(image, [m for m, _ in fields], [_stored(f) for _, f in fields])
        dr.sync_thread()
        self.kernel_s += time.perf_counter() - tk
        for m, f in fields:
            idx = dr.compress(m)
            if dr.width(idx) == 0:
                continue
            kids.append(tuple(None if x is None else _take(x, idx) for x in _stored(f)))
        if not kids:
            return None
        if len(kids) == 1:
            return _restored(kids[0])
        return _restored(tuple(None if a is None else _concat(a, b) for a, b in zip(*kids)))

    def _add(self, image, pix, value, active):
        if backend.scalar():
            if active:
                image[3 * pix:3 * pix + 3] += [value[0], value[1], value[2]]
            return
        for c in range(3):
            dr.scatter_reduce(dr.ReduceOp.Add, image, value[c], pix * 3 + c, active,
                              mode=self._add_mode)

    # ------------------------------------------------------------ whole image
    def _texture_columns(self):
        """The texture table's specular and opacity columns as they are now (read at every
        render: the API may change either)."""
        self.bsdf.sync()
        rows = self.bsdf.rows                   # (the table may end in a pad row)
        return (np.array(dr.detach(self.bsdf.specular))[:rows],
                np.array(dr.detach(self.bsdf.opacity))[:rows])

    def _branches_used(self, spec, opac):
        """(mirror, straight-through): whether any ray can spawn that child (a texture at 0
        spawns no child, so its gradient was 0 there already)."""
        # the same tests as the level's want_r and (want_t | skip)
        return (bool(np.any(spec > MINCONTRIB)), bool(np.any(opac < 1.0)) or bool(self.volumes))

    def _add_mode_for(self, spp):
        """How a level's colours are added to the image. With one camera ray a pixel and at
        most one child a ray, no two lanes of a level add to one pixel: the adds need neither
        atomics nor the per-thread image copies that Dr.Jit's default mode makes, clears and
        sums at every level (balls.dat: 3 ms of 165). Otherwise two lanes may meet (a
        pixel's samples are neighbours; a mirror and a straight-through child of one ray)."""
        if spp == 1 and sum(self._branches) <= 1:
            return dr.ReduceMode.NoConflicts
        return dr.ReduceMode.Auto

    def set_core(self, core, core_scene):
        """Attach the shadow core (:mod:`tachyon2mi.compile.shadow_core`)."""
        self.core, self.core_scene = core, core_scene
        self.core_reach = dr.opaque(mi.Float, 2.0 * float(core.extent))
        self._core_pays = None
        self._core_lights = self._light_positions()

    def _light_positions(self):
        """The point and spot lights' current local positions (the API may move them)."""
        return [np.array([float(dr.slice(self.light_pos[i][k])) for k in range(3)], np.float64)
                for i, l in enumerate(self.lights) if l.kind == "point"]

    def _core_usable(self, opac) -> bool:
        """Whether this render's shadow rays may start with the core's any-hit query: where
        the first render's probe found it pays, and only while its solids are opaque
        (``opac``: the opacity column now) and no light sits inside one (the API can change
        either)."""
        core = self.core
        if core is None or self.core_scene is None or not self.lights:
            return False
        if self._core_pays is None:
            # frames of one structure (a VMD movie, a -camfile path) share the first one's
            # verdict: a verdict that flipped between frames would compile the render's
            # kernels again (the verdict decides speed only, never the image)
            key = (self.cam.width, self.cam.height, len(self.lights), len(core.faces))
            verdict = _CORE_VERDICTS.get(key)
            if verdict is None:
                verdict = self._probe_core()
                if len(_CORE_VERDICTS) > 64:
                    _CORE_VERDICTS.clear()
                _CORE_VERDICTS[key] = verdict
            self._core_pays = verdict
        if not self._core_pays:
            return False
        if not np.all(opac[core.textures] >= OPAQUE):
            return False
        now = self._light_positions()
        if any(not np.array_equal(a, b) for a, b in zip(now, self._core_lights)):
            from ..compile.shadow_core import light_inside
            if any(light_inside(q, core) for q in now):
                return False
        return True

    def _probe_core(self) -> bool:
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
        si = self.core_scene.ray_intersect(mi.Ray3f(o, d))
        hit = si.is_valid()
        n = dr.select(dr.dot(si.n, d) > 0, -si.n, si.n)
        x = si.p + n * self._eps(si.p)
        # every light's shadow ray in one kernel, counted per lane, summed once
        tested = dr.zeros(mi.UInt32, dr.width(d))
        blocked = dr.zeros(mi.UInt32, dr.width(d))
        for i in range(len(self.lights)):
            _, L, dist, _ = self._light_at(i, x)
            lit = hit & (dr.dot(n, L) > 0)
            b = lit & self.core_scene.ray_test(_segment(x, L, dist * (1.0 - 1e-5)), lit)
            tested += dr.select(lit, 1, 0)
            blocked += dr.select(b, 1, 0)
        dr.eval(tested, blocked)
        tested, blocked = int(np.sum(np.array(tested))), int(np.sum(np.array(blocked)))
        self.core_probe = (blocked, tested)
        return tested > 0 and blocked >= CORE_MIN_BLOCKED * tested

    def _mask_array(self, mask):
        """``pixel_mask`` as an ``mi.Bool`` (made once per mask)."""
        hit = getattr(self, "_mask_cache", None)
        if hit is not None and hit[0] is mask:
            return hit[1]
        m = mi.Bool(np.ascontiguousarray(np.asarray(mask, bool).ravel()))
        self._mask_cache = (mask, m)
        return m

    def _trace_order(self, W, H):
        """The pixels to trace (all, or those of ``pixel_mask``) in 4×4 tiles
        (:func:`~.tachyon_camera.tiled_pixels`), as row-major indices (``mi.UInt32``): each
        16-lane packet then holds a square of neighbouring rays, whose camera, mirror and
        shadow rays (toward one light) stay close together through Embree's packet
        traversal, not a strip of one row (kernels: lattice −7 %, dna −5 %, balls −3 %).
        Samples keep their jitter streams (``primary_rays``). Made once per mask."""
        mask = getattr(self, "pixel_mask", None)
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

    def render_image(self, scene, seed=0, spp=None, sample_offset=0):
        """Sum of the samples' colours per pixel (not yet divided), as a flat Float (H·W·3)."""
        if backend.scalar():
            return self._render_image_scalar(scene, seed, spp, sample_offset)
        cam = self.cam
        spp = self.spp if spp is None else int(spp)
        W, H = cam.width, cam.height
        self._coverage = dr.zeros(mi.Float, W * H)
        self.kernel_s = 0.0                     # time spent waiting for the levels' kernels
        mask = getattr(self, "pixel_mask", None)
        if mask is None:
            image = dr.zeros(mi.Float, W * H * 3)
        else:
            # pixels that no geometry's footprint touches are background (compile.coverage)
            tot = self._background_fill(spp)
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
        spec, opac = self._texture_columns()
        self._branches = self._branches_used(spec, opac)
        self._add_mode = self._add_mode_for(spp)
        self._core_now = self._core_usable(opac)
        if self.grid is not None:
            # every sphere opaque now (the API may change that): shadow rays only ask whether
            # some sphere has a root before the light, without reading textures
            self.grid["opaque"] = bool(np.all(opac[self.grid["textures"]] >= OPAQUE))
        pixels = self._trace_order(W, H)
        pix, o, d, o64, d64 = primary_rays(cam, spp, seed, sample_offset, double=True, pixels=pixels)
        n = dr.width(d)
        state = (dr.full(mi.Float, 1.0, n), o, d, dr.full(mi.Int32, self.raydepth, n),
                 dr.full(mi.Int32, self._tc0(), n), dr.zeros(mi.Float, n),
                 dr.full(mi.UInt32, NO_SPHERE, n), dr.zeros(mi.Bool, n), o64, d64, pix)
        primary = True
        levels = 0
        self._seed = int(seed) * 7919 + int(sample_offset)
        while state is not None:
            self._level = levels
            w, o, d, depth, tc, optic, ssph, sout, o64, d64, pix = state
            state = self.level(scene, w, o, d, depth, tc, optic, ssph, sout, o64, d64,
                               mi.Bool(primary), image, pix)
            primary = False
            levels += 1
            dr.eval(image, self._coverage)
            if state is not None:
                dr.eval(_stored(state))
        self.last_levels = levels
        return image

    def _render_image_scalar(self, scene, seed=0, spp=None, sample_offset=0):
        """:meth:`render_image` under a scalar variant: each camera ray's tree is walked
        depth first, one ray at a time, through the same :meth:`level` (a flat numpy image).
        The ambient-occlusion streams are seeded per ray, not per wavefront lane, so AO
        noise differs from the JIT variants; everything else is the same arithmetic."""
        cam = self.cam
        spp = self.spp if spp is None else int(spp)
        image = np.zeros(cam.width * cam.height * 3, np.float64)
        self._coverage = np.zeros(cam.width * cam.height, np.float64)
        self.kernel_s = 0.0
        self._seed = int(seed) * 7919 + int(sample_offset)
        deepest = 0
        hook = getattr(self, "progress_hook", None)
        total = cam.width * cam.height * spp
        for lane, (pix, o, d, o64, d64) in enumerate(primary_rays(cam, spp, seed, sample_offset, double=True)):
            if hook is not None and lane % 256 == 0:
                hook(lane / total)
            stack = [(0, (mi.Float(1.0), o, d, self.raydepth, self._tc0(), 0.0, NO_SPHERE, False,
                          o64, d64, pix))]
            while stack:
                lvl, (w, o, d, depth, tc, optic, ssph, sout, o64, d64, pix) = stack.pop()
                self._level, self._lane = lvl, lane
                kids = self.level(scene, w, o, d, depth, tc, optic, ssph, sout, o64, d64,
                                  lvl == 0, image, pix)
                deepest = max(deepest, lvl + 1)
                for k in reversed(kids or []):
                    stack.append((lvl + 1, k))
        self.last_levels = deepest
        return image

    def _tc0(self):
        m = self.settings.trans_max_surfaces
        return 2 ** 31 - 1 if m is None else int(m)

    # ------------------------------------------------------------ Mitsuba entry points
    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        cam = self.cam
        n = spp if spp else self.spp
        img = self.render_image(scene, seed=int(seed) if not isinstance(seed, int) else seed, spp=n)
        img = img * (1.0 / n)
        return mi.TensorXf(img, shape=(cam.height, cam.width, 3))

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
        with dr.scoped_set_flag(dr.JitFlag.SymbolicLoops, False):
            with dr.resume_grad():
                img = self.render(scene, sensor, seed, spp)
                dr.backward_from(img * grad_in)

    def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
        with dr.scoped_set_flag(dr.JitFlag.SymbolicLoops, False):
            with dr.resume_grad():
                img = self.render(scene, sensor, seed, spp)
                dr.forward_to(img)
                return dr.grad(img)

    def traverse(self, cb):
        D = mi.ParamFlags.Differentiable
        for i, c in enumerate(self.light_color):
            cb.put(f"light_{i}_color", c, D)
        for i, (l, pos) in enumerate(zip(self.lights, self.light_pos)):
            # positions are in the compiler's local frame (world minus the camera centre)
            cb.put(f"light_{i}_" + ("direction" if l.kind == "directional" else "position"), pos,
                   D | mi.ParamFlags.Discontinuous)
        cb.put("fog_density", self.fog_density, D)
        cb.put("fog_color", self.fog_color, D)
        cb.put("background", self.background, D)

    def parameters_changed(self, keys=[]):
        pass

    def to_string(self):
        return f"TachyonIntegrator[lights={len(self.lights)}, raydepth={self.raydepth}]"


mi.register_integrator("tachyon", lambda props: TachyonIntegrator(props))

VARIANT = mi.variant()
