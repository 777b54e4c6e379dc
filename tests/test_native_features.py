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
    """Build without the ambient sky unless asked (``background="film"``): the closed forms
    here count the lights alone, and a one-sample render picks one emitter of several."""
    from tachyon2mi.errors import WarningSink
    from tachyon2mi.native import build
    model, _ = _parse(path)
    sink = WarningSink()
    b = build(model, warn=sink.warn, **{"background": "film", **opts})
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


def _faithful(path, spp=1):
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.render import render
    model, _ = _parse(path)
    return render(model, RenderOptions(spp=spp))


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
    faithful engine's, pixel for pixel. Without clipping 996 of 3072 pixels differ."""
    p = _write(tmp_path, scene_text(CLIPPED, res=(64, 48), cam="CENTER 0.3 0.2 -5 VIEWDIR 0 0 1 UPDIR 0.1 1 0"))
    ref = _faithful(p).alpha
    b, warnings = _build(p, materials=look)
    assert "tachyon_clip" in b.plugins and not warnings
    assert b.default_integrator()["type"] == "volpath"
    mine = _centres(b, {"type": "volpath", "max_depth": 8})[..., 3] > 0.5
    unclipped = _positions(b)[0]
    assert np.abs(unclipped.astype(float) - ref).sum() > 500      # clipping matters here
    # measured: 0 pixels of 3072 in both looks
    assert np.abs(mine.astype(float) - ref).sum() <= 2, np.abs(mine - ref).sum()


def test_clipped_sphere_closed_form(tmp_path):
    """Orthographic view along +z of a sphere of radius R clipped to x ≤ c: a pixel sees it
    exactly where its ray meets the sphere (the unclipped coverage) and x ≤ c; with the
    plane z ≤ 0 instead, the front cap is gone and every ray of the disk meets the back
    half from inside (the ray goes on behind a clipped hit, spec §3.8)."""
    R, c = 0.4, 0.15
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
    assert 1000 < hit.sum() < 0.8 * hit.size            # the whole disk lies in the view
    x = P[..., 0]
    for plane, want in ((f"1 0 0 {c}", hit & (x <= c)), ("0 0 1 0", hit)):
        p = _write(tmp_path, scene_text(body.format(plane=plane), res=(64, 64), cam=cam,
                                        proj="PROJECTION ORTHOGRAPHIC"))
        b, _ = _build(p)
        rgba = _centres(b, {"type": "volpath", "max_depth": 4})
        got = rgba[..., 3] > 0.5
        # measured: 0 differing pixels (1505 and 2061 covered)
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
    # measured: max error 0 in both looks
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
    # measured: max error 0 (opacity 0.5 and 0.2, both looks)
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
    # measured: max |native − faithful| 6e-8 on the floor, shadow edge included
    assert np.abs(img[floor] - ref[floor]).max() < 1e-4


# --------------------------------------------------------------------------- OUTLINE

def _interior(mask):
    m = mask.copy()
    m[1:-1, 1:-1] &= mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = False
    return m


