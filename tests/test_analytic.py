"""Our renders against closed-form images (``tests/oracles.py``, numpy, float64).

Each case is a small scene rendered at 1 spp (ANTIALIASING 0, so deterministic) by
``tachyon2mi.render.render`` and by the oracle, which restates the spec (§5 camera, §6
shading, §7 objects) without importing tachyon2mi.  Both images are quantised as Tachyon
quantises them (trunc(v·255), clamped) and compared in 8 bits.

The rule: every pixel within 1/255.  The only exception is a pixel whose lattice ray
grazes a silhouette, a rim or a shadow edge (``oracles.sensitive``: its value jumps by
more than 16 LSB when the ray moves by 1/20 pixel); there float32 (ours) and float64
(the oracle) may legitimately disagree about the hit.  The number of such mismatches is
measured and pinned per case (``SILHOUETTE_ALLOWED``), so a growth shows up.

The oracle itself is checked against the real Tachyon (``test_oracle_matches_tachyon``,
skipped without tachyon-nox): measured identical 8-bit images in every case.

Run with ``-s`` to see the measured maximum difference of every case.
"""
from __future__ import annotations

import numpy as np
import pytest

import oracles as O
from oracles import Camera, Cylinder, FCylinder, Light, Plane, Scene, Sphere, Tex

W, H = 64, 48
CAM = Camera(center=(0, 0, -5), viewdir=(0, 0, 1), updir=(0, 1, 0))
BG = (0.1, 0.2, 0.3)
WALL = Plane((0, 0, 2), (0, 0, -1), Tex(0.05, 0.9, color=(0.9, 0.85, 0.8)))


def _mirror_scene(raydepth: int) -> Scene:
    mirror = Sphere((-0.8, 0, 0), 0.9, Tex(0.05, 0.2, specular=0.7, color=(1, 1, 1)))
    other = Sphere((1.2, 0.3, -0.5), 0.6, Tex(0.2, 0.7, color=(0.2, 0.9, 0.2)))
    return Scene(W, H, CAM, [mirror, other], [Light("directional", (1, 1, 1), direction=(0, -0.5, 1))],
                 background=(0.3, 0.4, 0.6), raydepth=raydepth)


def _glass_scene(vmd: bool, raydepth: int = 6, wall: bool = True) -> Scene:
    glass = Sphere((0, 0, 0), 1.2, Tex(0.2, 0.6, opacity=0.3, color=(1, 0.3, 0.3)))
    objs = [glass] + ([Plane((0, 0, 3), (0, 0, -1), Tex(0.1, 0.8, color=(0.8, 0.8, 0.8)))] if wall else [])
    light = Light("point", (1, 1, 1), center=(0, 0, -3)) if wall else \
        Light("directional", (1, 1, 1), direction=(0.2, -0.3, 1))
    return Scene(W, H, CAM, objs, [light], background=(0.2, 0.5, 0.2), raydepth=raydepth, trans_vmd=vmd)


def _cyl(base, apex, w=W, h=H) -> Scene:
    return Scene(w, h, CAM, [FCylinder(base, apex, 0.6, Tex(0.1, 0.8, color=(1, 0.8, 0.3)))],
                 [Light("directional", (1, 1, 1), direction=(0.3, -1, 1))], background=(0.1, 0.1, 0.3))


def _thin_cyl(specular: float) -> Scene:
    return Scene(W, H, Camera(center=(0, 0, -5), zoom=8),
                 [Cylinder((0, 0, 0), (0, 1, 0.1), 0.05, Tex(0.1, 0.9, specular=specular, color=(0, 1, 0))),
                  Plane((0, 0, 1), (0, 0, -1), Tex(0.2, 0.8))],
                 [Light("point", (1, 1, 1), center=(4, 3, -2))], background=BG)


