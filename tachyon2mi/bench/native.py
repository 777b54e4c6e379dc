"""The native Mitsuba target against the faithful engine and tachyon-nox for 10³…10⁶ spheres: time per phase and peak memory, one fresh process each.

Scenes: ``scenes/gen_spheres.py --n N --seed 1`` (512², spheres of radius 0.001–0.01, 8
textures). Per size, three fresh processes in the same run, interleaved per size:

* native (``tachyon2mi.load(path, engine="mitsuba")``): parse, compile (the scene dict,
  :func:`tachyon2mi.native.compiler.build`), load (``mi.load_dict``: BSDFs, the curves,
  Embree's BVH), then renders at 1 spp with ``direct`` and ``path`` (max depth RAYDEPTH + 1),
  each twice (the first includes the kernel's compile or cache load);
* faithful (``tachyon2mi.render``, 1 spp, 2 threads): parse, compile_s, render_s;
* tachyon-nox (``-aasamples 0 -numthreads 2``): its parse, preprocess and trace times.

Each phase reports wall and CPU seconds (CPU: the process's user + system time over the
phase, all threads): on a shared machine the CPU time says what the work costs, the wall
time what it cost then. ``--native-max`` caps N; ``--native-doc PAGE`` writes the table into
PAGE's section ``python -m tachyon2mi.bench --parts native``.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

from . import common as C
from . import gen

SIZES = (10 ** 3, 10 ** 4, 10 ** 5, 10 ** 6)
RES = (512, 512)

_NATIVE_CHILD = r"""
import json, resource, sys, time
def now():
    u = resource.getrusage(resource.RUSAGE_SELF)
    return time.perf_counter(), u.ru_utime + u.ru_stime
def since(a):
    b = now()
    return round(b[0] - a[0], 4), round(b[1] - a[1], 4)
out = {}
t = now()
import drjit as dr, mitsuba as mi
from tachyon2mi.parser import parse
from tachyon2mi.render import select_variant
select_variant("auto")
from tachyon2mi.native import options_from
from tachyon2mi.native.compiler import build
out["import"] = since(t)
t = now(); model = parse(sys.argv[1]); out["parse"] = since(t)
from tachyon2mi.overrides import Overrides, apply
model = apply(model, Overrides(res=(int(sys.argv[2]), int(sys.argv[3]))))
t = now(); b = build(model, options_from({})); d = b.load_dict(); out["compile"] = since(t)
t = now(); scene = mi.load_dict(d); out["load"] = since(t)
out["curves"] = len(b.curves); out["spheres_builtin"] = len(b.sphere_keys); out["k"] = b.world_scale
for name in ("direct", "path"):
    integ = mi.load_dict({"type": name} if name == "direct" else
                         {"type": name, "max_depth": max(2, model.camera.raydepth + 1)})
    for rep in (1, 2):
        t = now()
        img = mi.render(scene, integrator=integ, spp=1, seed=rep)
        dr.eval(img); dr.sync_thread()
        out[f"{name}{rep}"] = since(t)
