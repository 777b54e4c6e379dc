"""The native engine's sensor: Tachyon's CAMERA as Mitsuba's built-in sensors.

PERSPECTIVE -> ``perspective`` (vertical fov 2·atan(1/(2·zoom)), spec §5),
ORTHOGRAPHIC -> ``orthographic`` (window (W/H)/(a·z) × 1/z world units),
PERSPECTIVE_DOF -> ``thinlens`` (focus distance 1, the equal-area disc of Tachyon's
rectangular lens, radius sqrt(APERTURE²·px·py/π); spec §5).

Tachyon's image-right is UPDIR × VIEWDIR (left-handed, spec §5): the sensor's
``to_world`` is Mitsuba's look-at with its x axis negated, so the image comes out as
Tachyon's without flipping pixels. The half-pixel offset of Tachyon's sample lattice is
reproduced with the principal point (perspective/thinlens) or a shifted frame
(orthographic).

Where no built-in is exact -- FISHEYE (latitude/longitude), ASPECTRATIO ≠ 1 or a FRUSTUM
whose pixels are not square (non-square pixels), PERSPECTIVE_DOF with antialiasing
(Tachyon's lens is a rectangle and its lattice has the half-pixel shift, ``thinlens`` has
a disc and no principal point) -- ``sensor="tachyon"`` gives the registered sensor
``tachyon_camera`` (:mod:`.sensors`), exact; the default ``sensor="builtin"`` keeps the
scene to plugins that ship with Mitsuba and draws the nearest built-in (a perspective
with Tachyon's vertical field of view, the frustum's centre as principal point) with a
warning. An off-centre FRUSTUM with square pixels is exact with the built-ins (principal
point, or a shifted orthographic frame).

``scale`` (the compiler's world scale k, positions × k): the camera's position, the
orthographic window, the focus distance and the lens are lengths and are multiplied by
it; angles (fields of view, the fisheye window) are not.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np


@dataclass(frozen=True)
class Pose:
    """Camera values the parameter keys ``camera.*`` address (float64, world frame)."""
    center: np.ndarray
    viewdir: np.ndarray
    updir: np.ndarray
    zoom: float


def _unit(v):
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def frame(viewdir, updir):
    """(view, up) as Tachyon orthonormalises them (spec §5), with a stand-in up when
    UPDIR is parallel to VIEWDIR."""
    view = _unit(viewdir)
    right = np.cross(np.asarray(updir, np.float64), view)
    if np.linalg.norm(right) < 1e-12:
        alt = np.array([0.0, 1.0, 0.0]) if abs(view[1]) < 0.9 else np.array([0.0, 0.0, 1.0])
        right = np.cross(alt, view)
    right = _unit(right)
    return view, _unit(np.cross(view, right))


def to_world(center, viewdir, updir, T):
    """Sensor-to-world transform (type ``T``: ``mi.ScalarTransform4f`` or, for
    differentiable values, ``mi.Transform4f``) for a camera at ``center``."""
    view, up = frame(viewdir, updir)
    c = [float(x) for x in center]
    look = T().look_at(origin=c, target=[c[k] + float(view[k]) for k in range(3)],
                       up=[float(x) for x in up])
    return look @ T().scale([-1.0, 1.0, 1.0])


def fov_y(zoom: float, frustum=None) -> float:
    if frustum is not None:
        l, r, b, t = frustum
        return 2.0 * math.degrees(math.atan(abs(t - b) / 2.0))
    return 2.0 * math.degrees(math.atan(0.5 / zoom))


SENSORS = ("builtin", "tachyon")
# Mitsuba samplers a native scene may use (NativeOptions.sampler)
SAMPLERS = ("independent", "ldsampler", "stratified", "multijitter")


def window(cam, width: int, height: int):
    """Tachyon's window (l, r, b, t) and lens extents (px, py) of spec §5."""
    px = (width / height) / cam.aspect / cam.zoom
    py = 1.0 / cam.zoom
    if cam.frustum is not None:
        return tuple(float(x) for x in cam.frustum), px, py
    return (-px / 2, px / 2, -py / 2, py / 2), px, py


