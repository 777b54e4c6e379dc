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
