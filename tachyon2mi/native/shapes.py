"""Tachyon primitives other than spheres as Mitsuba shapes (the native engine).

FCYLINDER / POLYCYLINDER segments -> ``cylinder`` (open, capless like Tachyon's);
CYLINDER (infinite) -> a ``cylinder`` ``PLANE_SCALE`` scene extents long;
PLANE -> a ``rectangle`` of half-size ``PLANE_SCALE`` × the extent of scene and camera,
centred under the camera (docs/native.md: horizon error); RING -> ``disk`` when its
inner radius is 0, else an annulus mesh of ``RING_SEGMENTS`` sides; BOX -> ``cube``;
TRI/STRI/VCSTRI/VERTEXARRAY/TPOLYFILE -> one ``mi.Mesh`` per (texture, kind) group
(STRI/VCSTRI with vertex normals, VCSTRI colours as the ``vertex_color`` attribute);
SCAPE -> a mesh with its vertex normals. Triangle faces are wound toward the camera
(:func:`face_camera`: Mitsuba's silhouette gradients need it).

Meshes are numbered in that order (triangle groups by first appearance, then SCAPEs):
``mesh.<k>`` in the parameter keys and ``mesh_<k>`` in the scene dict.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Tuple

import numpy as np

from .. import model

PLANE_SCALE = 1000.0
RING_SEGMENTS = 256


@dataclass
class MeshInfo:
    key: str
    triangles: np.ndarray          # indices into scene.geometry.triangles (or empty for SCAPE)
    texture: int
    vertex_count: int


def extent(scene: model.Scene) -> Tuple[np.ndarray, float]:
    """Centre and size of the bounded geometry together with the camera."""
    bb = scene.bounding_box()
    cam = np.asarray(scene.camera.center, np.float64)
    if bb is None:
        return cam, 1.0
    lo, hi = np.minimum(bb[0], cam), np.maximum(bb[1], cam)
    return (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)), 1e-6)


def _unit(v):
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def _frame_z(c, n, T, sx, sy=None):
    """A transform putting local z along ``n`` at ``c`` with x/y scaled by sx, sy."""
    n = _unit(n)
    up = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    c = [float(x) for x in c]
    look = T().look_at(origin=c, target=[c[k] + float(n[k]) for k in range(3)], up=[float(x) for x in up])
    return look @ T().scale([float(sx), float(sx if sy is None else sy), 1.0])


def cylinder_transform(base, apex, radius, T):
    """``cylinder`` to_world: local z from 0 to 1 along base -> apex, radius r (works with
    Dr.Jit values under ``mi.Transform4f``)."""
    import drjit as dr
    import mitsuba as mi
    if T is mi.ScalarTransform4f:
        axis = np.asarray(apex, np.float64) - np.asarray(base, np.float64)
        L = float(np.linalg.norm(axis))
        a = axis / max(L, 1e-300)
        up = [0.0, 1.0, 0.0] if abs(a[1]) < 0.9 else [1.0, 0.0, 0.0]
        b = [float(x) for x in base]
        return T().look_at(origin=b, target=[b[k] + float(a[k]) for k in range(3)], up=up) @ \
            T().scale([float(radius), float(radius), L])
    axis = apex - base
    L = dr.norm(axis)
    a = axis / L
    ay = dr.abs(a.y)
    up = dr.select(ay < 0.9, mi.Vector3f(0, 1, 0), mi.Vector3f(1, 0, 0))
    return T().look_at(origin=base, target=base + a, up=up) @ T().scale(mi.Vector3f(radius, radius, L))


@dataclass(frozen=True)
class _Ctx:
    """What the per-primitive builders of :data:`BUILDERS` share."""
    T: object                   # mi.ScalarTransform4f
    bsdf: object                # texture index -> BSDF reference
    ext: float                  # extent of scene and camera


def _cylinder(c, i, x: _Ctx):
    if c.radius[i] <= 0 or np.allclose(c.base[i], c.apex[i]):
        return None
    return {"type": "cylinder", "to_world": cylinder_transform(c.base[i], c.apex[i], c.radius[i], x.T),
            "bsdf": x.bsdf(int(c.texture[i]))}


def _infinite_cylinder(ic, i, x: _Ctx):
    a = _unit(ic.axis[i])
    if ic.radius[i] <= 0 or not np.any(a):
        return None
    half = PLANE_SCALE * x.ext
    b, e = ic.center[i] - a * half, ic.center[i] + a * half
    return {"type": "cylinder", "to_world": cylinder_transform(b, e, ic.radius[i], x.T),
            "bsdf": x.bsdf(int(ic.texture[i]))}


def _ring(r, i, x: _Ctx):
    if r.outer[i] <= r.inner[i] or not np.any(r.normal[i]):
        return None
    if r.inner[i] <= 0:
        return {"type": "disk", "to_world": _frame_z(r.center[i], r.normal[i], x.T, r.outer[i]),
                "bsdf": x.bsdf(int(r.texture[i]))}
    V, F = annulus(np.asarray(r.center[i], np.float64), r.normal[i], float(r.inner[i]), float(r.outer[i]))
    return (make_mesh(f"ring_{i}", V, F), x.bsdf(int(r.texture[i])))


def _box(b, i, x: _Ctx):
    lo, hi = np.minimum(b.min[i], b.max[i]), np.maximum(b.min[i], b.max[i])
    h = np.maximum((hi - lo) / 2, 1e-12)
    return {"type": "cube",
            "to_world": x.T().translate([float(v) for v in (lo + hi) / 2]).scale([float(v) for v in h]),
            "bsdf": x.bsdf(int(b.texture[i]))}


# key prefix -> (the geometry array, the builder of one entry: a dict, an (mi.Mesh, bsdf)
# pair, or None to skip a degenerate primitive)
BUILDERS = {
    "cylinder": ("cylinders", _cylinder),
    "infcylinder": ("infinite_cylinders", _infinite_cylinder),
    "ring": ("rings", _ring),
    "box": ("boxes", _box),
}


def _build(scene: model.Scene, bsdf, prefixes, skip=None) -> Dict[str, object]:
    """The entries of the BUILDERS ``prefixes``, except the indices in ``skip[prefix]``."""
    import mitsuba as mi
    skip = skip or {}
    x = _Ctx(mi.ScalarTransform4f, bsdf, extent(scene)[1])
    out: Dict[str, object] = {}
    for prefix in prefixes:
        field_name, make = BUILDERS[prefix]
        arr = getattr(scene.geometry, field_name)
        drop = skip.get(prefix, ())
        for i in range(len(arr)):
            if i in drop:
                continue
            v = make(arr, i, x)
            if v is not None:
                out[f"{prefix}_{i}"] = v
    return out


def cylinders(scene: model.Scene, bsdf, skip=()) -> Dict[str, dict]:
    """One ``cylinder`` per FCYLINDER (except the indices in ``skip``: drawn as bond curves,
    :mod:`.bonds`) and per infinite CYLINDER."""
    return _build(scene, bsdf, ("cylinder", "infcylinder"), {"cylinder": {int(i) for i in skip}})


def planes(scene: model.Scene, bsdf) -> Dict[str, dict]:
    """Each PLANE as a square ``rectangle`` of half-size PLANE_SCALE × extent, centred
    on the foot of the camera on the plane (so the horizon error is the same in every
    direction: about h / (PLANE_SCALE · extent) radians for a camera h above it)."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    g = scene.geometry
    cam = np.asarray(scene.camera.center, np.float64)
    _, ext = extent(scene)
    out = {}
    for i in range(len(g.planes)):
        n = _unit(g.planes.normal[i])
        if not np.any(n):
            continue
        p0 = np.asarray(g.planes.center[i], np.float64)
        if float(n @ (cam - p0)) < 0:
            n = -n              # face the camera: a self-lit plane's area emitter is one-sided
        foot = cam - n * float(n @ (cam - p0))
        half = PLANE_SCALE * ext
        out[f"plane_{i}"] = {"type": "rectangle", "to_world": _frame_z(foot, n, T, half),
                             "bsdf": bsdf(int(g.planes.texture[i]))}
    return out


