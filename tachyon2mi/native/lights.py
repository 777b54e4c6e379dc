"""Tachyon's lights, BACKGROUND, SKY_LIGHT / AMBIENT_OCCLUSION and the ambient term as
Mitsuba emitters (the ambient term: :func:`ambient_sky`; BACKGROUND: :func:`environment`).

Tachyon's point and spot lights do not fall off with distance (spec §6.2), Mitsuba's
``point`` and ``spot`` fall off as 1/d² and cannot be told otherwise. The native scene
keeps the physical 1/d² and matches Tachyon's brightness at one distance: the light's
intensity is I = π · COLOR · d_ref² (÷ Tachyon's ATTENUATION at d_ref, when given),
with d_ref the distance from the light to the centre of the scene's bounded geometry.
There a Lambertian surface of albedo Kd·C receives what Tachyon gives it (the π undoes
the BSDF's 1/π); nearer surfaces are brighter, farther ones darker, as under a real lamp.
A directional light gets irradiance π · COLOR. A light with RAD > 0, which Tachyon draws
as a visible sphere, becomes a spherical ``area`` emitter of that radius and the same
power (soft shadows), unless it subtends less than ``MIN_SPHERE_ANGLE`` (then a point). ``lights="tachyon"`` asks for registered falloff-free emitters
(:mod:`tachyon2mi.native.plugins`) instead.

With ``gradients=True`` every light becomes a small area emitter of the same power, so
that ``direct_projective``/``prb_projective`` see its shadow edges (delta lights give them
no boundary term, mitsuba-notes §9): a point light a sphere of radius
``GRAD_LIGHT_RADIUS`` × the scene's diagonal (radiance I/(π a²)); a spot light a disk of
that radius facing its direction (on-axis intensity kept; the cone becomes a cosine
lobe); a directional light a sphere ``GRAD_SUN_DISTANCE`` diagonals away, subtending
``GRAD_SUN_ANGLE`` degrees (irradiance kept). Shadows get penumbrae of that size.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np

from .. import model

GRAD_LIGHT_RADIUS = 0.05        # of the scene's bounding-box diagonal
GRAD_SUN_DISTANCE = 20.0        # bounding-box diagonals
GRAD_SUN_ANGLE = 1.0            # angular diameter, degrees
# a RAD > 0 light smaller than this (its radius over its distance to the scene centre) is
# a point light: Mitsuba samples a sphere emitter within its cone, whose 1 − cos θ_max
# (≈ ½ (r/d)²) vanishes in float32 below about 3·10⁻⁴ rad, and the light goes dark
# (teapot.dat's RAD 0.002 lights, 15 units away)
MIN_SPHERE_ANGLE = 1e-3


@dataclass
class LightInfo:
    """How light i of the scene is built, for the parameter keys ``light.<i>.*``."""
    index: int
    kind: str                    # point | spot | sphere | disk | directional | far_sphere | tachyon_point | tachyon_directional
    key: str                     # the scene-dict key
    color_scale: float           # Mitsuba value = COLOR × color_scale
    radius: float = 0.0          # area emitters
    position: Optional[np.ndarray] = None
    direction: Optional[np.ndarray] = None
    distance: float = 0.0        # far_sphere: distance from the scene centre
    centre: Optional[np.ndarray] = None


def _rgb(c, scale=1.0) -> dict:
    return {"type": "rgb", "value": [float(x) * scale for x in c]}


def scene_frame(scene: model.Scene) -> Tuple[np.ndarray, float]:
    """Centre and diagonal of the bounded geometry (lights excluded; camera when empty)."""
    import dataclasses
    no_lights = dataclasses.replace(scene, lights=())
    bb = no_lights.bounding_box()
    if bb is None:
        c = np.asarray(scene.camera.center, np.float64)
        return c + np.asarray(scene.camera.viewdir, np.float64), 1.0
    lo, hi = bb
    diag = float(np.linalg.norm(hi - lo))
    return (lo + hi) / 2, max(diag, 1e-6)


def _atten(l: model.PointLight, d: float) -> float:
    if l.attenuation is None:
        return 1.0
    a = l.attenuation
    v = a.constant + a.linear * d + a.quadratic * d * d
    return 1.0 / v if v > 0 else 1.0


def _look(pos, direction, T):
    d = np.asarray(direction, np.float64)
    d = d / max(np.linalg.norm(d), 1e-300)
    up = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    p = [float(x) for x in pos]
    return T().look_at(origin=p, target=[p[k] + float(d[k]) for k in range(3)], up=[float(x) for x in up])


def emitters(scene: model.Scene, mode: str, gradients: bool) -> Tuple[Dict[str, dict], List[LightInfo]]:
    """Scene-dict entries ``light_<i>`` and their :class:`LightInfo`."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    centre, diag = scene_frame(scene)
    scale_all = float(scene.settings.light_scale)
    out: Dict[str, dict] = {}
    info: List[LightInfo] = []
    for i, l in enumerate(scene.lights):
        key = f"light_{i}"
        col = np.asarray(l.color, np.float64) * scale_all
        if isinstance(l, model.DirectionalLight):
            d = np.asarray(l.direction, np.float64)
            d = d / max(np.linalg.norm(d), 1e-300)
            if gradients:
                dist = GRAD_SUN_DISTANCE * diag
                a = dist * math.tan(math.radians(GRAD_SUN_ANGLE) / 2)
                # E = L · π a² / dist² (a small sphere seen head-on) = π · COLOR
                k = dist * dist / (a * a)
                pos = centre - d * dist
                out[key] = {"type": "sphere", "to_world": T().translate([float(x) for x in pos]).scale(a),
                            "emitter": {"type": "area", "radiance": _rgb(col, k)}}
                info.append(LightInfo(i, "far_sphere", key, k, a, pos, d, dist, centre))
            elif mode == "tachyon":
                out[key] = {"type": "tachyon_directional", "direction": [float(x) for x in d],
                            "irradiance": _rgb(col, math.pi)}
                info.append(LightInfo(i, "tachyon_directional", key, math.pi, direction=d))
            else:
                out[key] = {"type": "directional", "direction": [float(x) for x in d],
                            "irradiance": _rgb(col, math.pi)}
                info.append(LightInfo(i, "directional", key, math.pi, direction=d))
            continue
        pos = np.asarray(l.center, np.float64)
        dref = max(float(np.linalg.norm(pos - centre)), 1e-3 * diag)
        k_int = math.pi * dref * dref * _atten(l, dref)
        spot = l.spot_direction is not None
        if mode == "tachyon" and not gradients:
            e = {"type": "tachyon_point", "position": [float(x) for x in pos],
                 "color": [float(x) * math.pi for x in col]}
            if l.attenuation is not None:
                a = l.attenuation
                e.update(kc=float(a.constant), kl=float(a.linear), kq=float(a.quadratic))
            if spot:
                e.update(direction=[float(x) for x in l.spot_direction],
                         falloff_start=float(l.falloff_start), falloff_end=float(l.falloff_end))
            out[key] = e
            info.append(LightInfo(i, "tachyon_point", key, math.pi, position=pos,
                                  direction=None if not spot else np.asarray(l.spot_direction, np.float64)))
            continue
        a = float(l.rad) if l.rad > MIN_SPHERE_ANGLE * dref else (GRAD_LIGHT_RADIUS * diag if gradients else 0.0)
        if spot and gradients:
            # a Lambertian disk of on-axis intensity L·π a² facing the spot's direction
            k = k_int / (math.pi * a * a)
            out[key] = {"type": "disk", "to_world": _look(pos, l.spot_direction, T) @ T().scale(a),
                        "emitter": {"type": "area", "radiance": _rgb(col, k)}}
            info.append(LightInfo(i, "disk", key, k, a, pos, np.asarray(l.spot_direction, np.float64)))
        elif spot:
            out[key] = {"type": "spot", "to_world": _look(pos, l.spot_direction, T),
                        "intensity": _rgb(col, k_int),
                        "cutoff_angle": float(max(l.falloff_end, 1e-3)),
                        "beam_width": float(min(max(l.falloff_start, 0.0), max(l.falloff_end, 1e-3)))}
            info.append(LightInfo(i, "spot", key, k_int, position=pos,
                                  direction=np.asarray(l.spot_direction, np.float64)))
        elif a > 0:
            # a sphere of radius a and radiance L has intensity L·π a² in every direction
            k = k_int / (math.pi * a * a)
            out[key] = {"type": "sphere", "to_world": T().translate([float(x) for x in pos]).scale(a),
                        "emitter": {"type": "area", "radiance": _rgb(col, k)}}
            info.append(LightInfo(i, "sphere", key, k, a, pos))
        else:
            out[key] = {"type": "point", "position": [float(x) for x in pos], "intensity": _rgb(col, k_int)}
            info.append(LightInfo(i, "point", key, k_int, position=pos))
    return out, info


