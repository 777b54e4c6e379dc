"""Clip groups, OUTLINE, transparency modes and transparent shadows in the native scene
(docs/native-features.md).

Each feature is checked against a closed form and against the faithful engine's image
(per pixel, at pixel centres, no antialiasing), in the look that draws it.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")

from test_native import _write, scene_text, tex   # noqa: E402  (shared scene helpers)


@pytest.fixture(autouse=True, scope="module")
def _no_stale_faithful_scenes():
    """As in test_native: collect faithful scenes left over from earlier modules."""
    import gc
    gc.collect()
    yield


def _parse(path):
    from tachyon2mi.errors import WarningSink
    from tachyon2mi.parser import parse
    sink = WarningSink()
    return parse(path, warn=sink), sink


def _build(path, **opts):
    from tachyon2mi.errors import WarningSink
    from tachyon2mi.native import build
    model, _ = _parse(path)
    sink = WarningSink()
    b = build(model, warn=sink.warn, **opts)
    return b, [str(w) for w in sink.items]


def _centres(b, integrator, spp=1):
    """A render at pixel centres (stratified, no jitter): RGBA."""
    d = b.load_dict(integrator)
    d["sensor"]["sampler"] = {"type": "stratified", "sample_count": spp, "jitter": False}
    return np.array(mi.render(mi.load_dict(d), spp=spp, seed=3))


def _positions(b):
    """World hit points of the first surface per pixel centre (aov ignores masks)."""
    a = _centres(b, {"type": "aov", "aovs": "dd.y:depth,pp:position"})
    return a[..., 0] > 0, a[..., 1:4]


def _faithful(path):
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.render import render
    model, _ = _parse(path)
    return render(model, RenderOptions(spp=1))


# --------------------------------------------------------------------------- clip groups

CLIPPED = f"""LIGHT CENTER 4 4 -6 RAD 0 COLOR 1 1 1
START_CLIPGROUP NUMPLANES 2
 1 0 0 0.4
 0 1 1 0.5
SPHERE CENTER 0 0 0 RAD 1.5 {tex(c='1 0 0')}
FCYLINDER BASE -2 -1.5 0 APEX -1.2 0 0.5 RAD 0.3 {tex(c='0 1 0')}
BOX MIN 1 -1.6 -0.5 MAX 2 -0.6 0.5 {tex(c='0 0 1')}
END_CLIPGROUP
START_CLIPGROUP NUMPLANES 1
 -1 0 0 -0.5
RING CENTER -0.2 1.6 -1 NORMAL 0.2 0.1 -1 INNER 0.2 OUTER 0.6 {tex(c='1 1 0')}
TRI V0 -1 -1.5 -1 V1 1.5 -1.5 -1 V2 1 -0.2 -1 {tex(c='1 0 1')}
PLANE CENTER 0 0 3 NORMAL 0 0.1 -1 {tex()}
END_CLIPGROUP
SPHERE CENTER -1.8 1 1 RAD 0.5 {tex(c='0 1 1')}
"""


@pytest.mark.parametrize("look", ["physical", "tachyon"])
def test_clip_groups_match_the_faithful_engine(tmp_path, look):
    """Coverage (alpha) of clipped spheres, cylinders, boxes, rings, triangles and planes
    (and the unclipped inside of a cut sphere seen through its opening) against the
    faithful engine's, pixel for pixel. Without clipping 200+ pixels differ."""
    p = _write(tmp_path, scene_text(CLIPPED, res=(64, 48), cam="CENTER 0.3 0.2 -5 VIEWDIR 0 0 1 UPDIR 0.1 1 0"))
    ref = _faithful(p).alpha
    b, warnings = _build(p, materials=look)
    assert "tachyon_clip" in b.plugins and not warnings
    assert b.default_integrator()["type"] == "volpath"
    mine = _centres(b, {"type": "volpath", "max_depth": 8})[..., 3] > 0.5
    unclipped = _positions(b)[0]
    assert np.abs(unclipped.astype(float) - ref).sum() > 200      # clipping matters here
    # measured: 0 pixels of 3072 in both looks
    assert np.abs(mine.astype(float) - ref).sum() <= 2, np.abs(mine - ref).sum()


