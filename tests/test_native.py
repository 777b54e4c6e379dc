"""The native engine (tachyon2mi.native): a scene of Mitsuba's own shapes.

Checks climb from the scene's structure, to closed forms (a Lambertian floor under a
point and a directional light), to silhouettes against the faithful engine, to the XML
export's round trip and the command line.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")
REPO = Path(__file__).resolve().parent.parent

@pytest.fixture(autouse=True, scope="module")
def _no_stale_faithful_scenes():
    """Dr.Jit traces every live BSDF instance of a virtual call, so a faithful scene left
    over from an earlier test module (its table BSDF syncing inside the traced call) would
    break these renders: collect such leftovers first (docs/native.md, Limits)."""
    import gc
    gc.collect()
    yield


TEX = "TEXTURE AMBIENT 0.1 DIFFUSE {kd} SPECULAR {ks} OPACITY {op} COLOR {c} TEXFUNC 0"


def tex(kd=0.8, ks=0.0, op=1.0, c="1 1 1", extra=""):
    t = TEX.format(kd=kd, ks=ks, op=op, c=c)
    return t.replace(" COLOR", f" {extra} COLOR") if extra else t


def scene_text(body, res=(48, 36), cam="CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0", proj="",
               extra=""):
    return f"""BEGIN_SCENE
RESOLUTION {res[0]} {res[1]}
CAMERA {proj}
 ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 6
 {cam}
END_CAMERA
{extra}
{body}
END_SCENE
"""


MIXED = scene_text(f"""
BACKGROUND 0.1 0.2 0.3
LIGHT CENTER 4 4 -6 RAD 0 COLOR 1 1 1
SPHERE CENTER 1 0 0 RAD 1 {tex(c='1 0 0')}
FCYLINDER BASE -2 -1 0 APEX -2 1 0 RAD 0.3 {tex(ks=0.3, c='0 1 0')}
PLANE CENTER 0 -1 0 NORMAL 0 1 0 {tex()}
RING CENTER 0 1.5 1 NORMAL 0 0 -1 INNER 0.2 OUTER 0.5 {tex(op=0.5, c='1 1 0')}
BOX MIN -0.5 -1 2 MAX 0.5 0 3 {tex(c='0 0 1', extra='PHONG PLASTIC 0.5 PHONG_SIZE 30')}
TRI V0 -1 -1 -1 V1 0 -1 -1 V2 -0.5 0 -1 {tex(c='1 0 1')}
""")


def _write(tmp_path, text, name="s.dat"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_every_primitive_is_a_mitsuba_shape(tmp_path):
    import tachyon2mi
    d = tachyon2mi.to_mitsuba(_write(tmp_path, MIXED))
    s = mi.load_dict(d)
    kinds = sorted(sh.class_name() for sh in s.shapes())
    # sphere, cylinder, rectangle (plane), annulus mesh (ring), cube (box), triangle mesh
    assert kinds == sorted(["Sphere", "Cylinder", "Rectangle", "Mesh", "Cube", "Mesh"])
    keys = set(mi.traverse(s).keys())
    assert {"sphere_0.to_world", "cylinder_0.to_world", "mesh_0.vertex_positions",
            "light_0.position", "sensor.to_world"} <= keys
    # built-in plugins only in the default scene; volpath for the transparent ring's shadows
    assert d["integrator"]["type"] == "volpath"
    opaque = tachyon2mi.to_mitsuba(_write(tmp_path, MIXED.replace("OPACITY 0.5", "OPACITY 1"), "o.dat"))
    assert opaque["integrator"]["type"] == "path"
    assert d["sensor"]["type"] == "perspective"


def _hits(scene_path, **opts):
    """Coverage and hit positions per pixel (aov: depth, position), 1 sample at pixel
    centres: channel 0 is 1 where a ray hit, 1..3 the hit point."""
    from tachyon2mi.native import build
    b = build(scene_path, **opts)
    d = b.load_dict({"type": "aov", "aovs": "dd.y:depth,pp:position"})
    d["sensor"]["sampler"] = {"type": "stratified", "sample_count": 1, "jitter": False}
    a = np.array(mi.render(mi.load_dict(d), spp=1))
    a[..., 0] = a[..., 0] > 0
    return b, d, a


LIGHTS = ["LIGHT CENTER 0.5 3 1 RAD 0 COLOR 1 0.5 0.25",
          "DIRECTIONAL_LIGHT DIRECTION -0.3 -1 0.4 COLOR 1 0.5 0.25",
          "SPOTLIGHT CENTER 0.5 3 1 RAD 0 DIRECTION 0 -1 0.3 FALLOFF_START 10 FALLOFF_END 50 COLOR 1 0.5 0.25"]


@pytest.mark.parametrize("look", ["physical", "tachyon"])
@pytest.mark.parametrize("light", LIGHTS)
def test_floor_matches_closed_form(tmp_path, light, look):
    """A Lambertian floor of albedo Kd under one light, rendered by `direct` at pixel
    centres, against L = Kd·C·E/π per pixel from the hit points: E = π·COLOR·cosθ for a
    directional light, π·COLOR·d_ref²·cosθ/d² for a point light (d_ref: light to the
    centre of the bounded geometry), times Tachyon's linear spot ramp for a spotlight.
    ``look="tachyon"`` (the registered BSDF and falloff-free lights): E has no d_ref²/d²,
    so L is Tachyon's Kd·C·COLOR·cosθ."""
    from tachyon2mi.native import build, lights
    txt = scene_text(f"""{light}
PLANE CENTER 0 -1 0 NORMAL 0 1 0 {tex(kd=0.7)}
SPHERE CENTER 0 -0.9 30 RAD 0.1 {tex(kd=0.7)}
""", cam="CENTER 0 1 -4 VIEWDIR 0 -0.5 1 UPDIR 0 1 0")
    p = _write(tmp_path, txt)
    # the light alone: no sky for the ambient term (test_ambient_sky_... checks that)
    b, d, aov = _hits(p, materials=look, lights=look, background="film")
    d["integrator"] = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
    img = np.array(mi.render(mi.load_dict(d), spp=1))[..., :3]
    P = aov[..., 1:4]
    floor = np.abs(P[..., 1] + 1.0) < 1e-3
    assert floor.sum() > 500
    col = np.array([1.0, 0.5, 0.25])
    model = b.scene
    if not light.startswith("DIRECTIONAL"):
        L = np.array([0.5, 3.0, 1.0])
        centre, _ = lights.scene_frame(model)
        dref2 = np.sum((L - centre) ** 2)
        v = L - P
        dist2 = np.sum(v * v, -1)
        cos = v[..., 1] / np.sqrt(dist2)
        E = math.pi * cos * (dref2 / dist2 if look == "physical" else 1.0)
        if light.startswith("SPOT"):
            axis = np.array([0.0, -1.0, 0.3]) / np.linalg.norm([0.0, -1.0, 0.3])
            g = np.degrees(np.arccos(np.clip(np.sum(-v / np.sqrt(dist2)[..., None] * axis, -1), -1, 1)))
            ramp = np.clip(1 - (g - 10) / 40, 0, 1)
            E = E * ramp
            # Mitsuba's spot ramps linearly in angle between beam_width and cutoff too;
            # pixels right at the ramp's ends are compared loosely below
            floor = floor & ((g < 9.5) | (g > 10.5)) & ((g < 49.5) | (g > 50.5))
    else:
        dirn = np.array([-0.3, -1.0, 0.4])
        cos = np.full(P.shape[:2], -dirn[1] / np.linalg.norm(dirn))
        E = math.pi * cos
    want = 0.7 * E[..., None] * col / math.pi
    # shadowed floor (behind the little sphere) excluded: none lies in the view here
    err = np.abs(img[floor] - want[floor]) / np.maximum(want[floor], 1e-3)
    assert np.count_nonzero(want[floor][:, 0] > 0.05) > 300       # lit, not only dark
    # measured: median 1e-7, max 4e-7 (float32)
    assert np.median(err) < 1e-5 and err.max() < 1e-4, (np.median(err), err.max())