def texture_use(scene: model.Scene) -> np.ndarray:
    """How many primitives use each texture (index: texture number)."""
    g = scene.geometry
    idx = [np.asarray(getattr(g, f).texture, np.int64).ravel()
           for f in ("spheres", "cylinders", "infinite_cylinders", "planes", "rings", "boxes", "triangles")]
    idx.append(np.array([int(s.texture) for s in g.scapes], np.int64))
    idx = np.concatenate(idx) if idx else np.zeros(0, np.int64)
    return np.bincount(idx, minlength=len(scene.textures))


def ambient_sky(scene: model.Scene) -> float:
    """Radiance of the white sky that replaces Tachyon's ambient term.

    Tachyon adds AMBIENT·C to every surface whatever surrounds it (spec §6.1). A
    Lambertian surface of albedo DIFFUSE·C under a uniform white sky of radiance
    L = AMBIENT / DIFFUSE reflects exactly AMBIENT·C where nothing hides the sky, less
    where something does (the occlusion Tachyon's ambient lacks), and nothing inside a
    closed room (where interreflection takes its place). One sky serves every surface, so
    L is the mean of AMBIENT / DIFFUSE over the primitives, each counted once, of
    textures that are lit (DIFFUSE > 0; self-lit textures are emitters instead)."""
    use = texture_use(scene)
    num = den = 0.0
    for t, n in zip(scene.textures, use):
        if n and t.diffuse > 0:
            num += n * t.ambient / t.diffuse
            den += n
    return float(num / den) if den else 0.0


