"""Native-engine gradients (docs/native_gradients.md): mesh faces wound toward the camera,
Tachyon's vertex normals kept when vertices move, and, per parameter kind, AD through
``direct_projective`` against central differences at test size (:data:`CASES`; the bench
``python -m tachyon2mi.bench.native_gradients`` has the averaged figures).

Each gradient test runs in a fresh interpreter: gradient renders trace every live BSDF
(Dr.Jit virtual calls), so faithful scenes left alive by other test modules must not share
the process (docs/native.md, Limits)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")
REPO = Path(__file__).resolve().parent.parent

# per kind: (measure() arguments, bound on |AD − FD| / |FD|). The bounds are the largest
# error measured at these settings over three seed sets (one for the sphere centre) plus
# about twice the AD estimate's seed-to-seed spread there (docs/native_gradients.md, Tests)
CASES = {
    "sphere centre": (dict(res=(32, 24), spp=256, fd_spp=1024, seeds=2), 0.28),
    "sphere radius": (dict(res=(24, 18), spp=64, fd_spp=256, seeds=2), 0.32),
    "mesh vertices": (dict(res=(24, 18), spp=64, fd_spp=256, seeds=2, without=("floor", "sphere")), 0.30),
    # the whole scene; seeds 0-3 include the render (seed 3) whose octree construction
    # fails: 5.8 % with the indirect term kept (native/guiding.py; AD spread 4.8 %), 39 %
    # when Mitsuba drops it
    "mesh vertices (floor, sphere)": (dict(res=(32, 24), spp=256, fd_spp=1024, seeds=4), 0.16),
}
# light.0.position has no case: at test size its AD spread over seeds is 125-286 % (a row
# takes ~400 s here), so no bound both holds and could fail (docs/native_gradients.md)


def _in_own_process(name) -> bool:
    """Run test ``name`` in a fresh interpreter (True: the caller is the parent and is done)."""
    if os.environ.get("T2M_NATIVE_GRAD_CHILD") == "1":
        return False
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"{__file__}::{name}"],
                       capture_output=True, text=True,
                       env={**os.environ, "T2M_NATIVE_GRAD_CHILD": "1", "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    return True


def _measure(case):
    from tachyon2mi.bench import native_gradients as G
    args, _ = CASES[case]
    return G.measure("point", case.split(" (")[0], "direct_projective", boundary=0.5, **args)


def test_mesh_faces_face_the_camera_and_keep_the_vertex_order():
    """Every triangle's geometric normal points toward the camera (Mitsuba's silhouette
    term needs it); the vertex buffer is the scene file's vertices in their order."""
    import tachyon2mi
    from tachyon2mi.bench import gradient_scene as GS
    ts = tachyon2mi.load_string(GS.scene_text((16, 12), "point"), engine="mitsuba", gradients=True)
    V = np.array(ts.params["mesh.0.vertex_positions"]).reshape(-1, 3)
    F = np.array(ts.params["mesh_0.faces"]).reshape(-1, 3)
    want = ts.model.geometry.triangles.vertices.reshape(-1, 3)
    assert np.allclose(V, want, atol=1e-6)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    g = np.cross(b - a, c - a)
    to_cam = GS.CAMERA_CENTER - (a + b + c) / 3
    assert np.all(np.einsum("ij,ij->i", g, to_cam) > 0)
    # the scene file's winding faces away: the face was turned
    assert not np.array_equal(F[0], [0, 1, 2])


def test_smooth_normals_survive_moving_the_vertices():
    """Mitsuba recomputes a mesh's vertex normals from its positions on every update;
    ts.params puts Tachyon's (STRI) normals back, flipped with the face toward the camera."""
    import tachyon2mi
    from tachyon2mi.bench import gradient_scene as GS
    txt = GS.scene_text((16, 12), "point").replace(
        "TRI V0 -2.2 -1 -0.5 V1 -1.2 -1 -0.5 V2 -1.7 0.2 0",
        "STRI V0 -2.2 -1 -0.5 V1 -1.2 -1 -0.5 V2 -1.7 0.2 0 N0 -0.5 0 -1 N1 0.5 0 -1 N2 0 0.3 -1")
    ts = tachyon2mi.load_string(txt, engine="mitsuba", gradients=True)
    p = ts.params
    n0 = np.array(p["mesh_0.vertex_normals"]).reshape(-1, 3)
    given = np.array([[-0.5, 0, -1], [0.5, 0, -1], [0, 0.3, -1]])
    given /= np.linalg.norm(given, axis=1, keepdims=True)
    assert np.allclose(n0, -given, atol=1e-5)          # flipped: the face was turned to the camera
    p["mesh.0.vertex_positions"] = p["mesh.0.vertex_positions"] + 0.1
    p.update()
    assert np.allclose(np.array(p["mesh_0.vertex_normals"]).reshape(-1, 3), n0, atol=1e-6)
    assert np.allclose(np.array(p["mesh.0.vertex_positions"]).reshape(-1, 3)[0], [-2.1, -0.9, -0.4], atol=1e-6)


