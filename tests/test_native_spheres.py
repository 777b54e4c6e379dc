"""Many spheres as native Mitsuba shapes (tachyon2mi.native.spheres): the selection rule,
exactness of the chosen shapes against a float64 brute force, and per-sphere colours."""
from __future__ import annotations

import numpy as np
import pytest

from tachyon2mi.bench import native_spheres as B
from tachyon2mi.native import spheres as S

VARIANT = "llvm_ad_rgb"


@pytest.fixture(scope="module")
def mi():
    mitsuba = pytest.importorskip("mitsuba", reason="mitsuba is not installed")
    if VARIANT not in mitsuba.variants():
        pytest.skip(f"Mitsuba variant {VARIANT} is not available")
    mitsuba.set_variant(VARIANT)
    return mitsuba


# ----------------------------------------------------------------------------- the rule (numpy only)

def test_scale_is_a_power_of_two_bringing_the_smallest_radius_to_curve_radius():
    for rmin in (1e-3, 0.017, 1.0, 3.3, 1e3):
        r = np.concatenate([np.full(200, rmin), np.full(50, rmin * 30)])
        k = S.scene_scale(r)
        assert np.log2(k) == round(np.log2(k))
        assert S.CURVE_RADIUS <= k * rmin < 2 * S.CURVE_RADIUS
        p = S.plan(np.zeros((250, 3)), r * k, opaque=True)
        assert p.curve.size == 250 and p.spheres.size == 0
    assert S.scene_scale(np.ones(500), opaque=False) == 1.0
    assert S.scene_scale(np.full(S.FEW - 1, 1e-3)) == 1.0


def test_transparent_few_small_huge_and_far_spheres_are_builtin_spheres():
    c = np.zeros((500, 3))
    r = np.full(500, 8.0)
    assert S.plan(c, r, opaque=False).spheres.size == 500           # inside-start rays
    assert S.plan(c, r, opaque=True, builtin=True).spheres.size == 500
    assert S.plan(c[:S.FEW - 1], r[:S.FEW - 1], opaque=True).spheres.size == S.FEW - 1
    r2 = r.copy()
    r2[:3] = [0.5, 2e5, 8.0]                  # below / above the measured radius range
    c2 = c.copy()
    c2[2] = 8.0 * S.MAX_OFFSET_RADII * 1.01   # every coordinate far from the origin
    c2[3] = [8.0 * S.MAX_OFFSET_RADII * 1.01, 0, 0]   # one far coordinate: segment on y
    p = S.plan(c2, r2, opaque=True)
    assert p.spheres.tolist() == [0, 1, 2] and p.curve.size == 497


def test_control_points_are_short_centred_segments():
    rng = np.random.default_rng(0)
    c = rng.uniform(-50, 50, (300, 3)).astype(np.float32)
    c[0] = [3e4, 2e4, 1e4]                    # segment goes along z, 2 ulps long there
    r = rng.uniform(1, 100, 300).astype(np.float32)
    cp = S.control_points(c, r).reshape(300, 2, 4)
    seg = (cp[:, 1, :3] - cp[:, 0, :3]).astype(np.float64)
    length = np.linalg.norm(seg, axis=1)
    assert (length > 0).all()
    ulp = np.spacing(np.abs(c).min(1)).astype(np.float64)
    assert (length <= np.maximum(S.SEGMENT * r, 2 * ulp) + 2 * ulp).all()   # + rounding
    assert (length >= np.minimum(S.SEGMENT * r, ulp)).all()
    mid = 0.5 * (cp[:, 0, :3].astype(np.float64) + cp[:, 1, :3])
    assert (np.abs(mid - c).max(1) <= np.maximum(S.SEGMENT * r, 2 * np.spacing(np.abs(c).max(1)))).all()
    assert np.count_nonzero(seg[0]) == 1 and seg[0][2] > 0
    assert (cp[:, :, 3] == r[:, None]).all()


@pytest.mark.parametrize("args, msg", [
    ((np.zeros((3, 2)), np.ones(3)), "shape"),
    ((np.zeros((3, 3)), np.ones(2)), "radii"),
    ((np.zeros((3, 3)), np.array([1.0, 0.0, 1.0])), "positive"),
    ((np.full((3, 3), np.nan), np.ones(3)), "finite"),
])
def test_bad_input_is_one_clear_error(args, msg):
    with pytest.raises(ValueError, match=msg):
        S.plan(*args, opaque=True)


