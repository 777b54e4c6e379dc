"""Minimal models: does a scene pay for integrator features it does not use?

The integrator (``plugins/tachyon_integrator.py``) decides in Python, while tracing,
which code goes into the kernels: each of the switches below adds code only when the
compiled scene has it (planes and infinite cylinders, clip groups, rings, boxes,
triangles, cylinders, spheres, VCSTRI colours, outlines, Raster3D alpha, neighbour
lists, light spheres, volumes, fog, gradient backgrounds, AO, shader mode).  For every
scene this part lists the switches that are on and measures our ``render_s`` (median
of N after two untimed renders of each variant, one fresh process per scene, variants
interleaved A B C A B C)
with one feature forced on by adding an object that changes no pixel:

* ``+plane``: a PLANE through a point 10^4 scene units behind the camera, facing away
  (it can show in backward reflections: see ``mae``);
* ``+clip``: a START_CLIPGROUP (plane 0 0 0 -1, which clips everything in the group)
  around one tiny sphere behind the camera;
* ``+ring``: a tiny RING behind the camera;
* ``+fog``: FOG LINEAR starting at 10^30 (scenes without fog only).

``cost %`` = render_s(variant) / render_s(scene) − 1, and ``mae`` checks that the image
did not change.  A timed render that compiled a kernel (Dr.Jit's kernel history says
so: some scenes trace a slightly different kernel from one render to the next) is not
a warm time: it is left out of the median and counted in ``recompiles``.  A cost above 5 % for a feature means the gating in the integrator is
what keeps scenes without that feature from paying it.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import List, Optional

from . import common as C

_CHILD = r"""
import json, os, re, statistics, sys, tempfile
import numpy as np
from tachyon2mi.errors import WarningSink
from tachyon2mi.parser import parse
from tachyon2mi.render import render, select_variant
from tachyon2mi.options import RenderOptions
from tachyon2mi.overrides import Overrides, apply
from tachyon2mi.compile import compile_scene

select_variant("llvm_ad_rgb")
path, repeat, max_spp = sys.argv[1], int(sys.argv[2]), int(sys.argv[4])
res = tuple(int(x) for x in sys.argv[3].split("x")) if sys.argv[3] != "-" else None
text = open(path, errors="replace").read()

def load(t):
    fd, p = tempfile.mkstemp(suffix=".dat", dir=os.path.dirname(os.path.abspath(path)) if os.access(os.path.dirname(os.path.abspath(path)), os.W_OK) else None)
    with os.fdopen(fd, "w") as fh:
        fh.write(t)
    try:
        s = parse(p, warn=WarningSink())
    finally:
        os.unlink(p)
    return apply(s, Overrides(res=res)) if res else s

base = parse(path, warn=WarningSink())
if res:
    base = apply(base, Overrides(res=res))
cam = base.camera
c = np.array(cam.center, float); v = np.array(cam.viewdir, float); v /= np.linalg.norm(v)
far = c - 1e4 * v
F = " ".join(f"{x:.6g}" for x in far)
N = " ".join(f"{x:.6g}" for x in -v)
TEX = "TEXTURE AMBIENT 0 DIFFUSE 0 SPECULAR 0 OPACITY 1 COLOR 0 0 0 TEXFUNC 0"
extra = {
    "+plane": f"PLANE CENTER {F} NORMAL {N} {TEX}\n",
    "+clip": f"START_CLIPGROUP NUMPLANES 1 0 0 0 -1\nSPHERE CENTER {F} RAD 0.001 {TEX}\nEND_CLIPGROUP\n",
    "+ring": f"RING CENTER {F} NORMAL {N} INNER 0.001 OUTER 0.002 {TEX}\n",
}
if base.settings.fog.mode == "off":
    extra["+fog"] = "FOG LINEAR START 1e30 END 2e30 DENSITY 1 COLOR 0 0 0\n"
m = list(re.finditer(r"END_SCENE", text, re.IGNORECASE))
scenes = {"scene": base}
errors = {}
if m:
    k = m[-1].start()
    for name, add in extra.items():
        try:
            scenes[name] = load(text[:k] + add + text[k:])
        except Exception as e:
            errors[name] = f"{type(e).__name__}: {e}"

def switches(sc):
    comp = compile_scene(sc)
    I = comp.integrator
    on = [k[4:] for k, val in I.t.items() if k.startswith("has_") and val is True]
    if I.planes: on.append(f"planes({len(I.planes)})")
    if I.icyls: on.append(f"infcyl({len(I.icyls)})")
    if I.clip_planes: on.append(f"clip({len(I.clip_planes)})")
    if I.volumes: on.append(f"volumes({len(I.volumes)})")
    if I.light_spheres: on.append("light_spheres")
    if I.ao is not None: on.append("ao")
    S = I.settings
    if S.fog.mode != "off": on.append(f"fog({S.fog.mode})")
    if S.gradient is not None: on.append("gradient")
    on.append(f"shader={S.shader_mode}")
    # a feature can move the spheres off the grid (a ring: no longer spheres alone)
    on.append(f"spheres={comp.info.get('spheres')}")
    return on

