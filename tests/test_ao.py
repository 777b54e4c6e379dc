"""Ambient occlusion (spec §6.6): :mod:`tachyon2mi.plugins.tachyon_ao`.

Closed forms used below (ω on the hemisphere H around the normal N, V the visibility,
F the transparent filter; Tachyon's estimator is (2/S)·Σ V·F·(N·ω) with ω uniform on H):

* E[AO] = aocolour · (1/π)·∫_H V·F·(N·ω) dω: the *cosine-weighted* visible fraction.
* Open sky: (1/π)·∫_H (N·ω) dω = 1, so AO = aocolour.
* A floor point at distance a from a perpendicular wall of height h, infinitely long:
  the wall's cosine-weighted share is the 2-D form factor ½(1 − a/√(a²+h²)), so
  AO = ½ + a / (2·√(a² + h²)) (→ ½ for an infinite wall, → 1 far away).
* A transparent sheet of opacity o over the whole sky, crossed once by every occlusion
  ray: AO = (1 − o)·aocolour; each further crossing multiplies by its own (1 − o).

The scenes are orthographic views straight down at the floor, so every pixel's hit point
is known (spec §5: Tachyon's lattice puts pixel column c at x = −½w + (c+1)·w/W).
"""
from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")
dr = pytest.importorskip("drjit")

from tachyon2mi import overrides, parse_string  # noqa: E402
from tachyon2mi import render as render_mod  # noqa: E402

render_mod.select_variant("llvm_ad_rgb")

import tachyon2mi.compile as compile_mod  # noqa: E402
from tachyon2mi.plugins.tachyon_ao import AmbientOcclusionTerm  # noqa: E402

TACHYON = shutil.which("tachyon-nox")
needs_tachyon = pytest.mark.skipif(TACHYON is None, reason="tachyon-nox not installed")

TACHYON_ESTIMATOR = dict(distribution="uniform", stratified=False)


# --------------------------------------------------------------------------- helpers

def compile_ao(text, spp=1, ov=None, **ao_kw):
    """Parse ``text``, compile it with AO allowed and attach an AmbientOcclusionTerm."""
    scene = parse_string(text)
    if ov is not None:
        scene = overrides.apply(scene, ov)
    comp = compile_mod.compile_scene(scene, spp=spp)
    if scene.settings.ao is not None:
        # (replaces the compiler's own term, if it makes one, to choose the sampler)
        comp.integrator.ao = AmbientOcclusionTerm(scene.settings.ao, **ao_kw)
    return scene, comp


def render_ao(text, spp=1, seed=0, ov=None, **ao_kw):
    """(H, W, 3) linear image, the mean of ``spp`` samples."""
    _, comp = compile_ao(text, spp=spp, ov=ov, **ao_kw)
    img = comp.integrator.render_image(comp.scene, seed=seed, spp=spp)
    return np.array(img, dtype=np.float64).reshape(comp.height, comp.width, 3) / spp


FLOOR_TEX = "TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0"


def floor_scene(body="", shader="AMBIENT_OCCLUSION AMBIENT_COLOR 1 1 1 RESCALE_DIRECT 0.5 SAMPLES 16",
                mode="FULL", cx=0.0, res=16, floor_tex=FLOOR_TEX, cam_z=-5.0):
    """An orthographic camera at (cx, 0, cam_z) looking +z at the floor z = 0 (normal −z),
    window 4×4 world units."""
    return f"""BEGIN_SCENE
RESOLUTION {res} {res}
CAMERA PROJECTION ORTHOGRAPHIC ZOOM 0.25 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 3
 CENTER {cx} 0 {cam_z} VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
SHADER_MODE {mode} {shader} END_SHADER_MODE
BACKGROUND 0 0 0
PLANE CENTER 0 0 0 NORMAL 0 0 -1
 {floor_tex}
{body}
END_SCENE
"""


def column_x(cx, res, half=2.0):
    return cx - half + (np.arange(res) + 1) * (2 * half / res)


# --------------------------------------------------------------------------- construction

