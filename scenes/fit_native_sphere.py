"""Recover a sphere's position from a target image with the native engine's gradients.

Run as ``python scenes/fit_native_sphere.py [--iters N] [--spp N] [--res W H] [--loss K]``.
The scene is :mod:`tachyon2mi.bench.gradient_scene` (a floor, a sphere of radius 0.6, a
triangle, a point light, a grey BACKGROUND as an emitter), built with ``gradients=True`` so
the light is a small area emitter and the sphere's shadow edge has a boundary term. It is
rendered once as the target (``direct``, 1024 spp); the sphere then starts 0.5 units (83 %
of its radius) away and ``sphere.0.center`` is fitted by Adam through ``direct_projective``
(``sppc`` = ``--spp``, a quarter of that for the visibility terms, octree guiding) with
momentum ``--beta1`` 0.5 (Adam's usual 0.9 overshoots and then wanders on the noise), the
step decaying geometrically from ``--lr`` to ``--decay`` (a tenth) of it; the answer is
the mean of the iterates of the last quarter.

The loss (``--loss product``, the default) is mean((I1 - T)(I2 - T)) with I2 a second,
independent ``direct`` render (a primal one, no AD) at the same spp:
:func:`tachyon2mi.bench.native_gradients.product_loss`. Its gradient is unbiased for the
noise-free squared error's; ``--loss mse`` (one render's squared error) adds the gradient
of the pixel variance, which moves the minimum. Prints the loss and the position error per
iteration, and at the end the error in units of the radius (the goal is < 1 %; the exit
status is 1 when it is missed).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from tachyon2mi.bench import gradient_scene as GS  # noqa: E402

TRUE = GS.SPHERE_CENTER
START = TRUE + np.array([0.35, 0.25, 0.3])
RADIUS = GS.RADIUS


SEED2 = 1 << 20      # seeds of the second, independent renders (the AD ones count from 0)


def independent_render(ts, spp, seed):
    """A primal render (``direct``, no AD graph) independent of the differentiated one."""
    import drjit as dr
    with dr.suspend_grad():
        return dr.detach(ts.render(spp=spp, seed=seed, integrator={"type": "direct"}))


def fit(iters=40, spp=64, res=(48, 36), lr=0.05, integrator="direct_projective", verbose=True,
        loss_kind="product", decay=0.1, beta1=0.5):
    import drjit as dr
    import mitsuba as mi
    from tachyon2mi.bench.native_gradients import integrator_dict, product_loss, render_ad
    ts = GS.load(res, "point", background=0.3, background_mode="emitter")
    p = ts.params
    target = mi.TensorXf(ts.numpy(ts.render(spp=1024, seed=12345, integrator={"type": "direct"})))
    integ = integrator_dict(integrator, spp, 0.25)
    opt = mi.ad.Adam(lr=lr, beta_1=beta1)
    opt["c"] = mi.Point3f(*[float(x) for x in START])
    t0 = time.perf_counter()
    tail = []
    for it in range(iters):
        p["sphere.0.center"] = opt["c"]
        p.update()
        img = render_ad(ts, integ, it)
        if loss_kind == "mse":
            loss = dr.mean(dr.square(img - target), axis=None)
            dr.backward(loss)
        else:
            loss = product_loss(img, independent_render(ts, spp, SEED2 + it), target)
        opt.step()
        opt.set_learning_rate(lr * decay ** ((it + 1) / iters))     # a decaying step settles Adam
        c = np.array(opt["c"]).ravel()
        if it >= iters - max(1, iters // 4):
            tail.append(c)
        if verbose:
            print(f"{it:3d} loss {float(np.asarray(loss).ravel()[0]):.6f} centre {c.round(4)} "
                  f"error {np.linalg.norm(c - TRUE) / RADIUS * 100:.2f} % of r", flush=True)
    c = np.mean(tail, axis=0)
    return c, float(np.linalg.norm(c - TRUE)) / RADIUS, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=40)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--res", type=int, nargs=2, default=(48, 36))
    ap.add_argument("--lr", type=float, default=0.05)
    ap.add_argument("--integrator", default="direct_projective")
    ap.add_argument("--loss", choices=("product", "mse"), default="product",
                    help="product: mean((I1-T)(I2-T)) of two independent renders; mse: mean((I-T)^2)")
    ap.add_argument("--decay", type=float, default=0.1, help="final step as a fraction of --lr")
    ap.add_argument("--beta1", type=float, default=0.5, help="Adam's momentum")
    a = ap.parse_args(argv)
    c, rel, secs = fit(a.iters, a.spp, tuple(a.res), a.lr, integrator=a.integrator, loss_kind=a.loss,
                       decay=a.decay, beta1=a.beta1)
    print(f"recovered {c.round(4)} (true {TRUE}); error {rel * 100:.2f} % of the radius; {secs:.0f} s")
    return 0 if rel < 0.01 else 1


if __name__ == "__main__":
    raise SystemExit(main())