@pytest.mark.parametrize("kind", list(CASES))
def test_gradient_matches_finite_differences(kind):
    """AD (direct_projective, octree guiding) against central differences with common
    random numbers, the point light as a small area emitter. The sphere's rows include its
    shadow on the floor; the mesh row is the lone triangle (its silhouette only), where the
    faces as the scene file winds them (seen from the back) gave 44-76 % and the faces
    wound toward the camera 3-17 %; the whole-scene mesh row needs the shadow's boundary
    term kept where Mitsuba's guiding construction fails (native/guiding.py)."""
    if _in_own_process(f"test_gradient_matches_finite_differences[{kind}]"):
        return
    r = _measure(kind)
    assert np.sign(r["ad"]) == np.sign(r["fd"]), r
    assert r["rel_err"] < CASES[kind][1], r


class _Detail:
    """A stand-in for a projective integrator's ``proj_detail`` whose guiding construction
    fails on the first ``fails`` calls."""
    def __init__(self, fails):
        self.fails, self.seeds, self.guiding_distr = fails, [], None

    def init_indirect_silhouette(self, scene, sensor, seed):
        self.seeds.append(seed)
        self.guiding_distr = "built" if len(self.seeds) > self.fails else None


class _Integrator:
    def __init__(self, fails, guiding="octree"):
        self.guiding, self.proj_detail = guiding, _Detail(fails)


@pytest.mark.parametrize("fails", [0, 1, 3, 4, 9])
def test_failed_guiding_is_retried_then_unguided(fails):
    """keep_indirect_term: a failed construction is retried with other seeds, and after
    RETRIES retries the indirect term is sampled without guiding rather than dropped (Mitsuba
    3.9.1 leaves guiding_distr None and renders no indirect term)."""
    from tachyon2mi.native.guiding import RETRIES, keep_indirect_term
    integ = keep_indirect_term(_Integrator(fails))
    assert keep_indirect_term(integ) is integ
    integ.proj_detail.init_indirect_silhouette(None, None, 0xAFAFAFAF ^ 1003)
    d = integ.proj_detail
    assert len(d.seeds) == min(fails, RETRIES) + 1 and len(set(d.seeds)) == len(d.seeds)
    if fails <= RETRIES:
        assert d.guiding_distr == "built"
    else:
        assert isinstance(d.guiding_distr, mi.ad.UniformDistr)
    # guiding 'none' and integrators without projective guiding are left alone
    plain = _Integrator(9, guiding="none")
    keep_indirect_term(plain).proj_detail.init_indirect_silhouette(None, None, 1)
    assert plain.proj_detail.guiding_distr is None
    assert keep_indirect_term(object) is object


def test_product_loss_gradient_is_unbiased_where_the_squared_error_is_not():
    """The fit script's loss (:func:`product_loss`) on a synthetic "render" whose noise
    grows with the parameter, I = θx + θε per pixel (x fixed, ε unit normal, T = θ₀x): the
    gradient it back-propagates must average to the noise-free loss's, 2·mean((θ−θ₀)x²),
    while the squared error of one render adds 2θ (the variance's gradient). Pixels play
    the part of seeds: 200 000 of them give a standard error ~0.006 against 0.053."""
    import drjit as dr
    from drjit.llvm.ad import Float, TensorXf
    from tachyon2mi.bench.native_gradients import product_loss

    rng = np.random.default_rng(7)
    n, theta0, theta = 200_000, 1.0, 1.2
    x = rng.uniform(0.0, 1.0, n)
    e1, e2 = rng.standard_normal(n), rng.standard_normal(n)
    target = TensorXf(theta0 * x)
    exact = 2.0 * np.mean((theta - theta0) * x * x)

    def grad(loss_fn):
        t = Float(theta)
        dr.enable_grad(t)
        img = TensorXf(t * Float(x) + t * Float(e1))
        value = loss_fn(img)
        return float(dr.grad(t)[0]), value

    img2 = TensorXf(theta * (x + e2))
    g_prod, value = grad(lambda img: product_loss(img, img2, target))
    g_mse, _ = grad(lambda img: dr.backward(dr.mean(dr.square(img - target), axis=None)))
    # standard errors: the spread of the per-pixel terms / sqrt(n)
    r1, r2 = (theta - theta0) * x + theta * e1, (theta - theta0) * x + theta * e2
    se = float(np.std(2.0 * r2 * (x + e1)) / np.sqrt(n))
    assert abs(g_prod - exact) < 5 * se, (g_prod, exact, se)
    assert abs(g_mse - exact - 2 * theta) < 5 * se, (g_mse, exact, se)   # the bias it removes
    # the value it returns estimates the noise-free loss mean(((θ−θ₀)x)²), not the MSE's
    # mean(((θ−θ₀)x)²) + θ²
    se_v = float(np.std(r1 * r2) / np.sqrt(n))
    assert abs(float(value.array[0]) - np.mean(((theta - theta0) * x) ** 2)) < 5 * se_v, (value, se_v)