def test_settings_and_validation():
    from tachyon2mi.model import AmbientOcclusion
    t = AmbientOcclusionTerm(AmbientOcclusion((0.5, 0.25, 1.0), 12, 0.2))
    assert t.samples == 12 and t.color == (0.5, 0.25, 1.0)
    assert AmbientOcclusionTerm(AmbientOcclusion((1, 1, 1), 12, None), samples=3).samples == 3
    with pytest.raises(ValueError):
        AmbientOcclusionTerm(AmbientOcclusion((1, 1, 1), 0, None))
    with pytest.raises(ValueError):
        AmbientOcclusionTerm(AmbientOcclusion((1, 1, 1), 4, None), distribution="cube")


def test_compiler_attaches_the_term():
    """compile_scene gives the integrator an AmbientOcclusionTerm with the scene's settings
    (and none without AO)."""
    scene = parse_string(floor_scene(shader="AMBIENT_OCCLUSION AMBIENT_COLOR 0.5 0.5 0.5 "
                                            "RESCALE_DIRECT 0.2 SAMPLES 7"))
    try:
        comp = compile_mod.compile_scene(scene, spp=1)
    except compile_mod.NotSupported:
        pytest.skip("the compiler does not enable ambient occlusion yet")
    assert isinstance(comp.integrator.ao, AmbientOcclusionTerm)
    assert comp.integrator.ao.samples == 7 and comp.integrator.ao.color == (0.5, 0.5, 0.5)
    assert compile_mod.compile_scene(parse_string(floor_scene(shader="")), spp=1).integrator.ao is None


# --------------------------------------------------------------------------- open sky

def test_open_sky_plane_mean_is_the_ao_colour():
    # the default sampler: cosine directions, so every unoccluded sample weighs exactly 1
    img = render_ao(floor_scene(res=16))
    np.testing.assert_allclose(img, 1.0, atol=1e-6)
    # Tachyon's own estimator: 2·(N·ω), ω uniform on the hemisphere; per sample the variance
    # is 4·Var(U) = 1/3, so with S = 16 and 4 spp the pixel std is √(1/3/64) = 0.072 and the
    # mean of 32·32 pixels has std 0.0023.
    img = render_ao(floor_scene(res=32), spp=4, **TACHYON_ESTIMATOR)[..., 0]
    # measured over seeds 0–5: mean − 1 within ±0.0076 (sd 0.0034), std 0.070–0.075
    assert abs(img.mean() - 1.0) < 0.015
    assert 0.06 < img.std() < 0.085                           # it is noisy: truly sampled
    # stratified uniform: the same mean, much less noise
    img = render_ao(floor_scene(res=32), spp=1, distribution="uniform")[..., 0]
    assert abs(img.mean() - 1.0) < 0.01                       # measured: within ±0.0036 (seeds 0–5)
    assert img.std() < 0.05                                   # measured: 0.035–0.038 (0.144 independent)


def test_ao_colour_is_per_channel_and_scaled_by_kd_and_texture_colour():
    tex = "TEXTURE AMBIENT 0.1 DIFFUSE 0.5 SPECULAR 0 OPACITY 1 COLOR 1 0.5 0.25 TEXFUNC 0"
    img = render_ao(floor_scene(shader="AMBIENT_OCCLUSION AMBIENT_COLOR 0.8 0.4 1.0 RESCALE_DIRECT 0.5 SAMPLES 4",
                                floor_tex=tex, res=8))
    want = np.array([1, 0.5, 0.25]) * (0.5 * np.array([0.8, 0.4, 1.0]) + 0.1)
    np.testing.assert_allclose(img.reshape(-1, 3), np.broadcast_to(want, (64, 3)), atol=1e-6)


# --------------------------------------------------------------------------- corner

WALL_H = 1.0


def wall_scene(samples):
    # a wall x = 0, z ∈ [−h, 0] (towards the camera), 2000 units long in y, as two TRIs
    h = WALL_H
    body = f"""TRI V0 0 -1000 0 V1 0 1000 0 V2 0 1000 {-h}
 {FLOOR_TEX}
TRI V0 0 -1000 0 V1 0 1000 {-h} V2 0 -1000 {-h}
 {FLOOR_TEX}"""
    return floor_scene(body, shader=f"AMBIENT_OCCLUSION AMBIENT_COLOR 1 1 1 RESCALE_DIRECT 0.5 SAMPLES {samples}",
                       cx=-2.5, res=32)