def test_outline_closed_form_and_faithful(tmp_path):
    """OUTLINE 0.7 OUTLINE_WIDTH 0.9 (spec §6.4) in the tachyon look: under a directional
    light, L = Kd·C·COLOR·(N·L)·o, o = 0.3 + 0.7·(1 − (1 − (N·d)²)^(0.1·32)), per pixel from
    the hit's normal and view direction, and the faithful engine's image per pixel. The
    physical look warns that it draws no outline."""
    from tachyon2mi.native import outline
    body = f"""DIRECTIONAL_LIGHT DIRECTION -0.3 -0.4 1 COLOR 1 0.9 0.8
SPHERE CENTER 0 0 0 RAD 1.5 {tex(kd=0.8, c='0.9 0.7 0.5', extra='OUTLINE 0.7 OUTLINE_WIDTH 0.9').replace('AMBIENT 0.1', 'AMBIENT 0')}
"""
    p = _write(tmp_path, scene_text(body, res=(64, 48)))
    b, warnings = _build(p, materials="tachyon", lights="tachyon")
    assert not warnings
    a = _centres(b, {"type": "aov", "aovs": "dd.y:depth,pp:position,nn:sh_normal"})
    hit, P, N = a[..., 0] > 0, a[..., 1:4], a[..., 4:7]
    img = _centres(b, {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0})[..., :3]
    d = P - np.array([0.0, 0.0, -5.0])
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    L = -np.array([-0.3, -0.4, 1.0]) / np.linalg.norm([-0.3, -0.4, 1.0])
    nl = np.maximum(np.sum(N * L, -1), 0.0)
    o = outline.factor(np.abs(np.sum(N * d, -1)), 0.7, 0.9)
    want = 0.8 * np.array([0.9, 0.7, 0.5]) * np.array([1.0, 0.9, 0.8]) * (nl * o)[..., None]
    core = _interior(hit)
    assert core.sum() > 500 and (o[core] < 0.6).sum() > 30          # the rim is darkened
    # measured: max |error| 1.2e-7
    assert np.abs(img[core] - want[core]).max() < 1e-4
    ref = _faithful(p).image
    # measured: max |native − faithful| 5.4e-7 on interior pixels
    assert np.abs(img[core] - ref[core]).max() < 2e-3, np.abs(img[core] - ref[core]).max()
    _, phys = _build(p)
    assert any("OUTLINE is not drawn in the physical look" in w for w in phys)


# --------------------------------------------------------------------------- transparency modes

def test_raster3d_closed_form(tmp_path):
    """TRANSMODE R3D, Kd 0, in front of a white sky: a surface seen face-on passes
    1 − α', α' = ¼(1 + cos(π(1 − α)))² (spec §6.5); an orthographic view sees every pixel
    of a facing TRI at normal incidence. Without R3D it passes 1 − α."""
    from tachyon2mi.native import transparency
    for r3d in (True, False):
        t = tex(kd=0.0, op=0.3, extra="TRANSMODE R3D" if r3d else "")
        p = _write(tmp_path, scene_text(f"""BACKGROUND 1 1 1
TRI V0 -3 -3 0 V1 3 -3 0 V2 0 3 0 {t}
""", res=(32, 24), proj="PROJECTION ORTHOGRAPHIC"))
        b, _ = _build(p, materials="tachyon", background="emitter")     # BACKGROUND is the sky
        hit, _ = _positions(b)
        img = _centres(b, {"type": "path", "max_depth": 4})[..., :3]
        a = transparency.r3d_alpha(0.3, 1.0) if r3d else 0.3
        assert hit.sum() > 100
        assert np.abs(img[hit] - (1.0 - a)).max() < 1e-5, (img[hit].mean(), 1 - a)


MODES = {
    "orig": "",
    "vmd": "SHADER_MODE FULL TRANS_VMD END_SHADER_MODE",
    "raster3d": "SHADER_MODE FULL TRANS_RASTER3D END_SHADER_MODE",
    "vmd+raster3d": "SHADER_MODE FULL TRANS_VMD TRANS_RASTER3D END_SHADER_MODE",
    "max_surfaces_0": "SHADER_MODE FULL TRANS_MAX_SURFACES 0 END_SHADER_MODE",
}


