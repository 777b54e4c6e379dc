"""The one test scene of the native-gradient bench and the two fit scripts.

:func:`scene_text` writes it (a floor, a red sphere of radius :data:`RADIUS` over it, a blue
triangle standing on it, one light of a Tachyon kind from :data:`LIGHTS`, optionally a
second sphere and a cylinder that give a camera fit more to hold on to); :func:`load`
builds it with the native engine; :func:`ramp_weights` is the weighted-loss weight
image. ``python -m tachyon2mi.bench.native_gradients`` (docs/native_gradients.md),
``scenes/fit_native_sphere.py`` and ``scenes/fit_native_camera.py`` all use it, so a
measured gradient and a fit are about the same picture.
"""
from __future__ import annotations

from typing import Iterable, Optional, Tuple

import numpy as np

# one line per Tachyon light kind; "area" is a point light with a radius (Tachyon draws
# it as a sphere; the native scene makes it a spherical area emitter), "environment" is
# SKY_LIGHT (ambient occlusion: the native scene's constant environment)
LIGHTS = {
    "point": "LIGHT CENTER 1.5 4 -1 RAD 0 COLOR 1 1 1",
    "spot": "SPOTLIGHT CENTER 1.5 4 -1 RAD 0 DIRECTION -0.3 -1 0.25 FALLOFF_START 20 FALLOFF_END 40 COLOR 1 1 1",
    "directional": "DIRECTIONAL_LIGHT DIRECTION -0.3 -1 0.25 COLOR 1 1 1",
    "area": "LIGHT CENTER 1.5 4 -1 RAD 0.5 COLOR 1 1 1",
    "environment": "SKY_LIGHT NUMSAMPLES 16 COLOR 1 1 1",
}
# light kinds with a light.0.position key
POSITIONED = ("point", "spot", "area")

SPHERE_CENTER = np.array([0.0, 0.0, 0.5])
RADIUS = 0.6
CAMERA_CENTER = np.array([0.0, 2.5, -5.0])
_TEX = "TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR {} TEXFUNC 0"

# the objects: the first three are always there; the others on request (extras=...)
OBJECTS = {
    "floor": "PLANE CENTER 0 -1 0 NORMAL 0 1 0 " + _TEX.format("1 1 1"),
    "sphere": "SPHERE CENTER {c} RAD {r} " + _TEX.format("0.9 0.3 0.2"),
    "triangle": "TRI V0 -2.2 {y} -0.5 V1 -1.2 {y} -0.5 V2 -1.7 0.2 0 " + _TEX.format("0.2 0.5 0.9"),
    "sphere2": "SPHERE CENTER 1.4 -0.5 1.2 RAD 0.5 " + _TEX.format("0.2 0.8 0.3"),
    "cylinder": "FCYLINDER BASE 1.5 -1 0 APEX 1.5 0.5 0.5 RAD 0.25 " + _TEX.format("0.9 0.8 0.2"),
}


def scene_text(res: Tuple[int, int] = (32, 24), light: str = "point", *, tri_y: float = -1.0,
               extras: Iterable[str] = (), without: Iterable[str] = (), background: Optional[float] = None,
               sphere_center=SPHERE_CENTER, camera_center=CAMERA_CENTER) -> str:
    """The scene as Tachyon text. ``tri_y``: height of the triangle's base edge (-1 rests
    it on the floor); ``without``: objects left out; ``background``: a grey BACKGROUND
    level (None: black)."""
    if light not in LIGHTS:
        raise ValueError(f"light {light!r} is not one of {', '.join(LIGHTS)}")
    c = " ".join(f"{float(x):.9g}" for x in sphere_center)
    cam = " ".join(f"{float(x):.9g}" for x in camera_center)
    lines = ["BEGIN_SCENE", f"RESOLUTION {int(res[0])} {int(res[1])}", "CAMERA",
             " ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 3",
             f" CENTER {cam} VIEWDIR 0 -0.45 1 UPDIR 0 1 0", "END_CAMERA", LIGHTS[light]]
    if background is not None:
        lines.append(f"BACKGROUND {background:g} {background:g} {background:g}")
    for name in [n for n in ("floor", "sphere", "triangle", *extras) if n not in tuple(without)]:
        lines.append(OBJECTS[name].format(c=c, r=f"{RADIUS:g}", y=f"{tri_y:g}"))
    lines.append("END_SCENE")
    return "\n".join(lines) + "\n"


def load(res=(32, 24), light="point", *, gradients=True, background_mode="auto", sampler="independent",
         **text_options):
    """The scene through ``tachyon2mi.load_string(..., engine="mitsuba")`` (``sampler``: the
    sensor's Mitsuba sampler)."""
    import tachyon2mi
    return tachyon2mi.load_string(scene_text(res, light, **text_options), engine="mitsuba",
                                  gradients=gradients, background=background_mode, sampler=sampler)


def ramp_weights(res):
    """Loss weights (H, W, 3): 0.5 at the left edge to 1.5 at the right, plus 10 % fixed
    noise (seed 1), so a sideways motion changes the loss coherently instead of cancelling
    between the two sides of an object."""
    import mitsuba as mi
    W, H = int(res[0]), int(res[1])
    rng = np.random.default_rng(1)
    ramp = 0.5 + np.linspace(0.0, 1.0, W)[None, :, None] + 0.1 * rng.uniform(0.0, 1.0, (H, W, 3))
    return mi.TensorXf(np.broadcast_to(ramp, (H, W, 3)).astype(np.float32).copy())