def test_clipped_sphere_closed_form(tmp_path):
    """Orthographic view along +z of a sphere of radius R clipped to x ≤ c: a pixel sees it
    exactly where its ray meets the sphere (the unclipped coverage) and x ≤ c; with the
    plane z ≤ 0 instead, the front cap is gone and every ray of the disk meets the back
    half from inside (the ray goes on behind a clipped hit, spec §3.8)."""
    R, c = 1.2, 0.35
    body = f"""LIGHT CENTER 0 0 -6 RAD 0 COLOR 1 1 1
START_CLIPGROUP NUMPLANES 1
 {{plane}}
SPHERE CENTER 0 0 0 RAD {R} {tex()}
END_CLIPGROUP
"""
    cam = "CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0"
    plain = _write(tmp_path, scene_text(body.replace("START_CLIPGROUP NUMPLANES 1\n {plane}\n", "")
                                        .replace("END_CLIPGROUP\n", ""), res=(64, 64), cam=cam,
                                        proj="PROJECTION ORTHOGRAPHIC"), "plain.dat")
    b0, _ = _build(plain)
    hit, P = _positions(b0)
    assert hit.sum() > 1000
    x = P[..., 0]
    for plane, want in ((f"1 0 0 {c}", hit & (x <= c)), ("0 0 1 0", hit)):
        p = _write(tmp_path, scene_text(body.format(plane=plane), res=(64, 64), cam=cam,
                                        proj="PROJECTION ORTHOGRAPHIC"))
        b, _ = _build(p)
        rgba = _centres(b, {"type": "volpath", "max_depth": 4})
        got = rgba[..., 3] > 0.5
        # measured: 0 differing pixels
        assert np.count_nonzero(got != want) <= 1, np.count_nonzero(got != want)
        assert got.sum() > 300


def _shadow_scene(occluder_tex, clip="", light="DIRECTIONAL_LIGHT DIRECTION 0 -1 0 COLOR 1 1 1", extra=""):
    """A floor y = −1 (Kd 0.7, AMBIENT 0) under a horizontal square occluder y = 1 over
    x, z ∈ [−1, 1] (two TRIs), lit straight down; the camera sits between them."""
    sq = (f"TRI V0 -1 1 -1 V1 1 1 -1 V2 1 1 1 {occluder_tex}\n"
          f"TRI V0 -1 1 -1 V1 1 1 1 V2 -1 1 1 {occluder_tex}\n")
    if clip:
        sq = f"START_CLIPGROUP NUMPLANES 1\n {clip}\nEND_CLIPGROUP\n".replace("END_CLIPGROUP", sq + "END_CLIPGROUP")
    return scene_text(f"""{light}
{sq}PLANE CENTER 0 -1 0 NORMAL 0 1 0 {tex(kd=0.7).replace('AMBIENT 0.1', 'AMBIENT 0')}
""", res=(64, 48), cam="CENTER 0 0.5 -3.5 VIEWDIR 0 -0.45 1 UPDIR 0 1 0", extra=extra)


def _floor(b):
    hit, P = _positions(b)
    floor = hit & (np.abs(P[..., 1] + 1.0) < 1e-3)
    inside = floor & (np.abs(P[..., 0]) < 0.95) & (np.abs(P[..., 2]) < 0.95)   # under the square
    outside = floor & ((np.abs(P[..., 0]) > 1.05) | (np.abs(P[..., 2]) > 1.05))
    return floor, inside, outside, P


@pytest.mark.parametrize("look", ["physical", "tachyon"])
def test_clipped_part_casts_no_shadow(tmp_path, look):
    """The occluder clipped to x ≤ 0: the floor is dark under its left half and lit as
    if nothing were there (L = Kd·COLOR, the light straight down) under the right half,
    through volpath's null transmission of the clipped part."""
    p = _write(tmp_path, _shadow_scene(tex(), clip="1 0 0 0"))
    b, _ = _build(p, materials=look, lights=look)
    floor, inside, outside, P = _floor(b)
    img = _centres(b, {"type": "volpath", "max_depth": 2})[..., :3]
    left = inside & (P[..., 0] < -0.05)
    right = inside & (P[..., 0] > 0.05)
    assert left.sum() > 100 and right.sum() > 100 and outside.sum() > 100
    lit = 0.7                       # both looks: Kd·COLOR·cos with the light overhead
    # measured: exact to float32 (max error 6e-8)
    assert np.abs(img[right] - lit).max() < 1e-4 and np.abs(img[outside] - lit).max() < 1e-4
    assert img[left].max() < 1e-6