@pytest.mark.parametrize("mode", list(MODES))
def test_transparency_modes_match_the_faithful_engine(tmp_path, mode):
    """A lit transparent sphere (Kd 0.6, OPACITY 0.4, AMBIENT 0) in front of a lit wall,
    one directional light from the camera's side, black background: the tachyon look
    under volpath (max_depth 2: direct light at every surface reached straight through,
    none after a bounce) against the faithful engine's image, both averaging 128 samples
    over each pixel. The lobe chosen at each transparent crossing is random: the mean over
    the sphere agrees within 0.003, each pixel within 0.08. (With a PHONG highlight the
    native sphere is darker: Tachyon does not filter a highlight by the transparent
    surfaces its shadow ray crosses, docs/native-features.md.)"""
    phong = ""
    z = lambda t: t.replace("AMBIENT 0.1", "AMBIENT 0")
    body = f"""DIRECTIONAL_LIGHT DIRECTION 0.2 -0.3 1 COLOR 1 1 1
SPHERE CENTER 0 0 0 RAD 1.3 {z(tex(kd=0.6, op=0.4, c='0.2 0.6 1', extra=phong))}
PLANE CENTER 0 0 2 NORMAL 0 0 -1 {z(tex(kd=0.8, c='1 0.8 0.6'))}
"""
    p = _write(tmp_path, scene_text(body, res=(64, 48), extra=MODES[mode]))
    b, warnings = _build(p, materials="tachyon", lights="tachyon")
    assert not warnings and b.default_integrator()["type"] == "volpath"
    hit, P = _positions(b)
    # both average 128 samples over each pixel's area (box filter): edges compare too
    img = _centres(b, {"type": "volpath", "max_depth": 2}, spp=128)[..., :3]
    ref = _faithful(p, spp=128).image
    ball = _interior(hit & (np.abs(P[..., 2] - 2.0) > 1e-3))
    assert ball.sum() > 50
    wall = _interior(hit & (np.abs(P[..., 2] - 2.0) < 1e-3))
    assert wall.sum() > 200
    diff = img[ball] - ref[ball]
    # measured (|mean|, max |pixel|): orig 0.0010/0.042, vmd 0.0008/0.023, raster3d
    # 0.0001/0.045, vmd+raster3d 0.0003/0.026, max_surfaces_0 0.0004/0.047; wall mean 5e-5
    assert np.abs(diff.mean(0)).max() < 0.003 and np.abs(diff).max() < 0.08, (diff.mean(0), np.abs(diff).max())
    assert np.abs(img[wall] - ref[wall]).mean() < 3e-4


def test_physical_look_warns_for_what_it_cannot_draw(tmp_path):
    """RASTER3D and -trans_max_surfaces are opacity rules the physical mask cannot follow;
    n ≥ 1 is not representable in either look (a BSDF cannot count crossings)."""
    body = f"SPHERE CENTER 0 0 0 RAD 1 {tex(op=0.5, extra='TRANSMODE R3D')}\n"
    p = _write(tmp_path, scene_text(body, extra="SHADER_MODE FULL TRANS_MAX_SURFACES 0 END_SHADER_MODE"))
    _, w = _build(p)
    assert any("RASTER3D" in x for x in w) and any("-trans_max_surfaces 0" in x for x in w)
    p = _write(tmp_path, scene_text(body, extra="SHADER_MODE FULL TRANS_MAX_SURFACES 2 END_SHADER_MODE"))
    _, w = _build(p, materials="tachyon")
    assert len(w) == 1 and "-trans_max_surfaces 2 is not represented" in w[0]


# --------------------------------------------------------------------------- export

@pytest.mark.parametrize("look", ["physical", "tachyon"])
def test_export_of_clip_groups(tmp_path, look):
    """The XML names ``tachyon_clip`` (and says what to import); after
    ``plugins.register()`` it loads with mi.load_file and renders the in-process image
    (mean abs error ≤ 1/255); ``.builtin.xml`` names no registered plugin, cuts triangle
    meshes exactly and draws the other clipped objects whole, with a warning."""
    import os
    from tachyon2mi.errors import WarningSink
    from tachyon2mi.native import build, plugins
    from tachyon2mi.native.export import export
    body = CLIPPED.replace("OPACITY 1.0 COLOR 1 0 0", "OPACITY 0.6 TRANSMODE R3D OUTLINE 0.5 OUTLINE_WIDTH 0.2 COLOR 1 0 0")
    assert body != CLIPPED
    p = _write(tmp_path, scene_text(body, res=(48, 36)))
    model, _ = _parse(p)
    sink = WarningSink()
    b = build(model, materials=look, warn=sink.warn)
    out = tmp_path / "out"
    out.mkdir()
    files = export(b, out / "scene.xml", warn=sink.warn)
    text = (out / "scene.xml").read_text()
    assert 'type="tachyon_clip"' in text and "p.register()" in text
    if look == "tachyon":
        assert 'name="r3d" value="true"' in text and 'name="outline" value="0.5"' in text
    alt = (out / "scene.builtin.xml").read_text()
    assert "tachyon_" not in alt and str(out / "scene.builtin.xml") in files
    assert any("tachyon_clip" in str(w) and "unclipped" in str(w) for w in sink.items)
    plugins.register()
    a = np.array(mi.render(mi.load_dict(b.load_dict()), spp=16, seed=7))
    c = np.array(mi.render(mi.load_file(str(out / "scene.xml")), spp=16, seed=7))
    # measured: 4.3e-8 in both looks
    assert np.abs(a - c).mean() <= 1 / 255, np.abs(a - c).mean()
    u = np.array(mi.render(mi.load_file(str(out / "scene.builtin.xml")), spp=16, seed=7))
    assert np.abs(u[..., 3] - a[..., 3]).sum() > 50          # spheres etc. unclipped: more coverage
    # the TRI of the second clip group (keep x ≥ 0.5) is cut exactly in the built-in file
    tri = [n for n in os.listdir(out) if n.startswith("scene.builtin.mesh_")]
    assert len(tri) == 1
    V = np.array(mi.traverse(mi.load_dict({"type": "ply", "filename": str(out / tri[0])}))["vertex_positions"])
    assert V.reshape(-1, 3)[:, 0].min() >= 0.5 - 1e-6


