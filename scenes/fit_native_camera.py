"""Recover a camera position from a target image (native engine), by the documented
workaround: Mitsuba 3.9.1's ``sensor.to_world`` is not differentiable (AD through
``camera.center`` gives no gradient, docs/native.md), so the gradient of the image loss is
taken by central differences with common random numbers (the same seed on both sides of
each step, ``direct`` integrator), and Adam follows it with a step that decays by 5 % an iteration.

Run as ``python scenes/fit_native_camera.py [--iters N] [--spp N] [--res W H]``. The camera
starts 0.4 units (≈ 9 % of the scene's extent) away from the target's; the goal is an error
below 1 % of the extent (the bounding-box diagonal of the objects, 4.5 here).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

SCENE = """BEGIN_SCENE
RESOLUTION {w} {h}
CAMERA
 ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 3
 CENTER 0 2.5 -5 VIEWDIR 0 -0.45 1 UPDIR 0 1 0
END_CAMERA
DIRECTIONAL_LIGHT DIRECTION -0.3 -1 0.25 COLOR 1 1 1
BACKGROUND 0.2 0.2 0.2
PLANE CENTER 0 -1 0 NORMAL 0 1 0 TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0
SPHERE CENTER 0 0 0.5 RAD 0.6 TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.9 0.3 0.2 TEXFUNC 0
SPHERE CENTER 1.4 -0.5 1.2 RAD 0.5 TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.2 0.8 0.3 TEXFUNC 0
FCYLINDER BASE -1.5 -1 0 APEX -1.5 1 0.5 RAD 0.3 TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.2 0.4 0.9 TEXFUNC 0
END_SCENE
"""
TRUE = np.array([0.0, 2.5, -5.0])
START = TRUE + np.array([0.3, -0.2, 0.18])


def fit(iters=60, spp=8, res=(48, 36), lr=0.05, h=0.02, decay=0.95, verbose=True):
    import mitsuba as mi
    import tachyon2mi
    ts = tachyon2mi.load_string(SCENE.format(w=res[0], h=res[1]), engine="mitsuba")
    lo, hi = ts.model.bounding_box()
    extent = float(np.linalg.norm(hi - lo))
    p = ts.params
    integ = {"type": "direct"}
    target = ts.numpy(ts.render(spp=64, seed=999, integrator=integ))

    def loss(c, seed):
        p["camera.center"] = mi.Point3f(*[float(x) for x in c])
        p.update()
        return float(np.mean((ts.numpy(ts.render(spp=spp, seed=seed, integrator=integ)) - target) ** 2))

    c = START.astype(np.float64).copy()
    m = np.zeros(3)
    v = np.zeros(3)
    t0 = time.perf_counter()
    for it in range(iters):
        g = np.zeros(3)
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            g[k] = (loss(c + e, it) - loss(c - e, it)) / (2 * h)
        m = 0.9 * m + 0.1 * g
        v = 0.999 * v + 0.001 * g * g
        mh, vh = m / (1 - 0.9 ** (it + 1)), v / (1 - 0.999 ** (it + 1))
        c = c - lr * decay ** it * mh / (np.sqrt(vh) + 1e-12)     # a decaying step damps Adam's swing
        if verbose:
            print(f"{it:3d} centre {c.round(4)} error {np.linalg.norm(c - TRUE) / extent * 100:.2f} % of the extent",
                  flush=True)
    return c, float(np.linalg.norm(c - TRUE) / extent), time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=60)
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--res", type=int, nargs=2, default=(48, 36))
    a = ap.parse_args(argv)
    c, rel, secs = fit(a.iters, a.spp, tuple(a.res))
    print(f"recovered {c.round(4)} (true {TRUE}); error {rel * 100:.2f} % of the extent; {secs:.0f} s")
    return 0 if rel < 0.01 else 1


if __name__ == "__main__":
    raise SystemExit(main())
