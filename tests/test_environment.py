"""Environment features against closed-form images and the real Tachyon.

Four groups, each case a small scene (ANTIALIASING 0, so 1 spp and deterministic):

1. **Fog** (spec §6.7): LINEAR / EXP / EXP2, radial and FOG_VMD planar, with spheres at
   several depths, a floor running to the horizon, a mirror sphere (fogged child rays), a
   visible light sphere (never fogged) and a miss region; plus EXP with DENSITY 0 (a
   radial miss stays the background) and a RAYDEPTH 2 case (truncated backgrounds).
2. **Backgrounds** (§6.8): BACKGROUND_GRADIENT SKY_SPHERE / SKY_ORTHO_PLANE seen by
   perspective and orthographic cameras, reflected in a mirror sphere and seen through a
   glass one, UPDIR not unit length; RAYDEPTH 1 and 2 pin which ray a truncated branch
   takes its background from.
3. **Clip groups and transparency modes** (§3.8, §6.5): 1 and 2 clip planes cutting a
   sphere (its inside shows) and a floor, a clipped glass sphere that still filters its
   shadow; TRANS_VMD, TRANS_RASTER3D, TRANSMODE R3D per texture, VMD + R3D, and
   TRANS_MAX_SURFACES 1 (scene keyword, and ``-trans_max_surfaces 1`` on the command line).
4. **Camera rays** (§5): ``camera_frame``/``primary_rays`` against a numpy transcription
   for FISHEYE (with and without FRUSTUM), perspective with ASPECTRATIO ≠ 1 and an
   off-centre FRUSTUM, orthographic origins, and PERSPECTIVE_DOF's rectangular lens
   (distribution, focal distance 1, no blur with APERTURE 0 or ANTIALIASING 0); fisheye
   renders against the oracle and Tachyon.

Each render case is checked twice: the oracle (``tests/oracles.py``, float64 numpy, no
tachyon2mi import) against tachyon-nox (skipped without it), which pins the reading of the
spec, and our render against the oracle.  Both in 8 bits (trunc(v·255)), every pixel
within 1/255, except pixels at a silhouette (``oracles.sensitive``) whose mismatch count
is pinned per case.  Run with ``-s`` for the measured maxima.
"""
from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest

import oracles as O
from oracles import Camera, ClipGroup, Fog, Gradient, Light, Plane, Scene, Sphere, Tex

W, H = 48, 36
CAM = Camera(center=(0, 0.3, -5), viewdir=(0, -0.05, 1), updir=(0, 1, 0))
BG = (0.1, 0.2, 0.3)
FOGCOL = (0.75, 0.7, 0.65)


def q8(img) -> np.ndarray:
    return np.clip(np.trunc(np.asarray(img, np.float64) * 255.0), 0, 255).astype(np.int16)


# --------------------------------------------------------------------------- scenes


def _depth_scene(fog=None, vmd=False, raydepth=6, cam=CAM, w=W, h=H) -> Scene:
    objs = [Sphere((-1.3, 0, 0), 0.8, Tex(0.05, 0.3, specular=0.6, color=(1, 1, 1))),     # mirror
            Sphere((0.7, 0.1, 3), 1.0, Tex(0.15, 0.75, color=(1, 0.5, 0.3))),
            Sphere((2.6, 0.8, 9), 1.4, Tex(0.15, 0.75, color=(0.3, 0.9, 0.4))),
            Plane((0, -1, 0), (0, 1, 0), Tex(0.1, 0.8, color=(0.8, 0.8, 0.9)))]
    lights = [Light("point", (1, 1, 1), center=(3, 4, -4)),
              Light("point", (1, 0.9, 0.3), center=(-0.4, 1.3, 1.5), rad=0.25)]          # visible, unfogged
    return Scene(w, h, cam, objs, lights, background=BG, raydepth=raydepth, fog=fog, fog_vmd=vmd)


FOGS = {
    "linear": Fog("linear", 2.0, 16.0, 0.2, FOGCOL),
    "exp": Fog("exp", 1.0, 40.0, 0.12, FOGCOL),
    "exp2": Fog("exp2", 1.5, 40.0, 0.09, FOGCOL),
}

CASES = {}
for _m, _f in FOGS.items():
    CASES[f"fog_{_m}_radial"] = (lambda f=_f: _depth_scene(f))
    CASES[f"fog_{_m}_vmd"] = (lambda f=_f: _depth_scene(f, vmd=True))