@pytest.mark.parametrize("kw,spp,tol", [
    (dict(), 8, 0.012),                     # measured max |column mean − closed form| 0.0034–0.0074 (seeds 0–5)
    (TACHYON_ESTIMATOR, 8, 0.04),           # measured 0.015–0.026 (independent samples: noisier)
])
def test_corner_visible_fraction_closed_form(kw, spp, tol):
    img = render_ao(wall_scene(16), spp=spp, **kw)[..., 0]
    a = -column_x(-2.5, 32)                 # distance of each column to the wall: 0.625 … 4.5
    want = 0.5 + a / (2 * np.sqrt(a * a + WALL_H ** 2))
    col = img.mean(axis=0)
    assert want.min() < 0.75 and want.max() > 0.98          # the test spans the whole curve
    err = np.abs(col - want)
    assert err.max() < tol, (np.round(col, 4), np.round(want, 4))
    if not kw:
        # sharp enough to see a wall half a pixel off (0.0625 units)
        a2 = a - 0.0625
        assert np.abs(col - (0.5 + a2 / (2 * np.sqrt(a2 * a2 + WALL_H ** 2)))).max() > tol


def test_infinite_wall_gives_one_half():
    img = render_ao(floor_scene("PLANE CENTER 0 0 0 NORMAL 1 0 0\n " + FLOOR_TEX, cx=-2.5, res=16), spp=2)
    # every floor point sees exactly half of the cosine-weighted sky
    assert abs(img[..., 0].mean() - 0.5) < 0.01               # measured 0.5000 (the lattice is symmetric)


# --------------------------------------------------------------------------- transparency

def sheet(z, o, kind="PLANE"):
    tex = f"TEXTURE AMBIENT 0 DIFFUSE 0 SPECULAR 0 OPACITY {o} COLOR 1 1 1 TEXFUNC 0"
    if kind == "PLANE":
        return f"PLANE CENTER 0 0 {z} NORMAL 0 0 1\n {tex}"
    return f"SPHERE CENTER 0 0 0 RAD {z}\n {tex}"


def test_transparent_sheet_filters_ao():
    # the sheet z = −2 is behind the camera (z = −1): only the occlusion rays meet it
    img = render_ao(floor_scene(sheet(-2, 0.3), res=8, cam_z=-1))
    np.testing.assert_allclose(img, 0.7, atol=1e-5)
    # two crossings: the sheet and the far side of a big transparent sphere around everything
    img = render_ao(floor_scene(sheet(-2, 0.3) + "\n" + sheet(50, 0.6, "SPHERE"), res=8, cam_z=-1))
    np.testing.assert_allclose(img, 0.7 * 0.4, atol=1e-5)
    # an opaque sheet blocks the whole sky
    img = render_ao(floor_scene(sheet(-2, 1.0), res=8, cam_z=-1))
    np.testing.assert_allclose(img, 0.0, atol=1e-6)


def test_shadow_filter_off_lets_transparent_occluders_through():
    # -shadow_filter_off: transparent objects neither block nor filter (spec §6.5)
    img = render_ao(floor_scene(sheet(-2, 0.3), res=8, cam_z=-1), ov=overrides.Overrides(shadow_filter=False))
    np.testing.assert_allclose(img, 1.0, atol=1e-5)


def test_light_spheres_do_not_occlude():
    # a big point-light sphere right above the floor (behind the camera): ignored by AO rays
    body = "LIGHT CENTER 0 0 -3 RAD 1.5 COLOR 0 0 0"
    img = render_ao(floor_scene(body, res=8, cam_z=-1))
    np.testing.assert_allclose(img, 1.0, atol=1e-5)