def annulus(center, normal, inner, outer, nseg=RING_SEGMENTS):
    """(V, F) of an annulus whose polygon has the exact ring's area between the radii."""
    n = _unit(normal)
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u = _unit(np.cross(n, a))
    v = np.cross(n, u)
    ang = 2 * np.pi * np.arange(nseg) / nseg
    # equal area polygon: r_poly² · n/2 · sin(2π/n) = π r²
    k = math.sqrt(2 * math.pi / (nseg * math.sin(2 * math.pi / nseg)))
    ring = np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v
    V = np.concatenate([center + ring * inner * k, center + ring * outer * k])
    j = np.arange(nseg)
    j1 = (j + 1) % nseg
    F = np.concatenate([np.stack([j, nseg + j, nseg + j1], 1), np.stack([j, nseg + j1, j1], 1)])
    return V, F


def rings_and_boxes(scene: model.Scene, bsdf) -> Dict[str, object]:
    return _build(scene, bsdf, ("ring", "box"))


def make_mesh(name: str, V: np.ndarray, F: np.ndarray, N=None, colors=None):
    """An ``mi.Mesh`` from numpy (float32 positions, uint32 faces, optional vertex normals
    and ``vertex_color``)."""
    import mitsuba as mi
    m = mi.Mesh(name, vertex_count=len(V), face_count=len(F),
                has_vertex_normals=N is not None, props=mi.Properties())
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float(np.ascontiguousarray(V, np.float32).ravel())
    p["faces"] = mi.UInt32(np.ascontiguousarray(F, np.uint32).ravel())
    if N is not None:
        p["vertex_normals"] = mi.Float(np.ascontiguousarray(N, np.float32).ravel())
    p.update()
    if colors is not None:
        m.add_attribute("vertex_color", 3, mi.Float(np.ascontiguousarray(colors, np.float32).ravel()))
    return m