def inexact(cam, width: int, height: int) -> list:
    """Why no built-in sensor draws this camera exactly (empty: one does)."""
    (l, r, b, t), _, _ = window(cam, width, height)
    why = []
    if cam.projection == "fisheye":
        why.append("FISHEYE (latitude/longitude) has no built-in Mitsuba sensor")
    elif cam.projection != "orthographic" and abs(abs(r - l) / width - abs(t - b) / height) > 1e-6 * abs(t - b) / height:
        # the perspective built-ins assume square pixels (ASPECTRATIO, or a FRUSTUM of
        # another shape); the orthographic one takes each half-extent on its own
        why.append(f"non-square pixels (ASPECTRATIO {cam.aspect:g} or the FRUSTUM's shape) have no "
                   "built-in sensor; pixels are square here")
    if cam.projection == "perspective_dof" and cam.aperture > 0 and cam.antialiasing > 0:
        why.append("PERSPECTIVE_DOF's rectangular lens and half-pixel lattice are drawn by thinlens "
                   "(a disc of the same area, pixel centres)")
    return why


def registered_dict(scene, width: int, height: int, scale: float = 1.0) -> dict:
    """The ``tachyon_camera`` sensor (no film/sampler) for ``scene.camera``."""
    import mitsuba as mi
    cam = scene.camera
    (l, r, b, t), px, py = window(cam, width, height)
    proj = cam.projection
    if proj == "perspective_dof" and not (cam.aperture > 0 and cam.antialiasing > 0):
        proj = "perspective"         # Tachyon blurs only with antialiasing (spec §5)
    k = float(scale)
    wk = k if proj == "orthographic" else 1.0
    s = {"type": "tachyon_camera", "projection": proj,
         "to_world": to_world(np.asarray(cam.center, np.float64) * k, cam.viewdir, cam.updir,
                              mi.ScalarTransform4f),
         "left": l * wk, "right": r * wk, "bottom": b * wk, "top": t * wk, "far_clip": 1e7 * k}
    if proj == "perspective_dof":
        s.update(lens_x=cam.aperture * px * k, lens_y=cam.aperture * py * k, focus_distance=k)
    return s


def sensor_dict(scene, width: int, height: int, spp: int, warn=None, sensor: str = "builtin",
                scale: float = 1.0, sampler: str = "independent") -> dict:
    """The ``sensor`` entry of the scene dict: ``sensor="tachyon"`` gives the registered
    sensor where no built-in is exact (:func:`inexact`), built-ins otherwise; ``sampler``:
    one of :data:`SAMPLERS`."""
    film = {"type": "hdrfilm", "width": int(width), "height": int(height),
            "pixel_format": "rgba", "rfilter": {"type": "box"}, "sample_border": False}
    if sensor == "tachyon" and inexact(scene.camera, width, height):
        from . import sensors
        sensors.register()
        s = registered_dict(scene, width, height, scale)
    else:
        s = builtin_dict(scene, width, height, warn, scale)
    s["film"] = film
    s["sampler"] = {"type": sampler, "sample_count": int(spp)}
    return s