def test_sphere_occluder_form_factor():
    # an opaque sphere (radius r, centre C) wholly above the floor's horizon takes the
    # cosine-weighted share (r/|C−P|)²·cos β of P's sky, β the angle between N and C−P
    r, C = 0.8, np.array([0.5, -0.3, -1.5])
    body = f"SPHERE CENTER {C[0]} {C[1]} {C[2]} RAD {r}\n {FLOOR_TEX}"
    img = render_ao(floor_scene(body, res=16, cam_z=-0.5), spp=4, samples=64)[..., 0]
    x = column_x(0.0, 16)
    X, Y = np.meshgrid(x, x[::-1])                            # file row 0 is the top (+y)
    v = np.stack([C[0] - X, C[1] - Y, np.full_like(X, -C[2])], -1)
    dist = np.linalg.norm(v, axis=-1)
    want = 1.0 - (r / dist) ** 2 * (v[..., 2] / dist)
    assert want.min() < 0.8 and np.ptp(want) > 0.15
    err = img - want
    # measured: max 0.027, mean |err| 0.0060, mean err +0.0007 (noise: 0.0065 / 0.0017 /
    # +0.0002 with 16 spp × 256 samples)
    assert np.abs(err).max() < 0.045 and np.abs(err).mean() < 0.01, (np.abs(err).max(), np.abs(err).mean())
    assert abs(err.mean()) < 0.003
    # the same picture mirrored (wrong pixel convention) would be far off
    assert np.abs(img - want[::-1]).max() > 0.05


# --------------------------------------------------------------------------- forms and gates

DOWN_LIGHT = "DIRECTIONAL_LIGHT DIRECTION 0 0 1 COLOR 0.5 0.5 0.5"     # travels +z: straight onto the floor


def test_sky_light_form_leaves_the_lights_alone():
    img = render_ao(floor_scene(DOWN_LIGHT, shader="", res=8).replace(
        "BACKGROUND 0 0 0", "BACKGROUND 0 0 0\nSKY_LIGHT NUMSAMPLES 8 COLOR 0.25 0.5 0.125"))
    want = 0.5 * 1.0 + np.array([0.25, 0.5, 0.125])          # lights at scale 1, plus AO
    np.testing.assert_allclose(img.reshape(-1, 3), np.broadcast_to(want, (64, 3)), atol=1e-5)


def test_rescale_direct_scales_the_lights_not_the_ao():
    img = render_ao(floor_scene(DOWN_LIGHT, shader="AMBIENT_OCCLUSION AMBIENT_COLOR 0.3 0.3 0.3 "
                                "RESCALE_DIRECT 0.2 SAMPLES 4", res=8))
    np.testing.assert_allclose(img, 0.2 * 0.5 + 0.3, atol=1e-5)


def test_auto_and_add_skylight():
    text = floor_scene(DOWN_LIGHT, shader="", res=8)
    img = render_ao(text, ov=overrides.Overrides(auto_skylight=0.7, skylight_samples=4))
    np.testing.assert_allclose(img, (1 - 0.7) * 0.5 + 0.7, atol=1e-5)
    img = render_ao(text, ov=overrides.Overrides(add_skylight=0.7, skylight_samples=4))
    np.testing.assert_allclose(img, 0.5 + 0.7, atol=1e-5)


def test_no_ao_when_kd_and_phong_are_below_mincontrib():
    # Kd = 0.001 < MINCONTRIB: AO is skipped, so the pixel is 0 rather than 0.001
    dim = "TEXTURE AMBIENT 0 DIFFUSE 0.001 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0"
    img = render_ao(floor_scene(floor_tex=dim, res=4))
    assert np.abs(img).max() == 0.0
    # with a highlight above MINCONTRIB the same Kd does get AO (and no lights: no highlight)
    shiny = dim.replace("COLOR", "PHONG PLASTIC 0.5 PHONG_SIZE 10 COLOR")
    img = render_ao(floor_scene(floor_tex=shiny, res=4))
    np.testing.assert_allclose(img, 0.001, rtol=1e-4)


def test_medium_shader_has_no_ao():
    for ov in (None, overrides.Overrides(shader_mode="medium")):
        mode = "MEDIUM" if ov is None else "FULL"
        img = render_ao(floor_scene(mode=mode, res=4), ov=ov)
        assert np.abs(img).max() == 0.0
    # and the full shader on the same scene does have it
    assert render_ao(floor_scene(res=4)).min() > 0.99


