"""Clip groups (START_CLIPGROUP … END_CLIPGROUP, spec §3.8) in the native scene.

Tachyon discards a hit p on an object of a clip group when a·p > d for any of the
group's planes (a, b, c, d), and the ray goes on behind it. The native scene says the
same thing in Mitsuba's terms: the object's BSDF is wrapped in a built-in ``mask``
whose opacity is the registered texture ``tachyon_clip`` — 1 where p is inside every
plane, 0 where it is clipped — evaluated at the world-space hit point ``si.p``. Where
the opacity is 0 the surface does not exist: camera and bounce rays pass it as a null
interaction (``volpath`` counts no bounce for it), and ``volpath``'s shadow rays pass
it through ``mask``'s null transmission, so clipped parts cast no shadow. The clip is
exact for every shape kind (spheres, cylinders, planes, rings, boxes, meshes): it is
tested per hit point, not by cutting geometry.

How the compiler uses it: :func:`split_textures` gives every (texture, clip group) pair
in use a texture of its own (:class:`ClippedTexture`, appended to the scene's textures,
the geometry's texture indices remapped), so every shape builder groups primitives by
clip group without knowing about clipping; :func:`wrap_maker` makes those textures'
BSDFs ``mask(tachyon_clip, <the look's BSDF>)``.

Differences from Tachyon: a *transparent* object still filters Tachyon's shadow rays
where it is clipped away (spec §3.8's quirk); here a clipped part is simply absent.
``path`` cannot let shadow rays through any surface (it tests visibility with
``ray_test``), so a scene with clip groups defaults to ``volpath``.
"""
from __future__ import annotations

import dataclasses
from typing import Dict, List, Tuple

import numpy as np

from .. import model

TEXTURE_NAME = "tachyon_clip"
_registered = set()


@dataclasses.dataclass(frozen=True)
class ClippedTexture(model.Texture):
    """A texture used by the objects of one clip group: ``planes`` is ((a, b, c, d), …)."""
    clip: int = -1
    planes: Tuple[Tuple[float, float, float, float], ...] = ()


_GEOMETRY_ARRAYS = ("spheres", "cylinders", "infinite_cylinders", "planes", "rings", "boxes", "triangles")


def planes_text(planes) -> str:
    """The ``planes`` property of ``tachyon_clip``: 4 numbers a plane, space separated
    (a string, so the XML export can carry any number of planes)."""
    return " ".join(repr(float(x)) for p in planes for x in p)


def texture_dict(planes) -> dict:
    return {"type": TEXTURE_NAME, "planes": planes_text(planes)}


def clip_bsdf(inner: dict, planes) -> dict:
    """``inner`` restricted to the inside of ``planes``."""
    return {"type": "mask", "opacity": texture_dict(planes), "bsdf": inner}


def is_clipped(scene: model.Scene) -> bool:
    if not scene.clip_groups:
        return False
    g = scene.geometry
    return (any(np.any(np.asarray(getattr(g, n).clip) >= 0) for n in _GEOMETRY_ARRAYS)
            or any(s.clip >= 0 for s in g.scapes) or any(v.clip >= 0 for v in g.volumes))


def split_textures(scene: model.Scene) -> model.Scene:
    """The scene with one texture per (texture, clip group) pair in use; the same scene
    when nothing is clipped. SCALARVOLs are not textured surfaces: their clip is cut into
    the medium's density grid (:mod:`.volume_clip`)."""
    if not is_clipped(scene):
        return scene
    textures: List[model.Texture] = list(scene.textures)
    index: Dict[Tuple[int, int], int] = {}

    def virtual(t: int, c: int) -> int:
        if c < 0 or c >= len(scene.clip_groups):
            return t
        if (t, c) not in index:
            planes = tuple(tuple(float(x) for x in row) for row in np.asarray(scene.clip_groups[c].planes, np.float64))
            fields = {f.name: getattr(scene.textures[t], f.name) for f in dataclasses.fields(model.Texture)}
            index[(t, c)] = len(textures)
            textures.append(ClippedTexture(**fields, clip=c, planes=planes))
        return index[(t, c)]

    g = scene.geometry
    changes = {}
    for name in _GEOMETRY_ARRAYS:
        arr = getattr(g, name)
        if not len(arr) or not np.any(np.asarray(arr.clip) >= 0):
            continue
        tex = np.asarray(arr.texture).copy()
        for i in np.nonzero(np.asarray(arr.clip) >= 0)[0]:
            tex[i] = virtual(int(tex[i]), int(arr.clip[i]))
        changes[name] = dataclasses.replace(arr, texture=tex.astype(np.asarray(arr.texture).dtype))
    scapes = tuple(dataclasses.replace(s, texture=virtual(int(s.texture), s.clip)) if s.clip >= 0 else s
                   for s in g.scapes)
    if scapes != g.scapes:
        changes["scapes"] = scapes
    return dataclasses.replace(scene, textures=tuple(textures), geometry=dataclasses.replace(g, **changes))