def builtin_dict(scene, width: int, height: int, warn=None, scale: float = 1.0) -> dict:
    """The nearest built-in sensor (no film/sampler), with a warning where it is not exact."""
    import mitsuba as mi
    cam = scene.camera
    T = mi.ScalarTransform4f
    k = float(scale)
    view, up = frame(cam.viewdir, cam.updir)
    right = np.cross(up, view)
    (l, r, b, t), px, py = window(cam, width, height)
    proj = "perspective" if cam.projection == "fisheye" else cam.projection
    nearest = inexact(cam, width, height)
    frustum = cam.frustum
    ppx, ppy = 0.5 / width, -0.5 / height      # Tachyon's samples sit +½ px right and up
    if frustum is not None:
        # off-centre window: the principal point moves to the window's centre; the
        # horizontal extent follows the vertical one (square pixels)
        ppx += (l + r) / 2 / max(abs(r - l), 1e-30)
        ppy -= (b + t) / 2 / max(abs(t - b), 1e-30)
    if nearest and warn is not None:
        warn("native engine: " + "; ".join(nearest) + " (nearest built-in sensor used; "
             "sensor='tachyon' draws it exactly)", cam.loc)
    tw = to_world(np.asarray(cam.center, np.float64) * k, cam.viewdir, cam.updir, T)
    if proj == "orthographic":
        # Mitsuba's orthographic film spans [-1,1] × [-1/aspect, 1/aspect] before to_world
        hx, hy = abs(r - l) / 2 * k, abs(t - b) / 2 * k
        hy_film = hy * (width / height)
        # half a pixel right and up, plus the window's centre (an off-centre FRUSTUM)
        shift = right * (hx / width + (l + r) / 2 * k) + up * (hy / height + (b + t) / 2 * k)
        return {"type": "orthographic",
                "to_world": T().translate([float(x) for x in shift]) @ tw @ T().scale([hx, hy_film, 1.0]),
                "near_clip": 1e-6 * k, "far_clip": 1e7 * k}
    s = {"type": "perspective", "to_world": tw, "fov": fov_y(cam.zoom, frustum), "fov_axis": "y",
         "near_clip": 1e-4 * k, "far_clip": 1e7 * k,
         "principal_point_offset_x": ppx, "principal_point_offset_y": ppy}
    if proj == "perspective_dof" and cam.aperture > 0 and cam.antialiasing > 0:
        s["type"] = "thinlens"
        s["aperture_radius"] = math.sqrt(cam.aperture ** 2 * px * py / math.pi) * k
        s["focus_distance"] = k
        del s["principal_point_offset_x"], s["principal_point_offset_y"]
    return s


def moved(cam, pose: Pose):
    """``cam`` (a ``model.Camera``) with the values of the ``camera.*`` keys."""
    vec = lambda v: tuple(float(x) for x in np.asarray(v, np.float64).ravel())
    return dataclasses.replace(cam, center=vec(pose.center), viewdir=vec(pose.viewdir),
                               updir=vec(pose.updir), zoom=float(pose.zoom))


def rebuilt_dict(cam, width: int, height: int, kind: str, scale: float = 1.0) -> dict:
    """The sensor dict (no film/sampler) the compiler builds for camera ``cam`` (the model's
    units) in a world ``scale`` times larger, of the type it chose (``kind``: the built
    sensor's type; it does not depend on the pose or ZOOM). The same steps as the compiler:
    the scaled camera, then :func:`registered_dict` or :func:`builtin_dict`, then the
    lengths the model does not hold."""
    from . import world_scale
    view = SimpleNamespace(camera=world_scale.scaled_camera(cam, scale))
    d = registered_dict(view, width, height) if kind == "tachyon_camera" else builtin_dict(view, width, height)
    return world_scale.scale_sensor(d, scale)


def sensor_values(d: dict, width: int, height: int) -> dict:
    """The Mitsuba parameters (``mi.traverse`` names of the sensor) of sensor dict ``d``
    that a camera change can alter: ``to_world``; ``x_fov`` (the dict's vertical ``fov``
    as Mitsuba converts it for the film's aspect), ``aperture_radius``, the principal
    point (perspective kinds); ``window`` and ``lens`` (``tachyon_camera``)."""
    import mitsuba as mi
    out = {"to_world": mi.Transform4f(mi.Matrix4f(np.array(d["to_world"].matrix, np.float64)))}
    if "fov" in d:
        fy = math.radians(d["fov"])
        out["x_fov"] = mi.Float(math.degrees(2.0 * math.atan(math.tan(fy / 2.0) * width / height)))
    for n in ("aperture_radius", "focus_distance", "principal_point_offset_x", "principal_point_offset_y"):
        if n in d:
            out[n] = mi.Float(float(d[n]))
    if d["type"] == "tachyon_camera":
        out["window"] = mi.Float([float(d[n]) for n in ("left", "right", "bottom", "top")])
        out["lens"] = mi.Float([float(d.get(n, 0.0)) for n in ("lens_x", "lens_y")])
    return out


def pose_of(scene) -> Pose:
    cam = scene.camera
    return Pose(np.asarray(cam.center, np.float64), np.asarray(cam.viewdir, np.float64),
                np.asarray(cam.updir, np.float64), float(cam.zoom))
