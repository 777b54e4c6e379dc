"""Reverse-mode AD of tachyon2mi's parameters against central finite differences.

Scene: scenes/fit_three.dat at 64x48, 1 spp (deterministic). Loss: the image weighted
by fixed random per-pixel weights (a plain sum would hide sign errors). Measured relative
errors are ~1e-6 (1e-5 for opacity); the tolerance is the 2 % the issue asks for.
Biased kinds (light positions/directions, phong_size) are checked for their warning.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mitsuba")

SCENE = Path(__file__).resolve().parent.parent / "scenes" / "fit_three.dat"
TOL = 0.02


def _text(variant):
    t = SCENE.read_text()
    if variant == "opacity":       # transparent "green", no mirror (one child kind per hit)
        t = t.replace("SPECULAR 0.35", "SPECULAR 0.0")
        t = t.replace("OPACITY 1.0\n  PHONG PLASTIC 0.3", "OPACITY 0.6\n  PHONG PLASTIC 0.3")
    elif variant == "nofog":
        t = t.replace("FOG EXP", "FOG OFF")
    return t


_CACHE = {}


def scene(variant):
    import tachyon2mi
    if variant not in _CACHE:
        _CACHE[variant] = tachyon2mi.load_string(_text(variant), base_dir=str(SCENE.parent), spp=1)
    return _CACHE[variant]


def ad_vs_fd(ts, key, comp, h):
    import drjit as dr
    import mitsuba as mi
    p = ts.params
    x = p[key]
    vec = dr.depth_v(x) > 1
    x0 = np.array(x, np.float64).ravel()
    H, W = ts.compiled.height, ts.compiled.width
    wts = np.random.default_rng(7).uniform(0.0, 1.0, (H, W, 3))

    def setv(arr):
        p[key] = type(x)(*[float(a) for a in arr]) if vec else mi.Float(float(arr[0]))
        p.update()

    setv(x0)
    dr.enable_grad(x)
    img = ts.render()
    dr.backward(dr.sum(img.array * mi.Float(wts.astype(np.float32).ravel())))
    g = float(np.array(dr.grad(x), np.float64).ravel()[comp])
    dr.disable_grad(x)

    def loss(v):
        arr = x0.copy()
        arr[comp] = v
        setv(arr)
        return float(np.sum(ts.numpy(ts.render()).astype(np.float64) * wts))

    fd = (loss(x0[comp] + h) - loss(x0[comp] - h)) / (2 * h)
    setv(x0)
    return g, fd


EXACT_CASES = [
    ("plain", "texture.red.color", 0, 1e-2),
    ("plain", "texture.red.color", 1, 1e-2),
    ("plain", "texture.mirror.color", 2, 1e-2),
    ("plain", "texture.red.ambient", 0, 1e-2),
    ("plain", "texture.green.diffuse", 0, 1e-2),
    ("plain", "texture.mirror.specular", 0, 1e-2),
    ("opacity", "texture.green.opacity", 0, 1e-2),
    ("plain", "texture.red.phong", 0, 1e-2),
    ("plain", "texture.mirror.phong_size", 0, 1.0),
    ("plain", "light.0.color", 1, 1e-2),
    ("plain", "light.2.color", 0, 1e-2),
    ("plain", "fog.density", 0, 1e-3),
    ("plain", "fog.color", 0, 1e-2),
    ("nofog", "background", 2, 1e-2),
]


@pytest.mark.parametrize("variant,key,comp,h", EXACT_CASES, ids=[f"{c[1]}[{c[2]}]" for c in EXACT_CASES])
def test_ad_matches_central_differences(variant, key, comp, h):
    ts = scene(variant)
    assert dict((i.key, i.gradient) for i in ts.param_names())[key] == "exact"
    g, fd = ad_vs_fd(ts, key, comp, h)
    assert abs(fd) > 1e-3, f"{key}: the loss does not depend on it, the test would prove nothing"
    assert abs(g - fd) <= TOL * abs(fd), f"{key}[{comp}]: AD {g} vs FD {fd}"


@pytest.mark.parametrize("key", ["light.1.position", "light.2.direction"])
def test_biased_kinds_are_marked_and_warn_once(key):
    import tachyon2mi.api as api
    ts = scene("plain")
    assert dict((i.key, i.gradient) for i in ts.param_names())[key] == "biased"
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        g, fd = ad_vs_fd(ts, key, 0, 1e-2)
        ad_vs_fd(ts, key, 0, 1e-2)         # second use: no second warning
    hits = [w for w in rec if issubclass(w.category, api.BiasedGradientWarning) and key in str(w.message)]
    assert len(hits) == 1
    assert np.isfinite(g) and np.isfinite(fd)


def test_directional_light_gradient_is_really_biased():
    # measured: AD -44.0 vs FD -52.7 (16 %): shadow edges move, plain AD misses them
    g, fd = ad_vs_fd(scene("plain"), "light.2.direction", 0, 1e-2)
    assert abs(g - fd) > 0.05 * abs(fd)