def test_cli_transparency_flags_reach_the_tachyon_look(tmp_path):
    """``-trans_vmd`` and ``-trans_max_surfaces 0`` on the command line give the image the
    same settings written in the file give (the overrides reach the native scene), and
    differ from the default."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    from tachyon2mi.imageio import read_png
    repo = Path(__file__).resolve().parent.parent
    body = f"""BACKGROUND 0.2 0.3 0.4
LIGHT CENTER 2 3 -4 RAD 0 COLOR 1 1 1
SPHERE CENTER 0 0 0 RAD 1.3 {tex(kd=0.7, op=0.4, c='1 0.5 0.2')}
"""
    env = {**os.environ, "PYTHONPATH": str(repo)}

    def run(name, extra_text, flags):
        p = _write(tmp_path, scene_text(body, res=(24, 18), extra=extra_text), f"{name}.dat")
        out = tmp_path / f"{name}.png"
        r = subprocess.run([sys.executable, "-m", "tachyon2mi", str(p), "--engine", "mitsuba", "--materials",
                            "tachyon", "--spp", "8", *flags, "-o", str(out)], capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr
        return read_png(out).astype(np.int64)

    plain = run("plain", "", [])
    for flag, words in ((["-trans_vmd"], "TRANS_VMD"), (["-trans_max_surfaces", "0"], "TRANS_MAX_SURFACES 0")):
        by_flag = run("flag", "", flag)
        in_file = run("file", f"SHADER_MODE FULL {words} END_SHADER_MODE", [])
        assert np.array_equal(by_flag, in_file), flag
        assert np.abs(by_flag - plain).max() > 20, flag


def test_mesh_cut_closed_form():
    """clipping.clip_soup: the unit square (two triangles) cut to x ≤ 0.3 and x + y ≤ 1
    keeps area ∫₀^0.3 (1 − x) dx = 0.255, keeps its winding (+z normals) and interpolates
    a linear attribute exactly."""
    from tachyon2mi.native.clipping import clip_soup
    P = np.array([[[0, 0, 0], [1, 0, 0], [1, 1, 0]], [[0, 0, 0], [1, 1, 0], [0, 1, 0]]], np.float64)
    A = np.concatenate([P[..., :1] * 2 + P[..., 1:2], np.ones_like(P[..., :1])], -1)
    P2, A2 = clip_soup(P, A, [(1, 0, 0, 0.3), (1, 1, 0, 1.0)])
    n = np.cross(P2[:, 1] - P2[:, 0], P2[:, 2] - P2[:, 0])
    assert np.all(n[:, 2] >= 0) and np.all(P2[..., 0] <= 0.3 + 1e-12) and np.all(P2[..., :2].sum(-1) <= 1 + 1e-12)
    assert abs(n[:, 2].sum() / 2 - 0.255) < 1e-12
    assert np.allclose(A2[..., 0], P2[..., 0] * 2 + P2[..., 1]) and np.allclose(A2[..., 1], 1.0)
    assert len(clip_soup(P, A, [(0, 0, 1, -1.0)])[0]) == 0          # wholly clipped
