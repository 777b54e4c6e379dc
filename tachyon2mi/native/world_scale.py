"""The native scene's world scale: the whole scene multiplied by a power of two k.

The many-sphere representation (:mod:`.spheres`: one ``linearcurve`` segment per sphere) is
exact only for radii >= 1 in world units, so when the compiler puts spheres into curves it
builds the scene in a world k times larger (``k = spheres.scene_scale(radii)``, a power of
two, so that multiplying float32 or float64 coordinates by it is exact). The image must not
change. This module owns that mapping:

* :func:`scaled_scene` makes the scaled copy of the scene model the compiler reads: every
  position and length x k (sphere, cylinder, plane, ring, box, triangle, SCAPE, SCALARVOL
  boxes, light centres and radii, camera centre, clip planes' offsets, orthographic window
  via ZOOM / k and an orthographic FRUSTUM x k), LIGHT ATTENUATION per-distance terms
  (linear / k, quadratic / k^2, so that the factor at k·d equals the original at d), FOG
  START / END x k and DENSITY / k. Derived values then follow by themselves: a point or spot
  light's intensity π·COLOR·d_ref² grows by k² (Mitsuba's 1/d² fall-off), the gradient
  lights' radii (a fraction of the scene diagonal) by k, a SCALARVOL's sigma_t
  (OPACITY / box diagonal) by 1/k. Directions, colours, directional irradiance, emitted
  radiance and the environment are unchanged.
* :func:`scale_sensor` fixes what the sensor dict holds in world units but does not read
  from the model (the focus distance, Tachyon's fixed 1, and the lens size, of ``thinlens``
  and of the registered ``tachyon_camera``).
* :func:`scale_meshes` multiplies the vertex positions of meshes built from the unscaled
  model (a SCAPE's heights do not follow its X/Z scale, so SCAPEs are built unscaled and
  scaled afterwards).

Parameter keys stay in the user's units (:mod:`.params` multiplies by k when it writes).
Texture functions evaluated in world space (``materials="tachyon"`` with TEXFUNC != 0) are
not rescaled; :func:`allowed` refuses a scale for such scenes.
"""
from __future__ import annotations

import dataclasses
from typing import Dict

import numpy as np

from .. import model


def allowed(scene: model.Scene, materials: str) -> bool:
    """Whether the scene may be built in a scaled world: not when the Tachyon-look BSDF
    evaluates a world-space texture function (its coordinates would change)."""
    if materials != "tachyon":
        return True
    return all(t.texfunc == 0 for t in scene.textures)


def _arr(obj, k, names):
    return dataclasses.replace(obj, **{n: np.asarray(getattr(obj, n), np.float64) * k for n in names})


def _vec(v, k):
    return tuple(float(x) * k for x in v)


def _light(l, k):
    if isinstance(l, model.DirectionalLight):
        return l
    att = l.attenuation
    if att is not None:
        att = dataclasses.replace(att, linear=att.linear / k, quadratic=att.quadratic / (k * k))
    return dataclasses.replace(l, center=_vec(l.center, k), rad=float(l.rad) * k, attenuation=att)


def scaled_camera(cam: model.Camera, k) -> model.Camera:
    """The camera of :func:`scaled_scene` (also for ``camera.*`` keys, :mod:`.params`)."""
    return _camera(cam, k) if k != 1.0 else cam


def _camera(cam: model.Camera, k):
    kw = {"center": _vec(cam.center, k)}
    if cam.projection == "orthographic":
        # the window is 1/ZOOM (or the FRUSTUM) world units wide; perspective ones are angles
        kw["zoom"] = cam.zoom / k
        if cam.frustum is not None:
            kw["frustum"] = tuple(float(x) * k for x in cam.frustum)
    return dataclasses.replace(cam, **kw)


def _fog(f: model.Fog, k):
    if f.mode == "off":
        return f
    return dataclasses.replace(f, start=f.start * k, end=f.end * k, density=f.density / k)


def _clip(c: model.ClipGroup, k):
    p = np.array(c.planes, np.float64, copy=True)
    if p.size:
        p[:, 3] *= k                      # a·p > d: the normal stays, the offset scales
    return dataclasses.replace(c, planes=p)


def scaled_scene(scene: model.Scene, k: float) -> model.Scene:
    """The scene model in a world ``k`` times larger (module docstring); ``scene`` itself
    is left as it is. ``k == 1`` returns ``scene``."""
    if k == 1.0:
        return scene
    g = scene.geometry
    tri = g.triangles
    geo = dataclasses.replace(
        g,
        spheres=_arr(g.spheres, k, ("center", "radius")),
        cylinders=_arr(g.cylinders, k, ("base", "apex", "radius")),
        infinite_cylinders=_arr(g.infinite_cylinders, k, ("center", "radius")),
        planes=_arr(g.planes, k, ("center",)),
        rings=_arr(g.rings, k, ("center", "inner", "outer")),
        boxes=_arr(g.boxes, k, ("min", "max")),
        triangles=dataclasses.replace(tri, vertices=np.asarray(tri.vertices, np.float64) * k),
        scapes=tuple(dataclasses.replace(s, scale=_vec(s.scale, k), center=_vec(s.center, k))
                     for s in g.scapes),
        volumes=tuple(dataclasses.replace(v, min=_vec(v.min, k), max=_vec(v.max, k)) for v in g.volumes))
    st = scene.settings
    return dataclasses.replace(
        scene, geometry=geo, camera=_camera(scene.camera, k),
        lights=tuple(_light(l, k) for l in scene.lights),
        settings=dataclasses.replace(st, fog=_fog(st.fog, k)),
        clip_groups=tuple(_clip(c, k) for c in scene.clip_groups))


# the sensor lengths that do not come from the scaled model: Tachyon's fixed focal distance 1
# and the lens size (``thinlens``; the registered ``tachyon_camera``'s PERSPECTIVE_DOF lens)
_SENSOR_LENGTHS = {"thinlens": ("focus_distance", "aperture_radius"),
                   "tachyon_camera": ("focus_distance", "lens_x", "lens_y")}


def scale_sensor(sensor: Dict, k: float) -> Dict:
    """Lengths of the sensor dict that do not come from the model (:data:`_SENSOR_LENGTHS`)."""
    if k != 1.0:
        for name in _SENSOR_LENGTHS.get(sensor.get("type"), ()):
            if name in sensor:
                sensor[name] = float(sensor[name]) * k
    return sensor


def scale_meshes(meshes: Dict[str, tuple], keys, k: float) -> None:
    """Multiply the vertex positions of the ``mi.Mesh`` objects under ``keys`` by ``k``."""
    if k == 1.0:
        return
    import mitsuba as mi
    for key in keys:
        m = meshes[key][0]
        p = mi.traverse(m)
        p["vertex_positions"] = p["vertex_positions"] * k
        p.update()


def with_scapes_of(scaled: model.Scene, user: model.Scene) -> model.Scene:
    """``scaled`` with the user's (unscaled) SCAPEs, for building their meshes."""
    if scaled is user or not user.geometry.scapes:
        return scaled
    return dataclasses.replace(scaled, geometry=dataclasses.replace(scaled.geometry,
                                                                    scapes=user.geometry.scapes))