def test_write_doc_replaces_only_the_generated_block(tmp_path):
    page = tmp_path / "p.md"
    page.write_text(f"# T\n\nhand text\n\n{B.BEGIN}\nold\n{B.END}\n\ntail\n")
    B.write_doc(page, "new table")
    text = page.read_text()
    assert "hand text" in text and "tail" in text and "new table" in text and "old" not in text
    assert list(tmp_path.iterdir()) == [page]      # no temporary left behind


# ----------------------------------------------------------------------------- exactness (Mitsuba)

def _chosen_errors(mi, r, dr_, opaque, kinds, radii=None):
    rng = np.random.default_rng(3)
    c, rr, cam = B.layout(rng, r, dr_, k=144, pitch=3.0 * (max(radii) if radii else 1.0))
    if radii is not None:
        rr = (np.asarray(radii, np.float32)[np.arange(144) % len(radii)] * np.float32(r))
    k = S.scene_scale(rr, opaque=opaque)
    shapes = S.sphere_shapes(c * k, rr * k, None, opaque=opaque, variant=VARIANT)
    used = {"linearcurve" if key.endswith("_curve") else v["type"] for key, v in shapes.items()}
    out = {}
    for kind in kinds:
        o, d = B.rays(rng, kind, c, rr, cam)
        t_ref = B.nearest_hit_f64(o, d, c, rr)
        t = B.trace(mi, shapes, k, o, d)
        assert np.isfinite(t_ref).all()
        out[kind] = B.score(t_ref / rr, t / rr)
    return used, out


@pytest.mark.parametrize("r", [1e-3, 1.0, 1e3])
@pytest.mark.parametrize("dr_", [10, 10_000])
def test_opaque_spheres_exact_through_one_curve(mi, r, dr_):
    used, res = _chosen_errors(mi, r, dr_, True, ("centre", "rim"))
    assert used == {"linearcurve"}
    for kind, (found, good, mx, _) in res.items():
        assert found == 1.0 and good == 1.0, (kind, mx)


def test_mixed_radii_exact_through_one_curve(mi):
    used, res = _chosen_errors(mi, 0.017, 1000, True, ("centre", "rim"), radii=(0.5, 1.0, 30.0))
    assert used == {"linearcurve"}
    assert all(v[1] == 1.0 for v in res.values()), res


@pytest.mark.parametrize("r", [1e-3, 1e3])
def test_transparent_spheres_exact_from_inside_through_builtin_spheres(mi, r):
    used, res = _chosen_errors(mi, r, 1000, False, ("centre", "inside"))
    assert used == {"sphere"}
    assert all(v[1] == 1.0 for v in res.values()), res


def test_what_the_rule_works_around_is_still_there(mi):
    """Unscaled ellipsoids lose hits (ellipsoids.cpp divides by |d|, not |d|^2), curve
    spheres of radius < 1 lose hits, and both miss rays starting inside.  If a Mitsuba update
    changes one of these, this fails and the rule can be revisited."""
    res = B.accuracy_case(mi, "ellipsoids (extent 1)", 0.017, 300, kinds=("centre", "inside"))
    assert res["centre"][1] < 0.9 and res["inside"][0] < 0.5
    res = B.accuracy_case(mi, "linearcurve spheres (L = 1e-5 r), unscaled", 1e-3, 10,
                          kinds=("rim", "inside"))
    assert res["rim"][1] < 0.95 and res["inside"][0] < 0.5


def test_curve_file_loads_the_same_control_points(mi, tmp_path):
    rng = np.random.default_rng(7)
    c = rng.uniform(-500, 500, (150, 3)).astype(np.float32)
    r = rng.uniform(8, 20, 150).astype(np.float32)
    S.write_curve_file(tmp_path / "c.txt", c, r)
    shape = mi.load_dict({"type": "linearcurve", "filename": str(tmp_path / "c.txt")})
    from_file = np.array(mi.traverse(shape)["control_points"])
    built = S.sphere_shapes(c, r, None, opaque=True, variant=VARIANT)["sphere_curve"]
    np.testing.assert_array_equal(from_file, np.array(mi.traverse(built)["control_points"]))
    np.testing.assert_array_equal(from_file, S.control_points(c, r).ravel())


def test_unknown_variant_is_a_clear_error(mi):
    with pytest.raises(ValueError, match="not available"):
        S.sphere_shapes(np.zeros((1, 3)), np.ones(1), variant="no_such_variant")


