"""The sphere grid (compile/sphere_grid.py; ``plugins/engine/grid_walk.py``):
scenes of spheres alone find them by walking a uniform grid instead of Embree's proxies.
The ladder: the grid lists every sphere in every cell it touches; the walk finds the very
sphere a brute-force float64 search finds, ray by ray, for camera-like, inner and grazing
rays among overlapping spheres of mixed sizes (outliers included), and its shadow answers
are brute force's; images equal the proxies' bit for bit on opaque scenes with mirrors,
clip groups and planes — and with one sphere's entries taken out of the grid they do not,
so that comparison can fail; transparent shadows match tachyon-nox where the proxies' did
not (transtest.dat); the mode is chosen only where it holds everything."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tachyon2mi.api import load_string
from tachyon2mi.compile import sphere_grid as SG

EXAMPLES = Path("/usr/share/doc/tachyon/examples/scenes")


def _integrator_types():
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    import drjit as dr
    import mitsuba as mi
    return dr, mi


def _random_spheres(n=1500, seed=3):
    rng = np.random.default_rng(seed)
    c = rng.uniform(-1, 1, (n, 3))
    r = rng.uniform(0.01, 0.08, n)
    r[:3] = [0.6, 0.45, 0.3]                 # a few big ones, spanning many cells
    return c, r


# ---------------------------------------------------------------- the grid itself
def test_every_sphere_is_listed_in_every_cell_it_touches():
    c, r = _random_spheres()
    g = SG.build(c, r, np.arange(len(r)))
    assert g is not None and len(g.outliers) == 0
    assert np.prod(g.dims) <= SG.FINE_CELLS_PER_SPHERE * len(r) * 1.5
    cells = {}
    for cell in range(int(np.prod(g.dims))):
        for s in g.index[g.start[cell]:g.start[cell + 1]]:
            cells.setdefault(int(s), set()).add(cell)
    # brute force: a sphere touches a cell where the cell box and the ball intersect
    ix = np.indices(g.dims).reshape(3, -1).T                  # (cells, 3) as (x, y, z)
    lin = (ix[:, 2] * g.dims[1] + ix[:, 1]) * g.dims[0] + ix[:, 0]
    lo = g.lo + ix * g.cell
    hi = lo + g.cell
    for s in range(len(r)):
        nearest = np.clip(c[s], lo, hi)
        touch = np.linalg.norm(nearest - c[s], axis=1) <= r[s]
        assert set(lin[touch].tolist()) <= cells[s], s


def test_the_cell_size_follows_the_spheres():
    # random spheres: the fine grid (8 cells a sphere); a regular lattice of atoms, which the
    # fine grid would split in 8 each: one cell per atom; a million: 2 cells a sphere
    c, r = _random_spheres()
    assert np.prod(SG.build(c, r, np.arange(len(r))).dims) > 4 * len(r)
    g = np.stack(np.meshgrid(*[np.arange(9) * 0.125] * 3, indexing="ij"), -1).reshape(-1, 3)
    lat = SG.build(g, np.full(len(g), 0.03125), np.arange(len(g)))
    assert lat.dims.tolist() == [9, 9, 9] and len(lat.index) == len(g)
    big = SG.FINE_CELLS_MAX // SG.FINE_CELLS_PER_SPHERE + 1
    rng = np.random.default_rng(1)
    many = SG.build(rng.uniform(-1, 1, (big, 3)), np.full(big, 0.004), np.arange(big))
    assert np.prod(many.dims) <= SG.CELLS_PER_SPHERE * big * 1.2


def test_far_larger_spheres_stay_out_of_the_grid_and_tiny_far_clusters_keep_proxies():
    c, r = _random_spheres()
    r = r.copy()
    r[0] = 500.0                              # a dome around everything
    g = SG.build(c, r, np.arange(len(r)))
    assert g.outliers.tolist() == [0] and 0 not in set(g.index.tolist())
    # a stray small sphere 10⁴ away: tested by every ray, the grid stays where the others are
    c2, r2 = np.r_[c, [[1e4, 0, 0]]], np.r_[r, 0.001]
    g2 = SG.build(c2, r2, np.arange(len(r2)))
    assert g2.outliers.tolist() == [0, len(r)] and np.all(g2.cell < 0.5)     # (and the dome)
    # seventeen of them: the proxies are better
    c3 = np.r_[c, 1e4 + np.arange(17)[:, None] * [1.0, 0, 0]]
    assert SG.build(c3, np.r_[r, np.full(17, 0.001)], np.arange(len(c3))) is None
    # 1 µm spheres 10⁴ from the camera: float32 cannot walk cells that fine there
    assert SG.build(c * 1e-5 + 1e4, r * 1e-6 + 1e-7, np.arange(len(r))) is None


# ---------------------------------------------------------------- the walk
def _scene_text(c, r, extra="", res=(32, 32), light="LIGHT CENTER 4 5 -6 RAD 0 COLOR 1 1 1"):
    body = "".join(f"SPHERE CENTER {x:.6f} {y:.6f} {z:.6f} RAD {q:.6f} m\n" for (x, y, z), q in zip(c, r))
    return (f"BEGIN_SCENE RESOLUTION {res[0]} {res[1]}\nCAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 "
            "RAYDEPTH 4 CENTER 0.1 0.05 -4 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA\n"
            f"{light}\nTEXDEF m AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0.3 OPACITY 1 COLOR 0.9 0.6 0.3 "
            f"TEXFUNC 0\n{body}{extra}END_SCENE\n")


def _brute(o, d, c, r, tmax=np.inf):
    """Nearest root > 1e-6·r of each ray (float64) and its sphere, or (inf, -1)."""
    f = o[:, None, :] - c[None]
    b = -np.einsum("rsk,rk->rs", f, d)
    l = f + b[..., None] * d[:, None, :]
    disc = r[None] ** 2 - np.einsum("rsk,rsk->rs", l, l)
    h = np.sqrt(np.maximum(disc, 0))
    t0, t1 = b - h, b + h
    tiny = 1e-6 * r[None]
    t = np.where(t0 > tiny, t0, np.where(t1 > tiny, t1, np.inf))
    t = np.where(disc > 0, t, np.inf)
    t = np.where(t < tmax, t, np.inf)
    k = np.argmin(t, axis=1)
    return t[np.arange(len(o)), k], np.where(np.isfinite(t.min(1)), k, -1), t


@pytest.mark.parametrize("kind", ["camera", "inside", "grazing"])
def test_the_walk_finds_the_sphere_brute_force_finds(kind):
    dr, mi = _integrator_types()
    c, r = _random_spheres()
    ts = load_string(_scene_text(c, r), spheres="grid")
    integ = ts.compiled.integrator
    assert integ.grid is not None
    origin = ts.compiled.origin
    cl = c - origin
    rng = np.random.default_rng({"camera": 1, "inside": 2, "grazing": 3}[kind])
    n = 6000
    if kind == "camera":        # from the camera towards the cloud
        o = np.zeros((n, 3))
        d = rng.uniform(-0.3, 0.3, (n, 3)) + [0, 0, 1]
    elif kind == "inside":      # from points inside the cloud, every direction
        o = rng.uniform(-1, 1, (n, 3)) - origin
        d = rng.normal(size=(n, 3))
    else:                       # along the cells' faces and edges (zero components)
        o = rng.uniform(-1, 1, (n, 3)) - origin
        g = integ.t["grid_geometry"]
        o[:, 0] = g["lo"][0] + g["cell"][0] * rng.integers(0, g["dims"][0], n)
        d = rng.normal(size=(n, 3))
        d[: n // 2, 0] = 0.0
        d[n // 4: 3 * n // 4, 2] = 0.0
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o32, d32 = o.astype(np.float32), d.astype(np.float32)
    O = mi.Point3f(*[mi.Float(o32[:, k]) for k in range(3)])
    D = mi.Vector3f(*[mi.Float(d32[:, k]) for k in range(3)])
    none = dr.full(mi.UInt32, 0xFFFFFFFF, n)
    t, kind_, tex, clip, aux = integ.sphere_grid.closest(O, D, none, dr.zeros(mi.Bool, n), dr.full(mi.Bool, True, n))
    t, aux = np.array(t), np.array(aux)
    bt, bk, all_t = _brute(o32.astype(np.float64), d32.astype(np.float64), cl.astype(np.float32).astype(np.float64),
                           r.astype(np.float32).astype(np.float64))
    hit = np.isfinite(bt)
    assert hit.sum() > n // 10
    # where the nearest sphere is unambiguous (the runner-up is 1e-4 farther), the same one
    second = np.sort(all_t, axis=1)[:, 1]
    with np.errstate(invalid="ignore"):
        clear = ~hit | (second - bt > 1e-4)
    assert np.array_equal(np.isfinite(t)[clear], hit[clear])
    assert np.array_equal(aux[clear & hit], bk[clear & hit])
    # (float32 roots: measured within 3e-5 of float64 at distances up to 4)
    assert np.allclose(t[clear & hit], bt[clear & hit], rtol=1e-5, atol=1e-4)
    # and the shadow walk: blocked before a point 0.7 along the ray iff brute force has a root
    L = mi.Float(np.full(n, 0.7, np.float32))
    blocked, atten = integ.sphere_grid.shadow(O, D, L, none, dr.zeros(mi.Bool, n), dr.full(mi.Bool, True, n), True)
    bb = np.isfinite(_brute(o32.astype(np.float64), d32.astype(np.float64), cl.astype(np.float32).astype(np.float64),
                            r.astype(np.float32).astype(np.float64), tmax=0.7)[0])
    near_end = np.any(np.abs(all_t - 0.7) < 1e-4, axis=1)
    assert np.array_equal(np.array(blocked)[~near_end], bb[~near_end])


# ---------------------------------------------------------------- images
SCENES = {
    "mirrors and a plane": _scene_text(*_random_spheres(300, 5), res=(64, 48),
                                       extra="PLANE CENTER 0 -1.2 0 NORMAL 0 1 0 m\n"),
    "a clip group": _scene_text(*_random_spheres(200, 6), res=(64, 48),
                                extra="START_CLIPGROUP NUMPLANES 1 0.3 1 0 0.1\n"
                                      "SPHERE CENTER 0 0 0 RAD 0.9 m\nSPHERE CENTER 0.5 0.2 -0.5 RAD 0.4 m\n"
                                      "END_CLIPGROUP\n"),
}


def _image(text, spheres):
    ts = load_string(text, spheres=spheres)
    return ts, ts.numpy(ts.render())


@pytest.mark.parametrize("name", sorted(SCENES))
def test_images_equal_the_proxies_bit_for_bit(name):
    a_ts, a = _image(SCENES[name], "grid")
    b_ts, b = _image(SCENES[name], "proxies")
    assert a_ts.compiled.info["spheres"] == "grid" and b_ts.compiled.info["spheres"] == "proxies"
    assert np.ptp(a) > 0.3
    np.testing.assert_array_equal(a, b)


def test_a_sphere_left_out_of_the_grid_changes_the_image():
    import drjit as dr
    import mitsuba as mi
    text = SCENES["mirrors and a plane"]
    ts, right = _image(text, "grid")
    T = ts.compiled.integrator.t
    index = np.array(T["grid_index"])
    # the sphere the most pixels see (it lies in the middle of the view)
    lost = int(np.bincount(index).argmax())
    ranges = np.array(T["grid_range"]).astype(np.int64)       # (first, end) per cell
    keep = index != lost
    T["grid_index"] = mi.UInt32(index[keep].astype(np.uint32))
    T["grid_range"] = mi.UInt32(np.r_[0, np.cumsum(keep)][ranges].astype(np.uint32))
    wrong = ts.numpy(ts.render())
    assert np.count_nonzero(np.abs(wrong - right).max(axis=2) > 0.01) > 10


@pytest.mark.skipif(not (EXAMPLES / "transtest.dat").exists(), reason="tachyon-doc's examples not installed")
def test_transparent_shadows_match_tachyon(tmp_path):
    import shutil
    import subprocess
    if shutil.which("tachyon-nox") is None:
        pytest.skip("tachyon-nox not installed")
    from tachyon2mi.imageio import quantize, read_ppm
    from tachyon2mi.api import load
    ref_path = tmp_path / "ref.ppm"
    subprocess.run(["tachyon-nox", str(EXAMPLES / "transtest.dat"), "-o", str(ref_path), "-format", "PPM"],
                   capture_output=True, check=True)
    ref = read_ppm(str(ref_path)).astype(int)
    out = {}
    for mode in ("grid", "proxies"):
        ts = load(str(EXAMPLES / "transtest.dat"), spheres=mode)
        out[mode] = quantize(ts.numpy(ts.render())).astype(int)
    err = {m: np.abs(v - ref).max(axis=2) for m, v in out.items()}
    # measured: the grid within 1/255 everywhere; the proxies one pixel 3/255 off, since their
    # shadow loop counts a crossing once (a grazing shadow ray met a transparent sphere's exit
    # surface again a step on, up to three times: 15 pixels were 3–21/255 off)
    assert np.count_nonzero(err["grid"] > 1) == 0
    assert np.count_nonzero(err["proxies"] > 2) <= 1 and err["proxies"].max() <= 3


def test_the_mode_follows_the_scene_and_the_option():
    c, r = _random_spheres(50, 7)
    base = _scene_text(c, r)
    alone = load_string(base)
    assert alone.compiled.info["spheres"] == "grid" and alone.compiled.integrator.grid["alone"]
    assert alone.compiled.scene.shapes() == []           # no Mitsuba shape at all
    # beside other geometry the spheres go to the grid and the rest stays in the mesh
    tri = "TRI V0 0 0 0 V1 1 0 0 V2 0 1 0 m\n"
    mixed = load_string(base.replace("END_SCENE", tri + "END_SCENE"))
    assert mixed.compiled.info["spheres"] == "grid" and not mixed.compiled.integrator.grid["alone"]
    assert SG.eligible(mixed.model) is None
    assert load_string(base, spheres="proxies").compiled.info["spheres"] == "proxies"
    no_spheres = load_string(base.split("SPHERE")[0] + tri + "END_SCENE\n")
    assert no_spheres.compiled.info["spheres"] == "proxies" and SG.eligible(no_spheres.model) == "no spheres"


def _ball_and_stick(n=4, joints=True):
    """Atoms joined by bonds that meet inside them (VMD's style: two half-bonds per bond,
    their ends at the bond's middle), a triangle and a ring beside them."""
    rng = np.random.default_rng(11)
    pts = rng.uniform(-1, 1, (n * n, 3)) * [1.2, 0.9, 0.8]
    lines = []
    for i, p in enumerate(pts):
        lines.append(f"SPHERE CENTER {p[0]:.5f} {p[1]:.5f} {p[2]:.5f} RAD 0.12 m\n")
        for j in range(i + 1, len(pts)):
            q = pts[j]
            if np.linalg.norm(p - q) < 0.9:
                mid = 0.5 * (p + q)
                for a, b in ((p, mid), (mid, q)):
                    lines.append(f"FCYLINDER BASE {a[0]:.5f} {a[1]:.5f} {a[2]:.5f} "
                                 f"APEX {b[0]:.5f} {b[1]:.5f} {b[2]:.5f} RAD 0.04 s\n")
    lines.append("TRI V0 -1.5 -1.2 0.5 V1 1.5 -1.2 0.5 V2 0 -1.2 2.5 m\n")
    lines.append("RING CENTER 1.2 0.8 0.6 NORMAL 0 0.3 -1 INNER 0.1 OUTER 0.3 s\n")
    head = _scene_text(np.zeros((0, 3)), np.zeros(0), res=(80, 60)).replace("END_SCENE\n", "")
    head += "TEXDEF s AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.3 0.4 0.9 TEXFUNC 0\n"
    return head + "".join(lines) + "END_SCENE\n"


def test_beside_a_mesh_the_images_equal_the_proxies_bit_for_bit():
    text = _ball_and_stick()
    a_ts, a = _image(text, "auto")
    b_ts, b = _image(text, "proxies")
    assert a_ts.compiled.info["spheres"] == "grid" and b_ts.compiled.info["spheres"] == "proxies"
    assert np.ptp(a) > 0.3
    np.testing.assert_array_equal(a, b)


CORPUS = Path(__file__).resolve().parents[2] / "shared" / "corpus"


@pytest.mark.skipif(not (CORPUS / "vmd_enantiomers_vmdscene.dat").exists(),
                    reason="../shared/corpus not present (outside the project's CI)")
def test_a_vmd_export_renders_as_through_the_proxies():
    # camera sample 9 of this export met a bond whose proxy it entered through a face
    # coincident with its neighbour's: a mesh search bounded by the sphere the grid had
    # found then missed the bond (its other faces lay beyond the sphere); unbounded, the
    # images agree bit for bit
    import drjit as dr
    from tachyon2mi.api import load
    imgs = {}
    for mode in ("auto", "proxies"):
        ts = load(str(CORPUS / "vmd_enantiomers_vmdscene.dat"), spheres=mode)
        c = ts.compiled
        imgs[mode] = np.array(c.integrator.render_image(c.scene, spp=1, sample_offset=9))
        assert c.info["spheres"] == ("grid" if mode == "auto" else "proxies")
    np.testing.assert_array_equal(imgs["auto"], imgs["proxies"])


def test_the_command_line_reports_and_forces_the_mode(tmp_path, capsys):
    import json
    from tachyon2mi import cli
    scene = tmp_path / "s.dat"
    scene.write_text(_scene_text(*_random_spheres(40, 9), res=(24, 16)))
    seen = {}
    for mode in ("auto", "grid", "proxies"):
        assert cli.main([str(scene), "--spheres", mode, "--stats", "-nosave"]) == 0
        err = capsys.readouterr().err
        stats = json.loads(next(l for l in err.splitlines() if l.startswith("{")))
        seen[mode] = stats["spheres"]
    assert seen == {"auto": "grid", "grid": "grid", "proxies": "proxies"}
    assert cli.main([str(scene), "--spheres", "octree", "-nosave"]) == 2
    assert "octree" in capsys.readouterr().err


def test_a_sphere_made_transparent_through_the_api_is_seen_through_in_shadows():
    # all spheres opaque: shadow rays through the grid skip the texture reads; once the API
    # makes them transparent they read them again: the image is the one of a scene written
    # transparent from the start
    text = SCENES["mirrors and a plane"]
    ts = load_string(text, spheres="grid")
    before = ts.numpy(ts.render())
    assert ts.compiled.integrator.grid["opaque"] is True
    ts.params["texture.m.opacity"] = 0.4
    ts.params.update()
    after = ts.numpy(ts.render())
    assert ts.compiled.integrator.grid["opaque"] is False
    fresh = load_string(text.replace("SPECULAR 0.3 OPACITY 1", "SPECULAR 0.3 OPACITY 0.4"), spheres="grid")
    assert fresh.compiled.integrator.grid["opaque"] is False
    assert np.abs(after - before).max() > 0.05
    np.testing.assert_allclose(after, fresh.numpy(fresh.render()), atol=1e-6)


_CUT = """BEGIN_SCENE
RESOLUTION 96 96
CAMERA {proj} ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 4 CENTER 0 0 0.2 VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
LIGHT CENTER 2 3 -4 RAD 0 COLOR 1 1 1
LIGHT CENTER -2 1 0.1 RAD 0 COLOR 0.4 0.4 0.4
TEXDEF m AMBIENT 0.1 DIFFUSE 0.6 SPECULAR 0.3 OPACITY 1 COLOR 0.9 0.6 0.3 TEXFUNC 0
TEXDEF g AMBIENT 0.1 DIFFUSE 0.6 SPECULAR 0.2 OPACITY 0.5 COLOR 0.3 0.9 0.3 TEXFUNC 0
SPHERE CENTER 0 0 0 RAD 0.8 m
SPHERE CENTER 0.9 0.5 0.3 RAD 0.4 g
SPHERE CENTER -0.7 -0.6 0.6 RAD 0.5 m
SPHERE CENTER 0.1 0.9 1.5 RAD 0.3 g
PLANE CENTER 0 0 3 NORMAL 0 0 -1 m
END_SCENE
"""


@pytest.mark.parametrize("proj", ["PROJECTION ORTHOGRAPHIC ZOOM 0.5", "ZOOM 1"],
                         ids=["view plane cutting spheres", "camera inside a sphere"])
def test_rays_that_start_inside_spheres_match_tachyon(proj, tmp_path):
    # camera rays starting inside opaque and transparent spheres, mirror and straight-through
    # children among them; measured: the grid within 1/255 of tachyon-nox everywhere (the
    # proxies up to 10/255 off in 0.1–0.3 % of the pixels)
    import shutil
    import subprocess
    if shutil.which("tachyon-nox") is None:
        pytest.skip("tachyon-nox not installed")
    from tachyon2mi.imageio import quantize, read_ppm
    scene = tmp_path / "cut.dat"
    scene.write_text(_CUT.format(proj=proj))
    subprocess.run(["tachyon-nox", str(scene), "-o", str(tmp_path / "ref.ppm"), "-format", "PPM"],
                   capture_output=True, check=True)
    ref = read_ppm(str(tmp_path / "ref.ppm")).astype(int)
    ts = load_string(scene.read_text(), spheres="grid")
    assert ts.compiled.info["spheres"] == "grid"
    ours = quantize(ts.numpy(ts.render())).astype(int)
    assert np.abs(ours - ref).max() <= 1
