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

def test_one_radius_is_scaled_to_one_and_goes_to_ellipsoids():
    r = np.full(500, 0.017)
    reach = 100 * 0.017
    k = S.scene_scale(r, reach)
    assert abs(k * 0.017 - 1) * 100 <= S.MAX_OFFSET_RADII
    assert abs(k * 0.017 - 1) < 1e-6          # a single class lands on 1 exactly
    p = S.plan(np.zeros((500, 3)), r * k, opaque=True, reach=reach * k)
    assert p.ellipsoids.size == 500 and p.spheres.size == 0


def test_transparent_few_and_far_spheres_are_builtin_spheres():
    c = np.zeros((500, 3))
    r = np.ones(500)
    assert S.plan(c, r, opaque=False, reach=10).spheres.size == 500       # inside-start rays
    assert S.plan(c[:S.FEW - 1], r[:S.FEW - 1], opaque=True, reach=10).spheres.size == S.FEW - 1
    far = S.MAX_REACH_RADII * 1.01
    assert S.plan(c, r, opaque=True, reach=far).spheres.size == 500      # float32 floor
    assert S.scene_scale(r, far) == 1.0 and S.scene_scale(r, 10, opaque=False) == 1.0


def test_mixed_radii_scale_picks_the_largest_class_and_the_rest_are_spheres():
    r = np.concatenate([np.full(300, 0.5), np.full(100, 1.0), np.full(50, 2.0)])
    reach = 500.0                         # 1000 radii for r = 0.5: bands do not overlap
    k = S.scene_scale(r, reach)
    assert abs(k * 0.5 - 1) < 1e-6
    p = S.plan(np.zeros((450, 3)), r * k, opaque=True, reach=reach * k)
    assert sorted(p.ellipsoids.tolist()) == list(range(300))
    assert sorted(p.spheres.tolist()) == list(range(300, 450))


def test_close_radii_share_one_scale():
    # 100 radii: 0.5 ... 0.51 seen from 40 radii: all within one band
    r = np.linspace(0.5, 0.51, 400)
    reach = 20.0
    k = S.scene_scale(r, reach)
    p = S.plan(np.zeros((400, 3)), r * k, opaque=True, reach=reach * k)
    assert p.spheres.size == 0
    d = reach / r
    assert (d * np.abs(1 / (k * r) - 1) <= S.MAX_OFFSET_RADII).all()


@pytest.mark.parametrize("args, msg", [
    ((np.zeros((3, 2)), np.ones(3)), "shape"),
    ((np.zeros((3, 3)), np.ones(2)), "radii"),
    ((np.zeros((3, 3)), np.array([1.0, 0.0, 1.0])), "positive"),
    ((np.full((3, 3), np.nan), np.ones(3)), "finite"),
])
def test_bad_input_is_one_clear_error(args, msg):
    with pytest.raises(ValueError, match=msg):
        S.plan(*args, opaque=True)


def test_reach_from_covers_camera_and_box():
    c = np.array([[0, 0, 0], [10, 0, 0]], float)
    r = np.array([1.0, 1.0])
    assert S.reach_from([0, 0, 100], c, r) == pytest.approx(np.hypot(10, 100) + 1)
    assert S.reach_from([5, 0, 0], c, r) == pytest.approx(S.default_reach(c, r))


def test_write_doc_replaces_only_the_generated_block(tmp_path):
    page = tmp_path / "p.md"
    page.write_text(f"# T\n\nhand text\n\n{B.BEGIN}\nold\n{B.END}\n\ntail\n")
    B.write_doc(page, "new table")
    text = page.read_text()
    assert "hand text" in text and "tail" in text and "new table" in text and "old" not in text
    assert list(tmp_path.iterdir()) == [page]      # no temporary left behind


# ----------------------------------------------------------------------------- exactness (Mitsuba)

def _chosen_errors(mi, r, dr_, opaque, kinds):
    rng = np.random.default_rng(3)
    c, rr, cam = B.layout(rng, r, dr_, k=144)
    reach = S.reach_from(cam, c, rr)
    k = S.scene_scale(rr, reach, opaque=opaque)
    shapes = S.sphere_shapes(c * k, rr * k, None, opaque=opaque, variant=VARIANT, reach=reach * k)
    used = {v["type"] for v in shapes.values() if v["type"] in ("sphere", "ellipsoids")}
    out = {}
    for kind in kinds:
        o, d = B.rays(rng, kind, c, rr, cam)
        t_ref = B.nearest_hit_f64(o, d, c, rr)
        t = B.trace(mi, shapes, k, o, d)
        assert np.isfinite(t_ref).all()
        out[kind] = B.score(t_ref / rr, t / rr)
    return used, out