out = {"features": sorted(base.features), "errors": errors, "variants": {}}
try:
    out["switches"] = switches(base)
    for name, sc in scenes.items():
        if name != "scene":
            sw = set(switches(sc)) - set(out["switches"])
            out["variants"][name] = {"switches": sorted(sw)}
    spp = base.camera.antialiasing + 1
    opts = RenderOptions(threads=2, progress="off", spp=min(spp, max_spp) if max_spp > 0 else None)
    import drjit as dr
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    def compiled():
        return sum(1 for e in dr.kernel_history() if "cache_hit" in e and not e["cache_hit"])
    imgs = {}
    times = {name: [] for name in scenes}
    recompiles = {name: 0 for name in scenes}
    for _ in range(2):                       # warm-up: a scene's 2nd render in a process may
        for name, sc in scenes.items():      # trace a slightly different kernel than its 1st
            imgs[name] = render(sc, opts).image
    compiled()
    for _ in range(repeat):
        for name, sc in scenes.items():
            t = render(sc, opts).stats["render_s"]
            if compiled():                   # a kernel was compiled again: not a warm time
                recompiles[name] += 1
            else:
                times[name].append(t)
    med = lambda xs: statistics.median(xs) if xs else None
    out["recompiles"] = recompiles
    out["render_s"] = med(times["scene"])
    out["spp"] = opts.spp or spp
    out["res"] = "x".join(map(str, base.resolution))
    q = lambda a: np.clip(np.round(a * 255), 0, 255)
    for name in scenes:
        if name == "scene":
            continue
        t = med(times[name])
        out["variants"][name].update(render_s=t,
                                     cost=t / out["render_s"] - 1.0 if t and out["render_s"] else None,
                                     mae=float(np.abs(q(imgs[name]) - q(imgs["scene"])).mean()))
except Exception as e:
    out["error"] = f"{type(e).__name__}: {e}"
print(json.dumps(out))
"""

VARIANTS = ["+plane", "+clip", "+ring", "+fog"]


def run(scenes: List[Path], repeat: int, res: Optional[tuple], out: Optional[Path],
        timeout: float = 600, max_spp: int = 0) -> List[dict]:
    rows = []
    for path in scenes:
        row = {"scene": path.stem}
        try:
            p = subprocess.run([sys.executable, "-c", _CHILD, str(path), str(repeat),
                                f"{res[0]}x{res[1]}" if res else "-", str(max_spp)],
                               capture_output=True, text=True, env=C.conf._package_env(),
                               timeout=timeout, cwd=str(path.parent))
            d = json.loads(p.stdout.strip().splitlines()[-1]) if p.stdout.strip() else \
                {"error": (p.stderr.strip().splitlines() or ["?"])[-1]}
        except subprocess.TimeoutExpired:
            d = {"error": f"timed out after {timeout:g} s"}
        except ValueError:
            d = {"error": (p.stderr.strip().splitlines() or ["?"])[-1]}
        rc = d.get("recompiles") or {}
        row.update(res=d.get("res"), spp=d.get("spp"), render_s=d.get("render_s"),
                   recompiles=sum(rc.values()) if rc else None,
                   features=" ".join(d.get("features", [])),
                   switches=" ".join(d.get("switches", [])), error=d.get("error"))
        for v in VARIANTS:
            vd = d.get("variants", {}).get(v, {})
            row[f"{v}_cost"] = vd.get("cost")
            row[f"{v}_mae"] = vd.get("mae")
            row[f"{v}_adds"] = " ".join(vd.get("switches", [])) or None
        if d.get("errors"):
            row["variant_errors"] = d["errors"]
        rows.append(row)
        print("  " + "  ".join(f"{k}={C.fmt(v)}" for k, v in row.items() if v is not None), flush=True)
    C.write_table(rows, out, "minimal")
    _chart(rows, out)
    return rows


def pct(v):
    return None if v is None else 100.0 * v


COLS = [("scene", "scene", "{}"), ("res", "res", "{}"), ("spp", "spp", "{}"),
        ("render_s", "render_s", "{:.3f}"), ("timed renders that recompiled", "recompiles", "{}"),
        ("features (parser)", "features", "{}"),
        ("integrator switches on", "switches", "{}")] + \
       [(f"{v} cost %", f"{v}_pct", "{:+.0f}") for v in VARIANTS]


def table_rows(rows):
    out = []
    for r in rows:
        r = dict(r)
        for v in VARIANTS:
            r[f"{v}_pct"] = pct(r.get(f"{v}_cost"))
        out.append(r)
    return out


def _chart(rows, out):
    plt = C.pyplot() if out else None
    rs = [r for r in rows if r.get("render_s")]
    if plt is None or not rs:
        return
    fig, ax = plt.subplots(figsize=(max(6, 0.35 * len(rs)), 4))
    width = 0.8 / len(VARIANTS)
    for j, v in enumerate(VARIANTS):
        ax.bar([i + (j - 1.5) * width for i in range(len(rs))],
               [100 * (r.get(f"{v}_cost") or 0) for r in rs], width, label=v)
    ax.axhline(5, color="r", lw=0.7, ls="--", label="5 %")
    ax.set_xticks(range(len(rs)))
    ax.set_xticklabels([r["scene"] for r in rs], rotation=70, fontsize=7)
    ax.set_ylabel("render_s cost of one forced feature, %")
    ax.legend(fontsize=7)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    C.chart_note(fig, C.machine_line())
    fig.savefig(out / "minimal.png", dpi=110)
    plt.close(fig)
