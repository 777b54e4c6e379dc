"""SCALARVOL (spec §9.2): file loading, Tachyon's voxel march, the Mitsuba medium and the
physical mode.

The reference here is a numpy transcription of spec §9.2 written for this file, in
float64 like Tachyon. It covers the camera rays of spec §5 and the double integration
through the box. tachyon-nox pins that reading: on these synthetic volumes the numpy
model matches tachyon-nox's 16-bit output to one 16-bit step. The Dr.Jit march
(``tachyon2mi.plugins.tachyon_volume``) is then checked against both, composed the way
the integrator composes it.
"""
from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest

from tachyon2mi import model, parser
from tachyon2mi.errors import SceneError
from tachyon2mi.volumes import load_volume, load_volumes

mi = pytest.importorskip("mitsuba")
dr = pytest.importorskip("drjit")
from tachyon2mi import render as render_mod  # noqa: E402

render_mod.select_variant("llvm_ad_rgb")
from tachyon2mi.plugins.tachyon_volume import VolumeMarch, grid_to_world, medium_dict  # noqa: E402

LSB8 = 1.0 / 255.0
LSB16 = 1.0 / 65535.0


# --------------------------------------------------------------------------- scenes

def make_scene(tmp_path, data, *, proj="PERSPECTIVE", opacity=2.5, depth=6, res=(48, 36),
               viewdir="0.1 -0.05 1", center="0.1 0.05 -3.0", box=("-1 -0.8 -0.5", "1.1 0.7 0.6"),
               dim=None, fname="v.raw", background="0.2 0.3 0.4", extra=""):
    """Write ``data`` (numpy (Z, Y, X) uint8, or None for no file) and a scene using it."""
    if data is not None:
        np.ascontiguousarray(data, np.uint8).tofile(tmp_path / fname)
        Z, Y, X = data.shape
        dim = dim or (X, Y, Z)
    text = f"""BEGIN_SCENE
RESOLUTION {res[0]} {res[1]}
CAMERA
 PROJECTION {proj}
 ZOOM 0.9 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH {depth}
 CENTER {center}
 VIEWDIR {viewdir}
 UPDIR 0 1 0
END_CAMERA
BACKGROUND {background}
{extra}
SCALARVOL MIN {box[0]} MAX {box[1]} DIM {dim[0]} {dim[1]} {dim[2]} FILE {fname}
 TEXTURE AMBIENT 1 DIFFUSE 0 SPECULAR 0 OPACITY {opacity} COLOR 0.3 0.6 0.9 TEXFUNC 0
END_SCENE
"""
    path = tmp_path / "scene.dat"
    path.write_text(text)
    return path


def volumes_of_kind(kind):
    """Synthetic grids (Z, Y, X): constant, linear ramp along x+z, one bright voxel."""
    X, Y, Z = 16, 12, 10
    if kind == "constant":
        return np.full((Z, Y, X), 150, np.uint8)
    if kind == "ramp":
        z, y, x = np.mgrid[0:Z, 0:Y, 0:X]
        return np.round(255 * (x + z) / (X - 1 + Z - 1)).astype(np.uint8)
    if kind == "bright":
        a = np.zeros((Z, Y, X), np.uint8)
        a[5, 6, 8] = 255
        return a
    if kind == "random":
        return np.random.default_rng(1).integers(0, 256, (Z, Y, X)).astype(np.uint8)
    raise ValueError(kind)


# --------------------------------------------------------------------------- numpy reference

def camera_rays(scene):
    """Tachyon's primary rays (spec §5) in float64, rows top first: (o, d) of shape (H·W, 3)."""
    W, H = scene.resolution
    cam = scene.camera
    view = np.asarray(cam.viewdir, np.float64)
    view = view / np.linalg.norm(view)
    right = np.cross(np.asarray(cam.updir, np.float64), view)
    right /= np.linalg.norm(right)
    up = np.cross(view, right)
    up /= np.linalg.norm(up)
    px = (W / H) / cam.aspect / cam.zoom
    py = 1.0 / cam.zoom
    xs = np.arange(1, W + 1)
    ys = np.arange(H, 0, -1)
    gx, gy = np.meshgrid(-px / 2 + xs * (px / W), -py / 2 + ys * (py / H))
    s = gx[..., None] * right + gy[..., None] * up
    c = np.asarray(cam.center, np.float64)
    if cam.projection == "orthographic":
        o = c + s
        d = np.broadcast_to(view, s.shape)
    else:
        d = view + s
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        o = np.broadcast_to(c, s.shape)
    return np.array(o.reshape(-1, 3)), np.array(d.reshape(-1, 3))


