"""``--volume physical``: SCALARVOL grids as a physical emission–absorption medium.

This is a **different look** from Tachyon's. Tachyon (spec §9.2) adds colour linearly,
k·s·VoxelColor(s) per step, and stops at an opacity sum of 1. Here the same grid is a
Mitsuba ``heterogeneous`` medium with

* extinction σ_t(x) = s(x)·OPACITY/|MAX − MIN|, Tachyon's opacity per world unit, so a
  voxel of value 1 gives the same optical depth per step as Tachyon's k;
* no scattering; emitted radiance E(x) = VoxelColor(s(x)) (the heat ramp), stored as
  the medium's ``albedo`` grid and read as emission by the integrator below;

so a ray sees L = ∫ T(t)·σ_t(t)·E(t) dt + T·background, with T = exp(−∫σ_t) (Beer–
Lambert). Dense regions therefore fade in exponentially instead of saturating at a
hard sum of 1. The second pass through the box that Tachyon adds is not reproduced.

The integrator ``tachyon_emissive`` is unbiased delta tracking through Mitsuba's
medium API (``Medium.sample_interaction`` with the grid's majorant, real collisions
with probability σ_t/majorant). At a real collision it adds E and the path ends. It is
noisy in proportion to 1/√spp. Mitsuba's own ``volpath`` renders the same scene dict
(``integrator="volpath"``), but it treats the ramp as a scattering albedo and has no
volume emission in 3.9.1 (``heterogeneous`` has no ``emission`` property).

Only the volumes, the BACKGROUND colour (as a ``constant`` emitter that nothing
scatters) and the camera are built. Other geometry, lights and fog are not included.
The camera is Mitsuba's ``perspective`` (or ``orthographic``) sensor on Tachyon's view.
Tachyon's frame is left-handed, so the image is flipped horizontally after rendering,
and the principal point is shifted half a pixel, as Tachyon's samples sit on the pixel
lattice (spec §5). ASPECTRATIO ≠ 1, FRUSTUM, FISHEYE and DOF are approximated by a plain
perspective with Tachyon's vertical field of view.
"""
from __future__ import annotations

import math
from typing import List, Optional

import numpy as np

from . import model
from .volumes import VolumeData, load_volumes

INTEGRATOR = "tachyon_emissive"
_registered = {}


def _make_integrator_class():
    import drjit as dr
    import mitsuba as mi

    class TachyonEmissive(mi.SamplingIntegrator):
        """Delta tracking through null-BSDF boxes holding emission–absorption media.

        The medium's albedo is read as the emitted radiance. ``max_depth`` caps the
        number of boundary crossings plus null collisions a path may take (default
        4096). A path that reaches it contributes nothing further."""

        def __init__(self, props):
            mi.SamplingIntegrator.__init__(self, props)
            self.max_depth = int(props.get("max_depth", 4096))

        def sample(self, scene, sampler, ray, medium=None, active=True):
            n = dr.width(ray.d)
            active = mi.Bool(active) & dr.full(mi.Bool, True, n)
            o = mi.Point3f(ray.o)
            d = mi.Vector3f(ray.d)
            med = dr.zeros(mi.MediumPtr, n)
            L = dr.zeros(mi.Color3f, n)
            tsurf = dr.full(mi.Float, dr.inf, n)
            o_next = mi.Point3f(o)
            med_next = dr.zeros(mi.MediumPtr, n)
            need = mi.Bool(active)
            it = mi.UInt32(0)
            envs = scene.environment()
            max_depth = self.max_depth

            def cond(sampler, o, med, L, tsurf, o_next, med_next, need, active, it):
                return active

            def body(sampler, o, med, L, tsurf, o_next, med_next, need, active, it):
                # the next surface along the ray (box faces)
                si = scene.ray_intersect(mi.Ray3f(o, d), need)
                hit = si.is_valid()
                tsurf = dr.select(need, dr.select(hit, si.t, dr.inf), tsurf)
                sp = si.spawn_ray(d)
                o_next = dr.select(need & hit, sp.o, o_next)
                med_next = dr.select(need & hit, si.target_medium(d), med_next)
                escaped = need & ~hit & (med == None)          # noqa: E711 (Dr.Jit pointer test)
                if envs is not None:
                    bg = envs.eval(si, escaped)
                    L = dr.select(escaped, L + bg, L)
                active &= ~escaped
                need = mi.Bool(False)

                inside = active & (med != None)                # noqa: E711
                mray = mi.Ray3f(o, d)
                mray.maxt = tsurf
                mei = med.sample_interaction(mray, sampler.next_1d(inside), mi.UInt32(0), inside)
                coll = inside & mei.is_valid() & (mei.t < tsurf)
                sig_s, sig_n, sig_t = med.get_scattering_coefficients(mei, coll)
                maj = mei.combined_extinction[0]
                real = coll & (sampler.next_1d(coll) * maj < sig_t[0])
                emitted = dr.select(sig_t > 0, sig_s / dr.maximum(sig_t, 1e-30), 0.0)
                L = dr.select(real, L + emitted, L)
                active &= ~real
                null = coll & ~real
                o = dr.select(null, mei.p, o)
                tsurf = dr.select(null, tsurf - mei.t, tsurf)
                # no collision before the next face: cross it
                cross = active & ~null
                o = dr.select(cross, o_next, o)
                med = dr.select(cross, med_next, med)
                need = cross
                it = it + 1
                active &= it < max_depth
                return sampler, o, med, L, tsurf, o_next, med_next, need, active, it

            state = dr.while_loop((sampler, o, med, L, tsurf, o_next, med_next, need, active, it),
                                  cond, body, label="tachyon_emissive")
            L = state[3]
            return L, mi.Bool(True), []

        def aov_names(self):
            return []

        def to_string(self):
            return f"TachyonEmissive[max_depth={self.max_depth}]"

    return TachyonEmissive