def wrap_maker(make):
    """A BSDF maker that clips the BSDFs of :class:`ClippedTexture` textures."""
    def clipped(tex, *args, **kwargs):
        d = make(tex, *args, **kwargs)
        if isinstance(tex, ClippedTexture):
            d = clip_bsdf(d, tex.planes)
        return d
    clipped.__wrapped__ = make
    return clipped


def unclipped(d: dict) -> dict:
    """The nearest built-in of a clipped BSDF dict (for Mitsuba's own renderer): its
    unclipped BSDF."""
    if isinstance(d, dict) and d.get("type") == "mask" and isinstance(d.get("opacity"), dict) \
            and d["opacity"].get("type") == TEXTURE_NAME:
        return d["bsdf"]
    return d


def hoist_textures(d: dict) -> Dict[str, dict]:
    """Move every ``tachyon_clip`` texture of the scene dict ``d`` to a top-level entry
    ``clip_<k>`` (one per plane set) and reference it; returns the new entries. Mitsuba's
    XML writer cannot name a Python-registered plugin's tag, so the export writes these
    top-level elements itself."""
    out: Dict[str, dict] = {}
    by_planes: Dict[str, str] = {}

    def walk(v):
        if not isinstance(v, dict):
            return v
        if v.get("type") == TEXTURE_NAME:
            k = by_planes.setdefault(v["planes"], f"clip_{len(by_planes)}")
            out[k] = dict(v)
            return {"type": "ref", "id": k}
        return {k: walk(x) for k, x in v.items()}

    for k in list(d):
        if isinstance(d[k], dict) and k != "type":
            d[k] = walk(d[k])
    return out


def clip_soup(P: np.ndarray, A: np.ndarray, planes) -> Tuple[np.ndarray, np.ndarray]:
    """Cut a triangle soup to the inside of ``planes`` exactly (Sutherland–Hodgman per
    triangle, winding kept). P: (T, 3, 3) corners, A: (T, 3, k) per-corner attributes
    interpolated along the cut edges. Returns the new (P, A)."""
    P = np.asarray(P, np.float64)
    A = np.asarray(A, np.float64)
    for a, b, c, d in planes:
        if not len(P):
            break
        sd = P @ np.array([a, b, c], np.float64) - d              # (T, 3): > 0 is clipped
        inside = sd <= 0
        n_in = inside.sum(1)
        keep_P, keep_A = [P[n_in == 3]], [A[n_in == 3]]
        for count in (1, 2):
            sel = np.nonzero(n_in == count)[0]
            if not len(sel):
                continue
            # roll each triangle so its odd corner (the one inside for 1, outside for 2) is first
            odd = inside[sel] if count == 1 else ~inside[sel]
            r = np.argmax(odd, axis=1)
            idx = (r[:, None] + np.arange(3)[None, :]) % 3
            p = np.take_along_axis(P[sel], idx[..., None], 1)
            at = np.take_along_axis(A[sel], idx[..., None], 1)
            s_ = np.take_along_axis(sd[sel], idx, 1)

            def cut(i, j):
                t = (s_[:, i] / (s_[:, i] - s_[:, j]))[:, None]
                return p[:, i] + t * (p[:, j] - p[:, i]), at[:, i] + t * (at[:, j] - at[:, i])
            (x01, a01), (x02, a02) = cut(0, 1), cut(0, 2)
            if count == 1:
                keep_P.append(np.stack([p[:, 0], x01, x02], 1))
                keep_A.append(np.stack([at[:, 0], a01, a02], 1))
            else:                          # corners 1, 2 inside: the quad 1, 2, x02, x01
                keep_P += [np.stack([p[:, 1], p[:, 2], x02], 1), np.stack([p[:, 1], x02, x01], 1)]
                keep_A += [np.stack([at[:, 1], at[:, 2], a02], 1), np.stack([at[:, 1], a02, a01], 1)]
        P, A = np.concatenate(keep_P), np.concatenate(keep_A)
    return P, A