def ref_slab(o, d, lo, hi):
    inside = np.ones(len(o), bool)
    near = np.full(len(o), -np.inf)
    far = np.full(len(o), np.inf)
    for a in range(3):
        flat = d[:, a] == 0.0
        inside &= ~flat | ((o[:, a] >= lo[a]) & (o[:, a] <= hi[a]))
        safe = np.where(flat, 1.0, d[:, a])
        ta, tb = (lo[a] - o[:, a]) / safe, (hi[a] - o[:, a]) / safe
        near = np.where(flat, near, np.maximum(near, np.minimum(ta, tb)))
        far = np.where(flat, far, np.minimum(far, np.maximum(ta, tb)))
    return inside & (near <= far), near, far


def ref_voxel_color(s):
    out = np.zeros(s.shape + (3,))
    lowr = s < 0.25
    mid = (s >= 0.25) & (s < 0.75)
    top = s >= 0.75
    out[lowr, 0] = 4 * s[lowr]
    out[mid, 0] = 1
    out[mid, 1] = 2 * (s[mid] - 0.25)
    out[top, 0] = 1
    out[top, 1] = 1
    out[top, 2] = 4 * (s[top] - 0.75)
    return out


def ref_march(o, d, near, far, lo, hi, grid, opacity):
    """Spec §9.2 for each ray: fixed step, nearest voxel with the −1.5, saturating sum."""
    Z, Y, X = grid.shape
    N = math.sqrt(X * X + Y * Y + Z * Z)
    dt = float(np.linalg.norm(hi - lo)) / N
    k = opacity / N
    res = np.array([X, Y, Z], np.float64) - 1.5
    t = np.maximum(near, 0.0)
    total = np.zeros(len(o))
    col = np.zeros((len(o), 3))
    going = t <= far
    while going.any():
        p = (o + t[:, None] * d - lo) / (hi - lo)
        ijk = np.trunc(res * p + 0.5).astype(np.int64)
        ijk = np.clip(ijk, 0, np.array([X, Y, Z]) - 1)
        s = grid[ijk[:, 2], ijk[:, 1], ijk[:, 0]] / 255.0
        cand = total + k * s
        add = going & (cand < 1.0)
        col[add] += (k * s)[add, None] * ref_voxel_color(s[add])
        total[going] = np.where(cand[going] < 1.0, cand[going], 1.0)
        t = np.where(going, t + dt, t)
        going &= t <= far
    return col, total


def ref_pixels(scene, grid, *, single_pass=False):
    """The whole image of a box over the BACKGROUND colour, by Tachyon's recursion."""
    v = scene.geometry.volumes[0]
    lo, hi = np.asarray(v.min, np.float64), np.asarray(v.max, np.float64)
    opacity = scene.textures[v.texture].opacity
    bg = np.asarray(scene.settings.background, np.float64)
    eps = 1e-9

    def trace(o, d, depth):
        ok, near, far = ref_slab(o, d, lo, hi)
        thit = np.where(near > eps, near, far)
        hit = ok & (thit > eps)
        out = np.tile(bg, (len(o), 1))
        if not hit.any():
            return out
        h = np.nonzero(hit)[0]
        col, total = ref_march(o[h], d[h], near[h], far[h], lo, hi, grid, opacity)
        go_on = total < 1.0
        if depth <= 1:
            behind = np.tile(bg, (len(h), 1))          # truncation: the unscaled background
        else:
            P = o[h] + thit[h, None] * d[h]
            if single_pass:
                P = o[h] + far[h, None] * d[h]          # (wrong) model: continue from the exit
            behind = (1.0 - total)[:, None] * trace(P + eps * d[h], d[h], depth - 1)
        out[h] = col + np.where(go_on[:, None], behind, 0.0)
        return out

    o, d = camera_rays(scene)
    W, H = scene.resolution
    return trace(o, d, scene.camera.raydepth).reshape(H, W, 3)


# --------------------------------------------------------------------------- the Dr.Jit march, composed