def test_ambient_sky_gives_tachyons_ambient_term(tmp_path):
    """What replaces AMBIENT (lights.ambient_sky): a white sky of radiance AMBIENT/DIFFUSE,
    under which an open Lambertian floor reflects exactly Tachyon's AMBIENT·C, as the
    faithful engine draws an unlit floor; BACKGROUND stays behind the geometry."""
    import tachyon2mi
    from tachyon2mi.native import lights
    body = """BACKGROUND 0.1 0.2 0.3
PLANE CENTER 0 -1 0 NORMAL 0 1 0 TEXTURE AMBIENT 0.3 DIFFUSE 0.6 SPECULAR 0 OPACITY 1
 COLOR 1 0.5 0.25 TEXFUNC 0
"""
    p = _write(tmp_path, scene_text(body, cam="CENTER 0 1 -4 VIEWDIR 0 -0.3 1 UPDIR 0 1 0"))
    ts = tachyon2mi.load(p, engine="mitsuba")
    assert lights.ambient_sky(ts.model) == pytest.approx(0.5)
    img = np.array(ts.render(spp=64, integrator="path"))
    f = tachyon2mi.load(p)
    ref = f.numpy(f.render())[..., :3]
    floor = ref[..., 0] > 0.2                      # the floor (Tachyon: 0.3·C), not the sky
    assert floor.sum() > 500 and (~floor).sum() > 200
    assert np.allclose(ref[floor], [0.3, 0.15, 0.075], atol=1e-6)
    # measured at 64 spp (seeds 0, 1): mean relative error over the floor -7e-4 and 5e-4
    # (the noise level; the rectangle's finite size hides a negligible sliver of sky),
    # median per pixel 0.022
    err = (img[floor] - ref[floor]) / ref[floor]
    assert abs(err.mean()) < 3e-3 and np.median(np.abs(err)) < 0.05, (err.mean(), np.median(np.abs(err)))
    # the sky is hidden from camera rays: BACKGROUND behind the floor, as in Tachyon (rows
    # clear of the horizon, which the pixel filter blends)
    rows = [r for r in range(ref.shape[0] - 1) if not floor[r].any() and not floor[r + 1].any()]
    assert len(rows) >= 3
    assert np.allclose(img[rows[:-1]], [0.1, 0.2, 0.3], atol=1e-6)
    # and so for an integrator given as a dict (the rule lives in Built.with_film_background)
    as_dict = np.array(ts.render(spp=4, integrator={"type": "path", "max_depth": 3}))
    assert np.allclose(as_dict[rows[:-1]], [0.1, 0.2, 0.3], atol=1e-6)
    # one sky for all: the mean of AMBIENT/DIFFUSE over the primitives
    two = body + f"SPHERE CENTER 0 0 3 RAD 0.5 {tex(kd=0.5)}\nSPHERE CENTER 1 0 3 RAD 0.5 {tex(kd=0.5)}\n"
    m = tachyon2mi.load(_write(tmp_path, scene_text(two), "two.dat"), engine="mitsuba").model
    assert lights.ambient_sky(m) == pytest.approx((0.5 + 0.2 + 0.2) / 3)


