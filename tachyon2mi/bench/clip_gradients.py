"""Gradients of a sphere in a clip group against central finite differences.

``python -m tachyon2mi.bench.clip_gradients [--res 32 24] [--spp 64] [--fd-spp 256]
[--seeds 4] [--boundary 0.25] [--light area] [--cases clipped unclipped]
[--integrators prb_projective] [--axes x]`` measures the derivative of the weighted image
loss of :mod:`.native_gradients` (L = Σ w·I, :func:`.gradient_scene.ramp_weights`) with
respect to the sphere centre of :mod:`.gradient_scene`, by AD through a projective
integrator and by central differences with common random numbers, for the sphere as it is
(``unclipped``) and inside a clip group whose plane faces the camera and cuts a circular
opening into its front (``clipped``, :data:`PLANE`). The clip is the ``tachyon_clip``
opacity of a ``mask`` (docs/native-features.md): the projective integrators sample the
silhouettes of shapes, not where a texture's value jumps, so the opening's rim has no
boundary term. The difference between the clipped row's AD and FD is that missing term.

The sampling (interior spp, boundary factor, seeds, the primal integrator of the
differences) is :func:`.native_gradients.measure`'s. ``--cases cut_mesh full_mesh`` replace
the sphere by a triangle mesh cut exactly at the plane (its rim then a mesh boundary edge
that the integrators do sample) or whole, as a check of that construction
(:func:`measure_mesh`).
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from . import gradient_scene as GS
from .native_gradients import PRIMAL, _cpu, _spread, integrator_dict, render_ad

# a plane with the camera's view direction (0, -0.45, 1) as its inner normal: points nearer
# the camera than 0.46 from the sphere's centre are clipped, which opens a hole of radius
# 0.39 (the sphere's radius is 0.6) through which the inside of the far half shows
_N = np.array([0.0, 0.45, -1.0])
PLANE = (*_N, float(_N @ GS.SPHERE_CENTER) + 0.5)
AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
H = 0.1                     # the differences' step (world units; the sphere's radius is 0.6)


def scene_text(res, light: str, clipped: bool) -> str:
    """:func:`.gradient_scene.scene_text` with its sphere inside a clip group of :data:`PLANE`."""
    text = GS.scene_text(res, light)
    if not clipped:
        return text
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith("SPHERE "))
    plane = " ".join(f"{x:.9g}" for x in PLANE)
    lines[k:k + 1] = ["START_CLIPGROUP NUMPLANES 1", " " + plane, lines[k], "END_CLIPGROUP"]
    return "\n".join(lines) + "\n"


def measure(light="area", clipped=True, integrator="prb_projective", axis="x", res=(32, 24), spp=64,
            seeds=4, fd_spp=None, boundary=0.25, seed0=0) -> dict:
    """AD and FD of d L / d t for the sphere centre moved by t along ``axis``."""
    import drjit as dr
    import mitsuba as mi
    import tachyon2mi
    ts = tachyon2mi.load_string(scene_text(res, light, clipped), engine="mitsuba", gradients=True)
    w = GS.ramp_weights(res)
    integ = integrator_dict(integrator, spp, boundary)
    plain = {"type": PRIMAL.get(integrator, integrator)}
    if plain["type"] != "direct":
        plain["max_depth"] = 3
    key = "sphere.0.center"
    p = ts.params
    c0 = np.array(p[key], np.float64).ravel()
    e = AXES[axis]

    def at(t):
        p[key] = mi.Point3f(*[float(c0[k]) + t * e[k] for k in range(3)])
        p.update()

    def loss(seed, n, it):
        img = render_ad(ts, it, seed) if n is None else ts.render(spp=n, seed=seed, integrator=it)
        return dr.sum(img * w, axis=None)

    n = fd_spp or 4 * spp
    ad, fd = _ad_and_fd(at, lambda seed: loss(seed, None, integ), lambda seed: loss(seed, n, plain),
                        seeds, seed0)
    return _row(ad, fd, light=light, case="clipped" if clipped else "unclipped", integrator=integrator,
                axis=axis, spp=spp, boundary=boundary, fd_spp=n)


def _ad_and_fd(at, ad_loss, fd_loss, seeds, seed0):
    """Per seed: dL/dt at t = 0 by ``dr.backward`` of ``ad_loss(seed)`` and the central
    difference over ±H of ``fd_loss(seed)`` with one seed on both sides (common random
    numbers); ``at(t)`` moves the sphere, and puts it back at 0 at the end."""
    import drjit as dr
    import mitsuba as mi
    ad, fd = [], []
    for s in range(seeds):
        t = mi.Float(0.0)
        dr.enable_grad(t)
        at(t)
        dr.backward(ad_loss(1000 + seed0 + s))
        ad.append(float(dr.grad(t)[0]))
        with dr.suspend_grad():
            at(mi.Float(H))
            lp = float(np.asarray(fd_loss(2000 + seed0 + s)).ravel()[0])
            at(mi.Float(-H))
            lm = float(np.asarray(fd_loss(2000 + seed0 + s)).ravel()[0])
        fd.append((lp - lm) / (2 * H))
    at(mi.Float(0.0))
    return np.array(ad), np.array(fd)


def _row(ad, fd, *, spp, boundary, fd_spp, **fields) -> dict:
    """A measured row: ``fields`` (light, case, integrator, axis), the means, spreads and
    relative error of the per-seed estimates, the sample counts and the per-seed values."""
    return {**fields, "ad": float(ad.mean()), "fd": float(fd.mean()),
            "ad_spread": _spread(ad), "fd_spread": _spread(fd),
            "rel_err": float(abs(ad.mean() - fd.mean()) / max(abs(fd.mean()), 1e-30)),
            "spp": int(spp), "boundary": float(boundary), "fd_spp": int(fd_spp), "seeds": len(ad),
            "ad_seeds": [float(x) for x in ad], "fd_seeds": [float(x) for x in fd]}


def sphere_mesh(planes, nu=96, nv=192):
    """The gradient scene's sphere as a welded UV-sphere mesh (nu × nv quads) cut exactly to
    ``planes`` (:func:`..native.clipping.clip_soup`): (V, F, N). Its rim is a boundary edge
    of the mesh, which the projective integrators sample as a silhouette."""
    from ..native.clipping import clip_soup
    th = np.linspace(0.0, np.pi, nu + 1)
    ph = np.linspace(0.0, 2 * np.pi, nv + 1)[:-1]
    T, P = np.meshgrid(th, ph, indexing="ij")
    U = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a, b = i * nv + j, i * nv + (j + 1) % nv
    c, d = a + nv, b + nv
    F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    c0, r = GS.SPHERE_CENTER, GS.RADIUS
    soup, _ = clip_soup((c0 + r * U)[F], np.zeros((len(F), 3, 0)), planes)
    pts = soup.reshape(-1, 3)
    uniq, inv = np.unique(np.round(pts / 1e-7).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.ravel()
    V = np.zeros((len(uniq), 3))
    V[inv] = pts
    F = inv.reshape(-1, 3)
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    return V, F, (V - c0) / r


def measure_mesh(cut=True, integrator="prb_projective", res=(32, 24), spp=64, seeds=4, fd_spp=None,
                 boundary=0.25, seed0=0, normals="vertex") -> dict:
    """:func:`measure` for the clipped scene with its sphere replaced by :func:`sphere_mesh`
    (cut to :data:`PLANE`, or whole with ``cut=False``; the mesh gets the sphere's BSDF
    without the mask), moved along x. The plane's normal has no x component, so the cut
    mesh moves rigidly: its vertex positions are V + t·x̂ on both sides of the differences.
    ``normals``: "vertex" (smooth shading, the sphere's own normals) or "face" (flat)."""
    import drjit as dr
    import mitsuba as mi
    from ..native import build, clipping
    from ..native.shapes import make_mesh
    from ..parser import parse_string
    b = build(parse_string(scene_text(res, "area", True)), gradients=True)
    w = GS.ramp_weights(res)
    d = b.load_dict()
    sk = next(k for k in b.shapes if k.startswith("sphere"))
    ref = b.shapes[sk]["bsdf"]
    bsdf = clipping.unclipped(b.bsdfs[ref["id"]] if ref.get("type") == "ref" else ref)
    V, F, N = sphere_mesh([PLANE] if cut else [])
    m = make_mesh("cut_sphere", V, F, N if normals == "vertex" else None)
    m.set_bsdf(mi.load_dict(bsdf))
    del d[sk]
    d["cut_sphere"] = m
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    V0 = mi.Float(V.astype(np.float32).ravel())
    E = mi.Float(np.tile(np.float32([1, 0, 0]), len(V)))

    def at(t):
        params["cut_sphere.vertex_positions"] = V0 + t * E
        params.update()

    integ = mi.load_dict(b.with_film_background(integrator_dict(integrator, spp, boundary)))
    plain = mi.load_dict(b.with_film_background({"type": PRIMAL.get(integrator, integrator), "max_depth": 3}))

    def loss(img):
        return dr.sum(img[..., :3] * w, axis=None)

    n = fd_spp or 4 * spp
    ad, fd = _ad_and_fd(at, lambda seed: loss(mi.render(scene, params, integrator=integ, spp=0, seed=seed)),
                        lambda seed: loss(mi.render(scene, integrator=plain, spp=n, seed=seed)), seeds, seed0)
    case = ("cut_mesh" if cut else "full_mesh") + ("" if normals == "vertex" else " (face normals)")
    return _row(ad, fd, light="area", case=case, integrator=integrator, axis="x",
                spp=spp, boundary=boundary, fd_spp=n)


def line(r) -> str:
    return (f"{r['light']:6s} {r['case']:9s} {r['integrator']:15s} centre.{r['axis']} "
            f"AD {r['ad']:+.5g} (±{100 * r['ad_spread']:.2f} %) FD {r['fd']:+.5g} (±{100 * r['fd_spread']:.2f} %) "
            f"AD−FD {r['ad'] - r['fd']:+.4g} err {100 * r['rel_err']:.1f} % "
            f"spp {r['spp']}x{r['boundary']:g} fd {r['fd_spp']} seeds {r['seeds']}")


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.clip_gradients")
    ap.add_argument("--res", type=int, nargs=2, default=(32, 24))
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--boundary", type=float, default=0.25)
    ap.add_argument("--fd-spp", type=int, default=None)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--light", default="area", choices=tuple(GS.LIGHTS))
    ap.add_argument("--cases", nargs="*", default=["clipped", "unclipped"],
                    choices=("clipped", "unclipped", "cut_mesh", "full_mesh"),
                    help="cut_mesh, full_mesh: the sphere as a mesh (cut, whole) in the clipped scene (x only)")
    ap.add_argument("--integrators", nargs="*", default=["prb_projective"])
    ap.add_argument("--axes", nargs="*", default=["x"], choices=tuple(AXES))
    ap.add_argument("--mesh-normals", default="vertex", choices=("vertex", "face"),
                    help="shading normals of the cut_mesh / full_mesh cases")
    a = ap.parse_args(argv)
    args = argv if argv is not None else sys.argv[1:]
    print("# command: python -m tachyon2mi.bench.clip_gradients " + " ".join(args), flush=True)
    print("# cpu: " + _cpu(), flush=True)
    for case in a.cases:
        for integ in a.integrators:
            for axis in (a.axes if case in ("clipped", "unclipped") else ["x"]):
                t0 = time.perf_counter()
                if case.endswith("_mesh"):
                    r = measure_mesh(case == "cut_mesh", integ, tuple(a.res), a.spp, a.seeds, a.fd_spp, a.boundary,
                                     normals=a.mesh_normals)
                else:
                    r = measure(a.light, case == "clipped", integ, axis, tuple(a.res), a.spp, a.seeds,
                                a.fd_spp, a.boundary)
                print(line(r) + f" [{time.perf_counter() - t0:.0f} s]", flush=True)
                print("#   AD per seed " + " ".join(f"{x:+.4g}" for x in r["ad_seeds"])
                      + "; FD per seed " + " ".join(f"{x:+.4g}" for x in r["fd_seeds"]), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