def drjit_pixels(scene, march_of=None):
    """The plugin's march, composed like the integrator: each box face hit adds β·col and
    continues from the hit point with β·(1 − sum); depth truncation adds the background."""
    vols = load_volumes(scene)
    origin = np.asarray(scene.camera.center, np.float64)
    vm = VolumeMarch(vols[0], origin)
    o, d = camera_rays(scene)
    o = o - origin
    n = len(o)
    bg = np.asarray(scene.settings.background, np.float64)
    O = mi.Point3f(*[mi.Float(o[:, a].astype(np.float32)) for a in range(3)])
    D = mi.Vector3f(*[mi.Float(d[:, a].astype(np.float32)) for a in range(3)])
    out = np.zeros((n, 3))
    beta = np.ones(n)
    alive = np.ones(n, bool)
    depth = scene.camera.raydepth
    while True:
        hit, t, col, total = vm.shade(O, D, mi.Bool(alive))
        hit = np.asarray(hit) & alive
        col = np.asarray(col).T                       # Color3f → (3, n)
        total = np.asarray(total, np.float64)
        miss = alive & ~hit
        out[miss] += beta[miss, None] * bg
        out[hit] += beta[hit, None] * col[hit]
        go_on = hit & (total < 1.0)
        if depth <= 1:
            out[go_on] += beta[go_on, None] * bg
            break
        beta = np.where(go_on, beta * (1.0 - total), 0.0)
        alive = go_on
        if not alive.any():
            break
        depth -= 1
        tt = mi.Float(np.asarray(t, np.float32))
        O = O + D * tt + D * 1e-6
    W, H = scene.resolution
    return out.reshape(H, W, 3)


def read_ppm(path):
    raw = path.read_bytes()
    magic, w, h, mx, body = raw.split(maxsplit=4)
    assert magic == b"P6"
    w, h, mx = int(w), int(h), int(mx)
    a = np.frombuffer(body, ">u2" if mx > 255 else "u1", w * h * 3).reshape(h, w, 3)
    return a / mx


def nox_render(exe, scene_path, *extra):
    out = scene_path.parent / "nox.ppm"
    r = subprocess.run([exe, "-format", "PPM48", "-o", str(out), *extra, scene_path.name],
                       cwd=scene_path.parent, capture_output=True, text=True, timeout=120)
    assert out.exists(), r.stdout + r.stderr
    return read_ppm(out), r.stdout


CASES = [  # kind, projection, opacity, depth, viewdir
    ("constant", "PERSPECTIVE", 2.5, 6, "0.1 -0.05 1"),
    ("ramp", "PERSPECTIVE", 8.1, 6, "0.1 -0.05 1"),
    ("bright", "PERSPECTIVE", 60.0, 3, "0.1 -0.05 1"),
    ("ramp", "ORTHOGRAPHIC", 2.5, 6, "0 0 1"),          # rays parallel to two slabs
    ("random", "ORTHOGRAPHIC", 8.1, 2, "0.1 -0.05 1"),
    ("random", "PERSPECTIVE", 2.5, 1, "0.1 -0.05 1"),
]


# --------------------------------------------------------------------------- 1. loading

def _vol(tmp_path, dim, nbytes=None, name="v.raw", texture=None):
    path = tmp_path / name
    if nbytes is not None:
        path.write_bytes((np.arange(nbytes) % 251).astype(np.uint8).tobytes())
    return model.ScalarVol((0, 0, 0), (1, 1, 1), dim, name, str(path), 0, -1, loc="here:1:1")


def test_layout_x_fastest(tmp_path):
    X, Y, Z = 5, 4, 3
    vd = load_volume(_vol(tmp_path, (X, Y, Z), X * Y * Z))
    z, y, x = 2, 3, 1
    assert vd.data.shape == (Z, Y, X) and vd.data.dtype == np.uint8
    assert vd.data[z, y, x] == (x + X * (y + Y * z)) % 251
    assert not vd.stand_in


def test_short_file_gives_stand_in(tmp_path):
    warns = []
    tex = model.Texture(opacity=3.0, color=(0.3, 0.6, 0.9))
    vd = load_volume(_vol(tmp_path, (4, 4, 4), 63), lambda m, loc: warns.append((m, loc)), texture=tex)
    assert vd.stand_in and vd.data is None
    assert np.allclose(vd.color, (0.3, 0.6, 0.9))
    assert len(warns) == 1 and "63 bytes" in warns[0][0] and warns[0][1] == "here:1:1"


