"""tachyon2mi.load / TachyonScene: keys, writes, refusals, and an optimisation."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mitsuba")

SCENE = Path(__file__).resolve().parent.parent / "scenes" / "fit_three.dat"


@pytest.fixture(scope="module")
def ts():
    import tachyon2mi
    return tachyon2mi.load(SCENE, spp=1, resolution=(48, 36))


def test_param_names_kinds(ts):
    info = {i.key: i for i in ts.param_names()}
    assert info["texture.red.color"].gradient == "exact"
    assert info["light.0.position"].gradient == "biased"
    assert info["light.2.direction"].gradient == "biased"
    assert info["camera.center"].gradient == "refused"
    assert info["spheres.radius"].gradient == "refused"
    assert {"fog.density", "fog.color", "background"} <= set(info)
    assert any(i.kind == "mitsuba" for i in ts.param_names(include_mitsuba=True))


def test_write_read_and_rerender(ts):
    import mitsuba as mi
    p = ts.params
    a = ts.numpy(ts.render())
    old = np.array(p["texture.red.color"]).ravel()
    assert np.allclose(old, [0.9, 0.15, 0.1], atol=1e-6)
    p["texture.red.color"] = mi.Color3f(0.1, 0.9, 0.1)
    p.update()
    assert np.allclose(np.array(p["texture.red.color"]).ravel(), [0.1, 0.9, 0.1], atol=1e-6)
    b = ts.numpy(ts.render())
    assert np.abs(b - a).max() > 0.1
    p["texture.red.color"] = mi.Color3f(*[float(x) for x in old])
    p.update()
    assert np.abs(ts.numpy(ts.render()) - a).max() < 1e-6


@pytest.mark.parametrize("key", ["camera.center", "camera.zoom", "spheres.center", "spheres.radius"])
def test_refused_keys_raise(ts, key):
    from tachyon2mi.api import UnsupportedParameter
    with pytest.raises(UnsupportedParameter, match="refused"):
        ts.params[key]
    with pytest.raises(UnsupportedParameter):
        ts.params[key] = 1.0


def test_optimisation_recovers_parameters():
    import sys
    sys.path.insert(0, str(SCENE.parent))
    import fit_texture
    start = {"texture.red.color": (0.5, 0.5, 0.5), "texture.green.color": (0.6, 0.4, 0.6),
             "texture.mirror.color": (0.6, 0.6, 0.4), "texture.mirror.specular": 0.1,
             "light.0.color": (0.4, 0.5, 0.6)}
    ts, truth, fitted, losses, _ = fit_texture.fit(start, iters=100, lr=0.03, resolution=(48, 36),
                                                   verbose=False)
    assert losses[0] / losses[-1] >= 100, (losses[0], losses[-1])
    for k in truth:
        err = np.max(np.abs(fitted[k] - truth[k]) / np.abs(truth[k]))
        assert err < 0.02, (k, truth[k], fitted[k])


def test_a_texture_made_transparent_or_reflective_later_spawns_its_children():
    """A level spawns only the children some texture can take (no straight-through branch
    while every texture is opaque, no mirror one while none reflects); the table is read
    again at every render, so making a texture transparent or reflective through the API
    gives the image of a scene written that way."""
    import tachyon2mi
    base = """BEGIN_SCENE
RESOLUTION 40 30
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 4
  CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.3 0.2 0.1
LIGHT CENTER 2 3 -4 RAD 0.05 COLOR 1 1 1
TEXDEF front AMBIENT 0.1 DIFFUSE 0.7 SPECULAR {spec} OPACITY {opac} COLOR 0.9 0.2 0.2 TEXFUNC 0
TEXDEF back AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0 OPACITY 1 COLOR 0.2 0.9 0.2 TEXFUNC 0
SPHERE CENTER 0 0 0 RAD 1 front
SPHERE CENTER 0.5 0.4 3 RAD 1.5 back
SPHERE CENTER -1.5 0 -1.5 RAD 0.5 back
END_SCENE
"""
    ts = tachyon2mi.load_string(base.format(spec=0, opac=1))
    plain = ts.numpy(ts.render())
    ts.params["texture.front.opacity"] = 0.4
    ts.params["texture.front.specular"] = 0.5
    ts.params.update()
    got = ts.numpy(ts.render())
    want_ts = tachyon2mi.load_string(base.format(spec=0.5, opac=0.4))
    want = want_ts.numpy(want_ts.render())
    assert np.abs(got - plain).max() > 0.1
    assert np.abs(got - want).max() < 1e-6