CASES = {
    # §6.1/§6.2: Ka·C + Kd·C·(N·L)·colour, L = −normalize(DIRECTION)
    "diffuse_directional": lambda: Scene(
        W, H, CAM, [Sphere((0.2, 0.1, 0), 1.3, Tex(0.15, 0.75, color=(1, 0.6, 0.3)))],
        [Light("directional", (1, 0.9, 0.8), direction=(-1, -0.7, 1))], background=BG),
    # point light: no distance falloff at all without ATTENUATION
    "point_no_attenuation": lambda: Scene(
        W, H, CAM, [WALL], [Light("point", (1, 1, 1), center=(0.5, 0.5, 0))]),
    # ATTENUATION: 1/(Kc + Kl·d + Kq·d²), d = |Pl − P| + EPSILON
    "point_attenuation": lambda: Scene(
        W, H, CAM, [WALL], [Light("point", (1, 1, 1), center=(0.5, 0.5, 0), atten=(0.2, 0.3, 0.1))]),
    # a sphere's shadow on the wall (shadow rays bounded by the light distance)
    "point_shadow": lambda: Scene(
        W, H, CAM, [WALL, Sphere((0.3, 0.2, 1.0), 0.5, Tex(0.1, 0.8, color=(0.4, 0.6, 1)))],
        [Light("point", (1, 1, 1), center=(-0.5, -0.3, -1))]),
    # spotlight: ramp linear in the angle between 10° and 30°
    "spot_ramp": lambda: Scene(
        W, H, CAM, [WALL],
        [Light("spot", (1, 0.8, 0.6), center=(0, 0, -1), direction=(0.1, 0, 1), falloff=(10, 30))]),
    "spot_ramp_attenuated": lambda: Scene(
        W, H, CAM, [WALL],
        [Light("spot", (0.6, 0.8, 1), center=(0.3, -0.2, -1), direction=(0, 0.1, 1), falloff=(5, 25),
               atten=(0.5, 0.1, 0.02))]),
    # Blinn: H = L − d unnormalised, (N·H/|H|)^e when N·H > MINCONTRIB, × light colour
    "blinn_plastic": lambda: Scene(
        W, H, CAM, [Sphere((0, 0, 0), 1.5, Tex(0.1, 0.5, color=(0.2, 0.4, 0.9), phong=0.6, phong_size=30))],
        [Light("point", (1, 0.9, 0.9), center=(2, 2, -4))]),
    # METAL: the highlight is tinted by the surface colour
    "blinn_metal": lambda: Scene(
        W, H, CAM, [Sphere((0, 0, 0), 1.5, Tex(0.1, 0.5, color=(0.2, 0.4, 0.9), phong=0.6, phong_size=30,
                                               metal=True))],
        [Light("point", (1, 1, 1), center=(2, 2, -4))]),
    # SPECULAR = additive mirror; the background and a second sphere are reflected
    "mirror_raydepth6": lambda: _mirror_scene(6),
    # RAYDEPTH 2: one bounce, then the truncated bounce returns the *unscaled* background
    "mirror_raydepth2": lambda: _mirror_scene(2),
    # RAYDEPTH 1: every mirror surface gets + background (not × Ks)
    "mirror_raydepth1": lambda: _mirror_scene(1),
    # opacity 0.3, orig mode: full local shading + 0.7 × behind (the back wall of the
    # sphere is shaded again from inside); the wall's light is filtered twice, 0.7²
    "opacity_orig": lambda: _glass_scene(vmd=False),
    # TRANS_VMD: the local colour is premultiplied by the opacity
    "opacity_vmd": lambda: _glass_scene(vmd=True),
    "opacity_over_background_orig": lambda: _glass_scene(vmd=False, wall=False),
    "opacity_over_background_vmd": lambda: _glass_scene(vmd=True, wall=False),
    # RAYDEPTH truncation of the transmitted ray: unscaled background
    "opacity_raydepth1": lambda: _glass_scene(vmd=False, raydepth=1),
    "opacity_raydepth2": lambda: _glass_scene(vmd=True, raydepth=2),
    # orthographic: a (W/H)/zoom × 1/zoom window of parallel rays from CENTER's plane
    "ortho_sphere": lambda: Scene(
        W, H, Camera(center=(0, 0, -5), zoom=0.25, ortho=True),
        [Sphere((0.3, -0.2, 0), 1.1, Tex(0.3, 0.6, color=(0.9, 0.9, 0.5)))],
        [Light("directional", (1, 1, 1), direction=(0.2, 0.1, 1))], background=BG),
    # visible light spheres (RAD > 0): flat light colour, in the mirror too, but they cast
    # no shadow (the ball sits between the second light and the wall)
    "light_spheres": lambda: Scene(
        W, H, CAM, [WALL, Sphere((-0.9, 0, 0.5), 0.7, Tex(0.05, 0.3, specular=0.6, color=(1, 1, 1)))],
        [Light("point", (1, 0.3, 0.3), center=(1.2, 0.5, 0.5), rad=0.3),
         Light("spot", (0.3, 0.3, 1), center=(0.6, -0.6, 1.2), rad=0.2, direction=(0, 0, 1),
               falloff=(20, 40))]),
    # §5 with everything non-trivial: VIEWDIR not unit length, UPDIR not perpendicular to
    # it, ZOOM and ASPECTRATIO != 1 (non-square pixels), a non-square image
    "camera_oblique": lambda: Scene(
        56, 40, Camera(center=(1, 2, -4), viewdir=(-0.5, -1, 2.5), updir=(0.3, 1, 0.2), zoom=1.7, aspect=1.3),
        [Sphere((0, 0, 0), 0.8, Tex(0.1, 0.8, color=(1, 0.7, 0.3))),
         Sphere((0.9, 0.4, 0.6), 0.4, Tex(0.1, 0.8, color=(0.3, 0.7, 1))),
         Plane((0, -0.8, 0), (0, 1, 0), Tex(0.1, 0.7, color=(0.8, 0.8, 0.8)))],
        [Light("directional", (1, 1, 1), direction=(-0.3, -1, 0.4))], background=BG),
    "camera_oblique_ortho": lambda: Scene(
        56, 40, Camera(center=(1, 2, -4), viewdir=(-0.5, -1, 2.5), updir=(0.3, 1, 0.2), zoom=0.4, aspect=0.8,
                       ortho=True),
        [Sphere((0, 0, 0), 0.8, Tex(0.1, 0.8, color=(1, 0.7, 0.3))),
         Plane((0, -0.8, 0), (0, 1, 0), Tex(0.1, 0.7, color=(0.8, 0.8, 0.8)))],
        [Light("directional", (1, 1, 1), direction=(-0.3, -1, 0.4))], background=BG),
    # capless FCYLINDER end-on: no caps, so only the inner wall ring is seen, and the
    # background shows through the middle
    "fcylinder_end_on": lambda: Scene(
        64, 64, CAM, [FCylinder((0, 0, -1), (0, 0, 1), 0.8, Tex(0.1, 0.8, color=(1, 0.8, 0.3)))],
        [Light("point", (1, 1, 1), center=(0, 0, -4))], background=(0.1, 0.1, 0.3)),
    "fcylinder_side_horizontal": lambda: _cyl((-1.5, 0, 0), (1.5, 0, 0)),
    "fcylinder_side_tilted": lambda: _cyl((-1.5, -0.3, 0), (1.5, 0.4, 0.2)),
    # the column x = W/2 has s_x = 0 exactly: its rays lie in the plane x = 0, through
    # the cylinder's axis
    "fcylinder_side_vertical": lambda: _cyl((0, -1.5, 0), (0, 1.5, 0)),
    # a thin infinite CYLINDER (as Sage writes them: RAD 0.05) in front of a wall, seen
    # through ZOOM 8; shadow rays leave its surface
    "cylinder_infinite_thin": lambda: _thin_cyl(0.0),
    # ... and with SPECULAR 0.3 (sage_twisted_cubic's texture t1): reflected rays leave it too
    "cylinder_infinite_thin_mirror": lambda: _thin_cyl(0.3),
    # SPECULAR and OPACITY < 1 on one surface: a reflected and a transmitted child ray
    "mirror_and_glass": lambda: Scene(
        32, 24, CAM, [Sphere((0, 0, 0), 1.2, Tex(0.2, 0.6, specular=0.5, opacity=0.7, color=(0.3, 0.3, 1)))],
        [Light("directional", (1, 1, 1), direction=(0, 0, 1))], background=(0.2, 0.5, 0.2)),
}

