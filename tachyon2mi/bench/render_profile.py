"""Where the render phase's time goes, per scene, in CPU seconds (user + system of this
process, all threads), which stay comparable on a machine other jobs load::

    python -m tachyon2mi.bench.render_profile --scenes balls,teapot,dna,lattice,820spheres,island

For each scene: the render phase's CPU seconds (the integrator's render calls, the compile
left out; median of ``--repeat`` renders after one warm-up render in this process), the
main thread's share of it, its CPU seconds spent tracing the levels in Python, the
levels (rays per level and the kernel time of each level's kernel), the kernels launched
and where they came from (compiled, Dr.Jit's memory or disk cache), and tachyon-nox's
whole process in CPU seconds (2 threads) with the ratio.  ``--no-shadows`` renders every
shadow ray as unblocked (the images differ: a measurement of the shadow rays' share, not
a render).  ``--loops`` counts instead how often each of the engine's loops runs: grid
cells walked and spheres tested per ray, Embree searches per ray, shadow rays, and
the share of each loop's packet lanes that do work.
"""
from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
from typing import List

from .pixel_hashes import scene_paths


def _cpu() -> float:
    t = os.times()
    return t.user + t.system


def _thread_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_THREAD)
    return r.ru_utime + r.ru_stime


def tachyon_cpu(path, threads: int = 2) -> float:
    """tachyon-nox's whole process, user + system seconds (its children's rusage)."""
    exe = shutil.which("tachyon-nox")
    if exe is None:
        return float("nan")
    with tempfile.TemporaryDirectory() as d:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        subprocess.run([exe, str(path), "-format", "PPM", "-o", os.path.join(d, "t.ppm"),
                        "-numthreads", str(threads)], cwd=str(path.parent), capture_output=True, timeout=600)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


class _Meter:
    """Wraps the integrator's render call and the level's Python call to time them."""

    def __init__(self):
        from ..plugins import tachyon_integrator as TI
        from ..plugins.engine import level as LV
        self.render_cpu = self.main_cpu = self.trace_cpu = 0.0
        cls, lv = TI.TachyonIntegrator, LV.WavefrontLevel
        self._undo = [(cls, "render_image", cls.render_image), (lv, "__call__", lv.__call__)]
        ri, call = cls.render_image, lv.__call__
        meter = self

        def render_image(self, *a, **k):
            import drjit as dr
            c, m = _cpu(), _thread_cpu()
            img = ri(self, *a, **k)
            dr.eval(img)
            dr.sync_thread()
            meter.render_cpu += _cpu() - c
            meter.main_cpu += _thread_cpu() - m
            return img

        def level(self, *a, **k):
            # the main thread's CPU time in the level's Python call: its tracing (no kernel
            # runs meanwhile: the scheduler waits for each level's kernel before the next)
            m = _thread_cpu()
            out = call(self, *a, **k)
            meter.trace_cpu += _thread_cpu() - m
            return out
        cls.render_image, lv.__call__ = render_image, level

    def reset(self):
        self.render_cpu = self.main_cpu = self.trace_cpu = 0.0

    def close(self):
        for owner, name, f in self._undo:
            setattr(owner, name, f)


def _no_shadows():
    from ..plugins.engine import shadows as SH
    import mitsuba as mi
    orig = SH.ShadowQuery.trace
    SH.ShadowQuery.trace = lambda self, scene, p, Ng, L, dist, ss, so, active, exact_self=False: \
        (mi.Bool(active), mi.Float(1.0))
    return lambda: setattr(SH.ShadowQuery, "trace", orig)


LOOP_MODULES = ("grid_walk", "shadows", "closest_hit", "lights")