def test_long_file_uses_first_bytes(tmp_path):
    warns = []
    vd = load_volume(_vol(tmp_path, (4, 4, 4), 64 * 3 + 5), lambda m, loc: warns.append(m))
    assert not vd.stand_in
    assert np.array_equal(vd.data.ravel(), np.arange(64) % 251)
    assert len(warns) == 1 and "first 64" in warns[0]


def test_missing_file(tmp_path):
    warns = []
    vd = load_volume(_vol(tmp_path, (4, 4, 4), None, name="nope.raw"), lambda m, loc: warns.append(m))
    assert vd.stand_in and len(warns) == 1 and "nope.raw" in warns[0]
    # a file the parser did not find: the parser warns once, the loader does not repeat it
    path = make_scene(tmp_path, None, dim=(4, 4, 4), fname="absent.raw")
    sink = []
    from tachyon2mi.errors import WarningSink
    ws = WarningSink()
    scene = parser.parse(str(path), warn=ws)
    assert any("absent.raw" in w.message for w in ws.items)
    vd = load_volumes(scene, lambda m, loc: sink.append(m))[0]
    assert vd.stand_in and sink == []
    assert np.allclose(vd.color, (0.3, 0.6, 0.9))
    col, total = VolumeMarch(vd).march(mi.Point3f(0, 0, -3), mi.Vector3f(0, 0, 1), mi.Float(2.5),
                                      mi.Float(3.6), True)
    assert np.allclose(np.asarray(col).ravel(), (0.3, 0.6, 0.9)) and float(total[0]) == 1.0


def test_dim_zero(tmp_path):
    path = make_scene(tmp_path, np.zeros((2, 2, 2), np.uint8), dim=(4, 0, 4))
    with pytest.raises(SceneError) as e:
        parser.parse(str(path))
    assert (e.value.line, e.value.col) == (12, 50) and "DIM" in e.value.message
    with pytest.raises(SceneError, match="DIM"):
        load_volume(model.ScalarVol((0, 0, 0), (1, 1, 1), (3, 0, 2), "x", None, 0))


def test_example_voltest_reads_longer_file(examples_dir):
    warns = []
    scene = parser.parse(str(examples_dir / "voltest.dat"))
    vd = load_volumes(scene, lambda m, loc: warns.append(m))[0]
    assert vd.data.shape == (100, 256, 256) and len(warns) == 1


# --------------------------------------------------------------------------- 3. the march

@pytest.mark.parametrize("kind,proj,opacity,depth,viewdir", CASES)
def test_drjit_march_matches_reference(tmp_path, kind, proj, opacity, depth, viewdir):
    path = make_scene(tmp_path, volumes_of_kind(kind), proj=proj, opacity=opacity, depth=depth,
                      viewdir=viewdir)
    scene = parser.parse(str(path))
    ref = ref_pixels(scene, volumes_of_kind(kind))
    got = drjit_pixels(scene)
    assert np.abs(got - ref).max() <= LSB8
    assert ref.std() > 0.01          # the image is not trivially flat


def test_camera_inside_box(tmp_path):
    grid = volumes_of_kind("random")
    path = make_scene(tmp_path, grid, center="0.1 0.05 0.1")
    scene = parser.parse(str(path))
    assert np.abs(drjit_pixels(scene) - ref_pixels(scene, grid)).max() <= LSB8


def test_saturated_march_stops_at_one():
    vd = load_volume(model.ScalarVol((-1, -1, -1), (1, 1, 1), (2, 2, 2), "x", None, 0))
    vd.data = np.full((2, 2, 2), 255, np.uint8)
    vd.stand_in = False
    vd.opacity = 40.0                      # k = 40/√12 ≈ 11.5: the first step saturates
    col, total = VolumeMarch(vd).march(mi.Point3f(0, 0, -5), mi.Vector3f(0, 0, 1), mi.Float(4),
                                      mi.Float(6), True)
    assert float(total[0]) == 1.0 and np.allclose(np.asarray(col).ravel(), 0.0)