# silhouette pixels (oracles.sensitive) measured to differ by more than 1/255; each must
# also be sensitive, and the count may not grow
SILHOUETTE_ALLOWED = {
    # measured: 4 px (rows 35 and 40, cols 23/39 and 28/34) where the lattice ray grazes the
    # far rim (h ≈ |APEX − BASE|): the oracle *and Tachyon* hit the inner wall (57,46,17),
    # ours misses it (background 25,25,76)
    "fcylinder_end_on": 4,
}

XFAIL = {
}


def _params():
    out = []
    for name in CASES:
        marks = [pytest.mark.xfail(strict=True, reason=XFAIL[name])] if name in XFAIL else []
        out.append(pytest.param(name, id=name, marks=marks))
    return out


def quantize8(img) -> np.ndarray:
    return np.clip(np.trunc(np.asarray(img, np.float64) * 255.0), 0, 255).astype(np.int16)


def ours(sc: Scene) -> np.ndarray:
    import tachyon2mi
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.render import render
    res = render(tachyon2mi.parse_string(sc.dat()), RenderOptions())
    img = res.image
    assert img.shape == (sc.height, sc.width, 3) and img.dtype == np.float32
    return img


def compare(name: str, sc: Scene):
    ref = quantize8(O.render(sc))
    got = quantize8(ours(sc))
    diff = np.abs(got - ref).max(axis=2)
    sens = O.sensitive(sc)
    bad = diff > 1
    n_bad, n_hard = int(bad.sum()), int((bad & ~sens).sum())
    worst_smooth = int(diff[~sens].max()) if (~sens).any() else 0
    msg = (f"{name}: max |diff| {int(diff.max())}/255 (non-silhouette {worst_smooth}/255); "
           f"{n_bad} px > 1/255, {n_hard} of them not at a silhouette; "
           f"{int(sens.sum())} silhouette px; allowed silhouette mismatches "
           f"{SILHOUETTE_ALLOWED.get(name, 0)}")
    print("\n" + msg)
    return ref, got, diff, sens, msg