@pytest.mark.parametrize("r", [1e-3, 1.0, 1e3])
@pytest.mark.parametrize("dr_", [10, 1000])
def test_opaque_spheres_exact_through_ellipsoids(mi, r, dr_):
    used, res = _chosen_errors(mi, r, dr_, True, ("centre", "rim"))
    assert used == {"ellipsoids"}
    for kind, (found, good, mx, _) in res.items():
        assert found == 1.0 and good == 1.0, (kind, mx)


@pytest.mark.parametrize("r", [1e-3, 1e3])
def test_transparent_and_far_spheres_exact_through_builtin_spheres(mi, r):
    used, res = _chosen_errors(mi, r, 10, False, ("centre", "inside"))
    assert used == {"sphere"}
    assert all(v[1] == 1.0 for v in res.values()), res
    used, res = _chosen_errors(mi, r, 10_000, True, ("rim",))
    assert used == {"sphere"}
    assert res["rim"][1] == 1.0, res


def test_unscaled_ellipsoids_still_lose_hits(mi):
    """The defect the rule works around (ellipsoids.cpp divides by |d|, not |d|^2): if a
    Mitsuba update fixes it, this fails and the rule can be relaxed."""
    res = B.accuracy_case(mi, "ellipsoids (extent 1)", 0.017, 300, kinds=("centre",))
    assert res["centre"][1] < 0.9
    res = B.accuracy_case(mi, "ellipsoids (extent 1)", 1.0, 10, kinds=("inside",))
    assert res["inside"][0] < 0.5                 # back faces culled


# ----------------------------------------------------------------------------- colours

@pytest.mark.parametrize("opaque", [True, False])
def test_per_sphere_colours_reach_the_bsdf(mi, opaque):
    n = 144
    rng = np.random.default_rng(5)
    c, r, cam = B.layout(rng, 0.25, 40, k=n)
    col = rng.uniform(0.05, 0.95, (n, 3)).astype(np.float32)
    reach = S.reach_from(cam, c, r)
    k = S.scene_scale(r, reach, opaque=opaque)
    shapes = S.sphere_shapes(c * k, r * k, col, bsdf=None, opaque=opaque, variant=VARIANT,
                             reach=reach * k)
    assert (f"sphere_ellipsoids" in shapes) == opaque
    scene = mi.load_dict({"type": "scene", **shapes})
    o, d = B.rays(rng, "centre", c, r, cam)
    o = (o * k).astype(np.float32)
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, j]) for j in range(3)]),
                   mi.Vector3f(*[mi.Float(d[:, j]) for j in range(3)]))
    si = scene.ray_intersect(ray)
    # through the BSDF, as an integrator reads it (diffuse reflectance = the texture)
    ctx = mi.BSDFContext()
    bsdf = si.bsdf(ray)
    refl = np.array(bsdf.eval_diffuse_reflectance(si, True)).T
    assert np.isfinite(np.array(si.t)).all()
    np.testing.assert_allclose(refl, col, atol=1e-6)
    del ctx, scene


def test_colours_render_through_mitsubas_own_integrator(mi):
    """One sphere filling the centre pixel, rendered by Mitsuba's `aov` albedo and `path`."""
    n = 144
    c = np.zeros((n, 3), np.float32)
    c[:, 0] = np.arange(n) * 3.0          # sphere 0 at the origin, the rest off to +x
    r = np.ones(n, np.float32)
    col = np.tile(np.float32([0.1, 0.2, 0.3]), (n, 1))
    col[0] = [0.9, 0.5, 0.25]
    shapes = S.sphere_shapes(c, r, col, opaque=True, variant=VARIANT, reach=1000.0)
    assert "sphere_ellipsoids" in shapes
    sensor = {"type": "perspective", "fov": 5,
              "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 20], target=[0, 0, 0],
                                                         up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": 9, "height": 9, "rfilter": {"type": "box"}}}
    scene = mi.load_dict({"type": "scene", **shapes, "sensor": sensor,
                          "env": {"type": "constant", "radiance": 1.0}})
    alb = np.array(mi.render(scene, integrator=mi.load_dict({"type": "aov", "aovs": "a:albedo"}),
                             spp=4))
    np.testing.assert_allclose(alb[4, 4, :3], col[0], atol=1e-5)
    img = np.array(mi.render(scene, integrator=mi.load_dict({"type": "path", "max_depth": 2}),
                             spp=64))
    # white environment, one bounce: radiance = albedo x (fraction of sky seen) <= albedo
    ratio = img[4, 4] / col[0]
    assert np.all(ratio > 0.5) and np.all(ratio < 1.05) and np.ptp(ratio) < 0.2