# ----------------------------------------------------------------------------- colours

def _nearest_index(o, d, c, r):
    t = np.stack([B.nearest_hit_f64(o, d, c[i:i + 1], r[i:i + 1]) for i in range(c.shape[0])], 1)
    return np.argmin(t, 1)


@pytest.mark.parametrize("opaque", [True, False])
def test_per_sphere_colours_reach_the_bsdf(mi, opaque):
    n = 144
    rng = np.random.default_rng(5)
    c, r, cam = B.layout(rng, 0.25, 40, k=n)
    col = rng.uniform(0.05, 0.95, (n, 3)).astype(np.float32)
    k = S.scene_scale(r, opaque=opaque)
    shapes = S.sphere_shapes(c * k, r * k, col, bsdf=None, opaque=opaque, variant=VARIANT)
    assert ("sphere_curve" in shapes) == opaque
    scene = mi.load_dict({"type": "scene", **shapes})
    for kind in ("centre", "rim"):
        o, d = B.rays(rng, kind, c, r, cam)
        want = col[_nearest_index(o, d, c, r)]
        os_ = (o * k).astype(np.float32)
        ray = mi.Ray3f(mi.Point3f(*[mi.Float(os_[:, j]) for j in range(3)]),
                       mi.Vector3f(*[mi.Float(d[:, j]) for j in range(3)]))
        si = scene.ray_intersect(ray)
        assert np.isfinite(np.array(si.t)).all()
        # through the BSDF, as an integrator reads it (diffuse reflectance = the texture)
        refl = np.array(si.bsdf(ray).eval_diffuse_reflectance(si, True)).T
        np.testing.assert_allclose(refl, want, atol=1e-6)
    del scene