def test_table_from_logs_keeps_the_latest_row_of_each_setting(tmp_path):
    """--table-from: a row measured again (same light, kind, integrator, samples, seeds) in
    a later log replaces the earlier one in its place; other rows stay."""
    from tachyon2mi.bench import native_gradients as G
    row = ("{:12s} {:15s} {:18s} AD {} (±1.00 %) FD -4 (±1.00 %) err 0 % spp 256x0.5 fd 1024 seeds {}")
    a, b = tmp_path / "a.log", tmp_path / "b.log"
    a.write_text("# command: first\n" + row.format("point", "sphere centre", "direct_projective", -7, 6) + "\n"
                 + row.format("point", "mesh vertices", "direct_projective", -5.2, 6) + "\n")
    b.write_text("# command: second\n" + row.format("point", "mesh vertices", "direct_projective", -4.2, 6) + "\n"
                 + row.format("point", "mesh vertices", "direct_projective", -4.4, 8) + "\n")
    rows, cmds = G._rows_from_log(f"{a},{b}")
    assert cmds == ["first", "second"]
    assert [(r["kind"], r["ad"], r["seeds"]) for r in rows] == [
        ("sphere centre", -7.0, 6), ("mesh vertices", -4.2, 6), ("mesh vertices", -4.4, 8)]


def test_sampler_option_reaches_the_sensor():
    """``sampler=`` picks the sensor's Mitsuba sampler (the bench's ``--sampler``); an
    unknown name is a one-line SceneError."""
    from tachyon2mi.bench import gradient_scene as GS
    from tachyon2mi.errors import SceneError
    assert "LowDiscrepancySampler" in str(GS.load((8, 6), "point", sampler="ldsampler").scene.sensors()[0].sampler())
    assert "IndependentSampler" in str(GS.load((8, 6), "point").scene.sensors()[0].sampler())
    with pytest.raises(SceneError, match="sampler='sobol' is not one of"):
        GS.load((8, 6), "point", sampler="sobol")


def test_table_from_markdown_keeps_rows_and_later_rows_replace(tmp_path):
    """``--table-from`` reads a Markdown table back (old and new settings cells) and a later
    source's row replaces the same light/parameter/integrator row of an earlier one."""
    from tachyon2mi.bench import native_gradients as G
    old = {"light": "point", "kind": "sphere centre", "integrator": "direct_projective", "ad": -7.127, "fd": -6.977,
           "ad_spread": 0.0458, "fd_spread": 0.017, "rel_err": 0.0215, "spp": 256, "boundary": 0.5,
           "fd_spp": 1024, "seeds": 6}
    spot = {**old, "light": "spot", "ad": -6.399, "fd": -6.359, "rel_err": 0.0063}
    md = tmp_path / "t.md"
    G.write_md(str(md), G.table([G._with_defaults(dict(old)), G._with_defaults(dict(spot))], "python -m x --a", "cpu"))
    rows, cmds = G._rows_from_md(str(md))
    assert cmds == ["python -m x --a"]
    assert [(r["light"], r["spp"], r["sppp"], r["sppi"], r["seeds"], r["h"]) for r in rows] == \
        [("point", 256, 128, 128, 6, 0.1), ("spot", 256, 128, 128, 6, 0.1)]
    assert abs(rows[0]["rel_err"] - 0.0215) < 5e-4 and abs(rows[0]["ad"] + 7.127) < 1e-9
    log = tmp_path / "new.log"
    new = {**old, "ad": -7.0, "ad_spread": 0.01, "spp": 1024, "sppp": 64, "sppi": 256, "sampler": "ldsampler",
           "h": 0.05, "fd_spp": 4096, "seeds": 24, "rel_err": 0.0033, "over_step": True}
    log.write_text("# command: python -m y\n" + G._line({**new, "over_step": False}) + " [9 s]\n"
                   + G._line(new) + " [9 s]\n", encoding="utf-8")
    rows, cmds = G._rows_from_log(f"{md},{log}")
    assert cmds == ["python -m x --a", "python -m y"]
    # the AD-at-0 row takes the old one's place; the over-the-step row is a row of its own
    assert [(r["light"], r["spp"], r["sampler"], r["h"], r.get("over_step", False)) for r in rows] == \
        [("point", 1024, "ldsampler", 0.05, False), ("spot", 256, "independent", 0.1, False),
         ("point", 1024, "ldsampler", 0.05, True)]
    assert "| 1024 / 64 / 256 / 4096 / 24, ldsampler, h 0.05, AD over ±h |" in G.table(rows, "c", "cpu")
