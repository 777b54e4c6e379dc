"""Gradients of the native engine against central finite differences.

``python -m tachyon2mi.bench.native_gradients [--res 64 48] [--spp 256] [--seeds 4]
[--md docs/native_gradients.md]`` measures, for each parameter kind (sphere centre,
sphere radius, mesh vertex positions, light position, camera centre) and each
integrator (``direct_projective``, ``prb_projective``), the derivative of a weighted
image loss L = Σ w·I (w: a left-to-right ramp 0.5..1.5 plus 10 % fixed noise) with respect to a scalar step t along
a fixed direction, by AD and by central differences (h per kind, the same seed on both
sides). Each estimate is averaged over ``--seeds`` seeds; the table gives both means,
their seed-to-seed spreads (standard error / |mean|) and |AD − FD| / |FD|.

The scene (:data:`SCENE`) has a floor, a sphere over it, a triangle and one light of
each Tachyon kind in turn (point, spot, directional), built with ``gradients=True``:
so every light is a small area emitter and casts a shadow edge the integrators see.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

LIGHTS = {
    "point": "LIGHT CENTER 1.5 4 -1 RAD 0 COLOR 1 1 1",
    "spot": "SPOTLIGHT CENTER 1.5 4 -1 RAD 0 DIRECTION -0.3 -1 0.25 FALLOFF_START 20 FALLOFF_END 40 COLOR 1 1 1",
    "directional": "DIRECTIONAL_LIGHT DIRECTION -0.3 -1 0.25 COLOR 1 1 1",
}

SCENE = """BEGIN_SCENE
RESOLUTION {w} {h}
CAMERA
 ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 3
 CENTER 0 2.5 -5 VIEWDIR 0 -0.45 1 UPDIR 0 1 0
