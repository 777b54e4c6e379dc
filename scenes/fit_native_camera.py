"""Recover a camera position from a target image (native engine).

Run as ``python scenes/fit_native_camera.py [--iters N] [--spp N] [--res W H] [--method fd|shift]``.
The scene is :mod:`tachyon2mi.bench.gradient_scene` with its second sphere and cylinder, a
directional light and a grey BACKGROUND. Mitsuba 3.9.1's ``sensor.to_world`` is not
differentiable (AD through ``camera.center`` gives no gradient, docs/native_gradients.md), so:

* ``--method fd`` (default, the documented workaround): the gradient of the image loss is
  taken by central differences with common random numbers (the same seed on both sides of
  each step, ``direct`` integrator);
* ``--method shift``: by AD, moving the world by −t instead of the camera
  (:class:`tachyon2mi.native.world_shift.WorldShift`, ``direct_projective``, the scene built
  with ``gradients=True``).

Adam follows the gradient with a step that decays by 5 % an iteration. The camera starts
0.4 units (≈ 9 % of the scene's extent) away from the target's; the goal is an error below
1 % of the extent (the bounding-box diagonal of the objects); the exit status is 1 when it
is missed.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from tachyon2mi.bench import gradient_scene as GS  # noqa: E402

TRUE = GS.CAMERA_CENTER
START = TRUE + np.array([0.3, -0.2, 0.18])
EXTRAS = ("sphere2", "cylinder")


def fit(iters=60, spp=8, res=(48, 36), lr=0.05, h=0.02, decay=0.95, method="fd", verbose=True):
    import drjit as dr
    import mitsuba as mi
    ts = GS.load(res, "directional", gradients=(method == "shift"), background_mode="emitter",
                 extras=EXTRAS, background=0.2)
    lo, hi = ts.model.bounding_box()
    extent = float(np.linalg.norm(hi - lo))
    p = ts.params
    integ = {"type": "direct"}
    target = ts.numpy(ts.render(spp=256, seed=999, integrator=integ))

    def loss(c, seed):
        p["camera.center"] = mi.Point3f(*[float(x) for x in c])
        p.update()
        return float(np.mean((ts.numpy(ts.render(spp=spp, seed=seed, integrator=integ)) - target) ** 2))

    if method == "shift":
        from tachyon2mi.bench.native_gradients import integrator_dict, render_ad
        from tachyon2mi.native.world_shift import WorldShift
        shift = WorldShift(ts)
        ad_integ = integrator_dict("direct_projective", spp, 1.0)
        tgt = mi.TensorXf(target)

        def gradient(c, seed):
            p["camera.center"] = mi.Point3f(*[float(x) for x in c])
            p.update()
            t = mi.Vector3f(0.0)
            dr.enable_grad(t)
            shift.apply(t)
            dr.backward(dr.mean(dr.square(render_ad(ts, ad_integ, seed) - tgt), axis=None))
            g = np.array(dr.grad(t)).ravel()
            shift.apply(None)
            return g
    else:
        def gradient(c, seed):
            g = np.zeros(3)
            for k in range(3):
                e = np.zeros(3)
                e[k] = h
                g[k] = (loss(c + e, seed) - loss(c - e, seed)) / (2 * h)
            return g

    c = START.astype(np.float64).copy()
    m = np.zeros(3)
    v = np.zeros(3)
    t0 = time.perf_counter()
    for it in range(iters):
        g = gradient(c, it)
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
    ap.add_argument("--method", choices=("fd", "shift"), default="fd")
    a = ap.parse_args(argv)
    c, rel, secs = fit(a.iters, a.spp, tuple(a.res), method=a.method)
    print(f"recovered {c.round(4)} (true {TRUE}); error {rel * 100:.2f} % of the extent; {secs:.0f} s")
    return 0 if rel < 0.01 else 1


if __name__ == "__main__":
    raise SystemExit(main())
