"""Bounded primitives → numpy buffers for Mitsuba shapes, plus the per-primitive tables
the integrator reads (all host-side; nothing here imports Mitsuba).

Every hit is resolved to a *global primitive id* ``g = base[shape] + prim_index``; the
tables below are indexed by ``g``:

* ``kind``: how the shading normal is computed (see the ``K_*`` constants),
* ``tex``: index into the texture table, ``clip``: clip group (-1: none),
* ``aux``: index into the kind-specific arrays (sphere centres, triangle normals, ...).

Positions are re-centred on the camera (``origin``) in float64 before they become
float32, so precision does not depend on where the scene sits.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from .. import model

# Primitive kinds, as seen by the integrator.
K_SPHERE, K_LIGHT, K_TRI, K_STRI, K_VCSTRI, K_CYL, K_BOX, K_RING = range(8)

OPAQUE = 0.99999       # a texture casts shadows only if opacity >= this (spec §6.5)


@dataclass
class PrimTable:
    """Per-global-primitive columns, filled shape by shape in the order shapes are made."""
    kind: List[np.ndarray] = field(default_factory=list)
    tex: List[np.ndarray] = field(default_factory=list)
    clip: List[np.ndarray] = field(default_factory=list)
    aux: List[np.ndarray] = field(default_factory=list)
    count: int = 0

    def add(self, kind, tex, clip, aux) -> int:
        n = len(aux)
        base = self.count
        self.kind.append(np.broadcast_to(np.asarray(kind, np.uint32), (n,)))
        self.tex.append(np.asarray(tex, np.uint32).reshape(n))
        self.clip.append(np.asarray(clip, np.int32).reshape(n))
        self.aux.append(np.asarray(aux, np.uint32).reshape(n))
        self.count += n
        return base

    def columns(self):
        def cat(xs, dt):
            if not xs:
                return np.zeros(1, dt)
            if len(xs) == 1 and xs[0].strides[0] != 0:      # (a broadcast scalar is copied)
                return xs[0].astype(dt, copy=False)
            return np.concatenate(xs).astype(dt, copy=False)
        return (cat(self.kind, np.uint32), cat(self.tex, np.uint32),
                cat(self.clip, np.int32), cat(self.aux, np.uint32))


@dataclass
class MeshPart:
    """The one scene mesh: indexed triangles with per-face columns."""
    positions: Optional[np.ndarray]   # (V, 3) float32, re-centred; None once in Mitsuba
    faces: Optional[np.ndarray]       # (F, 3) uint32; None once in Mitsuba
    kind: np.ndarray         # (F,)
    tex: np.ndarray
    clip: np.ndarray
    aux: np.ndarray
    # (F', 3, 3) float32 corners of the faces that are no sphere or cylinder proxy (the
    # neighbour lists and the coverage mask need those only); kept when positions and
    # faces are released after the upload (10⁶ spheres: 170 MB)
    other_tris: Optional[np.ndarray] = None


# Octahedron around a unit sphere: its faces are tangent to the sphere, so every ray
# that meets the sphere crosses the octahedron first (or last, from inside).
def _skew_rotation():
    """A fixed rotation by irrational angles: proxy edges and vertices then never lie in
    the axis-aligned planes that scene rays so often lie in (a ray exactly along a mesh
    edge can slip between the two triangles)."""
    a, b, c = 0.5772156649, 1.2020569032, 0.9159655942
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rx = np.array([[1, 0, 0], [0, np.cos(c), -np.sin(c)], [0, np.sin(c), np.cos(c)]])
    return rz @ ry @ rx


_OCTA_V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                   np.float64) @ _skew_rotation().T
_OCTA_F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                    [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
OCTA_INFLATE = np.sqrt(3.0) * (1 + 1e-4)   # vertex distance for faces tangent to r (+margin)


def _geodesic(levels: int = 2, skew: bool = True):
    """A subdivided icosahedron scaled so that every face plane is at least 1 from the
    centre (it encloses the unit sphere): vertices, faces, circumradius. ``skew``: turned
    by :func:`_skew_rotation` (else in the standard orientation, vertices (0, ±1, ±φ) and
    their cyclic permutations)."""
    t = (1 + 5 ** 0.5) / 2
    v = [np.array(p, np.float64) for p in
         [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
          [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]]
    v = [p / np.linalg.norm(p) for p in v]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    for _ in range(levels):
        mid = {}

        def m(a, b):
            k = (min(a, b), max(a, b))
            if k not in mid:
                p = v[a] + v[b]
                v.append(p / np.linalg.norm(p))
                mid[k] = len(v) - 1
            return mid[k]
        f = [g for a, b, c in f for g in ([a, m(a, b), m(a, c)], [b, m(b, c), m(a, b)],
                                          [c, m(a, c), m(b, c)], [m(a, b), m(b, c), m(a, c)])]
    V, F = np.array(v), np.array(f)
    tri = V[F]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    inr = np.abs(np.einsum("ij,ij->i", nrm, tri[:, 0])).min()
    V = V / inr
    return (V @ _skew_rotation().T if skew else V), F, float(np.linalg.norm(V, axis=1).max())


# unit vertices, scaled by *_INFLATE (the circumradius that makes the faces tangent, plus
# a margin): reach = radius · *_INFLATE is then where the farthest vertex lies
_GEO_V, _GEO_F, GEO_CIRCUM = _geodesic(2)
_GEO_V = _GEO_V / GEO_CIRCUM
GEO_INFLATE = GEO_CIRCUM * (1 + 1e-4)
# The small spheres' proxy up to ICO_MAX of them: the icosahedron in its standard,
# axis-aligned orientation. Its box is 1.07 r (a skewed octahedron's up to 1.7 r: Embree's
# BVH separates neighbouring proxies only as well as their boxes do), its corners 1.26 r out,
# and 14 % of the camera rays that cross it miss the sphere (octahedra 35 %, cubes 43 %).
# Measured with camera rays alone (dna, 820spheres, balls, lattice) against the 44-face
# truncated cube it replaced (box r, 19 % false): as fast or faster to traverse, half the
# triangles to build, and watertight where the truncated cube was not — 0.085 % of the rays
# lying in an axis-aligned plane through a centre slipped through it between the two
# triangles of a face (1020 of 1.2 M; the icosahedron 0, test_stability).
_ICO_V, _ICO_F, ICO_CIRCUM = _geodesic(0, skew=False)
_ICO_V = _ICO_V / ICO_CIRCUM
ICO_INFLATE = ICO_CIRCUM * (1 + 1e-4)


BIG_SHAPES_MAX = 200     # more big spheres: geodesic proxies (Mitsuba shapes cost per shape)


def _median(a) -> float:
    """np.median's value without its NaN check, which imports numpy.ma (~10 ms of every
    process start here)."""
    a = np.asarray(a, np.float64).ravel()
    n = len(a)
    if n == 0:
        return float("nan")
    k = n // 2
    p = np.partition(a, [k - 1, k] if n % 2 == 0 else [k])
    return float(p[k]) if n % 2 else 0.5 * (float(p[k - 1]) + float(p[k]))


def _unique(a) -> np.ndarray:
    """Sorted distinct values (np.unique's, without its masked-array check: that imports
    numpy.ma on first use, ~8 ms of a process start)."""
    s = np.sort(np.asarray(a).ravel())
    return s[np.r_[True, s[1:] != s[:-1]]] if len(s) else s


def big_spheres(radius):
    """Spheres far larger than the typical one (> 8× the median radius, at most 1000 of
    them): up to BIG_SHAPES_MAX become exact Mitsuba spheres (:func:`build`), more get a
    tight 320-face proxy. An octahedron's corners reach 1.73 r out, and around a big sphere
    that shell holds the proxies of many small ones, each of which a ray crossing it would
    have to skip with another traversal (balls.dat)."""
    if len(radius) < 2:
        return np.zeros(len(radius), bool)
    big = radius > 8 * _median(radius)
    if big.sum() > 1000:
        return np.zeros(len(radius), bool)
    return big


# up to this many (non-big) spheres the 20-face icosahedron; beyond, the 8-face octahedron:
# building the BVH costs ~1 µs per triangle here, and the tighter proxy saves traversal per
# ray, not per sphere (A/B against octahedra, same period — balls, 7381 spheres: kernels
# 201 → 172–193 ms for +40–75 ms of compile); the 10⁴…10⁶-sphere scaling scenes stay on
# octahedra
ICO_MAX = 8000


def sphere_proxies(center, radius):
    """Polyhedra enclosing the spheres: icosahedra (octahedra beyond ICO_MAX spheres),
    and 320-face geodesic spheres for the few big ones (:func:`big_spheres`). Returns
    positions, faces, each face's sphere (index into the arguments) and each sphere's reach
    (distance from its centre to its proxy's farthest vertex: the neighbour lists and the
    integrator's jumps are built on it).

    Mitsuba's ``ellipsoids`` shape loses hits on small spheres seen from far away
    (measured: 40 % of the rays at distance/radius ≈ 70 with radius 0.017), so spheres
    are found through these proxies and intersected exactly by the integrator."""
    big = big_spheres(radius)
    small = np.nonzero(~big)[0]
    if len(small) <= ICO_MAX:
        SV, SF, SK = _ICO_V, _ICO_F, ICO_INFLATE
    else:
        SV, SF, SK = _OCTA_V, _OCTA_F, OCTA_INFLATE
    # (the float margin of the vertices included)
    cmax = np.abs(center).max(axis=1, initial=0.0)
    ext = radius * np.where(big, GEO_INFLATE, SK)
    # and the rounding of the float32 vertices (half an ulp per coordinate)
    reach = ext + 1e-7 * (1 + cmax) + 2e-7 * (cmax + ext)
    pos, faces, owner = [], [], []
    base = 0
    for sel, V, F, k in ((small, SV, SF, SK), (np.nonzero(big)[0], _GEO_V, _GEO_F, GEO_INFLATE)):
        if len(sel) == 0:
            continue
        # float32 vertices (what Embree gets), made in float64 chunk by chunk: a million
        # spheres' (N, 6, 3) float64 temporaries were 144 MB each (10⁶ spheres: −0.3 GB peak)
        p = np.empty((len(sel), len(V), 3), np.float32)
        for a in range(0, len(sel), 1 << 16):
            c = center[sel[a:a + (1 << 16)]]
            s_ = radius[sel[a:a + (1 << 16)], None, None] * k + 1e-7 * (1 + np.abs(c[:, None, :]))
            p[a:a + len(c)] = c[:, None, :] + s_ * V[None]
        pos.append(p.reshape(-1, 3))
        faces.append((F[None].astype(np.uint32) + np.uint32(base)
                      + np.uint32(len(V)) * np.arange(len(sel), dtype=np.uint32)[:, None, None]).reshape(-1, 3))
        owner.append(np.repeat(sel.astype(np.uint32), len(F)))
        base += len(sel) * len(V)
    if not pos:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32), np.zeros(0, np.uint32), reach
    one = lambda xs: xs[0] if len(xs) == 1 else np.concatenate(xs)
    return one(pos), one(faces), one(owner), reach


@dataclass
class Built:
    """Everything the Mitsuba side needs, as numpy."""
    origin: np.ndarray                           # world position of the local frame's origin
    sphere_center: np.ndarray                    # (S,3) float32, local frame (opaque + transparent)
    sphere_radius: np.ndarray
    sphere_reach: np.ndarray                     # (S,) proxy reach (exact radius for shapes)
    opaque_spheres: np.ndarray                   # indices into sphere arrays -> one ellipsoids shape
    single_spheres: np.ndarray                   # indices -> individual sphere shapes (transparent: inside
                                                 # is seen; big opaque ones: no proxy shell)
    light_spheres: list                          # (center_local, rad, light index)
    mesh: Optional[MeshPart]
    tri_ng: np.ndarray                           # (T,3) unit winding normal (V1-V0)x(V2-V0)
    sphere_shadow: np.ndarray                    # (S,) extra shadow transmission (dropped copies)
    tri_shadow: np.ndarray                       # (T,) the same for triangles
    tri_n: np.ndarray                            # (T,9) vertex normals as written
    tri_c: np.ndarray                            # (T,9) vertex colours
    cyl_base: np.ndarray                         # (C,3) local
    cyl_axis: np.ndarray                         # (C,3) unit
    cyl_len: np.ndarray
    cyl_rad: np.ndarray
    box_center: np.ndarray
    ring_center: np.ndarray
    ring_normal: np.ndarray
    ring_inner: np.ndarray
    ring_outer: np.ndarray
    stats: dict


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, np.float64), dtype=np.float32)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(n > 0, v / np.where(n > 0, n, 1), 0.0)
    return u


def _perp_frame(axis: np.ndarray):
    """Two unit vectors perpendicular to each (unit) axis."""
    a = np.where(np.abs(axis[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    u = _unit(np.cross(axis, a))
    v = np.cross(axis, u)
    return u, v


def segments_for(radius, distance, px_world, max_error_px=0.05, lo=8, hi=256):
    """Polygon sides so that a tube of ``radius`` seen at ``distance`` deviates from the
    true circle by at most ``max_error_px`` pixels.

    The polygon's vertex radius is 2r/(1+cos(π/n)), which splits the error evenly
    between vertices (outside) and edge midpoints (inside): r·tan²(π/2n).
    """
    tol = max_error_px * px_world * np.maximum(distance, 1e-9) / np.maximum(radius, 1e-30)
    n = np.pi / (2.0 * np.arctan(np.sqrt(np.maximum(tol, 1e-12))))
    return np.clip(np.ceil(n), lo, hi).astype(np.int64)


CYL_SELF = 0x80000000          # "self" ids of cylinders carry this bit (spheres do not)


def tube_triangles(base, axis_vec, radius, nseg):
    """Capless tessellated tubes; each cylinder i gets 2·nseg[i] triangles.
    Returns (F,3,3) vertices and the cylinder index of each face."""
    faces, owner = [], []
    length_axis = axis_vec
    unit_axis = _unit(axis_vec)
    u, v = _perp_frame(unit_axis)
    for n in _unique(nseg):
        sel = np.nonzero(nseg == n)[0]
        # the closing vertex is the first one again (bit-identical), or rays slip
        # through the crack along the seam
        # half a segment plus an irrational phase: no prism edge in the axis-aligned
        # plane through the cylinder's axis, where scene rays often lie
        ang = 2 * np.pi * ((np.arange(n + 1) % n) + 0.5 + 0.1234567) / n
        # circumscribed: the facets are tangent to the cylinder, so the prism encloses it
        # and the integrator refines each facet hit to the exact cylinder
        rv = radius[sel] / np.cos(np.pi / n) * (1 + 1e-5)
        ring = (np.cos(ang)[None, :, None] * u[sel, None, :] + np.sin(ang)[None, :, None] * v[sel, None, :])
        ring = ring * rv[:, None, None]                      # (k, n+1, 3)
        b = base[sel, None, :] + ring
        t = b + length_axis[sel, None, :]
        b0, b1, t0, t1 = b[:, :-1], b[:, 1:], t[:, :-1], t[:, 1:]
        f = np.stack([np.stack([b0, b1, t1], 2), np.stack([b0, t1, t0], 2)], 2)  # (k, n, 2, 3, 3)
        faces.append(f.reshape(-1, 3, 3))
        owner.append(np.repeat(sel, 2 * n))
    if not faces:
        return np.zeros((0, 3, 3)), np.zeros(0, np.int64)
    return np.concatenate(faces), np.concatenate(owner)


def ring_triangles(center, normal, inner, outer, nseg=96):
    """Annulus meshes that *cover* the exact annulus (outer polygon circumscribed, inner
    inscribed); the integrator rejects hits outside INNER < |p-c| < OUTER (spec §7.2)."""
    faces, owner = [], []
    nrm = _unit(normal)
    u, v = _perp_frame(nrm)
    n = nseg
    ang = 2 * np.pi * (np.arange(n + 1) % n) / n
    cs = np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * v[:, None, :]
    ro = (outer / np.cos(np.pi / n))[:, None, None]
    ri = inner[:, None, None]
    o = center[:, None, :] + cs * ro
    i = center[:, None, :] + cs * ri
    o0, o1, i0, i1 = o[:, :-1], o[:, 1:], i[:, :-1], i[:, 1:]
    f = np.stack([np.stack([i0, o0, o1], 2), np.stack([i0, o1, i1], 2)], 2)
    faces = f.reshape(-1, 3, 3)
    owner = np.repeat(np.arange(len(center)), 2 * n)
    return faces, owner


_BOX_FACES = np.array([
    [0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4],
    [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]])


def box_corners(lo, hi):
    """The 8 corners of each box [lo, hi]: (B, 8, 3), corner k takes hi on the axes of
    its bits (x: 4, y: 2, z: 1)."""
    return np.stack([np.where(np.array([(k >> 2) & 1, (k >> 1) & 1, k & 1]) == 1, hi, lo)
                     for k in range(8)], 1)


def box_triangles(bmin, bmax):
    lo, hi = np.minimum(bmin, bmax), np.maximum(bmin, bmax)
    faces = box_corners(lo, hi)[:, _BOX_FACES]           # (B, 12, 3, 3)
    return faces.reshape(-1, 3, 3), np.repeat(np.arange(len(lo)), 12)


def earlier_duplicates(rows: np.ndarray, eligible: np.ndarray):
    """Among the eligible rows, those with a bit-identical eligible row later in the array
    (only the last of each group of identical rows is kept).

    Returns (dropped (N,) bool, kept (N,) int: for a dropped row the index of the last
    row of its group, elsewhere the row itself)."""
    out = np.zeros(len(rows), bool)
    kept = np.arange(len(rows))
    idx = np.nonzero(eligible)[0]
    if len(idx) < 2:
        return out, kept
    r = np.ascontiguousarray(rows[idx], np.float64) + 0.0      # -0.0 and 0.0 are one point
    # a 64-bit hash of each row's bits finds the candidates (one integer sort, fast at 10⁶);
    # only rows whose hash repeats are compared in full
    bits = r.view(np.uint64)
    h = np.zeros(len(r), np.uint64)
    with np.errstate(over="ignore"):
        for k in range(bits.shape[1]):
            h = (h ^ bits[:, k]) * np.uint64(0x100000001B3) + np.uint64(k + 1)
    order = np.argsort(h, kind="stable")
    hs = h[order]
    rep = np.r_[hs[1:] == hs[:-1], False] | np.r_[False, hs[1:] == hs[:-1]]
    cand = order[rep]                       # rows sharing a hash, in hash order
    if len(cand) == 0:
        return out, kept
    sub = r[cand]
    key = sub.view(np.dtype((np.void, sub.dtype.itemsize * sub.shape[1]))).ravel()
    o2 = np.lexsort((cand, key))            # identical rows together, in declaration order
    sk = key[o2]
    new_group = np.r_[True, sk[1:] != sk[:-1]]
    gid = np.cumsum(new_group) - 1
    last = np.r_[np.nonzero(new_group)[0][1:], len(sk)] - 1       # last member of each group
    members = idx[cand[o2]]
    keep_as = members[last[gid]]
    out[members] = keep_as != members
    kept[members] = keep_as
    return out, kept


def _dedupe(rows, eligible, casts, opacity):
    """Drop earlier identical copies (Tachyon shows the one declared last: its object list
    runs in reverse and a tie keeps the first hit).  Copies that cast shadows and copies
    that filter them are grouped apart; each filtering copy dropped multiplies the kept
    one's shadow transmission by its 1 − opacity, since Tachyon's shadow rays cross every
    copy (spec §6.5).  Returns (dropped, shadow factor per row)."""
    rows = np.concatenate([rows, casts[:, None].astype(np.float64)], 1)
    dropped, kept = earlier_duplicates(rows, eligible)
    factor = np.ones(len(rows))
    sel = np.nonzero(dropped & ~casts)[0]
    np.multiply.at(factor, kept[sel], 1.0 - opacity[sel])
    return dropped, factor


def build(scene: model.Scene, textures_opacity: np.ndarray, px_world: float,
          ortho: bool, extra_triangles=(), sphere_grid: bool = False) -> Built:
    """Lay out the bounded geometry of ``scene``.

    ``textures_opacity`` (T,) decides which spheres need their inside (transparent ones
    become individual sphere shapes, spec §6.5); ``px_world`` is the size of one pixel
    at distance 1 (perspective) or in world units (orthographic) for tessellation.
    ``extra_triangles``: iterable of (vertices (F,3,3), normals (F,3,3), tex, clip) meshes
    generated elsewhere (SCAPE), shaded as STRI. ``sphere_grid``: the spheres are found
    through :mod:`.sphere_grid`, not the mesh: no proxies, no sphere shapes (``opaque_spheres``
    and ``single_spheres`` still list the drawn ones, opaque and transparent).
    """
    g = scene.geometry
    origin = np.array(scene.camera.center, np.float64)
    stats = {}

    # ---- spheres
    sc = g.spheres.center - origin
    sr = g.spheres.radius.astype(np.float64)
    stex = g.spheres.texture.astype(np.int64)
    transparent = textures_opacity[stex] < OPAQUE if len(stex) else np.zeros(0, bool)
    keep = sr > 0
    # identical copies would z-fight between their proxies: see _dedupe
    sphere_shadow = np.ones(len(sr))
    if len(sr) > 1:
        dup, sphere_shadow = _dedupe(np.concatenate([sc, sr[:, None]], 1), keep, ~transparent,
                                     textures_opacity[stex].astype(np.float64))
        keep &= ~dup
        stats["spheres_dropped_as_duplicates"] = int(dup.sum())
    opaque_idx = np.nonzero(keep & ~transparent)[0]
    single_idx = np.nonzero(keep & transparent)[0]
    if len(opaque_idx) > 1 and not sphere_grid:
        # the few big spheres become exact Mitsuba spheres: no proxy shell at all (a proxy
        # face is one more traversal for every ray leaving the sphere) — 820spheres −18 %,
        # balls −8 % of the kernels against 320-face geodesic proxies (A/B, same period)
        bigm = big_spheres(sr[opaque_idx])
        if 0 < bigm.sum() <= BIG_SHAPES_MAX:
            single_idx = np.sort(np.r_[single_idx, opaque_idx[bigm]])
            opaque_idx = opaque_idx[~bigm]
    reach = np.zeros(len(sr))
    reach[single_idx] = sr[single_idx]          # exact sphere shapes; proxies' below

    lights = []
    for li, l in enumerate(scene.lights):
        if isinstance(l, model.PointLight) and l.rad > 0:
            lights.append((np.asarray(l.center, np.float64) - origin, float(l.rad), li))

    # ---- everything with a mesh representation goes into one indexed mesh
    parts_v, parts_kind, parts_tex, parts_clip, parts_aux = [], [], [], [], []
    parts_p, parts_f = [], []
    if sphere_grid:
        reach[opaque_idx] = sr[opaque_idx]      # exact spheres, as the grid tests them
    elif len(opaque_idx):
        pp, ff, own, reach[opaque_idx] = sphere_proxies(sc[opaque_idx], sr[opaque_idx])
        own = opaque_idx[own]
        parts_p.append(pp); parts_f.append(ff)
        parts_kind.append(np.full(len(ff), K_SPHERE, np.uint32)); parts_tex.append(stex[own].astype(np.uint32))
        parts_clip.append(g.spheres.clip[own].astype(np.int32)); parts_aux.append(own.astype(np.uint32))
    t = g.triangles
    tri_v = t.vertices - origin if len(t) else np.zeros((0, 3, 3))
    tri_n = t.normals.reshape(-1, 9) if len(t) else np.zeros((0, 9))
    tri_c = t.colors.reshape(-1, 9) if len(t) else np.zeros((0, 9))
    tri_kind = t.kind.astype(np.int64) if len(t) else np.zeros(0, np.int64)
    tri_tex = t.texture.astype(np.int64) if len(t) else np.zeros(0, np.int64)
    tri_clip = t.clip.astype(np.int64) if len(t) else np.zeros(0, np.int64)
    for (ev, en, etex, eclip) in extra_triangles:
        tri_v = np.concatenate([tri_v, ev - origin])
        tri_n = np.concatenate([tri_n, en.reshape(-1, 9)])
        tri_c = np.concatenate([tri_c, np.zeros((len(ev), 9))])
        tri_kind = np.concatenate([tri_kind, np.full(len(ev), model.STRI)])
        tri_tex = np.concatenate([tri_tex, np.full(len(ev), etex)])
        tri_clip = np.concatenate([tri_clip, np.full(len(ev), eclip)])
    if len(tri_v):
        e0 = tri_v[:, 1] - tri_v[:, 0]
        e1 = tri_v[:, 2] - tri_v[:, 0]
        e2 = tri_v[:, 2] - tri_v[:, 1]
        eps = 1e-9
        # Tachyon drops a triangle with any edge shorter than EPSILON (spec §7.2)
        good = ((np.linalg.norm(e0, axis=1) > eps) & (np.linalg.norm(e1, axis=1) > eps)
                & (np.linalg.norm(e2, axis=1) > eps))
        ng = _unit(np.cross(e0, e1))
        good &= np.linalg.norm(ng, axis=1) > 0
        # identical triangles: the last one declared is seen (as for spheres above)
        op = textures_opacity[tri_tex].astype(np.float64)
        dup, tri_shadow = _dedupe(tri_v.reshape(-1, 9), good, op >= OPAQUE, op)
        good &= ~dup
        stats["triangles_dropped_as_duplicates"] = int(dup.sum())
        kmap = np.array([K_TRI, K_STRI, K_VCSTRI])
        idx = np.nonzero(good)[0]
        parts_v.append(tri_v[idx]); parts_kind.append(kmap[tri_kind[idx]])
        parts_tex.append(tri_tex[idx]); parts_clip.append(tri_clip[idx]); parts_aux.append(idx)
        stats["triangles_dropped"] = int(len(tri_v) - len(idx))
    else:
        ng = np.zeros((0, 3))
        tri_shadow = np.ones(0)

    # ---- capless cylinders as tessellated tubes with analytic normals
    cyl = g.cylinders
    cyl_base = cyl.base - origin if len(cyl) else np.zeros((0, 3))
    cyl_vec = (cyl.apex - cyl.base) if len(cyl) else np.zeros((0, 3))
    if len(cyl):
        ok = (np.linalg.norm(cyl_vec, axis=1) > 0) & (cyl.radius > 0)
        sel = np.nonzero(ok)[0]
        if ortho:
            dist = np.ones(len(sel))
        else:
            d0 = np.linalg.norm(cyl_base[sel], axis=1)
            d1 = np.linalg.norm(cyl_base[sel] + cyl_vec[sel], axis=1)
            dist = np.maximum(np.minimum(d0, d1) - cyl.radius[sel], 1e-6 * (1 + np.maximum(d0, d1)))
        nseg = segments_for(cyl.radius[sel], dist, px_world)
        faces, owner = tube_triangles(cyl_base[sel], cyl_vec[sel], cyl.radius[sel], nseg)
        owner = sel[owner]
        parts_v.append(faces); parts_kind.append(np.full(len(faces), K_CYL))
        parts_tex.append(cyl.texture[owner]); parts_clip.append(cyl.clip[owner]); parts_aux.append(owner)
        stats["cylinder_segments_max"] = int(nseg.max()) if len(nseg) else 0
    cyl_len = np.linalg.norm(cyl_vec, axis=1) if len(cyl) else np.zeros(0)
    cyl_rad = cyl.radius if len(cyl) else np.zeros(0)

    # ---- boxes
    bx = g.boxes
    box_center = np.zeros((0, 3))
    if len(bx):
        bmin, bmax = bx.min - origin, bx.max - origin
        box_center = 0.5 * (bmin + bmax)
        # a proxy a little larger than the box: the integrator solves the slab test
        # behind each face hit (rays along an edge slip between a mesh's triangles)
        lo, hi = np.minimum(bmin, bmax), np.maximum(bmin, bmax)
        pad = (1e-5 * (hi - lo).max(1) + 1e-6 * np.maximum(np.abs(lo), np.abs(hi)).max(1))[:, None]
        faces, owner = box_triangles(lo - pad, hi + pad)
        parts_v.append(faces); parts_kind.append(np.full(len(faces), K_BOX))
        parts_tex.append(bx.texture[owner]); parts_clip.append(bx.clip[owner]); parts_aux.append(owner)

    # ---- rings
    rg = g.rings
    ring_center = rg.center - origin if len(rg) else np.zeros((0, 3))
    ring_normal = _unit(rg.normal) if len(rg) else np.zeros((0, 3))
    if len(rg):
        ok = (rg.outer > rg.inner) & (rg.outer > 0) & (np.linalg.norm(rg.normal, axis=1) > 0)
        sel = np.nonzero(ok)[0]
        faces, owner = ring_triangles(ring_center[sel], ring_normal[sel],
                                      np.maximum(rg.inner[sel], 0), rg.outer[sel])
        owner = sel[owner]
        parts_v.append(faces); parts_kind.append(np.full(len(faces), K_RING))
        parts_tex.append(rg.texture[owner]); parts_clip.append(rg.clip[owner]); parts_aux.append(owner)

    for fv in parts_v:                       # unshared triangles -> indexed
        parts_p.append(_f32(fv.reshape(-1, 3)))
        parts_f.append(np.arange(3 * len(fv), dtype=np.uint32).reshape(-1, 3))
    mesh = None
    if parts_p:
        # the compact types the Mitsuba mesh and the integrator's columns take (float32,
        # uint32, int32): no second float64/int64 copy of a million-sphere mesh
        one = lambda xs, dt: (xs[0].astype(dt, copy=False) if len(xs) == 1
                              else np.concatenate([x.astype(dt, copy=False) for x in xs]))
        offs = np.cumsum([0] + [len(p) for p in parts_p[:-1]])
        faces = one([f + np.uint32(o) if o else f for f, o in zip(parts_f, offs)], np.uint32)
        mesh = MeshPart(one(parts_p, np.float32), faces, one(parts_kind, np.uint32),
                        one(parts_tex, np.uint32), one(parts_clip, np.int32),
                        one(parts_aux, np.uint32))
        if len(mesh.kind) == 0:
            mesh = None
        else:
            other = (mesh.kind != K_SPHERE) & (mesh.kind != K_CYL)
            mesh.other_tris = mesh.positions[mesh.faces[other]]

    return Built(
        origin=origin,
        sphere_center=_f32(sc.reshape(-1, 3)), sphere_radius=_f32(sr), sphere_reach=reach,
        opaque_spheres=opaque_idx, single_spheres=single_idx, light_spheres=lights,
        mesh=mesh,
        tri_ng=_f32(ng.reshape(-1, 3)), sphere_shadow=sphere_shadow, tri_shadow=tri_shadow, tri_n=_f32(tri_n), tri_c=_f32(tri_c),
        cyl_base=_f32(cyl_base), cyl_axis=_f32(_unit(cyl_vec)),
        cyl_len=_f32(cyl_len), cyl_rad=_f32(cyl_rad),
        box_center=_f32(box_center),
        ring_center=_f32(ring_center), ring_normal=_f32(ring_normal),
        ring_inner=_f32(rg.inner if len(rg) else np.zeros(0)),
        ring_outer=_f32(rg.outer if len(rg) else np.zeros(0)),
        stats=stats)


def _near(dx, dy, dz, reach):
    """|d| < reach, a superset of it: squared, with a margin for the rounding of either
    form (the exact test with ``np.linalg.norm`` runs once on the pairs kept). Per
    component: numpy sums a last axis of length 3 slowly (balls.dat: 21 → ~5 ms)."""
    return dx * dx + dy * dy + dz * dz < reach * reach * (1 + 1e-9) + 1e-300


def proxy_neighbours(center: np.ndarray, surf: np.ndarray, ext: np.ndarray, sources=None,
                     max_pairs: int = 20_000_000):
    """For each proxied primitive A (bounding sphere: centre, radius ``surf`` of its surface),
    the primitives B ≠ A whose proxy (bounding radius ``ext``) can contain a point of A's
    surface (|c_A − c_B| < surf_A + ext_B), as CSR arrays (start (N+1,), index (M,)).

    A ray leaving A may start inside B's proxy; it then meets B before any face of B's
    proxy, so the integrator tests these B analytically first.  Only the A in ``sources``
    (a boolean mask; default all) get lists: the integrator needs them only for primitives
    that spawn mirror rays.  More than ``max_pairs`` pairs raise ValueError."""
    n = len(surf)
    src = np.ones(n, bool) if sources is None else np.asarray(sources, bool)
    radius = surf
    if n < 2:
        return np.zeros(n + 1, np.int64), np.zeros(0, np.int64)
    # spheres much larger than typical are few: pair them by brute force; the rest go
    # through a grid whose cell is the largest reach between two of them
    # entries that reach nowhere (not drawn) take no part
    live = (radius + ext) > 0
    if np.count_nonzero(live) < 2:
        return np.zeros(n + 1, np.int64), np.zeros(0, np.int64)
    typical = float(_median((radius + ext)[live]))
    big = np.nonzero(live & (radius + ext > 4 * typical))[0]
    small = np.nonzero(live & (radius + ext <= 4 * typical))[0]
    pairs_a, pairs_b = [], []
    cx, cy, cz = (np.ascontiguousarray(center[:, j]) for j in range(3))
    if len(small) > 1:
        h = max(float(radius[small].max() + ext[small].max()), 1e-30)
        cs = center[small]
        cells = np.floor((cs - cs.min(0)) / h).astype(np.int64)
        # a linear spatial hash (wrapping int64): a scene a million cells wide has no room
        # for a dense key; colliding cells only add candidates, which the distance test drops
        prime = np.array([73856093, 19349663, 83492791], np.int64)
        key = cells @ prime
        order = np.argsort(key, kind="stable")
        skey = key[order]
        # the sources in key order: the queries below are then sorted too, and searching and
        # gathering walk memory in order (10× faster at 10⁶ than random order)
        asel = order[src[small][order]]
        akey = key[asel]
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    k2 = akey + (dx * prime[0] + dy * prime[1] + dz * prime[2])
                    lo = np.searchsorted(skey, k2, "left")
                    cnt = np.searchsorted(skey, k2, "right") - lo
                    tot = int(cnt.sum())
                    if tot == 0:
                        continue
                    if tot > max_pairs:
                        raise ValueError(f"too many overlapping proxies ({tot} candidate pairs)")
                    a = np.repeat(asel, cnt)
                    b = order[np.repeat(lo - np.cumsum(np.r_[0, cnt[:-1]]), cnt) + np.arange(tot)]
                    A, B = small[a], small[b]
                    ok = (A != B) & _near(cx[A] - cx[B], cy[A] - cy[B], cz[A] - cz[B],
                                          radius[A] + ext[B])
                    pairs_a.append(A[ok]); pairs_b.append(B[ok])
    # pairs with a big sphere on either side: brute force against everything
    # (B = L needs only the sources' distances: space.dat's 6565 large triangles against its
    # one sphere took 5 s as distances to all 27,869 entries)
    def against(Ls, cols, reach):
        """(row, column) of the pairs |c_L − c_col| < reach(L, col), block by block of at most
        ~64 k distances, cache-sized (balls.dat: its 91 big spheres one by one took 50 ms, in
        blocks of 1 M 35 ms, of 64 k ~8 ms)."""
        cxs, cys, czs = cx[cols][None, :], cy[cols][None, :], cz[cols][None, :]
        step = max(1, 65536 // max(len(cols), 1))
        for k in range(0, len(Ls), step):
            L = Ls[k:k + step]
            ok = _near(cxs - cx[L][:, None], cys - cy[L][:, None], czs - cz[L][:, None], reach(L, cols))
            li, ci = np.nonzero(ok)
            yield L[li], cols[ci]

    srcs = np.nonzero(src & live)[0]
    for L, A in against(big, srcs, lambda L, c: radius[c][None, :] + ext[L][:, None]):
        pairs_a.append(A); pairs_b.append(L)                                # A = any source, B = L
    for A, B in against(big[src[big]], np.nonzero(live)[0], lambda L, c: radius[L][:, None] + ext[c][None, :]):
        pairs_a.append(A); pairs_b.append(B)                                # A = L
    if not pairs_a:
        return np.zeros(n + 1, np.int64), np.zeros(0, np.int64)
    A = np.concatenate(pairs_a); B = np.concatenate(pairs_b)
    keep = A != B
    A, B = A[keep], B[keep]
    d = np.linalg.norm(center[A] - center[B], axis=1)
    keep = d < radius[A] + ext[B]
    A, B = A[keep], B[keep]
    pair = _unique(A * n + B)
    A, B = pair // n, pair % n
    start = np.zeros(n + 1, np.int64)
    np.add.at(start, A + 1, 1)
    return np.cumsum(start), B