def test_shadow_blocked():
    vd = load_volume(model.ScalarVol((-1, -1, -1), (1, 1, 1), (2, 2, 2), "x", None, 0))
    vm = VolumeMarch(vd)
    o = mi.Point3f([0, 0, 0, 3], [0, 0, 0, 3], [-3, -3, 0, 0])
    d = mi.Vector3f([0, 0, 0, 0], [0, 0, 0, 0], [1, 1, 1, 1])
    dist = mi.Float([10, 1.5, 0.5, 10])
    # through the box; stops before it; starts and ends inside it; misses it
    assert list(np.asarray(vm.shadow_blocked(o, d, dist, True))) == [True, False, False, False]


def test_parallel_ray_outside_slab_misses():
    vd = load_volume(model.ScalarVol((-1, -1, -1), (1, 1, 1), (2, 2, 2), "x", None, 0))
    hit, tn, tf = VolumeMarch(vd).intersect_box(mi.Point3f([0, 1.5], [0, 0], [-3, -3]),
                                                mi.Vector3f(0, 0, 1), True)
    assert list(np.asarray(hit)) == [True, False]
    assert np.allclose(np.asarray(tn)[0], 2.0) and np.allclose(np.asarray(tf)[0], 4.0)


# --------------------------------------------------------------------------- 3. against tachyon-nox

@pytest.mark.parametrize("kind,proj,opacity,depth,viewdir", CASES)
def test_reference_matches_tachyon(tmp_path, tachyon_nox, kind, proj, opacity, depth, viewdir):
    grid = volumes_of_kind(kind)
    path = make_scene(tmp_path, grid, proj=proj, opacity=opacity, depth=depth, viewdir=viewdir)
    nox, _ = nox_render(tachyon_nox, path)
    scene = parser.parse(str(path))
    ref = np.clip(ref_pixels(scene, grid), 0, 1)
    assert np.abs(ref - nox).max() <= 1.5 * LSB16        # measured: 1.53e-5 ≈ 1 step of 16 bits
    assert np.abs(np.clip(drjit_pixels(scene), 0, 1) - nox).max() <= LSB8
    if depth >= 3 and kind != "bright":
        # the double pass matters: continuing from the exit face is far off
        single = np.clip(ref_pixels(scene, grid, single_pass=True), 0, 1)
        assert np.abs(single - nox).max() > 0.05


def test_stand_in_matches_tachyon(tmp_path, tachyon_nox):
    grid = volumes_of_kind("random")
    path = make_scene(tmp_path, grid, dim=(16, 12, 11))          # one slice short
    nox, out = nox_render(tachyon_nox, path)
    assert "using object color" in out
    scene = parser.parse(str(path))
    warns = []
    vd = load_volumes(scene, lambda m, loc: warns.append(m))[0]
    assert vd.stand_in and len(warns) == 1
    origin = np.asarray(scene.camera.center)
    vm = VolumeMarch(vd, origin)
    o, d = camera_rays(scene)
    O = mi.Point3f(*[mi.Float(o[:, a] - origin[a]) for a in range(3)])
    D = mi.Vector3f(*[mi.Float(d[:, a]) for a in range(3)])
    hit, t, col, total = vm.shade(O, D, True)
    col = np.asarray(col).T
    img = np.where(np.asarray(hit)[:, None], col, [0.2, 0.3, 0.4]).reshape(nox.shape)
    assert np.abs(img - nox).max() <= 1.5 * LSB16


def test_engine_matches_tachyon(tmp_path, tachyon_nox, examples_dir):
    """engine.dat at 512², one sample: the Dr.Jit march from float32 rays against Tachyon.
    Measured: 6 of 262144 pixels above 1/255, the largest 0.0083 (float32 rays flip a
    nearest-voxel choice now and then)."""
    import shutil
    shutil.copy(examples_dir / "engine.dat", tmp_path / "engine.dat")
    (tmp_path / "vol").symlink_to(examples_dir / "vol")
    nox, _ = nox_render(tachyon_nox, tmp_path / "engine.dat", "-aasamples", "0")
    scene = parser.parse(str(tmp_path / "engine.dat"))
    err = np.abs(np.clip(drjit_pixels(scene), 0, 1) - nox).max(axis=-1)
    assert (err > LSB8).sum() <= 30 and err.max() <= 4 * LSB8
    assert nox.mean() > 0.05