def _normals_for(tri_N, tri_V):
    """Vertex normals of STRI/VCSTRI faces, unit length; a zero normal falls back to the
    face's geometric normal (Tachyon's rule, spec §7.3, is the compiler's business: a
    two-sided BSDF makes the sign irrelevant for shading)."""
    N = np.asarray(tri_N, np.float64).copy()
    fn = np.cross(tri_V[:, 1] - tri_V[:, 0], tri_V[:, 2] - tri_V[:, 0])
    ln = np.linalg.norm(N, axis=2, keepdims=True)
    bad = ln[..., 0] < 1e-30
    N = np.where(bad[..., None], fn[:, None, :], N)
    ln = np.linalg.norm(N, axis=2, keepdims=True)
    return N / np.maximum(ln, 1e-30)


def face_camera(tri_V: np.ndarray, tri_N, camera) -> Tuple[np.ndarray, object]:
    """Faces (F, 3) over the per-triangle vertices ``tri_V`` (T, 3, 3), wound so that each
    geometric normal faces the camera, and the vertex normals (3T, 3) flipped with them.

    Why: Mitsuba's projective integrators evaluate the radiance just inside a silhouette
    with the face's shading normal and, when that normal faces away from the viewer, bend
    it to grazing (``direct_projective.sample_radiance_difference``), so a triangle seen
    from its back side gets a wrong boundary term (measured: +55 % on a lone triangle's
    gradient, docs/native_gradients.md). A ``twosided`` BSDF shades both windings alike,
    and flipping the normals of a reversed face is Tachyon's own rule for a triangle seen
    from behind (spec §7.3, ``off``). The vertex buffer keeps the model's order (only the
    face indices change), so ``mesh.<k>.vertex_positions`` lines up with the scene file."""
    tri_V = np.asarray(tri_V, np.float64)
    g = np.cross(tri_V[:, 1] - tri_V[:, 0], tri_V[:, 2] - tri_V[:, 0])
    away = np.einsum("ij,ij->i", g, np.asarray(camera, np.float64) - tri_V.mean(axis=1)) < 0
    F = np.arange(3 * len(tri_V)).reshape(-1, 3)
    F[away] = F[away][:, [0, 2, 1]]
    if tri_N is None:
        return F, None
    N = np.where(away[:, None, None], -np.asarray(tri_N, np.float64), tri_N)
    return F, N.reshape(-1, 3)


def meshes(scene: model.Scene, bsdf, colour_bsdf) -> Tuple[Dict[str, tuple], List[MeshInfo]]:
    """Triangle groups and SCAPEs as ``(mi.Mesh, bsdf)`` pairs, and their :class:`MeshInfo`."""
    from ..scape import scape_mesh
    t = scene.geometry.triangles
    out, info = {}, []
    if len(t):
        # group: texture, and whether the group has vertex normals / colours
        smooth = (t.kind != model.TRI).astype(np.int64)
        vc = (t.kind == model.VCSTRI).astype(np.int64)
        gid = t.texture.astype(np.int64) * 4 + smooth * 2 + vc
        _, first, inv = np.unique(gid, return_index=True, return_inverse=True)
        for grp in np.argsort(first):
            sel = np.nonzero(inv == grp)[0]
            k = len(info)
            V = t.vertices[sel].reshape(-1, 3)
            is_smooth = t.kind[sel[0]] != model.TRI
            is_vc = t.kind[sel[0]] == model.VCSTRI
            N = _normals_for(t.normals[sel], t.vertices[sel]) if is_smooth else None
            F, N = face_camera(t.vertices[sel], N, scene.camera.center)
            tex = int(t.texture[sel[0]])
            cols = None
            if is_vc:
                kd = scene.textures[tex].diffuse
                cols = np.clip(t.colors[sel].reshape(-1, 3) * kd, 0.0, 1.0)
            key = f"mesh_{k}"
            out[key] = (make_mesh(key, V, F, N, cols), colour_bsdf(tex) if is_vc else bsdf(tex))
            info.append(MeshInfo(key, sel, tex, len(V)))
    for s in scene.geometry.scapes:
        V, N, F = scape_mesh(s)
        if len(F) == 0:
            continue
        nl = np.linalg.norm(N, axis=1)
        N = np.where(nl[:, None] > 0, N, np.array([0.0, 1.0, 0.0]))
        key = f"mesh_{len(info)}"
        out[key] = (make_mesh(key, V, F, N), bsdf(int(s.texture)))
        info.append(MeshInfo(key, np.zeros(0, np.int64), int(s.texture), len(V)))
    return out, info