def test_colours_render_through_mitsubas_own_integrators(mi):
    """One sphere filling the centre pixel, rendered by Mitsuba's `aov` albedo and `path`."""
    n = 144
    c = np.zeros((n, 3), np.float32)
    c[:, 0] = np.arange(n) * 3.0          # sphere 0 at the origin, the rest off to +x
    r = np.ones(n, np.float32)
    col = np.tile(np.float32([0.1, 0.2, 0.3]), (n, 1))
    col[0] = [0.9, 0.5, 0.25]
    k = S.scene_scale(r)
    shapes = S.sphere_shapes(c * k, r * k, col, opaque=True, variant=VARIANT)
    assert "sphere_curve" in shapes
    sensor = {"type": "perspective", "fov": 5,
              "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 20 * k], target=[0, 0, 0],
                                                         up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": 9, "height": 9, "rfilter": {"type": "box"}}}
    scene = mi.load_dict({"type": "scene", **shapes, "sensor": sensor,
                          "env": {"type": "constant", "radiance": 1.0}})
    alb = np.array(mi.render(scene, integrator=mi.load_dict({"type": "aov", "aovs": "a:albedo"}),
                             spp=4))
    np.testing.assert_allclose(alb[4, 4, :3], col[0], atol=1e-5)
    img = np.array(mi.render(scene, integrator=mi.load_dict({"type": "path", "max_depth": 2}),
                             spp=64))
    # white environment, direct light only: radiance = albedo x (unoccluded sky) <= albedo
    ratio = img[4, 4] / col[0]
    assert np.all(ratio > 0.5) and np.all(ratio < 1.05) and np.ptp(ratio) < 0.2


# ----------------------------------------------------------------- wired into the native compiler

def _many(n=300, seed=4, extra="", res=40, transparent=0):
    """n small random spheres (gen_spheres' radii, 0.001-0.01 x 10) in front of a camera,
    three textures, the last ``transparent`` of them with OPACITY 0.5."""
    rng = np.random.default_rng(seed)
    c = rng.uniform(-1, 1, (n, 3))
    r = rng.uniform(0.01, 0.1, n)
    t = rng.integers(0, 3, n)
    lines = [f"BEGIN_SCENE RESOLUTION {res} {res}",
             "CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 4 CENTER 0 0 -3 VIEWDIR 0 0 1 "
             "UPDIR 0 1 0 END_CAMERA",
             "BACKGROUND 0.1 0.1 0.2 LIGHT CENTER 4 4 -6 RAD 0 COLOR 0.8 0.8 0.8",
             "DIRECTIONAL_LIGHT DIRECTION 0 -1 1 COLOR 0.3 0.3 0.3"]
    for k, col in enumerate(("0.9 0.2 0.2", "0.2 0.9 0.2", "0.2 0.2 0.9")):
        lines.append(f"TEXDEF tex{k} AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 "
                     f"PHONG PLASTIC 0.4 PHONG_SIZE 30 COLOR {col} TEXFUNC 0")
    lines.append("TEXDEF glass AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 0.5 COLOR 1 1 1 TEXFUNC 0")
    for j in range(n):
        name = "glass" if j >= n - transparent else f"tex{t[j]}"
        lines.append(f"SPHERE CENTER {c[j, 0]:.5f} {c[j, 1]:.5f} {c[j, 2]:.5f} RAD {r[j]:.5f} {name}")
    lines += [extra, "END_SCENE"]
    return "\n".join(lines)


def _native(text, **opts):
    import tachyon2mi
    return tachyon2mi.load_string(text, engine="mitsuba", **opts)


def _img(ts, seed, spp=16, integrator="path"):
    return ts.numpy(ts.render(spp=spp, seed=seed, integrator=integrator))


def test_many_opaque_spheres_become_curves_with_the_built_in_image(mi):
    """300 opaque spheres: curves in a world scaled by a power of two (one per BSDF), and the
    image equals the one-`sphere`-each image: same seed, the mean difference is under a
    quarter of the built-in image's own seed-to-seed difference (measured 8e-5 against 3e-3
    for gen_spheres' 2000-sphere scene at 512², 16 spp)."""
    text = _many()
    a = _native(text)
    b = _native(text, sphere_shapes="builtin")
    assert len(a.built.curves) == 1 and not a.built.sphere_keys        # one colour-free BSDF
    assert a.built.world_scale == 2.0 ** np.ceil(np.log2(S.CURVE_RADIUS / a.model.geometry.spheres.radius.min()))
    assert b.built.world_scale == 1.0 and len(b.built.sphere_keys) == 300
    assert sum("LinearCurve" in str(type(s)) or str(s).startswith("LinearCurve") for s in a.scene.shapes()) == 1
    ia, ib, ib2 = _img(a, 1), _img(b, 1), _img(b, 2)
    spread = np.abs(ib - ib2).mean()
    assert spread > 0
    assert np.abs(ia - ib).mean() < 0.25 * spread, (np.abs(ia - ib).mean(), spread)
    # fewer than FEW opaque spheres: built-in spheres and no scale
    few = _native(_many(n=S.FEW - 1))
    assert few.built.world_scale == 1.0 and not few.built.curves


def test_mixed_transparent_and_opaque(mi):
    """Transparent spheres stay built-in `sphere` shapes (a curve misses rays starting inside
    it) beside the opaque ones' curves; the image equals the all-built-in one."""
    text = _many(n=260, transparent=20)
    a = _native(text)
    b = _native(text, sphere_shapes="builtin")
    assert sorted(a.built.sphere_keys) == list(range(240, 260))
    assert int((a.built.sphere_curve >= 0).sum()) == 240
    ia, ib, ib2 = _img(a, 1, integrator="volpath"), _img(b, 1, integrator="volpath"), _img(b, 2, integrator="volpath")
    assert np.abs(ia - ib).mean() < 0.25 * np.abs(ib - ib2).mean()


def test_sphere_keys_stay_in_model_units_on_the_curve(mi):
    """sphere.<i>.center|radius read the model's values as Dr.Jit variables; assigning and
    p.update() rewrite that sphere's two control points: k·(centre ∓ half a segment along
    its axis), radius k·r, every other control point unchanged."""
    import drjit as dr
    ts = _native(_many())
    p = ts.params
    k = ts.built.world_scale
    s = ts.model.geometry.spheres
    i = 17
    assert "sphere.17.center" in p and "sphere.17.radius" in p and "sphere.300.center" not in p
    c0 = np.array(p["sphere.17.center"]).ravel()
    assert np.allclose(c0, s.center[i], atol=1e-6) and abs(float(p["sphere.17.radius"][0]) - s.radius[i]) < 1e-7
    g = int(ts.built.sphere_curve[i])
    j = int(ts.built.sphere_segment[i])
    key = f"{ts.built.curves[g].key}.control_points"
    before = np.array(mi.traverse(ts.scene)[key]).reshape(-1, 4)
    p["sphere.17.center"] = mi.Point3f(0.25, -0.5, 0.125)
    p["sphere.17.radius"] = 0.0625
    p.update()
    after = np.array(mi.traverse(ts.scene)[key]).reshape(-1, 4)
    want = S.control_points(np.array([[0.25, -0.5, 0.125]]) * k, np.array([0.0625 * k])).reshape(2, 4)
    assert np.allclose(after[2 * j:2 * j + 2], want, rtol=1e-6, atol=1e-6 * k)
    rest = np.ones(len(after), bool)
    rest[2 * j:2 * j + 2] = False
    assert np.array_equal(after[rest], before[rest])
    # a moved sphere shows where the built-in one does
    b = _native(_many(), sphere_shapes="builtin")
    b.params["sphere.17.center"] = mi.Point3f(0.25, -0.5, 0.125)
    b.params["sphere.17.radius"] = 0.0625
    b.params.update()
    d = _img(ts, 1, integrator="direct") - _img(b, 1, integrator="direct")
    assert np.abs(d).mean() < 0.01
    # gradient requests on curve spheres: a warning, and the key says it has none
    info = {q.key: q for q in ts.param_names()}
    assert info["sphere.17.center"].gradient == "none"
    dr.enable_grad(p["sphere.3.center"])
    with pytest.warns(UserWarning, match="linearcurve"):
        p.update()


def test_export_round_trip_with_curves(mi, tmp_path):
    """--export writes each curve as Mitsuba's curve text file beside the XML; mi.load_file
    renders the in-process image (same spp, seed): mean abs error <= 1/255."""
    import os
    from tests.test_native import _export_cli
    src = tmp_path / "many.dat"
    src.write_text(_many(transparent=10))
    out = _export_cli(src, tmp_path / "out")
    names = sorted(os.listdir(out))
    assert sum(n.endswith(".txt") for n in names) == 3, names          # one file per texture
    ts = _native(src.read_text())
    a = np.array(mi.render(ts.scene, spp=16, seed=7))
    c = np.array(mi.render(mi.load_file(str(out / "scene.xml")), spp=16, seed=7))
    assert a.shape == c.shape
    assert np.abs(a - c).mean() <= 1 / 255, np.abs(a - c).mean() * 255


EVERYTHING = """
BACKGROUND 0.05 0.05 0.1
LIGHT CENTER 2 3 -4 RAD 0 COLOR 0.6 0.6 0.6
LIGHT CENTER -2 2 -3 RAD 0.3 COLOR 0.3 0.3 0.4
LIGHT CENTER 0 3 -1 RAD 0 ATTENUATION CONSTANT 1 LINEAR 0.2 QUADRATIC 0.05 COLOR 0.4 0.4 0.4
SPOTLIGHT CENTER 0 4 -2 RAD 0 DIRECTION 0 -1 0.3 FALLOFF_START 20 FALLOFF_END 30 COLOR 0.5 0.5 0.3
DIRECTIONAL_LIGHT DIRECTION -0.3 -1 0.5 COLOR 0.2 0.2 0.2
TEXDEF w AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.8 0.8 0.8 TEXFUNC 0
TEXDEF s AMBIENT 0.1 DIFFUSE 0.6 SPECULAR 0.3 OPACITY 1 PHONG METAL 0.5 PHONG_SIZE 40 COLOR 0.9 0.6 0.3 TEXFUNC 0
TEXDEF g AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 0.5 COLOR 0.3 0.9 0.9 TEXFUNC 0
PLANE CENTER 0 -1 0 NORMAL 0 1 0 w
FCYLINDER BASE -1.5 -1 0.5 APEX -1.5 0.5 0.5 RAD 0.25 s
CYLINDER CENTER 1.8 0 1 AXIS 0 1 0 RAD 0.1 w
RING CENTER 0 0.8 1.5 NORMAL 0 0 -1 INNER 0.2 OUTER 0.5 s
BOX MIN 0.6 -1 0.5 MAX 1.2 -0.4 1.1 s
TRI V0 -1 -1 -0.5 V1 0 -1 -0.5 V2 -0.5 0 -0.5 s
STRI V0 0.2 -1 -0.8 V1 0.9 -1 -0.8 V2 0.5 -0.2 -0.8 N0 0 0 -1 N1 0.3 0 -1 N2 0 0.3 -1 w
SPHERE CENTER 0 -0.5 0 RAD 0.5 s
SPHERE CENTER -0.6 0.3 -1 RAD 0.3 g
"""


@pytest.mark.parametrize("cam", ["", "ORTHOGRAPHIC", "PERSPECTIVE_DOF"])
@pytest.mark.parametrize("ka,kb", [(None, 0.125), (16.0, 64.0)])
def test_world_scale_leaves_the_image_unchanged(mi, cam, ka, kb):
    """Every light kind (point, RAD > 0, ATTENUATION, spot, directional), a plane, cylinders,
    a ring, a box, meshes and spheres (opaque, transparent), through the perspective,
    orthographic and thin-lens sensors: the scene built in worlds of two scales renders the
    same image (same seed: the mean difference is below 1 % of one image's seed-to-seed
    difference). (None, 1/8): unscaled against 1/8, all built-in spheres; (16, 64): the
    opaque sphere in a curve in both, so that only the scale differs (a curve against a
    built-in sphere decorrelates the paths that reach it)."""
    proj = {"": "", "ORTHOGRAPHIC": "PROJECTION ORTHOGRAPHIC",
            "PERSPECTIVE_DOF": "PROJECTION PERSPECTIVE_DOF FOCALLENGTH 1 APERTURE 0.05"}[cam]
    zoom = "0.3" if cam == "ORTHOGRAPHIC" else "1"
    aa = "4" if cam == "PERSPECTIVE_DOF" else "0"
    text = (f"BEGIN_SCENE RESOLUTION 40 32 CAMERA {proj} ZOOM {zoom} ASPECTRATIO 1 ANTIALIASING {aa} "
            "RAYDEPTH 4 CENTER 0 0.5 -4 VIEWDIR 0 -0.1 1 UPDIR 0 1 0 END_CAMERA" + EVERYTHING + "END_SCENE")
    a = _native(text) if ka is None else _native(text, sphere_shapes="curve", world_scale=ka)
    b = _native(text, sphere_shapes="curve", world_scale=kb)
    for ts, k in ((a, ka or 1.0), (b, kb)):
        in_curve = ka is not None and 0.5 * k >= S.CURVE_MIN_RADIUS       # the opaque sphere, radius 0.5
        assert ts.built.world_scale == k and len(ts.built.curves) == int(in_curve)
        assert sorted(ts.built.sphere_keys) == ([1] if in_curve else [0, 1])
        if cam == "PERSPECTIVE_DOF":
            assert ts.built.sensor["type"] == "thinlens"
    ia, ia2, ib = _img(a, 1, integrator="volpath"), _img(a, 2, integrator="volpath"), _img(b, 1, integrator="volpath")
    assert ia.mean() > 0.02
    assert np.abs(ia - ib).mean() < 0.01 * np.abs(ia - ia2).mean(), (np.abs(ia - ib).mean(), np.abs(ia - ia2).mean())


def test_world_scale_must_be_a_power_of_two(mi):
    from tachyon2mi.errors import SceneError
    with pytest.raises(SceneError, match="power of two"):
        _native(_many(n=5), sphere_shapes="curve", world_scale=3.0)
    with pytest.raises(SceneError, match="sphere_shapes"):
        _native(_many(n=5), sphere_shapes="ellipsoids")


def test_texture_colour_keys_recolour_curve_spheres(mi):
    """Textures that differ only in colour share one curve whose colour is per segment;
    texture.<name>.color still recolours their spheres, two textures changed together
    included: what the change does to the image (same seed) is what it does to the built-in
    spheres' image, within a tenth of the change."""
    deltas = []
    for mode in ("auto", "builtin"):
        ts = _native(_many(), sphere_shapes=mode)
        p = ts.params
        assert {"texture.tex0.color", "texture.tex1.color", "texture.tex2.color"} <= set(p.tachyon_keys())
        assert len(ts.built.curves) == (1 if mode == "auto" else 0)
        before = _img(ts, 1, integrator="direct")
        p["texture.tex0.color"] = mi.Color3f(0.1, 0.9, 0.9)
        p["texture.tex1.color"] = mi.Color3f(0.9, 0.9, 0.1)
        p.update()
        deltas.append(_img(ts, 1, integrator="direct") - before)
    change = np.abs(deltas[1]).mean()
    assert change > 2e-3
    assert np.abs(deltas[0] - deltas[1]).mean() < 0.1 * change, (np.abs(deltas[0] - deltas[1]).mean(), change)
