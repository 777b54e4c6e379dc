"""Recover texture colours, diffuse/specular weights and a light colour from a target image.

Run as ``python scenes/fit_texture.py [--iters N] [--out DIR]``. The target is rendered
from ``fit_three.dat`` with the file's values; the fit starts from other values and uses
Adam on an L2 image loss through tachyon2mi's differentiable API. It prints the loss per
iteration, the recovered values, and writes ``fit_texture.png`` (before | target | after)
and, when matplotlib is installed, ``fit_texture_loss.png``.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import numpy as np  # noqa: E402

import tachyon2mi  # noqa: E402

# key -> wrong starting value (the target uses the values in fit_three.dat)
START = {
    "texture.red.color": (0.5, 0.5, 0.5),
    "texture.green.color": (0.6, 0.4, 0.6),
    "texture.mirror.color": (0.6, 0.6, 0.4),
    "texture.red.diffuse": 0.4,
    "texture.green.diffuse": 0.9,
    "texture.mirror.specular": 0.1,
    "light.0.color": (0.4, 0.5, 0.6),
}


def _value(v):
    return np.array(v, np.float64).ravel()


def fit(start=START, iters=300, lr=0.02, resolution=(64, 48), verbose=True, log=print):
    """Fit ``start``'s keys; returns (ts, truth, fitted, losses, images)."""
    import drjit as dr
    import mitsuba as mi
    ts = tachyon2mi.load(os.path.join(HERE, "fit_three.dat"), spp=1, resolution=resolution)
    p = ts.params
    truth = {k: _value(p[k]) for k in start}
    target = ts.render()
    dr.eval(target)
    for k, v in start.items():
        p[k] = mi.Color3f(*v) if isinstance(v, tuple) else mi.Float(v)
    p.update()
    before = ts.render()
    opt = mi.ad.Adam(lr=lr)
    for k in start:
        opt[k] = p[k]
    p.update(opt)
    losses = []
    t0 = time.perf_counter()
    for it in range(iters):
        img = ts.render()
        loss = dr.mean(dr.square(img - target), axis=None)
        dr.backward(loss)
        opt.step()
        for k in start:            # keep weights and colours in Tachyon's valid range
            opt[k] = dr.clip(opt[k], 0.0, 1.0)
        p.update(opt)
        losses.append(float(np.array(loss).ravel()[0]))
        if verbose:
            log(f"iter {it:3d}  loss {losses[-1]:.3e}")
    dt = time.perf_counter() - t0
    after = ts.render()
    fitted = {k: _value(p[k]) for k in start}
    if verbose:
        log(f"{iters} iterations in {dt:.1f} s ({1000 * dt / max(iters, 1):.0f} ms/iteration)")
    return ts, truth, fitted, losses, (before, target, after)


def save_outputs(ts, images, losses, stem, out_dir):
    strip = np.concatenate([ts.numpy(i) for i in images], axis=1)
    path = ts.write(strip, os.path.join(out_dir, stem + ".png"))
    print(f"wrote {path} (before | target | after)")
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no loss plot (pip install matplotlib)")
        return
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.semilogy(losses)
    ax.set_xlabel("iteration")
    ax.set_ylabel("L2 image loss")
    ax.set_title(stem)
    fig.tight_layout()
    lp = os.path.join(out_dir, stem + "_loss.png")
    fig.savefig(lp, dpi=100)
    print(f"wrote {lp}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--out", default=".")
    a = ap.parse_args(argv)
    ts, truth, fitted, losses, images = fit(iters=a.iters)
    print(f"loss {losses[0]:.3e} -> {losses[-1]:.3e} ({losses[0] / max(losses[-1], 1e-30):.0f}x)")
    for k in truth:
        err = np.max(np.abs(fitted[k] - truth[k]) / np.maximum(np.abs(truth[k]), 1e-6))
        print(f"  {k:26s} target {np.round(truth[k], 4)}  fitted {np.round(fitted[k], 4)}  "
              f"max rel. error {100 * err:.2f} %")
    save_outputs(ts, images, losses, "fit_texture", a.out)


if __name__ == "__main__":
    main()
