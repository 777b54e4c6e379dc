"""Recover a point light's colour and position from a target image.

Run as ``python scenes/fit_light.py [--iters N] [--out DIR]``. The target is rendered
from ``fit_three.dat``; light 0 starts with a wrong colour and a wrong (world) position.
Light positions have *biased* gradients (plain AD misses moving shadow edges; a
``BiasedGradientWarning`` says so once), which still point the right way here. Prints the
loss per iteration and writes ``fit_light.png`` (before | target | after) and, with
matplotlib, ``fit_light_loss.png``.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402

import tachyon2mi  # noqa: E402
from fit_texture import save_outputs  # noqa: E402

START = {"light.0.color": (0.4, 0.5, 0.3), "light.0.position": (-2.5, 4.5, -5.0)}
LR = {"light.0.color": 0.02, "light.0.position": 0.25}


def fit(iters=300, resolution=(64, 48), verbose=True):
    import drjit as dr
    import mitsuba as mi
    ts = tachyon2mi.load(os.path.join(HERE, "fit_three.dat"), spp=1, resolution=resolution)
    p = ts.params
    truth = {k: np.array(p[k], np.float64).ravel() for k in START}
    target = ts.render()
    for k, v in START.items():
        p[k] = v
    p.update()
    before = ts.render()
    opts = {k: mi.ad.Adam(lr=LR[k]) for k in START}
    for k, o in opts.items():
        o[k] = p[k]
        p.update(o)
    losses = []
    t0 = time.perf_counter()
    for it in range(iters):
        loss = dr.mean(dr.square(ts.render() - target), axis=None)
        dr.backward(loss)
        for k, o in opts.items():
            o.step()
            if k.endswith(".color"):
                o[k] = dr.clip(o[k], 0.0, 1.0)
            p.update(o)
        losses.append(float(np.array(loss).ravel()[0]))
        if verbose:
            print(f"iter {it:3d}  loss {losses[-1]:.3e}  position {np.round(np.array(p['light.0.position']).ravel(), 3)}")
    if verbose:
        dt = time.perf_counter() - t0
        print(f"{iters} iterations in {dt:.1f} s ({1000 * dt / iters:.0f} ms/iteration)")
    fitted = {k: np.array(p[k], np.float64).ravel() for k in START}
    return ts, truth, fitted, losses, (before, target, ts.render())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--out", default=".")
    a = ap.parse_args(argv)
    ts, truth, fitted, losses, images = fit(iters=a.iters)
    print(f"loss {losses[0]:.3e} -> {losses[-1]:.3e} ({losses[0] / max(losses[-1], 1e-30):.0f}x)")
    for k in truth:
        print(f"  {k:18s} target {np.round(truth[k], 4)}  fitted {np.round(fitted[k], 4)}  "
              f"abs. error {np.max(np.abs(fitted[k] - truth[k])):.4f}")
    save_outputs(ts, images, losses, "fit_light", a.out)


if __name__ == "__main__":
    main()
