"""``python -m tachyon2mi.bench.native_sensors [INTEGRATOR ...]``: a sphere-centre gradient through
Mitsuba's projective integrators with the registered sensor ``tachyon_camera`` against central
differences, beside the built-in perspective (docs/native-sensors.md, "Gradients").

Scene: a dark diffuse sphere (radius 0.6) before a white constant environment, 32×24, box filter,
film border sampled; loss Σ w·I / (W·H) with w a left-to-right ramp 0.5…1.5; derivative along x.
AD: 256 spp, the mean of 4 seeds; differences: h = 0.05, ``direct`` at 1024 spp, the same seed on
both sides, the mean of 4 seeds; in parentheses the standard error of each mean over |mean|.
"""
from __future__ import annotations

import sys
import time

import numpy as np


def main(argv=None) -> int:
    import drjit as dr
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    integs = list(sys.argv[1:] if argv is None else argv) or ["direct_projective", "prb_projective"]
    print("| sensor | integrator | AD (spread) | FD (spread) | \\|AD-FD\\|/\\|FD\\| | time |")
    print("|---|---|---|---|---|---|")
    from ..native import sensors
    sensors.register()
    T = mi.ScalarTransform4f
    W, H = 32, 24
    tw = T().look_at(origin=[0, 0, -4], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([-1, 1, 1])
    film = {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}, "pixel_format": "rgb", "sample_border": True}
    px = W / H
    win = {"left": -px / 2, "right": px / 2, "bottom": -0.5, "top": 0.5}
    sens = {"built-in perspective": {"type": "perspective", "to_world": tw, "fov": 2 * np.degrees(np.arctan(0.5)), "fov_axis": "y", "film": film},
            "registered, square pixels": {"type": "tachyon_camera", "to_world": tw, **win, "film": film},
            "registered, ASPECTRATIO 1.6": {"type": "tachyon_camera", "to_world": tw, **dict(win, left=-px / 3.2, right=px / 3.2), "film": film},
            "registered fisheye": {"type": "tachyon_camera", "projection": "fisheye", "to_world": tw, **win, "film": film}}
    ramp = np.linspace(0.5, 1.5, W)[None, :, None] * np.ones((H, W, 3))
    wimg = mi.TensorXf(ramp.astype(np.float32))
    def scene(name, integ, x):
        return mi.load_dict({"type": "scene", "sensor": sens[name], "integrator": {"type": integ},
            "s": {"type": "sphere", "to_world": T().translate([x, 0.1, 0]) @ T().scale(0.6), "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.1, 0.1, 0.1]}}},
            "e": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}})
    def loss(img):
        return dr.sum(img * wimg, axis=None) / (W * H)
    val = lambda t: float(np.array(t).ravel()[0])
    for name in sens:
        for integ in integs:
            t = time.time()
            try:
                s = scene(name, integ, 0.0)
                p = mi.traverse(s)
                g = []
                for seed in range(4):
                    x = mi.Float(0.0); dr.enable_grad(x)
                    p["s.to_world"] = mi.Transform4f().translate(mi.Vector3f(x, 0.1, 0)) @ mi.Transform4f().scale(0.6)
                    p.update()
                    img = mi.render(s, p, spp=256, seed=seed)
                    dr.backward(loss(img))
                    g.append(float(dr.grad(x)[0]))
            except Exception as e:
                print(f"| {name} | `{integ}` | fails: {type(e).__name__}: {str(e).splitlines()[-1][:120]} | | |", flush=True)
                continue
            h = 0.05
            fd = []
            for seed in range(4):
                a = val(loss(mi.render(scene(name, "direct", h), spp=1024, seed=100 + seed)))
                b = val(loss(mi.render(scene(name, "direct", -h), spp=1024, seed=100 + seed)))
                fd.append((a - b) / (2 * h))
            ad, f = np.mean(g), np.mean(fd)
            print(f"| {name} | `{integ}` | {ad:.4f} ({np.std(g)/np.sqrt(4)/abs(ad)*100:.1f} %) | {f:.4f} ({np.std(fd)/np.sqrt(4)/abs(f)*100:.1f} %) | {abs(ad-f)/abs(f)*100:.1f} % |  {time.time()-t:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