def test_evaluate_respects_the_gate_directly():
    scene, comp = compile_ao(floor_scene(res=4))
    integ, term = comp.integrator, comp.integrator.ao
    n = 6
    p = mi.Point3f(dr.zeros(mi.Float, n))
    N = mi.Vector3f(0, 0, -1) + dr.zeros(mi.Vector3f, n)
    gate = mi.Bool(np.array([True, False, True, False, False, True]))
    rng = mi.PCG32(size=n, initstate=mi.UInt64(1), initseq=dr.arange(mi.UInt64, n))
    out = term.evaluate(integ.shadows, comp.scene, p, N, N, dr.full(mi.UInt32, 0xFFFFFFFF, n),
                        dr.zeros(mi.Vector3f, n), rng, gate)
    np.testing.assert_allclose(np.array(out[0]), [1, 0, 1, 0, 0, 1], atol=1e-6)


# --------------------------------------------------------------------------- cost

def test_kernel_does_not_grow_with_samples():
    """The samples are a symbolic loop with an opaque count: 2 and 64 samples give the
    same kernels (the same size and the same hash, so no recompilation)."""
    sizes, hashes = {}, {}
    for s in (2, 64):
        text = wall_scene(s)
        _, comp = compile_ao(text)
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            dr.kernel_history()                 # clear
            comp.integrator.render_image(comp.scene, spp=1)
            hist = dr.kernel_history()
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
        sizes[s] = max(h["operation_count"] for h in hist if "operation_count" in h)
        hashes[s] = sorted(h["hash"] for h in hist if "hash" in h)
    assert hashes[64] == hashes[2]
    assert sizes[64] == sizes[2], sizes          # (an unrolled loop would be ~30× larger)


def test_evaluated_loops_give_the_same_image():
    """Differentiation (render_backward/forward) turns symbolic loops off: same pixels."""
    for kw in ({}, TACHYON_ESTIMATOR):
        a = render_ao(wall_scene(8), spp=2, **kw)
        with dr.scoped_set_flag(dr.JitFlag.SymbolicLoops, False):
            b = render_ao(wall_scene(8), spp=2, **kw)
        np.testing.assert_array_equal(a, b)


def test_more_samples_less_noise_same_mean():
    a = render_ao(wall_scene(4), spp=2, **TACHYON_ESTIMATOR)[..., 0]
    b = render_ao(wall_scene(64), spp=2, **TACHYON_ESTIMATOR)[..., 0]
    assert abs(a.mean() - b.mean()) < 0.03                  # measured −0.005 … +0.015 (seeds 0–5)
    sa, sb = a.std(axis=0).mean(), b.std(axis=0).mean()     # noise within a column (same x)
    assert sb < sa / 2.5, (sa, sb)                          # ideally 1/4; measured 0.215–0.231 vs 0.054–0.056


# --------------------------------------------------------------------------- against Tachyon

def read_ppm48(path):
    data = path.read_bytes()
    head = data.split(b"\n", 3)
    w, h = map(int, head[1].split())
    return np.frombuffer(head[3], dtype=">u2").reshape(h, w, 3) / 65535.0


NOX_SCENE = """BEGIN_SCENE
RESOLUTION 64 64
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING {aa} RAYDEPTH 3
 CENTER 0 4 -6 VIEWDIR 0 -0.6 1 UPDIR 0 1 0
END_CAMERA
SHADER_MODE FULL AMBIENT_OCCLUSION AMBIENT_COLOR 1 1 1 RESCALE_DIRECT 0.3 SAMPLES {samples} END_SHADER_MODE
BACKGROUND 0.1 0.1 0.1
DIRECTIONAL_LIGHT DIRECTION -0.3 -1 0.4 COLOR 1 1 1
PLANE CENTER 0 0 0 NORMAL 0 1 0
 TEXTURE AMBIENT 0.05 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.9 0.8 0.6 TEXFUNC 0
SPHERE CENTER -1 1 1 RAD 1
 TEXTURE AMBIENT 0.05 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.6 0.7 0.9 TEXFUNC 0
SPHERE CENTER 0.6 0.5 0 RAD 0.5
 TEXTURE AMBIENT 0.05 DIFFUSE 0.8 SPECULAR 0 OPACITY 0.5 COLOR 1 1 1 TEXFUNC 0
BOX MIN 0.5 0 1.5 MAX 2 1.5 3
 TEXTURE AMBIENT 0.05 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.8 0.5 0.5 TEXFUNC 0
END_SCENE
"""