def environment(scene: model.Scene, background: str) -> Tuple[Dict[str, dict], Optional[np.ndarray]]:
    """The ``constant`` environment and the film colour composited after rendering.

    ``background="ambient"`` (the default): the environment is the white sky of
    :func:`ambient_sky` (none when every AMBIENT is 0) and BACKGROUND is painted behind
    the geometry (through the alpha channel; the integrator hides the sky from camera
    rays), as in Tachyon, where BACKGROUND lights nothing. ``"emitter"``: BACKGROUND is a
    constant environment (it lights the scene as a sky of that colour and is what a ray
    that leaves sees). ``"film"``: BACKGROUND is only painted behind the geometry, no
    environment. SKY_LIGHT / AMBIENT_OCCLUSION make the environment the AO colour, and
    BACKGROUND a film colour.
    """
    s = scene.settings
    bg = np.asarray(s.background, np.float64)
    if s.gradient is not None:
        g = s.gradient
        bg = (np.asarray(g.topcolor) + np.asarray(g.bottomcolor)) / 2
    if s.ao is not None:
        return {"environment": {"type": "constant", "radiance": _rgb(s.ao.color)}}, bg
    if background == "film":
        return {}, bg
    if background == "ambient":
        from .compiler import self_lit
        # Mitsuba's integrators hide directly seen emitters all together or not at all:
        # a self-lit surface (a picture, Sage's backdrop) must stay visible, so such a
        # scene gets no sky (its self-lit surfaces light it instead)
        use = texture_use(scene)
        shown = any(n and self_lit(t) for t, n in zip(scene.textures, use))
        sky = 0.0 if shown else ambient_sky(scene)
        return ({"environment": {"type": "constant", "radiance": _rgb((sky, sky, sky))}} if sky > 0 else {}), bg
    if np.any(bg > 0):
        return {"environment": {"type": "constant", "radiance": _rgb(bg)}}, None
    return {}, None