def register():
    """Register ``tachyon_emissive`` for the active Mitsuba variant (idempotent)."""
    import mitsuba as mi
    v = mi.variant()
    if v not in _registered:
        cls = _make_integrator_class()
        mi.register_integrator(INTEGRATOR, lambda props: cls(props))
        _registered[v] = cls
    return _registered[v]


def _sensor(scene: model.Scene, width: int, height: int, spp: int, origin: np.ndarray) -> dict:
    import mitsuba as mi
    from .plugins.tachyon_camera import camera_frame
    fr = camera_frame(scene.camera, width, height)
    T = mi.ScalarTransform4f
    center = np.asarray(scene.camera.center, np.float64) - origin
    look = T().look_at(origin=[float(x) for x in center],
                       target=[float(x) for x in center + fr.view],
                       up=[float(x) for x in fr.up])
    film = {"type": "hdrfilm", "width": int(width), "height": int(height), "pixel_format": "rgb",
            "rfilter": {"type": "box"}}
    # Tachyon samples half a pixel toward +right/+up of the pixel centre (spec §5). Mitsuba's
    # image x runs along −right here (the image is flipped afterwards), its y along −up.
    ppx, ppy = -0.5 / width, -0.5 / height
    if fr.projection == "orthographic":
        # Mitsuba's orthographic film spans [-1, 1] × [-1/aspect, 1/aspect] before to_world
        sy = (fr.top - fr.bottom) / 2 * (width / height)
        to_world = look @ T().scale([float((fr.rightb - fr.left) / 2), float(sy), 1.0])
        sensor = {"type": "orthographic", "to_world": to_world, "near_clip": 1e-6, "far_clip": 1e7}
        # orthographic has no principal point: shift the frame by half a pixel instead
        shift = fr.right * (fr.dx / 2) + fr.up * (fr.dy / 2)
        sensor["to_world"] = T().translate([float(x) for x in shift]) @ to_world
    else:
        fov = 2.0 * math.degrees(math.atan((fr.top - fr.bottom) / 2.0))
        sensor = {"type": "perspective", "to_world": look, "fov": fov, "fov_axis": "y",
                  "near_clip": 1e-4, "far_clip": 1e7,
                  "principal_point_offset_x": ppx, "principal_point_offset_y": ppy}
    sensor["film"] = film
    sensor["sampler"] = {"type": "independent", "sample_count": int(spp)}
    return sensor


def physical_scene_dict(scene: model.Scene, volumes: Optional[List[VolumeData]] = None, *,
                        spp: int = 16, warn=None, integrator: str = INTEGRATOR,
                        resolution=None) -> dict:
    """A Mitsuba scene dict: each SCALARVOL as a null-BSDF cube with an emission–absorption
    ``heterogeneous`` medium inside, the BACKGROUND as a ``constant`` emitter, Tachyon's
    camera, and ``integrator`` (``tachyon_emissive`` or e.g. ``volpath``).

    The local frame is centred on the camera (float32 precision), as in the compiler.
    """
    from .plugins.tachyon_volume import box_shape_dict, medium_dict
    if integrator == INTEGRATOR:
        register()
    if volumes is None:
        volumes = load_volumes(scene, warn)
    W, H = resolution or scene.resolution
    origin = np.asarray(scene.camera.center, np.float64)
    d = {"type": "scene", "sensor": _sensor(scene, W, H, spp, origin)}
    if integrator == INTEGRATOR:
        d["integrator"] = {"type": INTEGRATOR}
    else:
        d["integrator"] = {"type": integrator}
    bg = [float(c) for c in scene.settings.background]
    d["background"] = {"type": "constant", "radiance": {"type": "rgb", "value": bg}}
    for i, v in enumerate(volumes):
        d[f"scalarvol_{i}"] = box_shape_dict(v, origin, medium_dict(v, origin, albedo="heat"))
    return d


def render_physical(scene: model.Scene, *, spp: int = 16, seed: int = 0, warn=None,
                    volumes: Optional[List[VolumeData]] = None, resolution=None,
                    integrator: str = INTEGRATOR) -> np.ndarray:
    """Render ``scene``'s volumes physically. Returns float32 (H, W, 3), linear, row 0 at
    the top, in Tachyon's orientation."""
    import mitsuba as mi
    d = physical_scene_dict(scene, volumes, spp=spp, warn=warn, integrator=integrator,
                            resolution=resolution)
    ms = mi.load_dict(d)
    img = mi.render(ms, spp=spp, seed=seed)
    return np.ascontiguousarray(np.asarray(img, np.float32)[:, ::-1, :3])