u = resource.getrusage(resource.RUSAGE_SELF)
out["rss_mb"] = u.ru_maxrss / 1024
out["cpu_s"] = u.ru_utime + u.ru_stime
print(json.dumps(out))
"""


def sizes(cap: float) -> List[int]:
    return [n for n in SIZES if n <= cap]


def _child(code: str, path: Path, timeout: float, *extra) -> dict:
    t = time.perf_counter()
    try:
        p = subprocess.run([sys.executable, "-c", code, str(path), *map(str, extra)], capture_output=True,
                           text=True, env=C.conf._package_env(), timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:g} s"}
    wall = time.perf_counter() - t
    if p.returncode != 0:
        return {"error": ((p.stderr or p.stdout).strip().splitlines() or ["?"])[-1]}
    d = json.loads(p.stdout.strip().splitlines()[-1])
    d["process_s"] = wall
    return d


def native(path: Path, timeout: float, res=RES) -> dict:
    return _child(_NATIVE_CHILD, path, timeout, *res)


def faithful(path: Path, timeout: float, res=RES) -> dict:
    from .scaling import _OURS_CHILD
    return _child(_OURS_CHILD, path, timeout, *res)


def tachyon(path: Path, timeout: float, res=RES) -> dict:
    from .scaling import tachyon as run_tachyon
    return run_tachyon(path, res, timeout)


def _w(d, k):
    v = d.get(k)
    return v[0] if isinstance(v, list) else None


def _c(d, k):
    v = d.get(k)
    return v[1] if isinstance(v, list) else None


def row_of(n: int, nat: dict, fai: dict, tac: dict) -> dict:
    r = dict(n=n, curves=nat.get("curves"), k=nat.get("k"),
             n_parse_s=_w(nat, "parse"), n_parse_cpu=_c(nat, "parse"),
             n_compile_s=_w(nat, "compile"), n_compile_cpu=_c(nat, "compile"),
             n_load_s=_w(nat, "load"), n_load_cpu=_c(nat, "load"),
             n_direct_s=_w(nat, "direct2"), n_direct_cpu=_c(nat, "direct2"),
             n_direct_first_s=_w(nat, "direct1"),
             n_path_s=_w(nat, "path2"), n_path_cpu=_c(nat, "path2"),
             n_process_s=nat.get("process_s"), n_cpu_s=nat.get("cpu_s"), n_rss_mb=nat.get("rss_mb"),
             n_error=nat.get("error"),
             f_parse_s=fai.get("parse_s"), f_compile_s=fai.get("compile_s"), f_render_s=fai.get("render_s"),
             f_process_s=fai.get("process_s"), f_cpu_s=fai.get("cpu_s"), f_rss_mb=fai.get("rss_mb"),
             f_error=fai.get("error"),
             t_parse_s=tac.get("parse_s"), t_render_s=tac.get("render_s"), t_process_s=tac.get("process_s"),
             t_cpu_s=tac.get("cpu_s"), t_rss_mb=tac.get("rss_mb"), t_error=tac.get("error"))
    if r["n_compile_s"] is not None and r["n_load_s"] is not None:
        r["n_build_s"] = r["n_compile_s"] + r["n_load_s"]
        r["n_build_cpu"] = r["n_compile_cpu"] + r["n_load_cpu"]
    r["process_vs_tachyon"] = C.ratio(r["n_process_s"], r["t_process_s"])
    r["process_vs_faithful"] = C.ratio(r["n_process_s"], r["f_process_s"])
    r["render_vs_tachyon"] = C.ratio(r["n_path_s"], r["t_render_s"])
    r["cpu_vs_tachyon"] = C.ratio(r["n_cpu_s"], r["t_cpu_s"])
    r["cpu_vs_faithful"] = C.ratio(r["n_cpu_s"], r["f_cpu_s"])
    r["rss_vs_tachyon"] = C.ratio(r["n_rss_mb"], r["t_rss_mb"])
    r["rss_vs_faithful"] = C.ratio(r["n_rss_mb"], r["f_rss_mb"])
    return r


def _pair(w, c):
    return "–" if w is None else (f"{w:.2f}" if c is None else f"{w:.2f} / {c:.2f}")


COLS = [("N", "n", "{}"), ("curves", "curves", "{}")]


def markdown(rows: List[dict]) -> str:
    """Two tables: the native phases (wall / CPU s), and the three whole processes side by side."""
    a = ["| N | curves | parse s | compile s | load s | compile + load s | direct 1 spp s (first) | "
         "path 1 spp s | process s | peak RSS MB |", "|" + "---|" * 10]
    b = ["| N | native process s | faithful process s | tachyon-nox process s | native / faithful | "
         "native / tachyon | native path / tachyon trace | native RSS MB | faithful RSS MB | tachyon RSS MB | "
         "RSS native / tachyon | native CPU s | faithful CPU s | tachyon CPU s | CPU native / faithful | "
         "CPU native / tachyon |", "|" + "---|" * 16]
    f = C.fmt
    for r in rows:
        a.append(f"| {r['n']} | {f(r['curves'])} | {_pair(r['n_parse_s'], r['n_parse_cpu'])} | "
                 f"{_pair(r['n_compile_s'], r['n_compile_cpu'])} | {_pair(r['n_load_s'], r['n_load_cpu'])} | "
                 f"{_pair(r.get('n_build_s'), r.get('n_build_cpu'))} | "
                 f"{_pair(r['n_direct_s'], r['n_direct_cpu'])} ({f(r['n_direct_first_s'], '{:.2f}')}) | "
                 f"{_pair(r['n_path_s'], r['n_path_cpu'])} | {f(r['n_process_s'], '{:.2f}')} | "
                 f"{f(r['n_rss_mb'], '{:.0f}')} |")
        b.append(f"| {r['n']} | {f(r['n_process_s'], '{:.2f}')} | {f(r['f_process_s'], '{:.2f}')} | "
                 f"{f(r['t_process_s'], '{:.2f}')} | {f(r['process_vs_faithful'], '{:.2f}')} | "
                 f"{f(r['process_vs_tachyon'], '{:.2f}')} | {f(r['render_vs_tachyon'], '{:.2f}')} | "
                 f"{f(r['n_rss_mb'], '{:.0f}')} | {f(r['f_rss_mb'], '{:.0f}')} | {f(r['t_rss_mb'], '{:.0f}')} | "
                 f"{f(r['rss_vs_tachyon'], '{:.2f}')} | {f(r['n_cpu_s'], '{:.2f}')} | {f(r['f_cpu_s'], '{:.2f}')} | "
                 f"{f(r['t_cpu_s'], '{:.2f}')} | {f(r['cpu_vs_faithful'], '{:.2f}')} | {f(r['cpu_vs_tachyon'], '{:.2f}')} |")
        errs = [f"{w}: {r[k]}" for w, k in (("native", "n_error"), ("faithful", "f_error"), ("tachyon", "t_error"))
                if r.get(k)]
        if errs:
            b.append(f"| {r['n']} | " + "; ".join(errs) + " |" + " |" * 15)
    return ("Native phases, wall / CPU seconds (CPU = user + system of all threads over the phase); "
            "renders are the second of two, the first in brackets:\n\n" + "\n".join(a)
            + "\n\nWhole processes, same run (interleaved per N):\n\n" + "\n".join(b) + "\n")


def run(cap: float, out: Optional[Path], timeout: float = 900, sizes_list=None, res=RES) -> List[dict]:
    """One row per size (``sizes_list`` or :data:`SIZES` up to ``cap``) at ``res``."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="t2mi-native-") as d:
        for i, n in enumerate(sizes_list or sizes(cap)):
            path = Path(d) / f"spheres_{n}.dat"
            with open(path, "w") as fh:
                gen.WRITERS["spheres"](fh, n)
            if i == 0:
                native(path, timeout, res)          # warm Dr.Jit's kernel cache (not recorded)
                faithful(path, timeout, res)
            nat, fai, tac = native(path, timeout, res), faithful(path, timeout, res), tachyon(path, timeout, res)
            r = row_of(n, nat, fai, tac)
            rows.append(r)
            print("  " + "  ".join(f"{k}={C.fmt(v)}" for k, v in r.items() if v is not None), flush=True)
            path.unlink()
    C.write_table(rows, out, "native")
    return rows


