"""The registered sensor ``tachyon_camera`` (tachyon2mi/native/sensors.py).

Checks climb from ray directions against the faithful engine's camera (spec §5, float64
there, float32 here), to silhouettes of rendered scenes against the faithful engine's
coverage, to Mitsuba's integrators running with it, to the XML export naming it.
"""
from __future__ import annotations

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")

from tests.test_native import SIL, _hits, _write, scene_text  # noqa: E402

W, H = 40, 30
CAM = "CENTER 0.3 0.7 -5 VIEWDIR 0.1 -0.2 1 UPDIR 0.2 1 0"
# camera lines (before / after the frame) of each kind no built-in sensor draws exactly
KINDS = {
    "fisheye": ("PROJECTION FISHEYE ZOOM 1 ASPECTRATIO 1", ""),
    "fisheye panorama": ("PROJECTION FISHEYE ZOOM 1 ASPECTRATIO 1", "FRUSTUM -3.14159 3.14159 -1.5707 1.5707"),
    "aspectratio": ("ZOOM 1.3 ASPECTRATIO 1.7", ""),
    "off-centre frustum, non-square pixels": ("ZOOM 1 ASPECTRATIO 1", "FRUSTUM -0.2 0.7 -0.1 0.4"),
    "fisheye aspectratio": ("PROJECTION FISHEYE ZOOM 0.8 ASPECTRATIO 0.6", ""),
}
# kinds the built-ins draw exactly (the registered sensor is then not used)
EXACT_BUILTIN = {
    "off-centre frustum, square pixels": ("ZOOM 1 ASPECTRATIO 1", "FRUSTUM -0.2 0.6 -0.1 0.5"),
    "orthographic, off-centre frustum": ("PROJECTION ORTHOGRAPHIC ZOOM 1 ASPECTRATIO 1", "FRUSTUM -1 3 -0.5 2"),
    "orthographic aspectratio": ("PROJECTION ORTHOGRAPHIC ZOOM 0.5 ASPECTRATIO 2", ""),
}


def _scene(before, after, res=(W, H), body=None, aa=0, cam=CAM):
    from tachyon2mi.parser import parse_string
    t = f"""BEGIN_SCENE RESOLUTION {res[0]} {res[1]}
CAMERA {before} ANTIALIASING {aa} RAYDEPTH 4 {cam} {after} END_CAMERA
{body or 'SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0'}
END_SCENE"""
    return parse_string(t)


def _rows(a):
    a = np.array(a)
    return a.T if a.ndim == 2 and a.shape[0] == 3 else a


def _faithful_rays(scene):
    """Origins (relative to CENTER) and directions of the faithful engine's lattice rays,
    float64, in row-major pixel order."""
    from tachyon2mi.plugins.tachyon_camera import camera_frame, primary_rays
    cf = camera_frame(scene.camera, W, H)
    pix, _, _, o, d = primary_rays(cf, 1, 0, double=True)
    order = np.argsort(np.array(pix))
    return _rows(o)[order], _rows(d)[order]