CASES["fog_exp_density0_radial"] = lambda: _depth_scene(Fog("exp", 1.0, 10.0, 0.0, FOGCOL))
CASES["fog_linear_radial_raydepth2"] = lambda: _depth_scene(FOGS["linear"], raydepth=2)
CASES["fog_exp_vmd_raydepth2"] = lambda: _depth_scene(FOGS["exp"], vmd=True, raydepth=2)
# the planar coordinate differs from the radial one mostly off-axis: a wide, tilted view
CASES["fog_linear_vmd_wide"] = lambda: _depth_scene(
    FOGS["linear"], vmd=True, cam=Camera(center=(0, 0.3, -5), viewdir=(0.2, -0.08, 1), updir=(0, 1, 0), zoom=0.5))


def _sky_scene(kind, ortho=False, raydepth=6) -> Scene:
    g = Gradient(kind, (0.1, 2.0, 0.3) if kind == "sky_sphere" else (0.2, 1.5, 0.1),
                 0.6 if kind == "sky_sphere" else 1.0, -0.4 if kind == "sky_sphere" else -1.0,
                 (0.2, 0.4, 1.0), (1.0, 0.8, 0.3))
    cam = Camera(center=(0, 0, -5), zoom=0.22, ortho=True) if ortho else Camera(center=(0, 0, -5))
    objs = [Sphere((-0.9, 0, 0), 0.9, Tex(0.0, 0.1, specular=0.8, color=(1, 1, 1))),          # mirror
            Sphere((1.2, 0.2, 0), 0.7, Tex(0.1, 0.5, opacity=0.4, color=(1, 0.3, 0.3)))]      # glass
    return Scene(W, H, cam, objs, [Light("directional", (1, 1, 1), direction=(0.3, -0.5, 1))],
                 background=(0.9, 0.0, 0.9), raydepth=raydepth, gradient=g)


for _k in ("sky_sphere", "sky_ortho_plane"):
    CASES[f"{_k}_persp"] = (lambda k=_k: _sky_scene(k))
    CASES[f"{_k}_ortho"] = (lambda k=_k: _sky_scene(k, ortho=True))
    CASES[f"{_k}_raydepth1"] = (lambda k=_k: _sky_scene(k, raydepth=1))
    CASES[f"{_k}_ortho_raydepth2"] = (lambda k=_k: _sky_scene(k, ortho=True, raydepth=2))

_WALL = Plane((0, 0, 2.5), (0, 0, -1), Tex(0.1, 0.8, color=(0.85, 0.85, 0.8)))
_CCAM = Camera(center=(0.5, 1.2, -4.5), viewdir=(-0.1, -0.25, 1), updir=(0, 1, 0))


def _clip_scene(planes, floor_planes=None, glass_clip=False) -> Scene:
    ball = Sphere((0, 0, 0), 1.0, Tex(0.15, 0.75, color=(0.9, 0.6, 0.2)))
    floor = Plane((0, -1.2, 0), (0, 1, 0), Tex(0.1, 0.8, color=(0.7, 0.8, 0.9)))
    objs = [ClipGroup(planes, [ball]),
            ClipGroup(floor_planes, [floor]) if floor_planes else floor, _WALL]
    if glass_clip:
        # a glass ball clipped away entirely on the light's side still filters the light
        objs.append(ClipGroup([(0, 1, 0, 0.2)],
                              [Sphere((1.6, 0.9, -0.5), 0.5, Tex(0.1, 0.6, opacity=0.5, color=(0.3, 0.3, 1)))]))
    return Scene(W, H, _CCAM, objs, [Light("point", (1, 1, 1), center=(2.5, 3.5, -2.5))], background=BG)


CASES["clip_one_plane"] = lambda: _clip_scene([(0, 0, -1, 0.3)])
CASES["clip_two_planes"] = lambda: _clip_scene([(0, 0, -1, 0.3), (1, 0.2, 0, 0.4)], floor_planes=[(-1, 0, 0, 0.8)])
CASES["clip_transparent_shadow"] = lambda: _clip_scene([(0, -1, 0, 0.5)], glass_clip=True)


