"""Command-line rendering with the native engine (``--engine mitsuba``)."""
from __future__ import annotations

import time

import numpy as np


def _warn_fn(warn):
    return warn.warn if warn is not None and not callable(warn) else warn


# properties an integrator cannot do without (the rest keep Mitsuba's defaults)
INTEGRATOR_DEFAULTS = {"aov": {"aovs": "nn:sh_normal"}}


# integrators that take ``hide_emitters``: set where the environment lights the scene
# but the film background is what camera rays must show (docs/native.md, Ambient)
HIDES_EMITTERS = frozenset({"path", "volpath", "volpathmis", "direct", "prb", "prb_basic",
                            "direct_projective", "prb_projective"})


def integrator_dict(name: str, built=None) -> dict:
    d = {"type": name, **INTEGRATOR_DEFAULTS.get(name, {})}
    return built.with_film_background(d) if built is not None else d


def render_native(scene, options, *, warn=None):
    """Render a model with the native engine; returns a :class:`tachyon2mi.render.RenderResult`."""
    from ..render import RenderResult, select_variant
    t0 = time.perf_counter()
    variant = select_variant(options.variant)
    import drjit as dr
    import mitsuba as mi
    if options.threads:
        dr.set_thread_count(int(options.threads))
    from .compiler import NativeOptions, build
    opts = NativeOptions(materials=options.materials, lights=options.lights, spp=options.spp,
                          sensor=options.sensor).check()
    b = build(scene, opts, _warn_fn(warn))
    integ = b.default_integrator(False)
    if options.integrator:
        integ = integrator_dict(options.integrator, b)
    t1 = time.perf_counter()
    try:
        ms = mi.load_dict(b.load_dict(integ))
    except RuntimeError as e:
        from ..errors import SceneError
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise SceneError(f"--engine mitsuba: Mitsuba could not build the scene "
                         f"(integrator {integ['type']!r}): {msg}") from None
    t2 = time.perf_counter()
    img = np.asarray(mi.render(ms, spp=b.spp, seed=options.seed), np.float32)
    t3 = time.perf_counter()
    rgb = img[..., :3]
    alpha = img[..., 3] if img.shape[2] == 4 else None
    if alpha is not None and b.film_background is not None:
        rgb = rgb + (1.0 - alpha[..., None]) * b.film_background[None, None, :].astype(np.float32)
    stats = {"engine": "mitsuba", "integrator": integ["type"], "compile_s": t1 - t0, "load_s": t2 - t1,
             "render_s": t3 - t2, "spp": b.spp, "variant": variant,
             "shapes": len(ms.shapes()), "emitters": len(ms.emitters())}
    bad = ~np.isfinite(rgb)
    if bad.any():
        stats["nonfinite_pixels"] = int(np.count_nonzero(bad.any(axis=2)))
        rgb = np.nan_to_num(rgb, nan=0.0, posinf=0.0, neginf=0.0)
    stats["total_render_call_s"] = time.perf_counter() - t0
    return RenderResult(image=np.ascontiguousarray(rgb, np.float32), alpha=alpha, stats=stats)