def _sensor_rays(sensor_dict, aperture=(0.5, 0.5)):
    d = dict(sensor_dict, film={"type": "hdrfilm", "width": W, "height": H})
    sen = mi.load_dict(d)
    pix = np.arange(W * H)
    u = mi.Point2f((pix % W + 0.5) / W, (pix // W + 0.5) / H)        # pixel centres
    a = mi.Point2f(np.full(W * H, aperture[0]), np.full(W * H, aperture[1]))
    ray, w = sen.sample_ray(0.0, 0.5, u, a)
    assert np.allclose(np.array(w), 1.0)
    return _rows(ray.o), _rows(ray.d)


@pytest.mark.parametrize("kind", list(KINDS))
def test_registered_rays_are_the_faithful_cameras(kind):
    """Each pixel centre's ray is Tachyon's lattice ray (spec §5) to float32 rounding."""
    from tachyon2mi.native import camera as cm
    from tachyon2mi.native import sensors
    sensors.register()
    s = _scene(*KINDS[kind])
    assert cm.inexact(s.camera, W, H), kind
    o, d = _sensor_rays(cm.registered_dict(s, W, H))
    o0, d0 = _faithful_rays(s)
    o = o - np.asarray(s.camera.center)
    # measured: directions within 4e-7, origins 0 (float32 of unit vectors)
    assert np.abs(d - d0).max() < 1e-6, np.abs(d - d0).max()
    assert np.abs(o - o0).max() < 1e-6


def test_registered_dof_rays_are_the_faithful_lens():
    """PERSPECTIVE_DOF: from a point of Tachyon's rectangular lens (APERTURE·px × APERTURE·py)
    through the focal plane at distance 1; the aperture sample (a, b) is the lens point
    (a − ½, b − ½) of the faithful engine's lens sampler."""
    import mitsuba as mi
    from tachyon2mi.native import camera as cm
    from tachyon2mi.native import sensors
    from tachyon2mi.plugins.tachyon_camera import _ray, camera_frame
    sensors.register()
    s = _scene("PROJECTION PERSPECTIVE_DOF FOCALLENGTH 1 APERTURE 0.3 ZOOM 1 ASPECTRATIO 1.3", "", aa=4)
    d = cm.registered_dict(s, W, H)
    assert d["projection"] == "perspective_dof"
    cf = camera_frame(s.camera, W, H)
    pix = np.arange(W * H)
    x, y = (pix % W + 1).astype(np.float64), (H - pix // W).astype(np.float64)
    for a in ((0.5, 0.5), (0.1, 0.8), (0.97, 0.02)):
        o, dd = _sensor_rays(d, a)
        lens = (mi.Float64(np.full(W * H, a[0] - 0.5)), mi.Float64(np.full(W * H, a[1] - 0.5)))
        o0, d0 = _ray(cf, mi.Float64(x), mi.Float64(y), mi.Float64(0.0), mi.Float64(0.0), lens,
                      lambda v: mi.Float64(float(v)), mi.Point3d(np.zeros((3, W * H))))
        assert np.abs(dd - _rows(d0)).max() < 1e-6, a
        assert np.abs(o - np.asarray(s.camera.center) - _rows(o0)).max() < 1e-6, a


@pytest.mark.parametrize("kind", list(EXACT_BUILTIN))
def test_builtin_sensors_are_exact_where_claimed(kind):
    """Where :func:`inexact` says a built-in is exact (an off-centre window with square
    pixels, any orthographic window), its pixel-centre rays are Tachyon's."""
    from tachyon2mi.native import camera as cm
    s = _scene(*EXACT_BUILTIN[kind])
    assert not cm.inexact(s.camera, W, H)
    o, d = _sensor_rays(cm.builtin_dict(s, W, H))
    o0, d0 = _faithful_rays(s)
    o = o - np.asarray(s.camera.center)
    o = o - np.einsum("ij,ij->i", o, d0)[:, None] * d0      # near_clip moves the origin along the ray
    assert np.abs(d - d0).max() < 1e-5, np.abs(d - d0).max()
    assert np.abs(o - o0).max() < 1e-5, np.abs(o - o0).max()


SIL_CAMS = [("PROJECTION FISHEYE", "", "CENTER 0.3 0.2 -3 VIEWDIR 0 0 1 UPDIR 0.1 1 0"),
            ("PROJECTION FISHEYE", "FRUSTUM -3.1 3.1 -1.2 1.2", "CENTER 0.2 0.1 -2.5 VIEWDIR 0 0 1 UPDIR 0 1 0"),
            ("ZOOM 1.2 ASPECTRATIO 1.8", "", "CENTER 0.3 0.2 -5 VIEWDIR 0 0 1 UPDIR 0.1 1 0"),
            ("", "FRUSTUM -0.3 0.3 -0.3 0.1", "CENTER 4 2 -3 VIEWDIR -0.8 -0.4 0.6 UPDIR 0 1 0")]


@pytest.mark.parametrize("before,after,cam", SIL_CAMS)
def test_silhouettes_with_registered_sensor_match_the_faithful_engine(tmp_path, before, after, cam):
    """Coverage of every shape kind (test_native's SIL scene) through the registered
    sensor against the faithful engine's, pixel for pixel."""
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.parser import parse
    from tachyon2mi.render import render
    text = scene_text(SIL, res=(64, 48), cam=f"{cam} {after}", proj=before)
    text = text.replace("ZOOM 1.0 ASPECTRATIO 1.0", "" if "ZOOM" in before else "ZOOM 1.0 ASPECTRATIO 1.0")
    p = _write(tmp_path, text)
    ref = render(parse(p), RenderOptions(spp=1)).alpha
    b, d, aov = _hits(p, sensor="tachyon")
    assert d["sensor"]["type"] == "tachyon_camera"
    diff = np.abs(aov[..., 0] - ref)
    assert 100 < ref.sum() < ref.size - 300        # something and not everything
    # measured: 0-1 differing pixels of 3072 (an exact edge of the annulus' polygon)
    assert diff.sum() <= 3, diff.sum()
    _, _, near = _hits(p)                          # the nearest built-in: visibly different
    assert np.abs(near[..., 0] - ref).sum() > 30


def test_fisheye_example_silhouette(tmp_path, examples_dir):
    """Tachyon's own fisheye.dat (a 6.2 × 2.2 rad panorama of spheres over a plane) at
    96×96: coverage against the faithful engine's."""
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.parser import parse
    from tachyon2mi.render import render
    text = (examples_dir / "fisheye.dat").read_text().replace("RESOLUTION 512 512", "RESOLUTION 96 96")
    p = _write(tmp_path, text)
    ref = render(parse(p), RenderOptions(spp=1)).alpha
    _, _, aov = _hits(p, sensor="tachyon")
    diff = np.abs(aov[..., 0] - ref)
    assert 1000 < ref.sum() < ref.size - 500
    # measured: 0 pixels of 9216 (the plane's horizon error, docs/native.md, stays sub-pixel)
    assert diff.sum() <= 3, diff.sum()


FISH = scene_text(SIL, res=(48, 36), cam="CENTER 0.3 0.2 -3 VIEWDIR 0 0 1 UPDIR 0.1 1 0",
                  proj="PROJECTION FISHEYE", extra="BACKGROUND 0.2 0.3 0.4\nLIGHT CENTER 4 4 -6 RAD 0 COLOR 1 1 1")


def test_sensor_option_is_opt_in(tmp_path):
    """The default scene keeps to Mitsuba's own sensors (nearest one, with a warning);
    ``sensor="tachyon"`` names the registered one and lists it among the scene's plugins."""
    from tachyon2mi.errors import WarningSink
    from tachyon2mi.native import build
    from tachyon2mi.parser import parse
    p = _write(tmp_path, FISH)
    sink = WarningSink()
    b = build(parse(p), warn=sink.warn)
    assert b.sensor["type"] == "perspective" and "tachyon_camera" not in b.plugins
    assert any("FISHEYE" in str(w) and "sensor='tachyon'" in str(w) for w in sink.items)
    b = build(p, sensor="tachyon")
    assert b.sensor["type"] == "tachyon_camera" and "tachyon_camera" in b.plugins
    assert b.nearest_builtin("sensor")["type"] == "perspective"
    with pytest.raises(Exception, match="sensor"):
        build(p, sensor="nope")


def test_cli_sensor_option(tmp_path, capsys):
    """``--sensor tachyon`` draws the fisheye with the registered sensor (no nearest-sensor
    warning), the default warns and names the option, and ``--sensor`` needs the native engine."""
    from tachyon2mi.cli import main
    p = _write(tmp_path, FISH)
    assert main([str(p), "--engine", "mitsuba", "--integrator", "direct", "--spp", "2", "--no-server",
                 "-o", str(tmp_path / "reg.png"), "--sensor", "tachyon"]) == 0
    assert "sensor='tachyon'" not in capsys.readouterr().err
    assert main([str(p), "--engine", "mitsuba", "--integrator", "direct", "--spp", "2", "--no-server",
                 "-o", str(tmp_path / "near.png")]) == 0
    assert "sensor='tachyon'" in capsys.readouterr().err
    assert (tmp_path / "reg.png").stat().st_size > 100 and (tmp_path / "near.png").stat().st_size > 100
    assert main([str(p), "--sensor", "tachyon", "-o", str(tmp_path / "x.png")]) == 2
    assert "needs --engine mitsuba" in capsys.readouterr().err and not (tmp_path / "x.png").exists()
    assert main([str(p), "--engine", "mitsuba", "--sensor", "nope"]) == 2


def test_export_names_the_registered_sensor(tmp_path):
    """The XML names ``tachyon_camera`` and says what to import; it renders (mi.load_file)
    to the in-process image; the .builtin.xml beside it has only built-ins."""
    from tachyon2mi.errors import WarningSink
    from tachyon2mi.native import build, sensors
    from tachyon2mi.native.export import export
    p = _write(tmp_path, FISH)
    sink = WarningSink()
    b = build(p, sensor="tachyon")
    export(b, str(tmp_path / "f.xml"), warn=sink.warn)
    text = (tmp_path / "f.xml").read_text()
    assert 'type="tachyon_camera"' in text and '"projection" value="fisheye"' in text
    assert "import tachyon2mi.native.sensors as s; s.register()" in text.split("<scene")[0]
    builtin = (tmp_path / "f.builtin.xml").read_text()
    assert "tachyon_" not in builtin and '<sensor type="perspective"' in builtin
    assert any("tachyon_camera" in str(w) for w in sink.items)
    sensors.register()
    a = np.array(mi.render(mi.load_dict(b.load_dict()), spp=8, seed=3))
    c = np.array(mi.render(mi.load_file(str(tmp_path / "f.xml")), spp=8, seed=3))
    assert a.shape == c.shape and np.abs(a - c).mean() <= 1 / 255
    mi.load_file(str(tmp_path / "f.builtin.xml"))


@pytest.mark.parametrize("integrator", ["path", "direct", "prb", "direct_projective", "prb_projective"])
def test_integrators_render_through_the_registered_sensor(tmp_path, integrator):
    """Mitsuba's integrators (the gradient ones included) render the fisheye scene: the
    image is finite, its coverage is the faithful engine's, and a reflectance gradient
    flows back through the Python sensor."""
    import drjit as dr
    from tachyon2mi.native import build
    p = _write(tmp_path, FISH)
    b = build(p, sensor="tachyon")
    s = mi.load_dict(b.load_dict({"type": integrator}))
    params = mi.traverse(s)
    key = next(k for k in params.keys() if k.endswith("reflectance.value"))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(s, params, spp=4, seed=1)
    a = np.array(img)
    assert np.isfinite(a).all() and a[..., :3].mean() > 0.01
    dr.backward(dr.mean(img[..., :3], axis=None))
    g = np.array(dr.grad(params[key]))
    assert np.isfinite(g).all() and np.abs(g).sum() > 0


def test_pinhole_kind_carries_position_gradients():
    """Mitsuba's projective integrators take the primary-visibility Jacobian through
    ``projection_transform()``: for the pinhole kind it maps a point to the film position
    ``sample_direction`` gives, and a sphere-centre gradient comes out finite and non-zero
    (its agreement with differences is measured in docs/native-sensors.md); the fisheye
    kind has no projective transform and says so."""
    import drjit as dr
    from tachyon2mi.native import camera as cm
    from tachyon2mi.native import sensors
    sensors.register()
    s = _scene(*KINDS["aspectratio"])
    d = dict(cm.registered_dict(s, W, H), film={"type": "hdrfilm", "width": W, "height": H,
                                                 "pixel_format": "rgb", "sample_border": True})
    sen = mi.load_dict(d)
    rng = np.random.default_rng(3)
    pts = np.asarray(s.camera.center) + rng.uniform(-1, 1, (50, 3)) + [0, 0, 6]
    it = mi.Interaction3f()
    it.p = mi.Point3f(*[mi.Float(pts[:, k]) for k in range(3)])
    ds, w = sen.sample_direction(it, mi.Point2f(0.5, 0.5))
    q = sen.projection_transform() @ (sen.world_transform().inverse() @ it.p)
    ok = np.array(ds.pdf) > 0
    assert ok.sum() > 10
    uv = np.array(ds.uv) / np.array([[W], [H]])
    assert np.abs(np.array([q.x, q.y])[:, ok] - uv[:, ok]).max() < 1e-5
    T = mi.ScalarTransform4f
    sc = mi.load_dict({"type": "scene", "sensor": d, "integrator": {"type": "direct_projective"},
                       "s": {"type": "sphere", "to_world": T().translate([float(v) for v in np.asarray(s.camera.center) + [0.2, -0.3, 5]]),
                             "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.1, 0.1, 0.1]}}},
                       "e": {"type": "constant"}})
    p = mi.traverse(sc)
    x = mi.Float(0.0)
    dr.enable_grad(x)
    c0 = [float(v) for v in np.asarray(s.camera.center) + [0.2, -0.3, 5]]
    p["s.to_world"] = mi.Transform4f().translate(mi.Vector3f(c0[0] + x, c0[1], c0[2]))
    p.update()
    img = mi.render(sc, p, spp=16, seed=0)
    dr.backward(dr.sum(img * mi.TensorXf(np.linspace(0.5, 1.5, W, dtype=np.float32)[None, :, None]
                                        * np.ones((H, W, 3), np.float32)), axis=None))
    g = float(np.array(dr.grad(x)).ravel()[0])
    assert np.isfinite(g) and abs(g) > 0
    fish = mi.load_dict(dict(cm.registered_dict(_scene(*KINDS["fisheye"]), W, H),
                             film={"type": "hdrfilm", "width": W, "height": H}))
    with pytest.raises(Exception, match="projective transform"):
        fish.projection_transform()


# camera.* keys through ts.params: (PROJECTION ..., after the frame, ASPECTRATIO, ANTIALIASING,
# load options); each must give the sensor a scene written with the changed camera gets
POSE_A = ("0.3 0.7 -5", "0.1 -0.2 1", "0.2 1 0", 1.0)
POSE_B = ("-0.4 1.2 -4.5", "-0.15 -0.3 1", "-0.1 1 0.2", 1.6)
DOF = "PROJECTION PERSPECTIVE_DOF FOCALLENGTH 1 APERTURE 0.3"
SCALED = {"sphere_shapes": "curve", "world_scale": 8.0}
CAMERA_KEY_CASES = {
    "perspective": ("", "", 1, 0, {}, "perspective"),
    "perspective, off-centre frustum": ("", "FRUSTUM -0.2 0.6 -0.1 0.5", 1, 0, {}, "perspective"),
    "thinlens": (DOF, "", 1, 4, {}, "thinlens"),
    "thinlens, world scale 8": (DOF, "", 1, 4, SCALED, "thinlens"),
    "orthographic": ("PROJECTION ORTHOGRAPHIC", "", 2, 0, {}, "orthographic"),
    "orthographic, off-centre frustum": ("PROJECTION ORTHOGRAPHIC", "FRUSTUM -1 3 -0.5 2", 1, 0, {}, "orthographic"),
    "orthographic, world scale 8": ("PROJECTION ORTHOGRAPHIC", "FRUSTUM -1 3 -0.5 2", 1, 0, SCALED, "orthographic"),
    "tachyon_camera fisheye": ("PROJECTION FISHEYE", "", 1, 0, {"sensor": "tachyon"}, "tachyon_camera"),
    "tachyon_camera aspectratio": ("", "", 1.7, 0, {"sensor": "tachyon"}, "tachyon_camera"),
    "tachyon_camera dof, world scale 8": (DOF, "", 1.3, 4, {"sensor": "tachyon", **SCALED}, "tachyon_camera"),
}


def _pose_text(pose, proj, after, aspect, aa):
    c, v, u, z = pose
    return f"""BEGIN_SCENE RESOLUTION {W} {H}
CAMERA {proj} ZOOM {z} ASPECTRATIO {aspect} ANTIALIASING {aa} RAYDEPTH 4
 CENTER {c} VIEWDIR {v} UPDIR {u} {after}
END_CAMERA
LIGHT CENTER 2 3 -4 RAD 0 COLOR 1 1 1
SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 0.5 0.2 TEXFUNC 0
SPHERE CENTER 0.8 0.6 -1 RAD 0.3 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.2 0.5 1 TEXFUNC 0
END_SCENE
"""


def _scene_rays(ts, aperture=(0.3, 0.7)):
    sen = ts.scene.sensors()[0]
    pix = np.arange(W * H)
    u = mi.Point2f((pix % W + 0.5) / W, (pix // W + 0.5) / H)
    a = mi.Point2f(np.full(W * H, aperture[0]), np.full(W * H, aperture[1]))
    ray, _ = sen.sample_ray(0.0, 0.5, u, a)
    return _rows(ray.o), _rows(ray.d)


@pytest.mark.parametrize("case", list(CAMERA_KEY_CASES))
def test_camera_keys_give_the_sensor_of_the_changed_camera(tmp_path, case):
    """camera.center|viewdir|updir|zoom set through ts.params + update() give the sensor the
    compiler builds from a scene file with that camera: the same rays (pixel centres, an
    off-centre lens sample) and the same image, for every sensor kind (the orthographic
    window and off-centre shift, the thin lens's aperture, tachyon_camera's window and lens
    follow ZOOM; in a scaled world too)."""
    import tachyon2mi
    proj, after, aspect, aa, opts, kind = CAMERA_KEY_CASES[case]
    a = _write(tmp_path, _pose_text(POSE_A, proj, after, aspect, aa), "a.dat")
    b = _write(tmp_path, _pose_text(POSE_B, proj, after, aspect, aa), "b.dat")
    ts = tachyon2mi.load(a, engine="mitsuba", **opts)
    ref = tachyon2mi.load(b, engine="mitsuba", **opts)
    assert ts.built.sensor["type"] == ref.built.sensor["type"] == kind
    assert ts.built.world_scale == ref.built.world_scale == (8.0 if "world_scale" in opts else 1.0)
    o0, d0 = _scene_rays(ts)
    vec = lambda s: [float(x) for x in s.split()]
    p = ts.params
    p["camera.center"] = mi.Point3f(*vec(POSE_B[0]))
    p["camera.viewdir"] = mi.Vector3f(*vec(POSE_B[1]))
    p["camera.updir"] = mi.Vector3f(*vec(POSE_B[2]))
    p["camera.zoom"] = mi.Float(POSE_B[3])
    p.update()
    o, d = _scene_rays(ts)
    o1, d1 = _scene_rays(ref)
    assert np.abs(d - d0).max() > 0.1                        # the camera did move
    scale = max(1.0, np.abs(o1).max())
    # measured: identical (0.0) in every case
    assert np.abs(o - o1).max() < 1e-6 * scale, np.abs(o - o1).max()
    assert np.abs(d - d1).max() < 1e-6, np.abs(d - d1).max()
    img = np.array(ts.render(spp=2, seed=3))
    want = np.array(ref.render(spp=2, seed=3))
    assert np.abs(img - want).max() < 1e-5, np.abs(img - want).max()