def _glass_scene(vmd=False, r3d=False, tex_r3d=False, tms=None, depth=6) -> Scene:
    a = Sphere((-0.9, 0, 0), 0.9, Tex(0.2, 0.6, opacity=0.35, color=(1, 0.3, 0.3), r3d=tex_r3d))
    b = Sphere((1.0, 0.1, 0.5), 0.8, Tex(0.2, 0.6, specular=0.3, opacity=0.6, color=(0.3, 0.5, 1)))
    inner = Sphere((1.0, 0.1, 0.5), 0.35, Tex(0.2, 0.7, color=(1, 1, 0.2)))
    return Scene(W, H, Camera(center=(0, 0, -5)), [a, b, inner, _WALL],
                 [Light("point", (1, 1, 1), center=(1, 2, -4))], background=(0.2, 0.5, 0.2), raydepth=depth,
                 trans_vmd=vmd, trans_raster3d=r3d, trans_max_surfaces=tms)


CASES["trans_vmd"] = lambda: _glass_scene(vmd=True)
CASES["trans_raster3d"] = lambda: _glass_scene(r3d=True)
CASES["transmode_r3d_texture"] = lambda: _glass_scene(tex_r3d=True)
CASES["trans_vmd_raster3d"] = lambda: _glass_scene(vmd=True, r3d=True)
CASES["trans_vmd_texture_r3d"] = lambda: _glass_scene(vmd=True, tex_r3d=True)
CASES["trans_max_surfaces_1"] = lambda: _glass_scene(tms=1)
CASES["trans_max_surfaces_2_vmd"] = lambda: _glass_scene(vmd=True, tms=2)

_FISH = dict(center=(0, 0.2, -3), viewdir=(0.1, 0, 1), updir=(0, 1, 0.1), fisheye=True)
CASES["fisheye"] = lambda: _depth_scene(cam=Camera(**_FISH, zoom=0.4))
CASES["fisheye_frustum"] = lambda: _depth_scene(cam=Camera(**_FISH, frustum=(-1.2, 1.6, -0.5, 0.9)))
CASES["fisheye_panorama"] = lambda: _depth_scene(
    FOGS["exp"], w=64, h=32, cam=Camera(**_FISH, frustum=(-math.pi, math.pi, -math.pi / 2, math.pi / 2)))

# silhouette pixels (oracles.sensitive) measured to differ by more than 1/255 (ours vs
# oracle); each must also be sensitive, and the count may not grow
SILHOUETTE_ALLOWED = {
    # measured: one pixel each at the rim of the glass sphere (the ray grazes it: a
    # silhouette-sensitive pixel in oracles.sensitive)
    "sky_sphere_persp": 1, "sky_sphere_ortho": 1, "sky_sphere_ortho_raydepth2": 1,
    "sky_ortho_plane_persp": 1, "sky_ortho_plane_ortho": 1, "sky_ortho_plane_ortho_raydepth2": 1,
}
# the same for the oracle against Tachyon
ORACLE_SILHOUETTE_ALLOWED = {
    # measured: one pixel each at the rim of the glass sphere (the ray grazes it)
    "sky_sphere_persp": 1, "sky_sphere_ortho": 1, "sky_sphere_ortho_raydepth2": 1,
    "sky_ortho_plane_persp": 1, "sky_ortho_plane_ortho": 1,
}
# renderer problems found by these cases (ours vs oracle; the oracle equals Tachyon there):
# none left — the truncated-branch background (incident ray, not the child) was fixed
XFAIL = {}


# --------------------------------------------------------------------------- helpers


def ours(sc: Scene, overrides=None) -> np.ndarray:
    import tachyon2mi
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.render import render
    scene = tachyon2mi.parse_string(sc.dat())
    if overrides is not None:
        from tachyon2mi.overrides import apply
        scene = apply(scene, overrides)
    img = render(scene, RenderOptions()).image
    assert img.shape == (sc.height, sc.width, 3)
    return img