# --------------------------------------------------------------------------- transparent shadows

@pytest.mark.parametrize("look", ["physical", "tachyon"])
@pytest.mark.parametrize("opacity,shadow_filter,want", [
    (0.5, True, 0.5), (0.2, True, 0.8), (0.5, False, 1.0), (0.999995, True, 0.0)])
def test_shadow_through_transparent_surface(tmp_path, look, opacity, shadow_filter, want):
    """Spec §6.5: a shadow ray crossing a surface of opacity α < 0.99999 keeps (1 − α)
    of the light (all of it with shadow filtering off; none from 0.99999 up). The floor
    under the occluder is want × the lit floor, through the default integrator (volpath:
    Mitsuba's ``path`` blocks every shadow ray at any surface)."""
    mode = "" if shadow_filter else "SHADER_MODE FULL SHADOW_FILTER_OFF END_SHADER_MODE"
    p = _write(tmp_path, _shadow_scene(tex(op=opacity), extra=mode))
    b, _ = _build(p, materials=look, lights=look)
    integ = b.default_integrator()
    if look == "physical" and not shadow_filter:
        pytest.skip("the physical look's mask always filters shadows by 1 - opacity")
    if look == "physical" and opacity >= 0.99999:
        want = 1.0 - opacity        # the physical mask has no shadow-casting threshold
    assert integ["type"] == "volpath"
    floor, inside, outside, P = _floor(b)
    img = _centres(b, dict(integ, max_depth=2))[..., :3]
    assert inside.sum() > 200
    # measured: exact to float32
    assert np.abs(img[inside] - 0.7 * want).max() < 1e-4, (img[inside].min(), img[inside].max(), 0.7 * want)
    assert np.abs(img[outside] - 0.7).max() < 1e-4


def test_transparent_sphere_shadow_counts_both_crossings(tmp_path):
    """A sphere of opacity 0.5 above the floor: its shadow ray crosses it twice, the floor
    under its centre keeps 0.5² = 0.25 of the light (tachyon look, volpath), as in the
    faithful engine's image, per pixel."""
    txt = scene_text(f"""DIRECTIONAL_LIGHT DIRECTION 0 -1 0 COLOR 1 1 1
SPHERE CENTER 0 0.6 0.4 RAD 0.6 {tex(op=0.5).replace('AMBIENT 0.1', 'AMBIENT 0')}
PLANE CENTER 0 -1 0 NORMAL 0 1 0 {tex(kd=0.7).replace('AMBIENT 0.1', 'AMBIENT 0')}
""", res=(64, 48), cam="CENTER 0 2.5 -3.5 VIEWDIR 0 -0.8 1 UPDIR 0 1 0")
    p = _write(tmp_path, txt)
    b, _ = _build(p, materials="tachyon", lights="tachyon")
    hit, P = _positions(b)
    floor = hit & (np.abs(P[..., 1] + 1.0) < 1e-3)
    r2 = P[..., 0] ** 2 + (P[..., 2] - 0.4) ** 2
    core = floor & (r2 < 0.5 ** 2)
    ring = floor & (r2 > 0.7 ** 2)
    img = _centres(b, {"type": "volpath", "max_depth": 2})[..., :3]
    assert core.sum() > 20 and ring.sum() > 500
    assert np.abs(img[core] - 0.7 * 0.25).max() < 1e-4
    assert np.abs(img[ring] - 0.7).max() < 1e-4
    ref = _faithful(p).image[..., :3]
    # measured: max |native − faithful| 1.2e-7 on the floor
    assert np.abs(img[floor & ((r2 < 0.55 ** 2) | (r2 > 0.65 ** 2))] - ref[floor & ((r2 < 0.55 ** 2) | (r2 > 0.65 ** 2))]).max() < 2e-3
