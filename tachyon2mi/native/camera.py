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

Mitsuba has no sensor for FISHEYE (latitude/longitude), an off-centre FRUSTUM or
ASPECTRATIO ≠ 1 (non-square pixels): those get the nearest built-in (a perspective
with Tachyon's vertical field of view, the frustum's centre as principal point) and
a warning.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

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


def sensor_dict(scene, width: int, height: int, spp: int, warn=None) -> dict:
    """The ``sensor`` entry of the scene dict."""
    import mitsuba as mi
    cam = scene.camera
    T = mi.ScalarTransform4f
    film = {"type": "hdrfilm", "width": int(width), "height": int(height),
            "pixel_format": "rgba", "rfilter": {"type": "box"}, "sample_border": False}
    view, up = frame(cam.viewdir, cam.updir)
    right = np.cross(up, view)
    px = (width / height) / cam.aspect / cam.zoom
    py = 1.0 / cam.zoom
    proj = cam.projection
    nearest = []
    if proj == "fisheye":
        nearest.append("FISHEYE (latitude/longitude) has no built-in Mitsuba sensor")
        proj = "perspective"
    if abs(cam.aspect - 1.0) > 1e-6:
        nearest.append(f"ASPECTRATIO {cam.aspect:g} (non-square pixels) has no built-in sensor; "
                       "pixels are square here")
    frustum = cam.frustum
    ppx, ppy = 0.5 / width, -0.5 / height      # Tachyon's samples sit +½ px right and up
    if frustum is not None:
        l, r, b, t = frustum
        if abs(l + r) > 1e-9 or abs(b + t) > 1e-9:
            # off-centre window: the principal point moves to the window's centre; the
            # horizontal extent follows the vertical one (square pixels)
            nearest.append("an off-centre FRUSTUM is drawn with a shifted principal point "
                           "and square pixels")
            ppx += (l + r) / 2 / max(abs(r - l), 1e-30)
            ppy -= (b + t) / 2 / max(abs(t - b), 1e-30)
    if nearest and warn is not None:
        warn("native engine: " + "; ".join(nearest) + " (nearest built-in sensor used)", cam.loc)
    tw = to_world(cam.center, cam.viewdir, cam.updir, T)
    if proj == "orthographic":
        # Mitsuba's orthographic film spans [-1,1] × [-1/aspect, 1/aspect] before to_world
        hx = px / 2 if frustum is None else abs(frustum[1] - frustum[0]) / 2
        hy = py / 2 if frustum is None else abs(frustum[3] - frustum[2]) / 2
        hy_film = hy * (width / height)
        shift = right * (hx / width) + up * (hy / height)      # half a pixel right and up
        s = {"type": "orthographic",
             "to_world": T().translate([float(x) for x in shift]) @ tw @ T().scale([hx, hy_film, 1.0]),
             "near_clip": 1e-6, "far_clip": 1e7}
    else:
        s = {"type": "perspective", "to_world": tw, "fov": fov_y(cam.zoom, frustum), "fov_axis": "y",
             "near_clip": 1e-4, "far_clip": 1e7,
             "principal_point_offset_x": ppx, "principal_point_offset_y": ppy}
        if proj == "perspective_dof" and cam.aperture > 0 and cam.antialiasing > 0:
            s["type"] = "thinlens"
            s["aperture_radius"] = math.sqrt(cam.aperture ** 2 * px * py / math.pi)
            s["focus_distance"] = 1.0
            del s["principal_point_offset_x"], s["principal_point_offset_y"]
    s["film"] = film
    s["sampler"] = {"type": "independent", "sample_count": int(spp)}
    return s


def pose_of(scene) -> Pose:
    cam = scene.camera
    return Pose(np.asarray(cam.center, np.float64), np.asarray(cam.viewdir, np.float64),
                np.asarray(cam.updir, np.float64), float(cam.zoom))