def test_self_lit_sphere_emits_its_ambient_colour(tmp_path):
    """A self-lit SPHERE (AMBIENT > 0, DIFFUSE = SPECULAR = PHONG = 0) is a built-in sphere
    with an ``area`` emitter of radiance AMBIENT·C, as other self-lit shapes: path-traced
    pixels on it are exactly AMBIENT·C, the faithful engine's value there."""
    import tachyon2mi
    body = """BACKGROUND 0.1 0.2 0.3
SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0.6 DIFFUSE 0 SPECULAR 0 OPACITY 1 COLOR 1 0.5 0.25 TEXFUNC 0
SPHERE CENTER -1.3 0.7 -1 RAD 0.4 TEXTURE AMBIENT 0.5 DIFFUSE 0 SPECULAR 0 OPACITY 1 COLOR 0 1 0.5 TEXFUNC 0
SPHERE CENTER 1.5 0 1 RAD 0.5 """ + tex() + "\n"
    p = _write(tmp_path, scene_text(body))
    f = tachyon2mi.load(p)
    ref = f.numpy(f.render())[..., :3]
    # the curve path (many-sphere representation) leaves self-lit spheres built-in
    for shapes in ("builtin", "curve"):
        ts = tachyon2mi.load(p, engine="mitsuba", sphere_shapes=shapes)
        lit = [k for k, v in ts.built.shapes.items() if k.startswith("sphere_") and "emitter" in v]
        assert lit == ["sphere_0", "sphere_1"], (shapes, lit)
        assert len(ts.built.curves) == (shapes == "curve")
        _check_self_lit(np.array(ts.render(spp=16, integrator="path")), ref)


def _check_self_lit(img, ref):
    for want, n in (([0.6, 0.3, 0.15], 100), ([0.0, 0.5, 0.25], 12)):
        on = np.all(np.abs(ref - want) < 1e-6, axis=-1)
        # pixels whose 3x3 neighbourhood is on the sphere (the box filter blends the rim)
        inner = on.copy()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                inner &= np.roll(np.roll(on, dy, 0), dx, 1)
        assert inner.sum() >= n, (want, inner.sum())
        # an emitter seen directly and a black BSDF: exact (float32)
        assert np.abs(img[inner] - want).max() < 1e-6, (want, np.abs(img[inner] - want).max())


def _ppm(path, H=48, W=64):
    """A smooth test picture with a sharp bar (row 0 = the file's top row)."""
    y, x = np.mgrid[0:H, 0:W]
    img = np.stack([x / (W - 1), y / (H - 1), 0.5 + 0.5 * np.sin(x * 0.5 + y * 0.3)], -1)
    img[10:14, 8:40] = [1, 1, 0.2]
    q = (img * 255 + 0.5).astype(np.uint8)
    path.write_bytes(b"P6\n%d %d\n255\n" % (W, H) + q.tobytes())
    return q


