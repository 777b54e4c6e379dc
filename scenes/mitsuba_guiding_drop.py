"""Plain Mitsuba 3.9.1 (no tachyon2mi): a projective integrator drops the whole indirect
(shadow) boundary term of a render whose guiding construction fails.

``python scenes/mitsuba_guiding_drop.py [--seeds 16] [--guiding octree] [--res 32 24]
[--sppi 128] [--proj-seed-spp 512]``

The scene is the gradient bench's (docs/native_gradients.md) written directly as a Mitsuba
dict: a white floor, a blue triangle standing on it, a small spherical area light; the
camera sees only a thin penumbra of the triangle's shadow beside its foot. The triangle
moves along +x by a differentiable t; ``direct_projective`` runs with ``sppc = sppp = 0``
and ``sppi`` = 128, so dr.grad(t) of L = Σ I is the indirect boundary term alone. For each
render seed the script prints whether the integrator ended up with a guiding distribution
(``integrator.proj_detail.guiding_distr``) and the term: on the seeds where Mitsuba logs
"No valid indirect silhouette samples were found" (or "Failed to build the Octree guiding
distribution"), the distribution is None and the term is exactly 0, while the other seeds
agree with each other; ``--guiding none`` (no construction) gives non-zero values on every
seed. At Mitsuba's 512 projected seed rays a pixel only 1 to 9 of the ~1 400 projected seeds
of a render contribute here, so a failure is a matter of chance (seeds 1000-1023 all built
one; the bench scene's render seed 1003 fails); ``--proj-seed-spp 32`` makes it common
(6 of 8 seeds, each giving exactly 0). The cause is in ``mitsuba/python/ad/integrators/common.py``,
``render_indirect_silhouette``: it renders the term only ``if guiding_distr is not None``.
"""
from __future__ import annotations

import argparse

import drjit as dr
import mitsuba as mi


def scene_dict(res):
    T = mi.ScalarTransform4f
    diffuse = lambda rgb: {"type": "twosided", "bsdf": {"type": "diffuse",
                                                        "reflectance": {"type": "rgb", "value": rgb}}}
    tri = mi.Mesh("triangle", 3, 1)
    p = mi.traverse(tri)
    # wound so that its normal faces the camera
    p["vertex_positions"] = dr.ravel(mi.Point3f([-2.2, -1.7, -1.2], [-1.0, 0.2, -1.0], [-0.5, 0.0, -0.5]))
    p["faces"] = mi.UInt32([0, 1, 2])
    p.update()
    tri.set_bsdf(mi.load_dict(diffuse([0.16, 0.4, 0.72])))
    return {
        "type": "scene",
        # the camera looks from (0, 2.5, -5) along (0, -0.45, 1), mirrored in x and
        # off-centre by a fraction of a pixel as the bench's camera is
        "sensor": {"type": "perspective", "fov": 53.13010235415598, "fov_axis": "y",
                   "principal_point_offset_x": 1 / 48, "principal_point_offset_y": -1 / 36,
                   "to_world": T(mi.ScalarMatrix4f([[-1, 0, 0, 0], [0, 0.911922, -0.410365, 2.5],
                                                    [0, 0.410365, 0.911922, -5], [0, 0, 0, 1]])),
                   "film": {"type": "hdrfilm", "width": res[0], "height": res[1], "rfilter": {"type": "box"},
                            "sample_border": True},
                   "sampler": {"type": "independent"}},
        "floor": {"type": "rectangle", "bsdf": diffuse([0.8, 0.8, 0.8]),
                  "to_world": T(mi.ScalarMatrix4f([[0, 8712.06, 0, 0], [0, 0, 1, -1],
                                                   [8712.06, 0, 0, -5], [0, 0, 0, 1]]))},
        "triangle": tri,
        "sphere": {"type": "sphere", "center": [0, 0, 0.5], "radius": 0.6, "bsdf": diffuse([0.72, 0.24, 0.16])},
        "light": {"type": "sphere", "center": [1.5, 4, -1], "radius": 0.18,
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 760.0}}},
    }


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python scenes/mitsuba_guiding_drop.py")
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--guiding", default="octree", choices=("octree", "grid", "none"))
    ap.add_argument("--res", type=int, nargs=2, default=(32, 24))
    ap.add_argument("--sppi", type=int, default=128)
    ap.add_argument("--proj-seed-spp", type=int, default=512,
                    help="projected seed rays a pixel for the guiding construction (Mitsuba's default 512)")
    a = ap.parse_args(argv)
    mi.set_variant("llvm_ad_rgb")
    scene = mi.load_dict(scene_dict(a.res))
    integ = mi.load_dict({"type": "direct_projective", "sppc": 0, "sppp": 0, "sppi": a.sppi, "guiding": a.guiding})
    integ.proj_seed_spp = a.proj_seed_spp
    params = mi.traverse(scene)
    key = "triangle.vertex_positions"
    v0 = mi.Float(params[key])
    ex = dr.ravel(mi.Point3f(1.0, 0.0, 0.0) + dr.zeros(mi.Point3f, dr.width(v0) // 3))
    print(f"Mitsuba {mi.__version__}, {mi.variant()}, {a.res[0]}x{a.res[1]}, direct_projective "
          f"sppc=0 sppp=0 sppi={a.sppi} guiding={a.guiding}: dL/dt of L = sum(I), indirect term only")
    dropped = 0
    for s in range(a.seeds):
        t = mi.Float(0.0)
        dr.enable_grad(t)
        params[key] = v0 + t * ex
        params.update()
        img = mi.render(scene, params, integrator=integ, seed=1000 + s, spp=0)
        dr.backward(dr.sum(img, axis=None))
        g = dr.grad(t)[0]
        built = getattr(integ.proj_detail, "guiding_distr", None) is not None
        dropped += (not built) and a.guiding != "none"
        print(f"  seed {1000 + s}: guiding built {str(built):5s}  indirect term {g:+.5f}", flush=True)
    print(f"{dropped} of {a.seeds} renders had no guiding distribution")


if __name__ == "__main__":
    main()