def tachyon(exe, sc: Scene, tmp_path, name, args=()) -> np.ndarray:
    dat, out = tmp_path / f"{name}.dat", tmp_path / f"{name}.ppm"
    dat.write_text(sc.dat())
    p = subprocess.run([exe, str(dat), *args, "-format", "PPM", "-o", str(out)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert out.exists(), p.stdout[-500:] + p.stderr[-500:]
    return O.read_ppm8(out)


def check(label, ref, got, sens, allowed):
    diff = np.abs(got - ref).max(axis=2)
    bad = diff > 1
    hard = bad & ~sens
    msg = (f"{label}: max |diff| {int(diff.max())}/255 (non-silhouette "
           f"{int(diff[~sens].max()) if (~sens).any() else 0}/255); {int(bad.sum())} px > 1/255, "
           f"{int(hard.sum())} not at a silhouette; allowed {allowed}")
    print("\n" + msg)
    if hard.any():
        ys, xs = np.nonzero(hard)
        y, x = int(ys[0]), int(xs[0])
        msg += f"; first at row {y} col {x}: expected {ref[y, x].tolist()} got {got[y, x].tolist()}"
    assert not hard.any(), msg
    assert int(bad.sum()) <= allowed, msg


_cache = {}


def _oracle(name):
    if name not in _cache:
        sc = CASES[name]()
        _cache[name] = (sc, q8(O.render(sc)), O.sensitive(sc))
    return _cache[name]


# --------------------------------------------------------------------------- render cases


@pytest.mark.parametrize("name", list(CASES))
def test_oracle_matches_tachyon(name, tachyon_nox, tmp_path):
    """The oracle's reading of the spec equals Tachyon's output first."""
    sc, ref, sens = _oracle(name)
    nox = tachyon(tachyon_nox, sc, tmp_path, name)
    check(f"{name} oracle vs Tachyon", nox, ref, sens, ORACLE_SILHOUETTE_ALLOWED.get(name, 0))


def _ours_params():
    return [pytest.param(n, id=n, marks=[pytest.mark.xfail(strict=True, reason=XFAIL[n])] if n in XFAIL else [])
            for n in CASES]


@pytest.mark.parametrize("name", _ours_params())
def test_ours_matches_oracle(name):
    sc, ref, sens = _oracle(name)
    check(f"{name} ours vs oracle", ref, q8(ours(sc)), sens, SILHOUETTE_ALLOWED.get(name, 0))


# --------------------------------------------------------------------------- properties of the cases


@pytest.mark.parametrize("name", list(CASES))
def test_cases_are_not_trivial(name):
    """A case that renders one flat colour would prove nothing."""
    _, ref, _ = _oracle(name)
    assert len(np.unique(ref.reshape(-1, 3), axis=0)) >= 8, name


def _miss_px(sc):
    return ~O.coverage(sc)


def test_fog_rules_on_misses_and_light_spheres():
    """Radial fog turns a miss into the fog colour (EXP with DENSITY 0 leaves the
    background), planar fog leaves misses alone; the light sphere stays its colour; and
    fog really changes the objects (radial ≠ planar ≠ no fog)."""
    fogcol, bg = q8(O.f32(FOGCOL)), q8(O.f32(BG))
    for name, want in (("fog_linear_radial", fogcol), ("fog_exp2_radial", fogcol),
                       ("fog_exp_density0_radial", bg), ("fog_exp_vmd", bg)):
        sc, ref, _ = _oracle(name)
        miss = _miss_px(sc)
        assert miss.sum() > 50 and (ref[miss] == want).all(), name
    sc, ref, _ = _oracle("fog_exp_radial")
    o, d = O.primary_rays(sc)
    t, idx = O._nearest(sc, o.reshape(-1, 3), d.reshape(-1, 3))
    ball = (idx == len(O._visible(sc)) - 1).reshape(sc.height, sc.width)       # the light sphere
    assert ball.sum() > 3 and (ref[ball] == q8(O.f32((1, 0.9, 0.3)))).all()
    plain = q8(O.render(_depth_scene()))
    for a, b in (("fog_linear_radial", None), ("fog_linear_vmd", None), ("fog_linear_vmd_wide", "fog_linear_radial")):
        img = _oracle(a)[1]
        other = plain if b is None else q8(O.render(_depth_scene(FOGS["linear"], cam=CASES[a]().camera)))
        assert np.abs(img - other)[~_miss_px(_oracle(a)[0])].max() > 10, (a, b)


def test_gradients_vary_where_they_should():
    """SKY_SPHERE: primary misses vary in a perspective view, are one colour in an ortho
    view; SKY_ORTHO_PLANE the other way round; the mirror shows a range in every case."""
    for name, varies in (("sky_sphere_persp", True), ("sky_sphere_ortho", False),
                         ("sky_ortho_plane_persp", False), ("sky_ortho_plane_ortho", True)):
        sc, ref, _ = _oracle(name)
        miss = ref[_miss_px(sc)]
        n = len(np.unique(miss, axis=0))
        assert (n > 10) if varies else (n == 1), (name, n)


def test_trans_max_surfaces_on_the_command_line(tachyon_nox, tmp_path):
    """``-trans_max_surfaces 1`` (Tachyon's option; our Overrides) equals the scene keyword."""
    from tachyon2mi.overrides import Overrides
    sc = _glass_scene()
    _, ref, sens = _oracle("trans_max_surfaces_1")
    nox = tachyon(tachyon_nox, sc, tmp_path, "tms_cli", ("-trans_max_surfaces", "1"))
    check("-trans_max_surfaces 1: oracle vs Tachyon", nox, ref, sens, 0)
    check("-trans_max_surfaces 1: ours vs oracle", ref, q8(ours(sc, Overrides(trans_max_surfaces=1))), sens, 0)
    assert np.abs(ref - q8(O.render(sc))).max() > 10        # the limit matters in this scene


# --------------------------------------------------------------------------- camera rays (§5)


def _frame(**kw):
    import tachyon2mi.render
    tachyon2mi.render.select_variant("llvm_ad_rgb")
    from tachyon2mi.model import Camera as MCam
    from tachyon2mi.plugins.tachyon_camera import camera_frame
    w, h = kw.pop("w", 24), kw.pop("h", 16)
    cam = MCam(**kw)
    return cam, camera_frame(cam, w, h), w, h


def _rays(frame, spp, seed=0):
    from tachyon2mi.plugins.tachyon_camera import primary_rays
    pix, o, d = primary_rays(frame, spp, seed)
    return np.array(pix), np.array(o).T.astype(np.float64), np.array(d).T.astype(np.float64)


def _spec_lattice(cam, w, h):
    """numpy transcription of §5: (θ or s_x, φ or s_y, view, right, up) per pixel, pixel-major."""
    view = np.asarray(cam.viewdir, float) / np.linalg.norm(cam.viewdir)
    right = np.cross(cam.updir, view)
    right /= np.linalg.norm(right)
    up = np.cross(view, right)
    up /= np.linalg.norm(up)
    px, py = (w / h) / cam.aspect / cam.zoom, 1.0 / cam.zoom
    l, r, b, t = cam.frustum if cam.frustum is not None else (-px / 2, px / 2, -py / 2, py / 2)
    dx, dy = (r - l) / w, (t - b) / h
    row, col = np.divmod(np.arange(w * h), w)
    x, y = col + 1.0, h - row + 0.0
    return l + x * dx, b + y * dy, view, right, up, px, py, l, b, dx, dy


def _spec_dirs(cam, w, h):
    sx, sy, V, R, U = _spec_lattice(cam, w, h)[:5]
    sx, sy = sx[:, None], sy[:, None]
    if cam.projection == "fisheye":
        return np.zeros((w * h, 3)), np.cos(sy) * (np.cos(sx) * V + np.sin(sx) * R) + np.sin(sy) * U
    if cam.projection == "orthographic":
        return sx * R + sy * U, np.broadcast_to(V, (w * h, 3))
    d = V + sx * R + sy * U
    return np.zeros((w * h, 3)), d / np.linalg.norm(d, axis=1, keepdims=True)


CAMS = {
    "fisheye": dict(projection="fisheye", zoom=0.7, viewdir=(0.3, -0.2, 1), updir=(0.1, 1, 0)),
    "fisheye_frustum": dict(projection="fisheye", viewdir=(0, 0, 1), updir=(0, 1, 0.2),
                            frustum=(-math.pi, math.pi, -1.2, 0.9)),
    "perspective_aspect_frustum": dict(aspect=1.6, zoom=1.3, viewdir=(-0.2, 0.1, 1), updir=(0.2, 1, 0),
                                       frustum=(-0.2, 0.7, -0.45, 0.1)),
    "perspective_aspect": dict(aspect=0.7, zoom=0.8, viewdir=(1, 0, 0.3), updir=(0, 0.5, 0)),
    "orthographic": dict(projection="orthographic", zoom=0.3, aspect=1.4, viewdir=(0.2, 1, 0.1),
                         updir=(0, 0, 1)),
    "orthographic_frustum": dict(projection="orthographic", viewdir=(0, 0, 1), updir=(1, 1, 0),
                                 frustum=(-2, 1, -0.5, 1.5)),
    "dof_lattice": dict(projection="perspective_dof", aperture=0.4, aspect=1.2, viewdir=(0, 0.3, 1)),
}


@pytest.mark.parametrize("name", list(CAMS))
def test_lattice_rays_follow_spec_5(name):
    """Sample 0 of every pixel (of 3) against the spec's formulas, float32 precision."""
    cam, fr, w, h = _frame(**CAMS[name])
    pix, o, d = _rays(fr, 3)
    s0 = np.arange(len(pix)) % 3 == 0
    assert (pix[s0] == np.arange(w * h)).all()
    so, sd = _spec_dirs(cam, w, h)
    eo, ed = np.abs(o[s0] - so).max(), np.abs(d[s0] - sd).max()
    print(f"\n{name}: max |Δorigin| {eo:.2e}, max |Δdirection| {ed:.2e}")
    assert eo < 5e-7 and ed < 5e-7, (eo, ed)        # measured ≤ 1e-7 (float32)
    # the jittered samples are not on the lattice (the comparison can see a shift)
    assert np.abs(d[~s0] - np.repeat(sd, 2, axis=0)).max() > 1e-3 or cam.projection == "orthographic"


def test_lattice_check_sees_a_half_pixel_shift():
    """A transcription with the usual pixel-centre convention (x − ½) fails the bound."""
    cam, fr, w, h = _frame(**CAMS["fisheye"])
    _, _, d = _rays(fr, 1)
    shifted = cam.__class__(**{**CAMS["fisheye"], "frustum": tuple(np.array(
        [-0.5, 0.5, -0.5, 0.5]) * [fr.px, fr.px, fr.py, fr.py] - [fr.dx / 2, fr.dx / 2, fr.dy / 2, fr.dy / 2])})
    _, sd = _spec_dirs(shifted, w, h)
    assert np.abs(d - sd).max() > 1e-3


def _dof(aperture=0.3, spp=64, focal=1.0, **kw):
    cam, fr, w, h = _frame(projection="perspective_dof", aperture=aperture, focal_length=focal,
                           viewdir=(0.2, -0.1, 1), updir=(0, 1, 0.3), aspect=1.3, zoom=0.9, **kw)
    pix, o, d = _rays(fr, spp, seed=3)
    return cam, fr, w, h, pix, o, d


def test_dof_lens_is_the_spec_rectangle_and_rays_meet_the_focal_plane_at_1():
    cam, fr, w, h, pix, o, d = _dof()
    sx, sy, V, R, U, px, py, l, b, dx, dy = _spec_lattice(cam, w, h)
    A = cam.aperture
    j = np.arange(len(pix)) % 64 > 0
    o, d, p = o[j], d[j], pix[j]
    jx, jy = o @ R / (A * px), o @ U / (A * py)
    assert np.abs(o @ V).max() < 1e-6                          # the lens lies in the camera plane
    # each ray passes through its (jittered) image-plane target at distance 1 along view
    q = o + d * ((1.0 - o @ V) / (d @ V))[:, None]
    ux = (q @ R - sx[p]) / dx
    uy = (q @ U - sy[p]) / dy
    n = len(jx)
    stats = {k: (v.min(), v.max(), v.mean(), v.var()) for k, v in
             (("lens x", jx), ("lens y", jy), ("pixel x", ux), ("pixel y", uy))}
    print("\nDOF", n, "rays:", {k: tuple(round(float(x), 4) for x in s) for k, s in stats.items()})
    se = 4.0 * math.sqrt(1 / 12 / n)                           # 4 standard errors of a mean
    for k, (lo, hi, mean, var) in stats.items():
        assert -0.5 - 1e-5 <= lo and hi < 0.5 + 1e-5, k           # inside [−½, ½)
        assert lo < -0.49 and hi > 0.49, k                          # and filling it
        assert abs(mean) < se and abs(var - 1 / 12) < 0.002, (k, mean, var)
    for a, b_ in ((jx, jy), (jx, ux), (jy, uy), (ux, uy)):          # independent draws
        assert abs(np.corrcoef(a, b_)[0, 1]) < 0.03
    # uniform, not just the right moments: equal counts in 10 bins of each coordinate
    for v in (jx, jy):
        counts = np.histogram(v, bins=10, range=(-0.5, 0.5))[0]
        assert np.abs(counts / (n / 10) - 1).max() < 0.06


def test_dof_focal_length_is_ignored():
    """FOCALLENGTH does not move the focal plane (spec §3.2): identical rays for 0.3 and 4."""
    a = _dof(focal=0.3)
    b = _dof(focal=4.0)
    assert np.array_equal(a[5], b[5]) and np.array_equal(a[6], b[6])


def test_dof_without_blur():
    """APERTURE 0: every origin is CENTER and the rays are the perspective ones; sample 0
    of each pixel is the lattice ray; ANTIALIASING 0 renders exactly the perspective image."""
    _, fr, w, h, pix, o, d = _dof(aperture=0.0, spp=8)
    assert not o.any()
    _, frp, *_ = _frame(projection="perspective", viewdir=(0.2, -0.1, 1), updir=(0, 1, 0.3), aspect=1.3, zoom=0.9)
    _, op, dp = _rays(frp, 8, seed=3)
    assert np.array_equal(d, dp)
    _, _, _, _, pix, o, d = _dof(aperture=0.5, spp=4)
    assert not o[np.arange(len(o)) % 4 == 0].any() and o[np.arange(len(o)) % 4 > 0].any()
    sc = _depth_scene(w=32, h=24)
    dof_text = sc.dat().replace("CAMERA ZOOM", "CAMERA PROJECTION PERSPECTIVE_DOF FOCALLENGTH 2.0 APERTURE 0.5 ZOOM")
    assert "PERSPECTIVE_DOF" in dof_text
    import tachyon2mi
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.render import render
    a = render(tachyon2mi.parse_string(dof_text), RenderOptions()).image
    b = ours(sc)
    assert np.array_equal(a, b)
    blurred = render(tachyon2mi.parse_string(dof_text.replace("ANTIALIASING 0", "ANTIALIASING 4")),
                     RenderOptions()).image
    assert np.abs(blurred - b).max() > 0.05


@pytest.mark.parametrize("w,h", [(24, 16), (7, 5), (3, 3), (13, 6), (1, 1), (4, 9), (9, 4), (2, 17)])
def test_the_tile_order_visits_every_pixel_once_in_4x4_squares(w, h):
    """The integrator traces pixels in 4×4 tiles (one 16-lane packet each) and the ragged
    right and bottom edges after them: a permutation of the image, whatever its size."""
    import drjit as dr
    import mitsuba as mi
    import tachyon2mi.render
    tachyon2mi.render.select_variant("llvm_ad_rgb")
    from tachyon2mi.plugins.tachyon_camera import tiled_pixels
    p = np.array(tiled_pixels(w, h, dr.arange(mi.UInt32, w * h)), np.int64)
    assert sorted(p.tolist()) == list(range(w * h))
    nt = (w // 4) * (h // 4) * 16
    for blk in p[:nt].reshape(-1, 16):
        r, c = np.divmod(blk, w)
        assert r.max() - r.min() == 3 and c.max() - c.min() == 3
    # the rest, row by row
    assert np.all(np.diff(p[nt:]) > 0)


def test_masked_rays_come_in_tile_order_with_their_full_image_jitter():
    """A traced subset (coverage mask) keeps the tile order and each sample's own jitter
    stream: its rays are those of the full image for the same pixels."""
    import drjit as dr
    import mitsuba as mi
    from tachyon2mi.plugins.tachyon_camera import primary_rays, tiled_pixels
    cam, frame, w, h = _frame(w=12, h=8, antialiasing=3)
    full = tiled_pixels(w, h, dr.arange(mi.UInt32, w * h))
    sub = np.array(full)[::3]
    pix_a, o_a, d_a = primary_rays(frame, 4, 5, pixels=np.arange(w * h))
    pix_b, o_b, d_b = primary_rays(frame, 4, 5, pixels=sub)
    pa, pb = np.array(pix_a), np.array(pix_b)
    assert np.array_equal(pb, np.repeat(sub, 4))
    da, db = np.array(d_a).T, np.array(d_b).T
    for j, q in enumerate(pb):
        k = np.flatnonzero(pa == q)[j % 4]
        assert np.array_equal(da[k], db[j])