CHECKER = "TEXFUNC 1 CENTER 0.1 0 0.05 ROTATE 0 0 0 SCALE 1 1 1"
TEXTURED = {
    "image": "TEXFUNC 9 t.ppm CENTER 0.2 0 0.1 ROTATE 0.1 0.3 0 SCALE 0.12 0.15 1 UAXIS 1 0 0.2 VAXIS 0 0 1",
    "checker": CHECKER,
}
# kind -> (the body's fields before COLOR, the light's direction)
TEXTURED_BODY = {"image": ("DIFFUSE 1", "0 -1 0"), "checker": ("DIFFUSE 1", "0 -1 0"),
                 # PHONG over a texture: materials._textured_plastic's diffuse lobe is C exactly;
                 # a low light (18° above the floor) keeps most of the highlight (e = 200) out of view
                 "checker_phong": ("DIFFUSE 0.6 SPECULAR 0 OPACITY 1 PHONG PLASTIC 0.3 PHONG_SIZE 200", "3 -1 0")}
TEXTURED["checker_phong"] = CHECKER


@pytest.mark.parametrize("look", ["physical", "tachyon"])
@pytest.mark.parametrize("kind", list(TEXTURED))
def test_textured_plane_matches_the_faithful_engine(tmp_path, kind, look):
    """A lit floor (DIFFUSE 1, AMBIENT 0, a white directional light straight down) shows
    Tachyon's texture colour C: against the faithful engine per pixel, and, for the
    planar image in the physical look, against Tachyon's full-resolution bilinear lookup
    computed here from the hit points (materials.py: exact but in the last texel spacing
    of each period, and without Tachyon's MIP blending)."""
    import tachyon2mi
    q = _ppm(tmp_path / "t.ppm")
    fields, light = TEXTURED_BODY[kind]
    fields = fields if "OPACITY" in fields else fields + " SPECULAR 0 OPACITY 1"
    body = f"""DIRECTIONAL_LIGHT DIRECTION {light} COLOR 1 1 1
PLANE CENTER 0 0 0 NORMAL 0 1 0 TEXTURE AMBIENT 0 {fields} COLOR 1 1 1
 {TEXTURED[kind]}
"""
    p = _write(tmp_path, scene_text(body, res=(96, 72), cam="CENTER 0.3 3 -1 VIEWDIR 0 -1 0.3 UPDIR 0 0 1"))
    f = tachyon2mi.load(p)
    ref = f.numpy(f.render())[..., :3]
    b, d, aov = _hits(p, materials=look)
    d["integrator"] = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
    img = np.array(mi.render(mi.load_dict(d), spp=1))[..., :3]
    assert aov[..., 0].all()
    P = aov[..., 1:4].astype(np.float64)
    err = np.abs(img - ref).max(-1)
    if kind.startswith("checker"):
        # exact but on cell boundaries (cells 1/3 unit, a pixel's centre may fall either side)
        cell = 3 * (P - np.array([0.1, 0.0, 0.05]))
        edge = (np.abs(cell - np.round(cell + 0.5) + 0.5) < 0.02)[..., [0, 2]].any(-1)
        if kind == "checker_phong":
            # and but where a highlight lobe reaches (the two looks' lobes differ by design):
            # half-vectors within 25° of the normal
            V = np.array([0.3, 3.0, -1.0]) - P
            V /= np.linalg.norm(V, axis=-1, keepdims=True)
            Hv = V + np.array([-3.0, 1.0, 0.0]) / math.sqrt(10)
            edge |= Hv[..., 1] / np.linalg.norm(Hv, axis=-1) > math.cos(math.radians(25))
        assert err[~edge].max() < 1e-5 and (~edge).sum() > 0.8 * err.size, (err[~edge].max(), edge.sum())
        return
    qv = P - np.array([0.2, 0.0, 0.1])
    u = (qv @ np.array([1, 0, 0.2])) * 0.12 + 0.1
    v = (qv @ np.array([0, 0, 1.0])) * 0.15 + 0.3
    H, W = q.shape[:2]
    x, y = (u - np.floor(u)) * (W - 1), (v - np.floor(v)) * (H - 1)
    inner = (x < W - 2) & (y < H - 2) & (x > 0.5) & (y > 0.5)        # not the last spacing
    assert inner.sum() > 0.8 * inner.size
    # the faithful engine blends MIP levels (spec §8); measured here: median 0.011, max 0.054
    assert np.median(err[inner]) < 0.02 and err[inner].max() < 0.08, (np.median(err[inner]), err[inner].max())
    if look == "physical":
        T = q.astype(np.float64) / 255
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        fx, fy = (x - x0)[..., None], (y - y0)[..., None]
        x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
        want = (T[y0, x0] * (1 - fx) + T[y0, x1] * fx) * (1 - fy) + (T[y1, x0] * (1 - fx) + T[y1, x1] * fx) * fy
        e0 = np.abs(img - want).max(-1)
        assert e0[inner].max() < 1e-5, e0[inner].max()        # measured 1.9e-6 (float32)


