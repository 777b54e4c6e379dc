"""Recover a sphere's position from a target image with the native engine's gradients.

Run as ``python scenes/fit_native_sphere.py [--iters N] [--spp N] [--res W H]``. The scene
(:data:`SCENE`: a floor, a sphere of radius 0.6 and a point light, built with
``gradients=True`` so the light is a small area emitter and its shadow edge has a boundary
term) is rendered once as the target; the sphere then starts 0.5 units (83 % of its radius)
away and ``sphere.0.center`` is fitted by Adam (step 0.05, decaying 7 % an iteration) through ``direct_projective``
(``--integrator prb_projective`` for the other; the light is direct here). Prints the loss and the position error
per iteration, and at the end the error in units of the radius (the goal is < 1 %).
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
LIGHT CENTER 1.5 4 -1 RAD 0 COLOR 1 1 1
BACKGROUND 0.3 0.3 0.3
PLANE CENTER 0 -1 0 NORMAL 0 1 0 TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0
SPHERE CENTER 0 0 0.5 RAD 0.6 TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.9 0.3 0.2 TEXFUNC 0
END_SCENE
"""
TRUE = np.array([0.0, 0.0, 0.5])
START = np.array([0.35, 0.25, 0.8])
RADIUS = 0.6


def fit(iters=30, spp=8, res=(32, 24), lr=0.05, integrator="direct_projective", verbose=True):
    import drjit as dr
    import mitsuba as mi
    import tachyon2mi
    ts = tachyon2mi.load_string(SCENE.format(w=res[0], h=res[1]), engine="mitsuba", gradients=True,
                                background="emitter")
    p = ts.params
    target = mi.TensorXf(ts.numpy(ts.render(spp=256, seed=12345, integrator={"type": "direct"})))
    p["sphere.0.center"] = mi.Point3f(*[float(x) for x in START])
    p.update()
    opt = mi.ad.Adam(lr=lr)
    opt["c"] = mi.Point3f(*[float(x) for x in START])
    t0 = time.perf_counter()
    for it in range(iters):
        p["sphere.0.center"] = opt["c"]
        p.update()
        img = ts.render(spp=spp, seed=it, integrator={"type": integrator})
        loss = dr.mean(dr.square(img - target), axis=None)
        dr.backward(loss)
        opt.step()
        opt.set_learning_rate(lr * 0.93 ** (it + 1))     # a decaying step settles Adam
        c = np.array(opt["c"]).ravel()
        err = float(np.linalg.norm(c - TRUE))
        if verbose:
            print(f"{it:3d} loss {float(np.asarray(loss).ravel()[0]):.6f} centre {c.round(4)} "
                  f"error {err / RADIUS * 100:.2f} % of r", flush=True)
    c = np.array(opt["c"]).ravel()
    return c, float(np.linalg.norm(c - TRUE)) / RADIUS, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--res", type=int, nargs=2, default=(32, 24))
    ap.add_argument("--integrator", default="direct_projective")
    a = ap.parse_args(argv)
    c, rel, secs = fit(a.iters, a.spp, tuple(a.res), integrator=a.integrator)
    print(f"recovered {c.round(4)} (true {TRUE}); error {rel * 100:.2f} % of the radius; {secs:.0f} s")
    return 0 if rel < 0.01 else 1


if __name__ == "__main__":
    raise SystemExit(main())