# --------------------------------------------------------------------------- 2. the Mitsuba medium

def test_medium_grid_picks_tachyon_voxel():
    X, Y, Z = 7, 5, 4
    vd = load_volume(model.ScalarVol((-1, -0.5, 0.2), (1.5, 0.7, 1.0), (X, Y, Z), "x", None, 0))
    vd.data = np.arange(X * Y * Z, dtype=np.uint8).reshape(Z, Y, X)
    vd.stand_in = False
    med = mi.load_dict(medium_dict(vd))
    params = mi.traverse(med)
    key = [k for k in params.keys() if k.endswith("data")][0]
    assert tuple(params[key].shape) == (Z, Y, X, 1)
    grid = mi.load_dict(medium_dict(vd)["sigma_t"])
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 1, (2000, 3))
    q = vd.lo + p * (vd.hi - vd.lo)
    it = dr.zeros(mi.Interaction3f, len(q))
    it.p = mi.Point3f(*[mi.Float(q[:, a]) for a in range(3)])
    got = np.asarray(grid.eval_1(it))
    ijk = np.clip(np.trunc((np.array([X, Y, Z]) - 1.5) * p + 0.5).astype(int), 0, [X - 1, Y - 1, Z - 1])
    want = vd.data[ijk[:, 2], ijk[:, 1], ijk[:, 0]] / 255.0
    assert (np.abs(got - want) > 1e-6).mean() < 0.002      # boundary points may round either way
    assert grid_to_world(vd) is not None


# --------------------------------------------------------------------------- 4. physical mode

def test_physical_constant_density_beer_lambert(tmp_path):
    from tachyon2mi.volume_physical import render_physical
    value, opacity = 200, 3.0
    grid = np.full((6, 6, 6), value, np.uint8)
    path = make_scene(tmp_path, grid, proj="ORTHOGRAPHIC", opacity=opacity, viewdir="0 0 1",
                      center="0 0 -3", box=("-1 -1 -0.5", "1 1 0.5"), res=(16, 12))
    scene = parser.parse(str(path))
    img = render_physical(scene, spp=128, seed=1)
    s = value / 255.0
    sigma = s * opacity / math.sqrt(4 + 4 + 1)       # s · OPACITY / |MAX − MIN|
    T = math.exp(-sigma * 1.0)                       # path length through the box: 1
    from tachyon2mi.volumes import heat_ramp
    want = heat_ramp(np.array(s)) * (1 - T) + T * np.array([0.2, 0.3, 0.4])
    inner = img[2:-2, 2:-2].reshape(-1, 3).mean(axis=0)     # the box covers the whole view
    # 12·8·128 samples of a Bernoulli-like estimator: standard error < 0.003
    assert np.abs(inner - want).max() < 0.012, (inner, want)
    # it is not Tachyon's look: the march gives a different colour
    tachyon = ref_pixels(scene, grid)[6, 8]
    assert np.abs(tachyon - want).max() > 0.05


def test_march_gradient_wrt_density():
    """Reverse-mode AD through the march (evaluated loops, as Mitsuba's naive AD renders it)
    against a finite difference. Measured: 66.565 vs 66.658 (0.14 %)."""
    vd = load_volume(model.ScalarVol((-1, -1, -1), (1, 1, 1), (4, 4, 4), "x", None, 0))
    vd.stand_in = False
    vd.data = np.full((4, 4, 4), 60, np.uint8)
    vd.opacity = 2.0
    vm = VolumeMarch(vd)
    o = mi.Point3f(mi.Float(np.linspace(-0.5, 0.5, 16)), 0.1, -3)
    d = mi.Vector3f(0, 0, 1)

    def f(dens):
        vm.density = dens
        hit, t, col, total = vm.shade(o, d, True)
        return dr.sum(col[0] + col[1]) + dr.sum(total)

    base = np.asarray(vm.density)
    dens = mi.Float(base)
    dr.enable_grad(dens)
    with dr.scoped_set_flag(dr.JitFlag.SymbolicLoops, False):
        y = f(dens)
        dr.backward(y)
    g = float(dr.sum(dr.grad(dens))[0])
    h = 1e-3
    fd = float(((f(mi.Float(base + h)) - f(mi.Float(base))) / h)[0])
    assert g > 1.0 and abs(g - fd) < 0.01 * abs(fd)