# TEXFUNC -> (its parameters, the median per-pixel error measured against the faithful engine)
BAKED = {3: ("", 0.011), 6: ("", 2e-7), 7: ("t.ppm", 0.0032)}


@pytest.mark.parametrize("texfunc", list(BAKED))
def test_baked_textures_approximate_the_faithful_engine(tmp_path, texfunc):
    """Marble, cylindrical checker and cylindrical image on a lit sphere in the physical
    look: sampled into a grid over the sphere's box (texbake.py), so equal to the faithful
    engine but within a texel of an edge. Measured median error 0.011, 2e-7, 0.0032 and
    mean colour within 0.005; 90th percentiles 0.16, 0.45 (the checker's many edges), 0.007."""
    import tachyon2mi
    _ppm(tmp_path / "t.ppm")
    body = f"""DIRECTIONAL_LIGHT DIRECTION 0 0 1 COLOR 1 1 1
SPHERE CENTER 0 0 0 RAD 1.5 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 1 1 1
 TEXFUNC {texfunc} {BAKED[texfunc][0]} CENTER 0.1 0 0 ROTATE 0 0 0 SCALE 1 1 1
"""
    p = _write(tmp_path, scene_text(body, res=(64, 48), cam="CENTER 0 0 -4 VIEWDIR 0 0 1 UPDIR 0 1 0"))
    f = tachyon2mi.load(p)
    ref = f.numpy(f.render())[..., :3]
    b, d, aov = _hits(p)
    d["integrator"] = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
    img = np.array(mi.render(mi.load_dict(d), spp=1))[..., :3]
    hit = ref.max(-1) > 0.02
    assert hit.sum() > 1000
    err = np.abs(img - ref).max(-1)[hit]
    assert np.median(err) < 2 * BAKED[texfunc][1] + 1e-5, np.median(err)
    assert np.all(np.abs(img[hit].mean(0) - ref[hit].mean(0)) < 0.02)


def test_phong_over_textures_loads(tmp_path):
    """PHONG over vertex colours and over a grid texture, also with PHONG > 1 and DIFFUSE 1
    (where no blend weight keeps both lobes within Mitsuba's [0, 1] reflectances): the
    scene loads and renders finite (roughplastic alone refused both: its diffuse texture
    has no mean)."""
    body = f"""LIGHT CENTER 2 3 -4 RAD 0 COLOR 1 1 1
SPHERE CENTER 0 0 0 RAD 1 {tex(kd=1.0, extra="PHONG PLASTIC 1.1 PHONG_SIZE 30").replace("TEXFUNC 0", CHECKER)}
VCSTRI V0 -2 -1.5 1 V1 2 -1.5 1 V2 0 1.5 1 N0 0 0 -1 N1 0 0 -1 N2 0 0 -1 C0 1 0 0 C1 0 1 0 C2 0 0 1
 AMBIENT 0 DIFFUSE 0.7 SPECULAR 0 OPACITY 1 PHONG METAL 0.3 PHONG_SIZE 30 VCST
"""
    from tachyon2mi.native import build
    b = build(_write(tmp_path, scene_text(body)))
    assert sorted(v["bsdf"]["type"] for v in b.bsdfs.values()) == ["blendbsdf", "blendbsdf"]
    img = np.array(mi.render(mi.load_dict(b.load_dict()), spp=4))
    assert np.isfinite(img).all() and img[..., :3].max() > 0.1


SIL = f"""
SPHERE CENTER 1 0.2 0 RAD 1 {tex(c='1 0 0')}
SPHERE CENTER -1.5 1 1 RAD 0.5 {tex(c='0 1 0')}
FCYLINDER BASE -2 -1.5 0 APEX -1.2 0 0.5 RAD 0.3 {tex(c='0 1 0')}
BOX MIN -0.5 -1.6 2 MAX 0.5 -0.6 3 {tex(c='0 0 1')}
TRI V0 0.2 -1.5 -1 V1 1.5 -1.5 -1 V2 1 -0.8 -1 {tex(c='1 0 1')}
RING CENTER -0.2 1.6 1 NORMAL 0.2 0.1 -1 INNER 0.2 OUTER 0.6 {tex(c='1 1 0')}
"""