END_CAMERA
{light}
PLANE CENTER 0 -1 0 NORMAL 0 1 0 TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0
SPHERE CENTER 0 0 0.5 RAD 0.6 TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.9 0.3 0.2 TEXFUNC 0
TRI V0 -2.2 {tri_y} -0.5 V1 -1.2 {tri_y} -0.5 V2 -1.7 0.2 0 TEXTURE AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.2 0.5 0.9 TEXFUNC 0
END_SCENE
"""

# kind -> (key, direction of the step, finite-difference step h)
KINDS = {
    "sphere centre": ("sphere.0.center", (1.0, 0.0, 0.0), 0.1),
    "sphere radius": ("sphere.0.radius", None, 0.05),
    "mesh vertices": ("mesh.0.vertex_positions", (1.0, 0.0, 0.0), 0.1),
    "light position": ("light.0.position", (1.0, 0.0, 0.0), 0.2),
    "camera centre": ("camera.center", (1.0, 0.0, 0.0), 0.05),
}


def _setter(ts, key, direction):
    """(base value, f(t) -> value at step t) for ``key``."""
    import drjit as dr
    import mitsuba as mi
    base = ts.params[key]
    if key.endswith("vertex_positions"):
        b = np.array(base, np.float64).reshape(-1, 3)
        e = np.tile(np.asarray(direction, np.float64), (len(b), 1)).ravel()
        b0 = mi.Float(b.ravel().astype(np.float32))
        return lambda t: b0 + t * mi.Float(e.astype(np.float32))
    if direction is None:
        v0 = float(np.array(base).ravel()[0])
        return lambda t: mi.Float(v0) + t
    v0 = np.array(base, np.float64).ravel()
    cls = type(base)
    return lambda t: cls(*[float(v0[k]) + t * float(direction[k]) for k in range(3)])


def measure(light: str, kind: str, integrator: str, res=(64, 48), spp=256, seeds=4, fd_spp=None,
            tri_y: float = -1.0):
    import drjit as dr
    import mitsuba as mi
    import tachyon2mi
    key, direction, h = KINDS[kind]
    ts = tachyon2mi.load_string(SCENE.format(w=res[0], h=res[1], light=LIGHTS[light], tri_y=tri_y),
                                engine="mitsuba", gradients=True)
    # weights: a ramp across the image (0.5 at the left, 1.5 at the right) with a little
    # fixed noise, so a sideways motion changes the loss coherently instead of cancelling
    rng = np.random.default_rng(1)
    ramp = 0.5 + np.linspace(0.0, 1.0, res[0])[None, :, None] + 0.1 * rng.uniform(0.0, 1.0, (res[1], res[0], 3))
    w = mi.TensorXf(np.broadcast_to(ramp, (res[1], res[0], 3)).astype(np.float32).copy())
    integ = {"type": integrator, "max_depth": 3}
    f = _setter(ts, key, direction)
    p = ts.params

    def loss_at(t, seed, n):
        p[key] = f(t)
        p.update()
        img = ts.render(spp=n, seed=seed, integrator=integ)
        return dr.sum(img * w, axis=None)

    ad, fd = [], []
    for s in range(seeds):
        t = mi.Float(0.0)
        dr.enable_grad(t)
        loss = loss_at(t, 1000 + s, spp)
        dr.backward(loss)
        ad.append(float(dr.grad(t)[0]))
        with dr.suspend_grad():
            n = fd_spp or spp * 4
            lp = float(np.asarray(loss_at(mi.Float(h), 2000 + s, n)).ravel()[0])
            lm = float(np.asarray(loss_at(mi.Float(-h), 2000 + s, n)).ravel()[0])
        fd.append((lp - lm) / (2 * h))
    p[key] = f(mi.Float(0.0))
    p.update()
    ad, fd = np.array(ad), np.array(fd)
    se = lambda a: float(a.std(ddof=1) / np.sqrt(len(a)) / max(abs(a.mean()), 1e-30)) if len(a) > 1 else float("nan")
    return {"light": light, "kind": kind, "integrator": integrator, "ad": float(ad.mean()),
            "fd": float(fd.mean()), "ad_spread": se(ad), "fd_spread": se(fd),
            "rel_err": float(abs(ad.mean() - fd.mean()) / max(abs(fd.mean()), 1e-30))}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.native_gradients")
    ap.add_argument("--res", type=int, nargs=2, default=(64, 48))
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--fd-spp", type=int, default=None)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--lights", nargs="*", default=list(LIGHTS))
    ap.add_argument("--kinds", nargs="*", default=list(KINDS))
    ap.add_argument("--integrators", nargs="*", default=["direct_projective", "prb_projective"])
    ap.add_argument("--tri-y", type=float, default=-1.0,
                    help="height of the triangle's base edge (-1: resting on the floor)")
    ap.add_argument("--md", default=None, help="write the table (Markdown) to this file")
    ap.add_argument("--table-from", default=None, metavar="LOG",
                    help="no measurement: make the --md table from the lines an earlier run printed")
    a = ap.parse_args(argv)
    rows = []
    if a.table_from:
        rows = _rows_from_log(a.table_from)
    if not a.table_from:
        print("# command: python -m tachyon2mi.bench.native_gradients "
              + " ".join(argv if argv is not None else sys.argv[1:]), flush=True)
    for light in ([] if a.table_from else a.lights):
        for kind in [k.replace("_", " ") for k in a.kinds]:
            if kind == "light position" and light == "directional":
                continue
            for integ in a.integrators:
                t0 = time.perf_counter()
                try:
                    r = measure(light, kind, integ, tuple(a.res), a.spp, a.seeds, a.fd_spp, a.tri_y)
                except Exception as e:          # a row that fails is reported, the rest go on
                    msg = str(e).strip().splitlines()
                    print(f"{light:12s} {kind:15s} {integ:18s} failed: {msg[-1] if msg else type(e).__name__}",
                          flush=True)
                    rows.append({"light": light, "kind": kind, "integrator": integ, "error": msg[-1] if msg else ""})
                    continue
                r["s"] = time.perf_counter() - t0
                rows.append(r)
                print(f"{light:12s} {kind:15s} {integ:18s} AD {r['ad']:+.5g} (±{100 * r['ad_spread']:.2f} %) "
                      f"FD {r['fd']:+.5g} (±{100 * r['fd_spread']:.2f} %) err {100 * r['rel_err']:.1f} % "
                      f"[{r['s']:.0f} s]", flush=True)
    if a.md:
        cmd = "python -m tachyon2mi.bench.native_gradients " + " ".join(argv if argv is not None else sys.argv[1:])
        if a.table_from:
            cmd = "; ".join(_commands_of(a.table_from)) or cmd
        lines = [f"Command: `{cmd}`; CPU: {_cpu()}.", "",
                 "| light | parameter | integrator | AD | FD | AD spread | FD spread | \\|AD−FD\\|/\\|FD\\| |",
                 "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if "error" in r:
                lines.append(f"| {r['light']} | {r['kind']} | `{r['integrator']}` | failed: {r['error']} | | | | |")
                continue
            lines.append(f"| {r['light']} | {r['kind']} | `{r['integrator']}` | {r['ad']:+.4g} | {r['fd']:+.4g} | "
                         f"{100 * r['ad_spread']:.2f} % | {100 * r['fd_spread']:.2f} % | **{100 * r['rel_err']:.1f} %** |")
        with open(a.md, "w") as fh:
            fh.write("\n".join(lines) + "\n")
    return 0


_ROW = None


def _rows_from_log(paths):
    """Rows printed by earlier runs (``LIGHT KIND INTEGRATOR AD x (±s %) FD y (±t %) err e %``);
    several logs are comma-separated."""
    import re
    pat = re.compile(r"^(\S+)\s+(.+?)\s+(direct_projective|prb_projective)\s+AD (\S+) \(±(\S+) %\) "
                     r"FD (\S+) \(±(\S+) %\) err (\S+) %")
    rows = []
    for path in paths.split(","):
        for line in open(path, encoding="utf-8", errors="replace"):
            m = pat.match(line.strip())
            if m:
                rows.append({"light": m[1], "kind": m[2].strip(), "integrator": m[3], "ad": float(m[4]),
                             "fd": float(m[6]), "ad_spread": float(m[5]) / 100, "fd_spread": float(m[7]) / 100,
                             "rel_err": abs(float(m[4]) - float(m[6])) / max(abs(float(m[6])), 1e-30)})
    return rows


def _commands_of(paths):
    """The command lines recorded at the top of the logs (``# command: ...``)."""
    out = []
    for path in paths.split(","):
        for line in open(path, encoding="utf-8", errors="replace"):
            if line.startswith("# command: "):
                out.append(line[len("# command: "):].strip())
    return out


def _cpu() -> str:
    """The CPU model, its count and SIMD width (docs_tables.machine)."""
    from .. import docs_tables
    return docs_tables.machine().describe()


if __name__ == "__main__":
    raise SystemExit(main())