def clipped_mesh(mesh, planes, name: str):
    """An ``mi.Mesh`` cut exactly to the inside of ``planes`` (normals renormalised,
    ``vertex_color`` interpolated), or None when nothing is left."""
    import mitsuba as mi
    from .shapes import make_mesh
    p = mi.traverse(mesh)
    V = np.array(p["vertex_positions"], np.float64).reshape(-1, 3)
    F = np.array(p["faces"], np.int64).reshape(-1, 3)
    parts = []
    has_n = mesh.has_vertex_normals()
    if has_n:
        parts.append(np.array(p["vertex_normals"], np.float64).reshape(-1, 3))
    has_c = "vertex_color" in p.keys()
    if has_c:
        parts.append(np.array(p["vertex_color"], np.float64).reshape(-1, 3))
    attrs = np.concatenate(parts, 1) if parts else np.zeros((len(V), 0))
    P, A = clip_soup(V[F], attrs[F], planes)
    if not len(P):
        return None
    V2 = P.reshape(-1, 3)
    F2 = np.arange(len(V2)).reshape(-1, 3)
    A2 = A.reshape(len(V2), -1)
    N = A2[:, :3] / np.maximum(np.linalg.norm(A2[:, :3], axis=1, keepdims=True), 1e-30) if has_n else None
    C = A2[:, 3 * has_n:3 * has_n + 3] if has_c else None
    return make_mesh(name, V2, F2, N, C)


def planes_of(bsdf: dict):
    """The planes of a clipped BSDF dict (None when it is not clipped)."""
    if unclipped(bsdf) is bsdf:
        return None
    v = [float(x) for x in bsdf["opacity"]["planes"].split()]
    return [tuple(v[i:i + 4]) for i in range(0, len(v), 4)]


def _texture_class():
    import drjit as dr
    import mitsuba as mi

    class TachyonClip(mi.Texture):
        """1 inside every plane (a·p ≤ d), 0 where Tachyon clips (spec §3.8)."""

        def __init__(self, props):
            mi.Texture.__init__(self, props)
            vals = [float(x) for x in str(props.get("planes", "")).split()]
            if len(vals) % 4:
                raise ValueError(f"{TEXTURE_NAME}: 'planes' needs 4 numbers a plane, got {len(vals)}")
            self.planes = [tuple(vals[i:i + 4]) for i in range(0, len(vals), 4)]

        def eval_1(self, si, active=True):
            inside = mi.Bool(True)
            for a, b, c, d in self.planes:
                inside &= a * si.p.x + b * si.p.y + c * si.p.z <= d
            return dr.select(inside, mi.Float(1.0), mi.Float(0.0))

        def eval(self, si, active=True):
            return mi.Color3f(self.eval_1(si, active))

        def eval_3(self, si, active=True):
            return mi.Color3f(self.eval_1(si, active))

        def mean(self):
            return 1.0

        def max(self):
            return 1.0

        def is_spatially_varying(self):
            return True

        def traverse(self, cb):
            pass

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            return f"TachyonClip[{len(self.planes)} planes]"

    return TachyonClip


def register() -> None:
    """Register ``tachyon_clip`` for the active variant (idempotent)."""
    import mitsuba as mi
    from ..render import registration_variant
    v = registration_variant()
    if v in _registered:
        return
    cls = _texture_class()
    mi.register_texture(TEXTURE_NAME, lambda props: cls(props))
    _registered.add(v)