@pytest.mark.parametrize("proj,cam", [
    ("", "CENTER 0.3 0.2 -5 VIEWDIR 0 0 1 UPDIR 0.1 1 0"),
    ("PROJECTION ORTHOGRAPHIC", "CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0"),
    ("", "CENTER 4 2 -3 VIEWDIR -0.8 -0.4 0.6 UPDIR 0 1 0"),
])
def test_silhouettes_match_the_faithful_engine(tmp_path, proj, cam):
    """Coverage (alpha) of every shape kind against the faithful engine's: the same
    camera, handedness, field of view and half-pixel lattice."""
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.parser import parse
    from tachyon2mi.render import render
    p = _write(tmp_path, scene_text(SIL, res=(64, 48), cam=cam, proj=proj))
    ref = render(parse(p), RenderOptions(spp=1)).alpha
    b, d, aov = _hits(p)
    mine = aov[..., 0]
    diff = np.abs(mine - ref)
    # measured: 0, 0 and 1 pixel of 3072 (an exact edge of the annulus' polygon)
    assert diff.sum() <= 3, diff.sum()


def _export_cli(scene, out):
    """``tachyon2mi SCENE --export OUT/scene.xml`` in a child process (OUT made here); OUT."""
    out.mkdir()
    r = subprocess.run([sys.executable, "-m", "tachyon2mi", str(scene), "--export", str(out / "scene.xml")],
                       capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr
    return out


def test_export_round_trip(tmp_path):
    """XML + PLY written by --export load with mi.load_file to the in-process image
    (same spp and seed): mean abs error <= 1/255."""
    import tachyon2mi
    from tachyon2mi.native import build
    p = _write(tmp_path, MIXED)
    out = _export_cli(p, tmp_path / "out")
    names = sorted(os.listdir(out))
    assert "scene.xml" in names and sum(n.endswith(".ply") for n in names) == 2
    assert 'type="tachyon' not in (out / "scene.xml").read_text()
    a = np.array(mi.render(mi.load_dict(build(p).load_dict()), spp=16, seed=7))
    c = np.array(mi.render(mi.load_file(str(out / "scene.xml")), spp=16, seed=7))
    assert a.shape == c.shape
    assert np.abs(a - c).mean() <= 1 / 255


def test_export_writes_grid_textures(tmp_path):
    """Grid textures (an image floor, a baked marble sphere) are written as .vol files beside
    the XML, which renders to the in-process image: mean abs error <= 1/255."""
    import tachyon2mi
    from tachyon2mi.native import build
    _ppm(tmp_path / "t.ppm")
    body = f"""LIGHT CENTER 1 4 -2 RAD 0 COLOR 1 1 1
PLANE CENTER 0 -1 0 NORMAL 0 1 0 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 1 1
 {TEXTURED["image"]}
SPHERE CENTER 0 0 1 RAD 1 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 1 1
 TEXFUNC 3 CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1
"""
    p = _write(tmp_path, scene_text(body, cam="CENTER 0 2 -4 VIEWDIR 0 -0.5 1 UPDIR 0 1 0"))
    out = _export_cli(p, tmp_path / "out")
    assert sorted(n for n in os.listdir(out) if n.endswith(".vol")) == ["scene.grid0.vol", "scene.grid1.vol"]
    a = np.array(mi.render(mi.load_dict(build(p).load_dict()), spp=16, seed=3))
    c = np.array(mi.render(mi.load_file(str(out / "scene.xml")), spp=16, seed=3))
    assert a.shape == c.shape and a[..., :3].std() > 0.05
    assert np.abs(a - c).mean() <= 1 / 255, np.abs(a - c).mean()


def test_cli_engine_mitsuba(tmp_path):
    p = _write(tmp_path, MIXED)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = tmp_path / "o.png"
    r = subprocess.run([sys.executable, "-m", "tachyon2mi", str(p), "--engine", "mitsuba", "--integrator",
                        "direct", "--spp", "4", "-o", str(out)], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 100
    r = subprocess.run([sys.executable, "-m", "tachyon2mi", str(p), "--engine", "mitsuba", "--integrator",
                        "nosuch", "-o", str(tmp_path / "x.png")], capture_output=True, text=True, env=env)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "nosuch" in r.stderr
    assert not (tmp_path / "x.png").exists()
    r = subprocess.run([sys.executable, "-m", "tachyon2mi", str(p), "--integrator", "path", "-o",
                        str(tmp_path / "y.png")], capture_output=True, text=True, env=env)
    assert r.returncode == 2 and "needs --engine mitsuba" in r.stderr


def test_load_engine_mitsuba_and_params(tmp_path):
    import drjit as dr
    import tachyon2mi
    ts = tachyon2mi.load_string(MIXED, engine="mitsuba")
    assert ts.engine == "mitsuba" and len(ts.scene.shapes()) == 6
    p = ts.params
    for k in ("sphere.0.center", "sphere.0.radius", "cylinder.0.base", "cylinder.0.apex",
              "cylinder.0.radius", "mesh.0.vertex_positions", "camera.center", "camera.viewdir",
              "camera.updir", "camera.zoom", "light.0.position", "light.0.color",
              "texture.inline0.color", "texture.inline3.opacity"):
        assert k in p, k
    assert np.allclose(np.array(p["sphere.0.center"]).ravel(), [1, 0, 0])
    # moving the sphere moves the Mitsuba shape
    p["sphere.0.center"] = mi.Point3f(1, 0.5, 0)
    p.update()
    sh = [s for s in ts.scene.shapes() if s.class_name() == "Sphere"][0]
    bb = sh.bbox()
    assert abs((bb.min.y + bb.max.y) / 2 - 0.5) < 1e-5
    # the integrator argument: object, dict, name
    for integ in ({"type": "direct"}, "direct", mi.load_dict({"type": "direct"})):
        img = ts.render(spp=2, integrator=integ)
        assert img.shape == (36, 48, 3)
    with pytest.raises(Exception):
        tachyon2mi.load_string(MIXED, engine="nope")


def test_export_with_registered_plugins(tmp_path):
    """materials/lights='tachyon': the XML names the registered plugins and says what to
    import; the .builtin.xml beside it has only built-ins (the physical scene's image)."""
    from tachyon2mi.errors import WarningSink
    from tachyon2mi.native import build, plugins
    from tachyon2mi.native.export import export
    p = _write(tmp_path, MIXED)
    sink = WarningSink()
    b = build(p, materials="tachyon", lights="tachyon")
    files = export(b, str(tmp_path / "t.xml"), warn=sink.warn)
    text = (tmp_path / "t.xml").read_text()
    assert 'type="tachyon_look"' in text and 'type="tachyon_point"' in text
    assert "p.register()" in text.split("<scene")[0]
    builtin = (tmp_path / "t.builtin.xml").read_text()
    assert "tachyon_" not in builtin
    assert any("tachyon_point" in str(w) for w in sink.items)
    plugins.register()
    a = np.array(mi.render(mi.load_dict(b.load_dict()), spp=8, seed=3))
    c = np.array(mi.render(mi.load_file(str(tmp_path / "t.xml")), spp=8, seed=3))
    assert np.abs(a - c).mean() <= 1 / 255
    # the same integrator for both (the file keeps the registered scene's)
    integ = mi.load_dict({"type": "volpath", "max_depth": 7})
    a2 = np.array(mi.render(mi.load_dict(build(p).load_dict()), spp=8, seed=3, integrator=integ))
    c2 = np.array(mi.render(mi.load_file(str(tmp_path / "t.builtin.xml")), spp=8, seed=3, integrator=integ))
    assert np.abs(a2 - c2).mean() <= 1 / 255


def _look_scene(tmp_path, texture, extra=""):
    return _write(tmp_path, scene_text(f"""BACKGROUND 1 1 1
SPHERE CENTER 0 0 0 RAD 1.5 {texture}
""", res=(32, 24), extra=extra))


def test_tachyon_look_samples_what_it_evaluates(tmp_path):
    """The registered BSDF's sample() agrees with eval()/pdf(): under a white sky, `direct`
    with BSDF samples only and with emitter samples only estimate the same image (BACKGROUND
    made the sky: ``background="emitter"``)."""
    from tachyon2mi.native import build
    p = _look_scene(tmp_path, tex(kd=0.6, c="0.9 0.6 0.3", extra="PHONG PLASTIC 0.5 PHONG_SIZE 20"))
    b = build(p, materials="tachyon", background="emitter")
    out = []
    for es, bs in ((64, 0), (0, 64)):
        d = b.load_dict({"type": "direct", "emitter_samples": es, "bsdf_samples": bs})
        out.append(np.array(mi.render(mi.load_dict(d), spp=8, seed=1))[..., :3])
    ball = np.array(mi.render(mi.load_dict(b.load_dict({"type": "aov", "aovs": "dd.y:depth"})), spp=1))[..., 0] > 0
    a, c = out[0][ball].mean(0), out[1][ball].mean(0)
    assert ball.sum() > 150 and np.all(a > 0.2)
    # measured: relative difference of the means ~1e-3 (noise at 512 samples a pixel)
    assert np.all(np.abs(a - c) / a < 0.01), (a, c)


@pytest.mark.parametrize("mode,mirror", [("", 0.5), ("SHADER_MODE FULL TRANS_VMD END_SHADER_MODE", 0.3)])
def test_tachyon_look_mirror_and_transparency(tmp_path, mode, mirror):
    """Delta lobes through `path`: a sphere of SPECULAR 0.5, OPACITY 0.6, DIFFUSE 0 under a
    white sky. A crossing shows m·(reflected) + 0.4·(through), m = 0.5 in Tachyon's default
    transparency mode, 0.6·0.5 = 0.3 with TRANS_VMD (spec §6.1, §6.5). Outside, the
    reflection sees the sky; inside it meets the sphere again: L_in = m·L_in + 0.4, and the
    front surface shows m + 0.4·0.4/(1 − m) (0.82 and 0.5286); BACKGROUND made the sky:
    ``background="emitter"``."""
    from tachyon2mi.native import build
    p = _look_scene(tmp_path, tex(kd=0.0, ks=0.5, op=0.6), extra=mode)
    b = build(p, materials="tachyon", background="emitter")
    img = np.array(mi.render(mi.load_dict(b.load_dict({"type": "path", "max_depth": 24})), spp=64, seed=2))[..., :3]
    ball = np.array(mi.render(mi.load_dict(b.load_dict({"type": "aov", "aovs": "dd.y:depth"})), spp=1))[..., 0] > 0
    inner = ball.copy()                      # pixels wholly on the sphere
    inner[1:-1, 1:-1] &= ball[:-2, 1:-1] & ball[2:, 1:-1] & ball[1:-1, :-2] & ball[1:-1, 2:]
    v = img[inner]
    want = mirror + 0.4 * (0.4 / (1.0 - mirror))
    assert inner.sum() > 100
    assert abs(v.mean() - want) < 0.01, (v.mean(), want)


GRAD_SCENE = scene_text(f"""LIGHT CENTER 1.5 4 -1 RAD 0 COLOR 1 1 1
BACKGROUND 0.2 0.2 0.2
PLANE CENTER 0 -1 0 NORMAL 0 1 0 {tex()}
SPHERE CENTER 0 0 0.5 RAD 0.6 {tex(c='0.9 0.3 0.2')}
FCYLINDER BASE 1.5 -1 0 APEX 1.5 0.5 0.5 RAD 0.25 {tex(c='0.2 0.9 0.3')}
TRI V0 -2.2 -1 -0.5 V1 -1.2 -1 -0.5 V2 -1.7 0.2 0 {tex(c='0.2 0.5 0.9')}
""", res=(24, 18), cam="CENTER 0 2.5 -5 VIEWDIR 0 -0.45 1 UPDIR 0 1 0")


def _in_own_process(name) -> bool:
    """Run test ``name`` in a fresh interpreter (True: the caller is the parent and is done).
    Gradient renders trace every live BSDF (Dr.Jit virtual calls), so faithful scenes left
    alive by other test modules must not share the process."""
    if os.environ.get("T2M_NATIVE_CHILD") == "1":
        return False
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        f"{__file__}::{name}"], capture_output=True, text=True,
                       env={**os.environ, "T2M_NATIVE_CHILD": "1", "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    return True


def test_params_carry_gradients_to_every_position_key():
    """dr.enable_grad(p[key]) on a Tachyon key, render, backward: dr.grad(p[key]) is the
    gradient (non-zero for every kind); camera keys move the sensor but Mitsuba 3.9.1 gives
    its to_world no gradient."""
    if _in_own_process("test_params_carry_gradients_to_every_position_key"):
        return
    import drjit as dr
    import tachyon2mi
    ts = tachyon2mi.load_string(GRAD_SCENE, engine="mitsuba", gradients=True)
    p = ts.params
    keys = ["sphere.0.center", "sphere.0.radius", "cylinder.0.radius", "cylinder.0.apex",
            "mesh.0.vertex_positions", "light.0.position", "light.0.color", "texture.inline1.color"]
    for k in keys:
        dr.enable_grad(p[k])
    p.update()
    img = ts.render(spp=4, seed=1, integrator={"type": "direct_projective"})
    dr.backward(dr.mean(img, axis=None))
    for k in keys:
        g = np.array(dr.grad(p[k])).ravel()
        assert np.all(np.isfinite(g)) and np.abs(g).max() > 0, (k, g)
    # the camera key drives the sensor (values), not gradients
    p["camera.center"] = mi.Point3f(0.5, 2.5, -5)
    p.update()
    tw = np.array(p["sensor.to_world"].matrix).reshape(4, 4) if hasattr(p["sensor.to_world"], "matrix") else None
    if tw is not None:
        assert abs(tw[0, 3] - 0.5) < 1e-5


def test_sphere_centre_gradient_matches_finite_differences():
    """A cheap version of the gradient bench (tachyon2mi/bench/native_gradients.py): the
    sphere's x gradient of a ramp-weighted image loss through direct_projective, with the
    point light as a small area emitter casting the shadow, against central differences
    (h = 0.1, same seed both sides)."""
    if _in_own_process("test_sphere_centre_gradient_matches_finite_differences"):
        return
    from tachyon2mi.bench import native_gradients as G
    r = G.measure("point", "sphere centre", "direct_projective", res=(24, 18), spp=128, seeds=1, fd_spp=512)
    assert np.sign(r["ad"]) == np.sign(r["fd"])
    # measured 0.5 % at this seed; one seed at these settings spreads by ~15 % (the bench
    # table in docs/native.md has the averaged figures), which sets the bound
    assert r["rel_err"] < 0.25, r