def block_means(img, k=8):
    h, w = img.shape[:2]
    return img.reshape(k, h // k, k, w // k, -1).mean(axis=(1, 3))


def tachyon_render(tmp_path, text, name):
    (tmp_path / f"{name}.dat").write_text(text)
    subprocess.run([TACHYON, f"{name}.dat", "-format", "PPM48", "-o", f"{name}.ppm", "-numthreads", "2"],
                   cwd=tmp_path, capture_output=True, check=True, timeout=120)
    return read_ppm48(tmp_path / f"{name}.ppm")


def open_sky_text(aa, samples):
    # the NOX_SCENE floor alone (normal +y), seen from above: Tachyon's error for that normal
    return f"""BEGIN_SCENE
RESOLUTION 8 8
CAMERA PROJECTION ORTHOGRAPHIC ZOOM 0.25 ASPECTRATIO 1.0 ANTIALIASING {aa} RAYDEPTH 3
 CENTER 0 5 0 VIEWDIR 0 -1 0 UPDIR 0 0 1
END_CAMERA
SHADER_MODE FULL AMBIENT_OCCLUSION AMBIENT_COLOR 0.25 0.25 0.25 RESCALE_DIRECT 0.3 SAMPLES {samples} END_SHADER_MODE
BACKGROUND 0 0 0
PLANE CENTER 0 0 0 NORMAL 0 1 0
 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0
END_SCENE
"""


@needs_tachyon
def test_tachyon_ao_error_is_the_same_in_every_pixel(tmp_path):
    """Why the comparison below needs a converged reference: Tachyon reseeds its generator
    at every pixel, so every pixel's AO uses the same direction set. Under an open sky its
    value is one number for the whole image, off by that set's quadrature error."""
    few = tachyon_render(tmp_path, open_sky_text(3, 32), "few") * 4
    assert few.std() < 1e-9
    assert abs(few.mean() - 1.0) > 0.03                      # measured 1.0597 (AA 3 × 32 samples)
    many = tachyon_render(tmp_path, open_sky_text(3, 512), "many") * 4
    assert abs(many.mean() - 1.0) < 0.005                    # measured 1.0015 (AA 3 × 512 = 2048 directions)
    ours = render_ao(open_sky_text(3, 32), spp=4)
    np.testing.assert_allclose(ours * 4, 1.0, atol=1e-5)


@needs_tachyon
def test_mean_against_tachyon_nox(tmp_path):
    """Against Tachyon with 2048 directions per pixel (AA 3 × 512 samples; its own error on
    the floor is +0.15 %, above), compared in 8×8-pixel blocks. Ours: AA 3 × 32 samples.

    Measured (seeds 0–3): mean difference −0.0002 … −0.0006, block max 0.013–0.016, block
    mean 0.0017–0.0021. Against Tachyon with 16384 directions the mean is +0.003 (its
    floor error is −0.39 %). Detected: AO colour 0.98 (mean −0.011), shadow filter off
    (block max 0.18); Tachyon itself at AA 3 × 32 samples is off by +0.044."""
    ref = tachyon_render(tmp_path, NOX_SCENE.format(aa=3, samples=512), "ref")
    ours = np.clip(render_ao(NOX_SCENE.format(aa=3, samples=32), spp=4), 0, 1)
    assert ref.std() > 0.1                                   # a real picture
    B, R = block_means(ours), block_means(ref)
    diff = np.abs(B - R)
    assert abs(ours.mean() - ref.mean()) < 0.003, (ours.mean(), ref.mean())
    assert diff.max() < 0.03, diff.max()
    assert diff.mean() < 0.004, diff.mean()
