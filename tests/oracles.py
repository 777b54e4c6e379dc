"""Closed-form reference images for small Tachyon scenes, in plain numpy (float64).

This module deliberately imports nothing from ``tachyon2mi``: it restates the rules of
the project's Tachyon spec (``shared/spec/tachyon-spec.md``) independently, so that a
test comparing it with our renderer checks the renderer against the spec and not
against itself.

What is modelled (section numbers of the spec):

* §5 primary rays: perspective and orthographic, right = normalize(up × view), lattice
  point s(x, y) = (l + x·dx)·right + (b + y·dy)·up for x = 1..W, y = 1..H (from the
  bottom), output row H − y;
* §6.1 the full shader: ambient, Lambert without 1/π, Blinn highlights (plastic/metal),
  additive mirror reflection and straight-through transmission, the RAYDEPTH cut-off
  that returns the *unscaled* background, TRANS_VMD premultiplication;
* §6.2 point lights (ATTENUATION or none), directional lights, spotlights with a ramp
  linear in the angle (degrees converted with π ≈ 3.1415926), shadow rays with
  transparent filtering (one factor per crossing);
* §7 spheres, planes, infinite CYLINDERs and capless FCYLINDERs, all two-sided; light spheres (RAD > 0),
  flat in the light's colour and invisible to shadow rays;
* §2 every scene number rounded to float32 first; §10 quantisation trunc(v·255).

* §6.5 transparency modes: orig, TRANS_VMD, TRANS_RASTER3D (scene flag) and TRANSMODE R3D
  (per texture), TRANS_MAX_SURFACES;
* §6.7 fog (LINEAR / EXP / EXP2, radial or FOG_VMD planar, applied per ray segment);
* §6.8 backgrounds: solid, BACKGROUND_GRADIENT SKY_SPHERE and SKY_ORTHO_PLANE;
* §3.8 clip groups (a hit with a·p > d for any plane of its group is discarded; in shadow
  rays transparent objects still filter where clipped);
* §5 the FISHEYE (latitude/longitude) projection and FRUSTUM.

Only what the analytic tests need is here: no textures other than constant colour, no
antialiasing.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

MINCONTRIB = 0.001959
EPSILON = 1e-9
PI_TACHYON = 3.1415926          # the degrees-to-radians constant of the spotlight code


def f32(v) -> np.ndarray:
    """A scene number as Tachyon holds it: read as float32, widened to float64."""
    return np.asarray(np.asarray(v, dtype=np.float64).astype(np.float32), dtype=np.float64)


def _norm(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sum(a * b, axis=-1)


def quantize8(img: np.ndarray) -> np.ndarray:
    """Tachyon's 8-bit output: trunc(v·255) clamped to 0..255 (spec §10)."""
    return np.clip(np.trunc(np.asarray(img, np.float64) * 255.0), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- scene model


@dataclass
class Tex:
    ambient: float
    diffuse: float
    specular: float = 0.0
    opacity: float = 1.0
    color: Sequence[float] = (1.0, 1.0, 1.0)
    phong: float = 0.0
    phong_size: float = 100.0
    metal: bool = False
    r3d: bool = False                  # TRANSMODE R3D

    def dat(self) -> str:
        s = (f"TEXTURE AMBIENT {self.ambient} DIFFUSE {self.diffuse} SPECULAR {self.specular} "
             f"OPACITY {self.opacity} ")
        if self.r3d:
            s += "TRANSMODE R3D "
        if self.phong:
            s += f"PHONG {'METAL' if self.metal else 'PLASTIC'} {self.phong} PHONG_SIZE {self.phong_size} "
        c = self.color
        return s + f"COLOR {c[0]} {c[1]} {c[2]} TEXFUNC 0"


def _v(v) -> str:
    return " ".join(repr(float(x)) for x in v)


@dataclass
class Sphere:
    center: Sequence[float]
    rad: float
    tex: Tex

    def dat(self) -> str:
        return f"SPHERE CENTER {_v(self.center)} RAD {self.rad} {self.tex.dat()}"

    def candidates(self, o, d):
        """All intersection distances (inf where none), Tachyon's formula."""
        c, r = f32(self.center), float(f32(self.rad))
        V = c - o
        b = _dot(V, d)
        disc = b * b + r * r - _dot(V, V)
        ok = disc > 0
        s = np.sqrt(np.where(ok, disc, 0.0))
        t1 = np.where(ok, b - s, np.inf)
        t2 = np.where(ok, b + s, np.inf)
        return [t1, t2]

    def normal(self, p):
        return (p - f32(self.center)) / float(f32(self.rad))


@dataclass
class Plane:
    center: Sequence[float]
    normal_: Sequence[float]
    tex: Tex

    def dat(self) -> str:
        return f"PLANE CENTER {_v(self.center)} NORMAL {_v(self.normal_)} {self.tex.dat()}"

    def candidates(self, o, d):
        n = _norm(f32(self.normal_))
        dist = -float(np.dot(n, f32(self.center)))
        nd = _dot(d, n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(dist + _dot(o, n)) / nd
        return [np.where(nd != 0, t, np.inf)]

    def normal(self, p):
        return np.broadcast_to(_norm(f32(self.normal_)), p.shape)


@dataclass
class FCylinder:
    """Capless finite cylinder from BASE to APEX (spec §7.2)."""
    base: Sequence[float]
    apex: Sequence[float]
    rad: float
    tex: Tex

    def dat(self) -> str:
        return f"FCYLINDER BASE {_v(self.base)} APEX {_v(self.apex)} RAD {self.rad} {self.tex.dat()}"

    def candidates(self, o, d):
        base, apex, r = f32(self.base), f32(self.apex), float(f32(self.rad))
        axis = apex - base
        length = float(np.linalg.norm(axis))
        a = axis / length
        rc = o - base
        dp = d - _dot(d, a)[..., None] * a
        rp = rc - _dot(rc, a)[..., None] * a
        A = _dot(dp, dp)
        B = 2.0 * _dot(dp, rp)
        C = _dot(rp, rp) - r * r
        disc = B * B - 4 * A * C
        ok = (A > 0) & (disc >= 0)
        s = np.sqrt(np.where(ok, disc, 0.0))
        A_ = np.where(ok, A, 1.0)
        out = []
        for t in ((-B - s) / (2 * A_), (-B + s) / (2 * A_)):
            h = _dot(rc + t[..., None] * d, a)
            out.append(np.where(ok & (h > 0) & (h < length), t, np.inf))
        return out

    def normal(self, p):
        base, apex = f32(self.base), f32(self.apex)
        a = _norm(apex - base)
        q = p - base
        return _norm(q - _dot(q, a)[..., None] * a)


@dataclass
class Cylinder:
    """Infinite CYLINDER through CENTER along AXIS (its length does not matter, §7.2)."""
    center: Sequence[float]
    axis: Sequence[float]
    rad: float
    tex: Tex

    def dat(self) -> str:
        return f"CYLINDER CENTER {_v(self.center)} AXIS {_v(self.axis)} RAD {self.rad} {self.tex.dat()}"

    def candidates(self, o, d):
        c, r = f32(self.center), float(f32(self.rad))
        a = _norm(f32(self.axis))
        rc = o - c
        dp = d - _dot(d, a)[..., None] * a
        rp = rc - _dot(rc, a)[..., None] * a
        A = _dot(dp, dp)
        B = 2.0 * _dot(dp, rp)
        C = _dot(rp, rp) - r * r
        disc = B * B - 4 * A * C
        ok = (A > 0) & (disc >= 0)
        s = np.sqrt(np.where(ok, disc, 0.0))
        A_ = np.where(ok, A, 1.0)
        return [np.where(ok, (-B - s) / (2 * A_), np.inf), np.where(ok, (-B + s) / (2 * A_), np.inf)]

    def normal(self, p):
        a = _norm(f32(self.axis))
        q = p - f32(self.center)
        return _norm(q - _dot(q, a)[..., None] * a)


@dataclass
class Light:
    kind: str                                   # "point" | "directional" | "spot"
    color: Sequence[float]
    center: Sequence[float] = (0.0, 0.0, 0.0)
    direction: Sequence[float] = (0.0, 0.0, 1.0)
    atten: Optional[Tuple[float, float, float]] = None
    falloff: Tuple[float, float] = (0.0, 0.0)   # spot start/end, degrees
    rad: float = 0.0                            # > 0: a visible flat sphere (point/spot)

    def dat(self) -> str:
        col = f"COLOR {_v(self.color)}"
        if self.atten is not None:
            col = f"ATTENUATION CONSTANT {self.atten[0]} LINEAR {self.atten[1]} QUADRATIC {self.atten[2]} " + col
        if self.kind == "directional":
            return f"DIRECTIONAL_LIGHT DIRECTION {_v(self.direction)} COLOR {_v(self.color)}"
        if self.kind == "point":
            return f"LIGHT CENTER {_v(self.center)} RAD {self.rad} {col}"
        return (f"SPOTLIGHT CENTER {_v(self.center)} RAD {self.rad} DIRECTION {_v(self.direction)} "
                f"FALLOFF_START {self.falloff[0]} FALLOFF_END {self.falloff[1]} {col}")

    def towards(self, p):
        """(unit vector to the light, distance, atten·spot factor) for points p."""
        if self.kind == "directional":
            L = np.broadcast_to(-_norm(f32(self.direction)), p.shape)
            return L, np.full(p.shape[:-1], np.inf), np.ones(p.shape[:-1])
        v = f32(self.center) - p
        dist = np.linalg.norm(v, axis=-1)
        L = v / dist[..., None]
        dist = dist + EPSILON
        f = np.ones(p.shape[:-1])
        if self.atten is not None:
            kc, kl, kq = (float(x) for x in f32(self.atten))
            f = 1.0 / (kc + kl * dist + kq * dist * dist)
        if self.kind == "spot":
            D = _norm(f32(self.direction))
            gamma = np.arccos(np.clip(_dot(-L, D), -1.0, 1.0))
            start, end = (float(x) * PI_TACHYON / 180.0 for x in f32(self.falloff))
            ramp = 1.0 - (gamma - start) / (end - start)
            f = f * np.where(gamma <= start, 1.0, np.where(gamma > end, 0.0, ramp))
        return L, dist, f


class LightBall(Sphere):
    """A point or spot light's visible sphere: drawn flat in the light's colour, seen by
    primary, reflected and transmitted rays, ignored by shadow rays (spec §6.2)."""

    def __init__(self, light: Light):
        super().__init__(light.center, light.rad, Tex(0.0, 0.0, color=light.color))


@dataclass
class Camera:
    center: Sequence[float] = (0.0, 0.0, 0.0)
    viewdir: Sequence[float] = (0.0, 0.0, 1.0)
    updir: Sequence[float] = (0.0, 1.0, 0.0)
    zoom: float = 1.0
    aspect: float = 1.0
    ortho: bool = False
    fisheye: bool = False
    frustum: Optional[Tuple[float, float, float, float]] = None   # left right bottom top

    def dat(self, raydepth: int) -> str:
        proj = "PROJECTION ORTHOGRAPHIC " if self.ortho else ("PROJECTION FISHEYE " if self.fisheye else "")
        fr = f"FRUSTUM {_v(self.frustum)} " if self.frustum is not None else ""
        return (f"CAMERA {proj}ZOOM {self.zoom} ASPECTRATIO {self.aspect} ANTIALIASING 0 "
                f"RAYDEPTH {raydepth} CENTER {_v(self.center)} VIEWDIR {_v(self.viewdir)} "
                f"UPDIR {_v(self.updir)} {fr}END_CAMERA")


@dataclass
class Fog:
    """FOG LINEAR | EXP | EXP2 (spec §3.5, §6.7)."""
    mode: str                                   # "linear" | "exp" | "exp2"
    start: float
    end: float
    density: float
    color: Sequence[float]

    def dat(self) -> str:
        return (f"FOG {self.mode.upper()} START {self.start} END {self.end} DENSITY {self.density} "
                f"COLOR {_v(self.color)}")

    def factor(self, r):
        """The blend factor f(r), clamped to [0, 1]."""
        start, end, dens = (float(x) for x in f32((self.start, self.end, self.density)))
        r = np.asarray(r, np.float64)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            if self.mode == "linear":
                f = (end - r) / (end - start)
            elif self.mode == "exp":
                f = np.exp(-dens * (r - start))
            else:
                f = np.exp(-np.square(dens * (r - start)))
        return np.clip(f, 0.0, 1.0)


@dataclass
class Gradient:
    """BACKGROUND_GRADIENT SKY_SPHERE | SKY_ORTHO_PLANE (spec §6.8)."""
    kind: str                                   # "sky_sphere" | "sky_ortho_plane"
    updir: Sequence[float]
    top: float
    bottom: float
    topcolor: Sequence[float]
    bottomcolor: Sequence[float]

    def dat(self) -> str:
        return (f"BACKGROUND_GRADIENT {self.kind.upper()} UPDIR {_v(self.updir)} TOPVAL {self.top} "
                f"BOTTOMVAL {self.bottom} TOPCOLOR {_v(self.topcolor)} BOTTOMCOLOR {_v(self.bottomcolor)}")

    def color(self, o, d):
        U = f32(self.updir)                     # not normalised
        x = _dot(o if self.kind == "sky_ortho_plane" else d, U)
        top, bot = float(f32(self.top)), float(f32(self.bottom))
        v = np.clip((x - bot) / (top - bot), 0.0, 1.0)[..., None]
        return v * f32(self.topcolor) + (1.0 - v) * f32(self.bottomcolor)


@dataclass
class ClipGroup:
    """START_CLIPGROUP NUMPLANES k (a b c d)×k … END_CLIPGROUP (spec §3.8)."""
    planes: Sequence[Tuple[float, float, float, float]]
    objects: List = field(default_factory=list)

    def dat(self) -> str:
        pl = " ".join(_v(p) for p in self.planes)
        body = "\n".join(o.dat() for o in self.objects)
        return f"START_CLIPGROUP NUMPLANES {len(self.planes)} {pl}\n{body}\nEND_CLIPGROUP"


@dataclass
class Scene:
    width: int
    height: int
    camera: Camera
    objects: List = field(default_factory=list)
    lights: List[Light] = field(default_factory=list)
    background: Sequence[float] = (0.0, 0.0, 0.0)
    raydepth: int = 6
    trans_vmd: bool = False
    trans_raster3d: bool = False
    trans_max_surfaces: Optional[int] = None
    fog: Optional[Fog] = None
    fog_vmd: bool = False
    gradient: Optional[Gradient] = None

    def dat(self) -> str:
        """The scene as Tachyon .dat text (what the renderer under test parses)."""
        lines = ["BEGIN_SCENE", f"RESOLUTION {self.width} {self.height}"]
        flags = (["TRANS_VMD"] if self.trans_vmd else []) + (["TRANS_RASTER3D"] if self.trans_raster3d else []) \
            + ([f"TRANS_MAX_SURFACES {self.trans_max_surfaces}"] if self.trans_max_surfaces is not None else []) \
            + (["FOG_VMD"] if self.fog_vmd else [])
        if flags:
            lines.append(f"SHADER_MODE FULL {' '.join(flags)} END_SHADER_MODE")
        lines.append(self.camera.dat(self.raydepth))
        lines.append(f"BACKGROUND {_v(self.background)}")
        if self.gradient is not None:
            lines.append(self.gradient.dat())
        if self.fog is not None:
            lines.append(self.fog.dat())
        lines += [l.dat() for l in self.lights]
        lines += [o.dat() for o in self.objects]
        lines.append("END_SCENE")
        return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- rays


def primary_rays(sc: Scene, shift: Tuple[float, float] = (0.0, 0.0)):
    """(origins, unit directions), each (H, W, 3), row 0 = top of the image (spec §5).

    ``shift``: a lattice offset (x, y) in pixels, used only by :func:`sensitive`."""
    cam = sc.camera
    W, H = sc.width, sc.height
    view = _norm(f32(cam.viewdir))
    right = _norm(np.cross(f32(cam.updir), view))
    up = _norm(np.cross(view, right))
    zoom, aspect = float(f32(cam.zoom)), float(f32(cam.aspect))
    px = (W / H) / aspect / zoom
    py = 1.0 / zoom
    l, r, b, t = (-px / 2, px / 2, -py / 2, py / 2) if cam.frustum is None else \
        (float(v) for v in f32(cam.frustum))
    dx, dy = (r - l) / W, (t - b) / H
    x = np.arange(1, W + 1, dtype=np.float64) + shift[0]
    y = np.arange(H, 0, -1, dtype=np.float64) + shift[1]   # row r holds y = H − r
    sx = (l + x * dx)[None, :, None]
    sy = (b + y * dy)[:, None, None]
    s = sx * right + sy * up
    c = f32(cam.center)
    if cam.ortho:
        o = c + s
        d = np.broadcast_to(view, o.shape).copy()
    elif cam.fisheye:
        th, ph = sx, sy                           # radians (spec §5)
        d = _norm(np.cos(ph) * (np.cos(th) * view + np.sin(th) * right) + np.sin(ph) * up)
        o = np.broadcast_to(c, d.shape).copy()
    else:
        d = _norm(view + s)
        o = np.broadcast_to(c, d.shape).copy()
    return o, d


# --------------------------------------------------------------------------- shading


def _flat(sc: Scene) -> list:
    """[(object, clip planes (k, 4) or None)] with clip groups unpacked."""
    out = []
    for ob in sc.objects:
        if isinstance(ob, ClipGroup):
            pl = f32(np.asarray(ob.planes, np.float64).reshape(-1, 4))
            out += [(o, pl) for o in ob.objects]
        else:
            out.append((ob, None))
    return out


def _visible(sc: Scene) -> list:
    """What camera, reflected and transmitted rays can hit: the objects and light spheres."""
    return [ob for ob, _ in _visible_c(sc)]


def _visible_c(sc: Scene) -> list:
    return _flat(sc) + [(LightBall(l), None) for l in sc.lights if l.kind != "directional" and l.rad > 0]


def _cands(ob, planes, o, d, clip: bool = True):
    """The object's candidate distances with clipped hit points (§3.8) set to inf."""
    ts = ob.candidates(o, d)
    if planes is None or not clip:
        return ts
    out = []
    for t in ts:
        fin = np.isfinite(t)
        p = o + np.where(fin, t, 0.0)[..., None] * d
        cut = np.zeros(t.shape, bool)
        for a, b, c, dd in planes:
            cut |= a * p[..., 0] + b * p[..., 1] + c * p[..., 2] > dd
        out.append(np.where(fin & ~cut, t, np.inf))
    return out


def _nearest(sc: Scene, o, d):
    """(t, index into _visible) of the closest hit with t > EPSILON; index −1 for a miss."""
    best = np.full(o.shape[:-1], np.inf)
    idx = np.full(o.shape[:-1], -1)
    for k, (ob, pl) in enumerate(_visible_c(sc)):
        for t in _cands(ob, pl, o, d):
            t = np.where(t > EPSILON, t, np.inf)
            closer = t < best
            best = np.where(closer, t, best)
            idx = np.where(closer, k, idx)
    return best, idx


def _shadow(sc: Scene, p, L, maxdist):
    """Light transmitted along shadow rays: 0 if blocked, else Π(1 − opacity).  A
    transparent object filters even where it is clipped (§3.8: the opacity test first)."""
    f = np.ones(p.shape[:-1])
    for ob, pl in _flat(sc):
        opq = ob.tex.opacity >= 0.99999
        for t in _cands(ob, pl, p, L, clip=opq):
            hit = (t > EPSILON) & (t < maxdist)
            f = np.where(hit, 0.0 if opq else f * (1.0 - float(f32(ob.tex.opacity))), f)
    return f


def background(sc: Scene, o, d) -> np.ndarray:
    """Background colour of rays (o, d) (§6.8): solid or a gradient."""
    if sc.gradient is None:
        return np.broadcast_to(f32(sc.background), o.shape).copy()
    return sc.gradient.color(o, d)


def _fogged(sc: Scene, c, r):
    f = sc.fog.factor(r)[..., None]
    return f * c + (1.0 - f) * f32(sc.fog.color)


def _trace(sc: Scene, o, d, depth: int, tc: int, primary: bool = False) -> np.ndarray:
    col = background(sc, o, d)
    if sc.fog is not None and not sc.fog_vmd:
        col = _fogged(sc, col, np.full(o.shape[:-1], 1e18))     # radial: a miss is fogged at FHUGE
    t, idx = _nearest(sc, o, d)
    for k, ob in enumerate(_visible(sc)):
        m = idx == k
        if not m.any():
            continue
        if isinstance(ob, LightBall):          # flat light colour: no lighting, no recursion, no fog
            col[m] = f32(ob.tex.color)
            continue
        col[m] = _shade(sc, ob, o[m], d[m], t[m], depth, tc, primary)
    return col


def _shade(sc: Scene, ob, o, d, t, depth: int, tc: int, primary: bool = False) -> np.ndarray:
    tex = ob.tex
    n = o.shape[0]
    op = float(f32(tex.opacity))
    p = o + t[:, None] * d

    def transmit(w):
        if depth <= 1:
            return background(sc, o, d)        # the incident ray's background, unscaled
        return w * _trace(sc, p + EPSILON * d, d, depth - 1, tc - 1)

    if op < 1.0 and tc < 1:
        return transmit(1.0)
    N = ob.normal(p)
    N = np.where((_dot(N, d) > 0)[:, None], -N, N)
    C = f32(tex.color)
    ka, kd, ks = (float(x) for x in f32((tex.ambient, tex.diffuse, tex.specular)))
    phong, psize = float(f32(tex.phong)), float(f32(tex.phong_size))
    D = np.zeros((n, 3))
    Ph = np.zeros((n, 3))
    if kd > MINCONTRIB or phong > MINCONTRIB:
        for light in reversed(sc.lights):           # Tachyon's list order (sum order only)
            L, dist, fac = light.towards(p)
            I = _dot(N, L) * fac
            lit = I > MINCONTRIB
            sh = np.zeros(n)
            if lit.any():
                sh[lit] = _shadow(sc, p[lit], L[lit], dist[lit])
            vis = lit & (sh > 0)
            lc = f32(light.color)
            D += np.where(vis[:, None], (I * sh)[:, None] * lc, 0.0)
            if phong > MINCONTRIB:
                Hv = L - d
                nh = _dot(N, Hv)
                with np.errstate(invalid="ignore", divide="ignore"):
                    h = np.where(nh > MINCONTRIB,
                                 np.power(np.maximum(nh, 0) / np.linalg.norm(Hv, axis=-1), psize), 0.0)
                tint = C if tex.metal else lc
                Ph += np.where(vis[:, None], (h * phong)[:, None] * tint, 0.0)
    c = C * (kd * D + ka)
    c = c + Ph
    if ks > MINCONTRIB:
        if depth <= 1:
            c = c + background(sc, o, d)
        else:
            R = d - 2.0 * _dot(d, N)[:, None] * N
            c = c + ks * _trace(sc, p + EPSILON * R, R, depth - 1, tc)
    if op < 1.0 - MINCONTRIB:
        alpha = np.full(n, op)
        if sc.trans_raster3d or tex.r3d:
            alpha = 0.25 * np.square(1.0 + np.cos(np.pi * (1.0 - op) * _dot(N, d)))
        tau = transmit((1.0 - alpha)[:, None])
        if sc.trans_vmd:
            c = c * alpha[:, None]
        c = c + tau
    if sc.fog is not None:
        r = t * _dot(d, _norm(f32(sc.camera.viewdir))) if (sc.fog_vmd and primary) else t
        c = _fogged(sc, c, r)
    return c


def render(sc: Scene, shift: Tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """The float64 image (H, W, 3), row 0 = top: Tachyon's 1-spp render of ``sc``."""
    o, d = primary_rays(sc, shift)
    H, W = sc.height, sc.width
    tc = sc.trans_max_surfaces if sc.trans_max_surfaces is not None else 2 ** 31 - 1
    col = _trace(sc, o.reshape(-1, 3), d.reshape(-1, 3), sc.raydepth, tc, primary=True)
    return col.reshape(H, W, 3)


def coverage(sc: Scene) -> np.ndarray:
    """(H, W) bool: pixels whose primary ray hits any object."""
    o, d = primary_rays(sc)
    t, idx = _nearest(sc, o.reshape(-1, 3), d.reshape(-1, 3))
    return (idx >= 0).reshape(sc.height, sc.width)


def sensitive(sc: Scene, eps_px: float = 0.05, jump: int = 16) -> np.ndarray:
    """(H, W) bool: pixels whose 8-bit value jumps by more than ``jump`` when the lattice
    point moves by ``eps_px`` of a pixel in x or y.  Smooth shading never changes that
    fast, so these are the rays that graze a silhouette, a rim or a shadow edge (where
    float32 and float64 may disagree about the hit)."""
    base = quantize8(render(sc)).astype(np.int16)
    out = np.zeros(base.shape[:2], bool)
    for sh in ((eps_px, 0.0), (-eps_px, 0.0), (0.0, eps_px), (0.0, -eps_px)):
        q = quantize8(render(sc, sh)).astype(np.int16)
        out |= np.abs(q - base).max(axis=2) > jump
    return out


def read_ppm8(path) -> np.ndarray:
    """An 8-bit binary PPM (what ``tachyon-nox -format PPM`` writes) as int16 (H, W, 3)."""
    data = open(path, "rb").read()
    magic, w, h, maxval, _ = data.split(maxsplit=4)
    assert magic == b"P6" and int(maxval) == 255
    w, h = int(w), int(h)
    return np.frombuffer(data, np.uint8, offset=len(data) - w * h * 3).reshape(h, w, 3).astype(np.int16)