THRESHOLD_SIZES = (25, 50, 100, 200, 400)


def threshold(sizes_list=THRESHOLD_SIZES, repeat: int = 2, res=RES) -> List[dict]:
    """Where curves start to pay: for each N, the scene built with built-in spheres and with
    curves (``sphere_shapes="curve"``) in this process, CPU seconds of compile + load and of
    a second ``direct`` render (medians of ``repeat``, the two kinds interleaved)."""
    import io
    import resource
    import drjit as dr
    import mitsuba as mi
    from ..native import options_from
    from ..native.compiler import build
    from ..overrides import Overrides, apply
    from ..parser import parse_string
    from ..render import select_variant
    select_variant("auto")

    def cpu():
        u = resource.getrusage(resource.RUSAGE_SELF)
        return u.ru_utime + u.ru_stime
    acc = {}
    for _ in range(repeat):
        for n in sizes_list:
            f = io.StringIO()
            gen.WRITERS["spheres"](f, n)
            m = apply(parse_string(f.getvalue()), Overrides(res=res))
            for mode in ("builtin", "curve"):
                c0 = cpu()
                b = build(m, options_from({"sphere_shapes": mode}))
                scene = mi.load_dict(b.load_dict())
                c1 = cpu()
                integ = mi.load_dict({"type": "direct"})
                for seed in range(2):
                    c2 = cpu()
                    img = mi.render(scene, integrator=integ, spp=1, seed=seed)
                    dr.eval(img)
                    dr.sync_thread()
                    c3 = cpu()
                acc.setdefault((n, mode), []).append((c1 - c0, c3 - c2, len(b.bsdfs)))
    rows = []
    for n in sizes_list:
        r = {"n": n}
        for mode in ("builtin", "curve"):
            v = sorted(acc[(n, mode)])
            r[f"{mode}_load_cpu"] = C.median([x[0] for x in v])
            r[f"{mode}_direct_cpu"] = C.median([x[1] for x in v])
            r[f"{mode}_bsdfs"] = v[0][2]
        rows.append(r)
    return rows


THRESHOLD_COLS = [("N", "n", "{}"), ("built-in: BSDFs", "builtin_bsdfs", "{}"),
                  ("built-in: compile + load CPU s", "builtin_load_cpu", "{:.3f}"),
                  ("built-in: direct CPU s", "builtin_direct_cpu", "{:.3f}"),
                  ("curve: BSDFs", "curve_bsdfs", "{}"),
                  ("curve: compile + load CPU s", "curve_load_cpu", "{:.3f}"),
                  ("curve: direct CPU s", "curve_direct_cpu", "{:.3f}")]


