"""Rendering a parsed scene: variant choice (with the libLLVM guard), compilation,
sample passes, progress, timings (``--stats``).

Everything Mitsuba-related is imported here, on first use, so that parsing and
``--check`` stay free of it.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .compile import NotSupported  # noqa: F401  (re-exported: the CLI catches it)
from .errors import SceneError
from .options import RenderOptions


@dataclass
class RenderResult:
    image: np.ndarray                 # float32 (H, W, 3), linear, row 0 = top
    alpha: Optional[np.ndarray]
    stats: dict = field(default_factory=dict)


def _cuda_works() -> bool:
    try:
        import drjit as dr
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:
        return False


# A GPU run has not verified the CUDA path yet (conformance and tests): until one has,
# ``auto`` means the CPU and cuda_ad_rgb is an explicit, unverified choice (docs/callers.md).
CUDA_VERIFIED = False


def registration_variant() -> str:
    """The active Mitsuba variant, the default one selected where none is set yet: Python
    plugins are registered per variant (:mod:`tachyon2mi.native.plugins` and its kin)."""
    import mitsuba as mi
    return mi.variant() or select_variant("auto")


def select_variant(name: str = "auto", stream=None) -> str:
    """Set and return the Mitsuba variant.  ``auto``: ``llvm_ad_rgb`` (the CPU backend, on a
    libLLVM that drjit can use, never the 14/15 that abort) -- also where a GPU works, since
    ``cuda_ad_rgb`` has not been verified by a GPU run (:data:`CUDA_VERIFIED`); that one is
    used only when asked for by name."""
    if name not in ("auto", "llvm_ad_rgb", "cuda_ad_rgb", "scalar_rgb"):
        raise SceneError(f"unknown variant '{name}' (expected auto, llvm_ad_rgb, cuda_ad_rgb or scalar_rgb)")
    gpu_auto = name == "auto" and CUDA_VERIFIED
    if name in ("auto", "llvm_ad_rgb"):
        from . import llvm
        try:
            llvm.ensure_llvm(stream=stream)
        except SceneError:
            if not gpu_auto or not _cuda_works():
                raise
    import mitsuba as mi
    if name == "auto":
        name = "cuda_ad_rgb" if gpu_auto and _cuda_works() and "cuda_ad_rgb" in mi.variants() else "llvm_ad_rgb"
    if name == "cuda_ad_rgb" and not _cuda_works():
        raise SceneError("--variant cuda_ad_rgb: no working CUDA device/driver was found "
                         "(use --variant llvm_ad_rgb for the CPU)")
    if mi.variant() != name:
        _set_variant(mi, name)
        if name == "llvm_ad_rgb":
            from . import llvm
            llvm.set_block_size()
            llvm.set_fast_gather()
    # the plugins register themselves for the active variant
    _register_plugins()
    return name


# The CLI sets this: Mitsuba's own differentiable integrators (prb, prbvolpath, …), which
# set_variant imports and @dr.syntax rewrites from source (~0.2 s of every process start
# here), are never used by a command-line render, so they are registered unrewritten. A
# library user's process is left alone.
LEAN_START = False


def _set_variant(mi, name: str) -> None:
    if not LEAN_START:
        mi.set_variant(name)
        return
    import drjit as dr
    real = dr.syntax

    def unrewritten(f=None, **_):
        return f if f is not None else (lambda g: g)
    dr.syntax = unrewritten
    try:
        mi.set_variant(name)
    finally:
        dr.syntax = real


def _register_plugins():
    """The plugin classes derive from the active variant's ``mi.BSDF``/``mi.Integrator``:
    (re)import them for the variant now set."""
    import importlib
    import mitsuba as mi
    from .plugins import tachyon_bsdf, tachyon_camera, tachyon_integrator
    for mod in (tachyon_bsdf, tachyon_camera, tachyon_integrator):
        if getattr(mod, "VARIANT", None) != mi.variant():
            importlib.reload(mod)


class Progress:
    """A one-line progress display on a terminal; silent on pipes."""

    def __init__(self, total: int, mode: str, estimate_s: float, stream=None):
        self.stream = stream or sys.stderr
        tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.on = (mode == "on") or (mode == "auto" and tty and estimate_s > 2.0)
        self.total = total
        self.t0 = time.perf_counter()

    def update(self, done: int):
        if not self.on:
            return
        el = time.perf_counter() - self.t0
        frac = done / max(self.total, 1)
        eta = el / frac - el if frac > 0 else 0.0
        bar = "#" * int(30 * frac)
        self.stream.write(f"\rrendering [{bar:<30}] {100 * frac:5.1f}%  {el:6.1f}s  eta {eta:6.1f}s")
        self.stream.flush()

    def close(self):
        if self.on:
            self.stream.write("\n")
            self.stream.flush()


def render(scene, options: RenderOptions = RenderOptions(), *, warn=None, stream=None) -> RenderResult:
    """Render a :class:`tachyon2mi.model.Scene`; returns the linear float image."""
    if options.engine == "mitsuba":
        from .native.render import render_native
        return render_native(scene, options, warn=warn)
    stats = {}
    t0 = time.perf_counter()
    variant = select_variant(options.variant, stream=stream)
    import drjit as dr
    if options.threads:
        dr.set_thread_count(int(options.threads))
    from . import memory
    from .compile import compile_scene, fast_bvh_of, sphere_grid_of
    W, H = scene.resolution
    spp = options.spp or (scene.camera.antialiasing + 1)
    memory.check_scene(scene, options)
    if options.volume == "physical" and scene.geometry.volumes:
        return _render_physical(scene, options, spp, warn, stats, t0)
    t1 = time.perf_counter()
    comp = compile_scene(scene, spp=spp, warn=warn,
                         weight_cutoff=options.weight_cutoff, fast_bvh=fast_bvh_of(options.bvh),
                         sphere_grid=sphere_grid_of(options.spheres))
    stats["compile_s"] = time.perf_counter() - t1
    budget = memory.budget(options.max_memory)
    plan = memory.passes(W, H, spp, None if budget is None else budget // 2)
    integ = comp.integrator
    t2 = time.perf_counter()
    scalar = variant.startswith("scalar")
    # scalar variants trace about 1 ms per camera ray here (balls.dat), the JIT ones ~0.1 µs
    per_ray = 1e-3 if scalar else 1e-7
    prog = Progress(len(plan), options.progress, estimate_s=per_ray * W * H * spp, stream=stream)
    if scalar:
        # one pass can take minutes: report progress within it (fraction of its rays)
        integ.progress_hook = lambda frac: prog.update(frac)
    total = None
    coverage = None
    offset = 0
    kernel_t = 0.0
    for i, n in enumerate(plan):
        img = integ.render_image(comp.scene, seed=options.seed, spp=n, sample_offset=offset)
        tk = time.perf_counter()
        dr.sync_thread()
        kernel_t += time.perf_counter() - tk + integ.kernel_s
        total = img if total is None else total + img
        cov = integ._coverage
        coverage = cov if coverage is None else coverage + cov
        if len(plan) > 1 and not isinstance(total, np.ndarray):
            dr.eval(total, coverage)
        offset += n
        if scalar:
            integ.progress_hook = lambda frac, i=i + 1: prog.update(i + frac)
        prog.update(i + 1)
    prog.close()
    image = np.array(total * (1.0 / spp), dtype=np.float32).reshape(H, W, 3)
    alpha = np.array(coverage * (1.0 / spp), dtype=np.float32).reshape(H, W)
    stats["render_s"] = time.perf_counter() - t2
    stats["kernel_s"] = kernel_t
    if not np.all(np.isfinite(image)):
        # never let a NaN reach a file: report it as a renderer fault (spec: no NaN pixels)
        bad = int(np.count_nonzero(~np.isfinite(image)))
        image = np.nan_to_num(image, nan=0.0, posinf=0.0, neginf=0.0)
        stats["nonfinite_pixels"] = bad
    stats.update(spp=spp, variant=variant, shapes=comp.shapes, primitives=comp.primitives,
                 passes=len(plan), levels=getattr(integ, "last_levels", None),
                 bvh=comp.info.get("bvh"), spheres=comp.info.get("spheres"))
    if getattr(integ, "pixel_mask", None) is not None:
        stats["traced_pixels"] = int(np.count_nonzero(integ.pixel_mask))
    stats["total_render_call_s"] = time.perf_counter() - t0
    return RenderResult(image=image, alpha=alpha, stats=stats)


def _render_physical(scene, options, spp, warn, stats, t0) -> RenderResult:
    """``--volume physical``: the SCALARVOL grids as an emission–absorption medium rendered
    by Mitsuba (a different look from Tachyon's march; only the volumes and the background
    are drawn)."""
    from .volume_physical import render_physical
    w = warn.warn if warn is not None and not callable(warn) else warn
    if w is not None and (scene.object_count() > len(scene.geometry.volumes) + len(scene.point_lights)
                          or len(scene.geometry.planes)):
        w("--volume physical draws only the SCALARVOL volumes and the background", None)
    t2 = time.perf_counter()
    image = render_physical(scene, spp=spp, seed=options.seed, warn=w)
    stats.update(compile_s=0.0, render_s=time.perf_counter() - t2, kernel_s=None, spp=spp,
                 variant=_current_variant(), shapes=len(scene.geometry.volumes),
                 primitives=len(scene.geometry.volumes), passes=1, levels=None,
                 total_render_call_s=time.perf_counter() - t0)
    return RenderResult(image=np.asarray(image, np.float32), alpha=None, stats=stats)


def _current_variant() -> str:
    import mitsuba as mi
    return mi.variant()