def loop_counts(path, res=(256, 256), threads: int = 2) -> dict:
    """Per labelled loop of the engine: (lanes that enter it, lanes it is called with,
    iterations per entering lane, most iterations of a lane, lane use: the share of the
    packets' lane-trips that do work, a packet running as long as its longest lane), from
    one render at ``res``
    with evaluated loops (each loop's trip counts can then be read; the nesting stays:
    an inner loop is called once per outer iteration)."""
    import importlib
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    from ..errors import WarningSink
    from ..options import RenderOptions
    from ..overrides import Overrides, apply
    from ..parser import parse
    from ..render import render
    counts = {}
    real = dr.while_loop
    lanes = vector_width()

    def counted(state, cond, body, label=None, **kw):
        st = tuple(state)
        entering = np.array(cond(*st))
        out = real((dr.zeros(mi.UInt32, entering.size), *st), lambda c, *s: cond(*s),
                   lambda c, *s: (c + 1, *body(*s)), label=label, **kw)
        trips = np.array(out[0])
        e = counts.setdefault(label, [0, 0, 0, 0, 0])
        e[0] += int(np.count_nonzero(entering))
        e[1] += entering.size
        e[2] += int(trips.sum())
        e[3] = max(e[3], int(trips.max()) if trips.size else 0)
        # a packet of `lanes` neighbouring lanes runs as long as its longest lane
        packets = np.resize(trips, -(-trips.size // lanes) * lanes)
        packets[trips.size:] = 0
        e[4] += lanes * int(packets.reshape(-1, lanes).max(axis=1).sum())
        return out[1:]

    class _Dr:
        def __getattr__(self, k):
            return counted if k == "while_loop" else getattr(dr, k)
    mods = [importlib.import_module(f"..plugins.engine.{m}", __package__) for m in LOOP_MODULES]
    cwd = os.getcwd()
    os.chdir(path.parent)
    try:
        for m in mods:
            m.dr = _Dr()
        scene = apply(parse(str(path), warn=WarningSink()), Overrides(res=res))
        with dr.scoped_set_flag(dr.JitFlag.SymbolicLoops, False):
            render(scene, RenderOptions(threads=threads, progress="off"), warn=WarningSink())
    finally:
        for m in mods:
            m.dr = dr
        os.chdir(cwd)
    return {k: (a, n, it / max(a, 1), mx, it / max(slots, 1)) for k, (a, n, it, mx, slots) in counts.items()}


def vector_width() -> int:
    """Lanes of Dr.Jit's LLVM packets (drjit-core's C API; no Python binding in 1.5)."""
    import ctypes
    from ..llvm import _core_lib
    f = _core_lib()._Z21jit_llvm_vector_widthv
    f.restype = ctypes.c_uint32
    return int(f())


def profile(path, repeat: int, threads: int) -> dict:
    import drjit as dr
    from ..errors import WarningSink
    from ..options import RenderOptions
    from ..parser import parse
    from ..render import render
    cwd = os.getcwd()
    os.chdir(path.parent)
    meter = _Meter()
    try:
        scene = parse(str(path), warn=WarningSink())
        opts = RenderOptions(threads=threads, progress="off")
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history()
        render(scene, opts, warn=WarningSink())          # warm-up: kernels into memory
        first = dr.kernel_history()
        runs = []
        for _ in range(repeat):
            meter.reset()
            res = render(scene, opts, warn=WarningSink())
            hist = dr.kernel_history()
            runs.append((meter.render_cpu, meter.main_cpu, meter.trace_cpu, res.stats["render_s"], hist))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        meter.close()
        os.chdir(cwd)
    runs.sort(key=lambda r: r[0])
    cpu, main, trace, render_s, hist = runs[len(runs) // 2]
    jit = [e for e in hist if str(e["type"]).endswith("JIT")]
    levels = [(e["size"], e["execution_time"]) for e in jit if e.get("operation_count", 0) > 100]
    # Dr.Jit's own time per kernel: assembling its IR and looking it up (codegen), and
    # LLVM's compile where the lookup failed (backend), wall milliseconds
    jit_ms = sum(e.get("codegen_time", 0.0) + e.get("backend_time", 0.0) for e in hist)
    src = {"compiled": 0, "memory": 0, "disk": 0}
    for e in first:
        if "cache_hit" in e:
            src["compiled" if not e["cache_hit"] else "disk" if e.get("cache_disk") else "memory"] += 1
    return {"scene": path.stem, "cpu": cpu, "main": main, "trace": trace, "render_s": render_s,
            "median_of": len(runs), "levels": levels, "jit_ms": jit_ms, "launches": len(hist), "jit": len(jit),
            "first_render_kernels": src, "spread": (runs[0][0], runs[-1][0])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tachyon2mi.bench.render_profile",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="balls,teapot,dna,lattice,820spheres,island")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-shadows", action="store_true", help="every shadow ray unblocked (images differ)")
    ap.add_argument("--no-tachyon", action="store_true", help="do not run tachyon-nox")
    ap.add_argument("--loops", action="store_true",
                    help="instead: trip counts of the engine's loops, one render at 256x256 (evaluated loops)")
    a = ap.parse_args(argv)
    from ..render import select_variant
    select_variant("auto")
    undo = _no_shadows() if a.no_shadows else None
    rows: List[dict] = []
    if a.loops:
        for p in scene_paths(a.scenes.split(",")):
            print(f"{p.stem} (256x256): loop: lanes entering / lanes called, trips per entering lane, most, "
                  f"lane use")
            for k, (e, n, per, mx, use) in loop_counts(p, threads=a.threads).items():
                print(f"    {k}: {e}/{n}, {per:.2f}, {mx}, {100 * use:.0f} %", flush=True)
        return 0
    try:
        for p in scene_paths(a.scenes.split(",")):
            r = profile(p, a.repeat, a.threads)
            t = float("nan") if a.no_tachyon else statistics.median(tachyon_cpu(p, a.threads) for _ in range(a.repeat))
            lv = ", ".join(f"{n}: {ms:.0f}" for n, ms in r["levels"])
            print(f"{r['scene']}: render CPU {r['cpu']:.3f} s (main thread {r['main']:.3f}, tracing "
                  f"{1e3 * r['trace']:.1f} ms; runs {r['spread'][0]:.3f}-{r['spread'][1]:.3f}), render_s "
                  f"{r['render_s']:.3f}; tachyon-nox process CPU {t:.3f} s, ratio {r['cpu'] / t:.2f}\n"
                  f"    {len(r['levels'])} levels (rays: kernel ms) {lv}; {r['launches']} launches, "
                  f"{r['jit']} JIT kernels (IR and lookup {r['jit_ms']:.1f} ms wall); warm-up render's kernels "
                  f"{r['first_render_kernels']}", flush=True)
            rows.append(r)
    finally:
        if undo:
            undo()
    return 0


if __name__ == "__main__":
    sys.exit(main())