def _gradient_scene(n_small: int = 150, seed: int = 3) -> str:
    import numpy as np
    rng = np.random.default_rng(seed)
    lines = ["BEGIN_SCENE RESOLUTION 64 64 CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 4 "
             "CENTER 0 0 -4 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA",
             "BACKGROUND 0.3 0.3 0.3 LIGHT CENTER 2 3 -5 RAD 0.5 COLOR 1 1 1",
             "TEXDEF t AMBIENT 0 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.9 0.4 0.2 TEXFUNC 0",
             "SPHERE CENTER 0 0 0 RAD 0.6 t"]
    lines += [f"SPHERE CENTER {x:.3f} {y:.3f} 2 RAD 0.05 t" for x, y in rng.uniform(-1.5, 1.5, (n_small, 2))]
    return "\n".join(lines + ["END_SCENE"])


def curve_gradient(spp: int = 64, seeds: int = 4, h: float = 0.02, integrator: str = "prb_projective") -> List[dict]:
    """d loss / d x of the big sphere (x-ramp-weighted mean image) by AD, built-in sphere
    against the same sphere as a curve segment (AD through the raw ``control_points``: the sum
    of the x gradients of its two control points, times k), and by central differences of
    the model-unit x (h, ``seeds`` seeds averaged) through the ``sphere.0.center`` key."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    from .. import load_string
    from ..render import select_variant
    select_variant("auto")
    text = _gradient_scene()
    W = mi.TensorXf(np.repeat(np.linspace(0, 1, 64)[None, :, None], 64, 0).repeat(3, 2).astype(np.float32))

    def loss(img):
        return dr.mean(img * W, axis=None)
    rows = []
    for mode in ("builtin", "curve"):
        ts = load_string(text, engine="mitsuba", sphere_shapes=mode)
        integ = {"type": integrator}
        p = ts.params
        ads = []
        for sd in range(seeds):
            if mode == "builtin":
                c = p["sphere.0.center"]
                dr.enable_grad(c)
                p.update()
                dr.backward(loss(ts.render(spp=spp, seed=sd, integrator=integ)))
                ads.append(float(dr.grad(c).x[0]))
                dr.disable_grad(c)
            else:
                raw = mi.traverse(ts.scene)
                key = f"{ts.built.curves[0].key}.control_points"
                cp = raw[key]
                dr.enable_grad(cp)
                raw.update()
                img = ts._compose(mi.render(ts.scene, raw, integrator=ts.integrator(integ), spp=spp, seed=sd))
                dr.backward(loss(img))
                g = np.array(dr.grad(cp))
                j = int(ts.built.sphere_segment[0])
                ads.append(float(g[8 * j] + g[8 * j + 4]) * ts.built.world_scale)
                dr.disable_grad(cp)
        vals = []
        for sign in (1, -1):
            p["sphere.0.center"] = mi.Point3f(h * sign, 0, 0)
            p.update()
            vals.append(float(np.mean([loss(ts.render(spp=spp, seed=sd, integrator=integ)).array[0]
                                       for sd in range(seeds)])))
        rows.append({"sphere": mode, "ad": float(np.mean(ads)), "fd": (vals[0] - vals[1]) / (2 * h)})
    return rows


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.native",
                                 description="where many-sphere curves start to pay (the sphere_shapes threshold)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--doc", type=Path, default=None, help="write the table into this page")
    ap.add_argument("--gradient", action="store_true",
                    help="instead: a sphere's x gradient through a curve against a built-in sphere and finite differences")
    a = ap.parse_args(argv)
    from .. import docs_tables
    if a.gradient:
        rows = curve_gradient()
        print(C.markdown(rows, [("sphere as", "sphere", "{}"), ("AD (prb_projective)", "ad", "{:.5f}"),
                                ("central differences", "fd", "{:.5f}")]))
        return 0
    rows = threshold(repeat=a.repeat)
    cmd = "python -m tachyon2mi.bench.native" + (f" --repeat {a.repeat}" if a.repeat != 2 else "")
    body = C.markdown(rows, THRESHOLD_COLS) + "\n"
    print(body)
    if a.doc:
        docs_tables.write_section(a.doc, cmd.split(" --")[0] + " (threshold)", docs_tables.header(
            cmd, f"{C.drjit_target()}; gen_spheres.py scenes at 512x512, 1 spp; {C.load()}.") + body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
