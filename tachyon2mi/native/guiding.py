"""Projective integrators keep their indirect (shadow) boundary term when guiding fails.

Mitsuba 3.9.1's ``direct_projective`` and ``prb_projective`` rebuild, on every gradient
render, the guiding distribution of the indirectly seen silhouettes (shadow edges) from
projected seed rays (``proj_seed_spp`` = 512 a pixel). When none of those seeds has a
non-zero contribution, the construction is abandoned ("No valid indirect silhouette
samples were found", or "Failed to build the Octree guiding distribution ... No non-zero
mass points remain"), ``proj_detail.guiding_distr`` stays None and
``render_indirect_silhouette`` then skips the whole indirect term: that render's shadow
gradients are zero, although the log speaks only of guiding. In the gradient bench's scene
the triangle's visible shadow is a thin penumbra beside its foot, 0-7 of the 393 216 seeds
of a 32×24 render contribute, and one render seed in eight lost the term
(docs/native_gradients.md, Mesh vertices: the shadow term).

:func:`keep_indirect_term` wraps one integrator object: a failed construction is retried
with other seeds (:data:`RETRIES` times), and if every try fails the term is sampled
without guiding (Mitsuba's own ``guiding='none'`` distribution, uniform over the boundary
sample space: unbiased, noisier). A retry only picks another guiding distribution; the
boundary samples that are rendered come from the render's own sampler, as before.
"""
from __future__ import annotations

# retries with other seeds before falling back to unguided sampling
RETRIES = 3
# xor-ed into the guiding seed of retry k (odd constants: distinct seeds)
_SALTS = (0x9E3779B9, 0x85EBCA6B, 0xC2B2AE35, 0x27D4EB2F)


def keep_indirect_term(integrator):
    """``integrator`` with its guiding construction retried and, at worst, replaced by
    unguided sampling, so that no render drops the indirect boundary term. Integrators
    without projective guiding (or with ``guiding='none'``) are returned as they are."""
    pd = getattr(integrator, "proj_detail", None)
    init = getattr(pd, "init_indirect_silhouette", None)
    if init is None or getattr(integrator, "guiding", "none") == "none" or getattr(pd, "_t2m_kept", False):
        return integrator
    import mitsuba as mi

    def init_kept(scene, sensor, seed):
        level = mi.log_level()
        mi.set_log_level(mi.LogLevel.Error)        # Mitsuba's warning would say the term is gone
        try:
            init(scene, sensor, seed)
            for salt in _SALTS[:RETRIES]:
                if pd.guiding_distr is not None:
                    return
                init(scene, sensor, seed ^ salt)
        finally:
            mi.set_log_level(level)
        if pd.guiding_distr is None:
            mi.Log(mi.LogLevel.Warn, f"{integrator.guiding} guiding for the indirect silhouettes could not be "
                                     f"built ({RETRIES + 1} tries); this render samples them without guiding")
            pd.guiding_distr = mi.ad.UniformDistr()

    pd.init_indirect_silhouette = init_kept
    pd._t2m_kept = True
    return integrator