@pytest.mark.parametrize("name", _params())
def test_analytic_case(name):
    sc = CASES[name]()
    ref, got, diff, sens, msg = compare(name, sc)
    bad = diff > 1
    if (bad & ~sens).any():
        ys, xs = np.nonzero(bad & ~sens)
        y, x = int(ys[0]), int(xs[0])
        msg += f"; first at row {y} col {x}: oracle {ref[y, x].tolist()} ours {got[y, x].tolist()}"
    assert not (bad & ~sens).any(), msg
    assert int(bad.sum()) <= SILHOUETTE_ALLOWED.get(name, 0), msg


# ----------------------------------------------------------------------------- the oracle itself


@pytest.mark.parametrize("name", list(CASES))
def test_oracle_matches_tachyon(name, tachyon_nox, tmp_path):
    """The oracle is checked against the real Tachyon too (measured: identical 8-bit
    images in every case), so that the oracle and our renderer cannot share a misreading
    of the spec."""
    import subprocess
    sc = CASES[name]()
    dat, out = tmp_path / f"{name}.dat", tmp_path / f"{name}.ppm"
    dat.write_text(sc.dat())
    p = subprocess.run([tachyon_nox, str(dat), "-format", "PPM", "-o", str(out)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert out.exists(), p.stdout[-500:]
    ref = O.read_ppm8(out)
    diff = np.abs(ref - quantize8(O.render(sc))).max(axis=2)
    print(f"\n{name}: oracle vs Tachyon max |diff| {int(diff.max())}/255, {int((diff > 1).sum())} px > 1")
    assert int(diff.max()) <= 1, f"{name}: oracle vs Tachyon max |diff| {int(diff.max())}/255"


# ----------------------------------------------------------------------------- sanity


@pytest.mark.parametrize("name", [n for n in CASES if n not in XFAIL])
def test_cases_are_not_trivial(name):
    """A case that renders one flat colour would prove nothing."""
    img = quantize8(O.render(CASES[name]()))
    assert len(np.unique(img.reshape(-1, 3), axis=0)) >= 8, name


def test_the_comparison_detects_a_half_pixel_shift_and_a_mirror():
    """The 1/255 rule is sharp enough to see the usual pixel-centre convention (x − ½)
    and the handedness mirror (spec §5), both classic compile mistakes."""
    sc = CASES["diffuse_directional"]()
    got = quantize8(ours(sc))
    centred = quantize8(O.render(sc, shift=(-0.5, -0.5)))
    assert np.abs(got - centred).max() > 1
    assert np.abs(got - quantize8(O.render(sc))[:, ::-1]).max() > 1


def test_attenuation_and_spot_change_the_image():
    """The two point-light cases differ (so ATTENUATION is exercised), and the spotlight
    is dark outside FALLOFF_END and at full strength inside FALLOFF_START."""
    a = O.render(CASES["point_no_attenuation"]())
    b = O.render(CASES["point_attenuation"]())
    assert np.abs(a - b).max() > 0.1
    s = CASES["spot_ramp"]()
    img = O.render(s)
    amb = 0.05 * np.array([0.9, 0.85, 0.8])
    assert np.allclose(img[0, 0], O.f32(amb), atol=1e-6)          # far outside the cone: ambient only
    assert img.max() > 0.5


def test_ortho_coverage_is_the_disc():
    """Orthographic rays are parallel: the sphere covers exactly the lattice points within
    RAD of its centre (in the image plane), and our foreground is that set."""
    sc = CASES["ortho_sphere"]()
    cov = O.coverage(sc)
    o, _ = O.primary_rays(sc)
    c = O.f32(sc.objects[0].center)
    r = float(O.f32(sc.objects[0].rad))
    disc = np.hypot(o[..., 0] - c[0], o[..., 1] - c[1]) < r
    assert (cov == disc).all()
    got = quantize8(ours(sc))
    bg = quantize8(O.f32(BG))
    fg = (got != bg).any(axis=2)
    sens = O.sensitive(sc)
    print(f"\northo coverage: oracle {int(disc.sum())} px, ours {int(fg.sum())} px, "
          f"{int((fg != disc).sum())} differ ({int(((fg != disc) & ~sens).sum())} not at the silhouette)")
    assert not ((fg != disc) & ~sens).any()
    assert int((fg != disc).sum()) <= SILHOUETTE_ALLOWED.get("ortho_sphere", 0)


def test_fcylinder_end_on_shows_only_the_inner_wall():
    """Capless: the centre of the end-on view is background, the hits form a ring."""
    sc = CASES["fcylinder_end_on"]()
    cov = O.coverage(sc)
    assert not cov[sc.height // 2, sc.width // 2]
    got = quantize8(ours(sc))
    bg = quantize8(O.f32(sc.background))
    assert (got[sc.height // 2, sc.width // 2] == bg).all()
    fg = (got != bg).any(axis=2)
    sens = O.sensitive(sc)
    assert not ((fg != cov) & ~sens).any()
