"""Tachyon's ambient occlusion (spec §6.6) for the ``tachyon`` integrator.

Tachyon's estimator at a hit point P with (ray-facing) normal N is

    AO = (2/S) · Σ_{k<S} V(ω_k) · F(ω_k) · (N·ω_k) · aocolour

with ω_k uniform on the hemisphere around N, V the visibility of an unbounded ray from
P (light spheres ignored) and F the transparent-shadow filter (§6.5). Its expectation is

    E[AO] = aocolour · (1/π) ∫_{H(N)} V F (N·ω) dω ,

which is ``aocolour`` under an open sky. Only that mean is reproduced: Tachyon reseeds
its generator at every pixel, so its per-pixel noise is a fixed pattern that no other
sampler reproduces.

The default sampler draws cosine-distributed directions (estimator: the mean of V·F),
placed on a randomly shifted rank-1 lattice per lane — S stratified directions from two
random numbers. Every sample is still marginally cosine-distributed, so the mean is
unchanged; the variance is much lower than Tachyon's independent uniform samples.
``distribution="uniform", stratified=False`` gives Tachyon's own estimator (independent
uniform-hemisphere samples, weight 2·N·ω), used by the tests to check that both agree in
the mean.

The samples are a symbolic ``dr.while_loop``: the kernel does not grow with S; the
occlusion ray of every sample is :meth:`TachyonIntegrator.shadow` with unlimited length.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from . import backend

# fractional part of the golden ratio: the second lattice coordinate of sample k is k·G mod 1
GOLDEN = 0.6180339887498949


def _frac(x):
    """x mod 1 for x ≥ 0, kept below 1 in float32."""
    f = x - dr.floor(x)
    return dr.minimum(f, 0.99999994)


class AmbientOcclusionTerm:
    """The AO term added to an integrator's diffuse sum D (spec §6.6).

    ``ao_settings`` is a :class:`tachyon2mi.model.AmbientOcclusion` (colour, samples,
    rescale_direct; the last one is the compiler's business: it only scales the lights).

    * ``samples``: overrides the per-hit sample count (``None``: the scene's). The mean
      does not depend on it; only the noise does.
    * ``distribution``: ``"cosine"`` (default) or ``"uniform"`` (Tachyon's).
    * ``stratified``: lattice-stratified samples (default) or independent ones.
    """

    def __init__(self, ao_settings, *, samples=None, distribution: str = "cosine", stratified: bool = True):
        if distribution not in ("cosine", "uniform"):
            raise ValueError(f"distribution must be 'cosine' or 'uniform', got {distribution!r}")
        n = int(ao_settings.samples if samples is None else samples)
        if n < 1:
            raise ValueError(f"ambient occlusion needs at least one sample, got {n}")
        self.color = tuple(float(c) for c in ao_settings.color)
        self.samples = n
        self.distribution = distribution
        self.stratified = bool(stratified)
        self.max_rays = 0               # lanes × samples evaluated so far (an upper bound on the rays)

    def __repr__(self):
        return (f"AmbientOcclusionTerm(color={self.color}, samples={self.samples}, "
                f"distribution={self.distribution!r}, stratified={self.stratified})")

    # ------------------------------------------------------------------ sampling
    def _direction(self, u1, u2):
        """Local direction (z = cos θ) and the estimator's weight for that sample."""
        if self.distribution == "cosine":
            w = mi.warp.square_to_cosine_hemisphere(mi.Point2f(u1, u2))
            return w, mi.Float(1.0)
        z = u1
        r = dr.sqrt(dr.maximum(1.0 - z * z, 0.0))
        s, c = dr.sincos(dr.two_pi * u2)
        return mi.Vector3f(r * c, r * s, z), 2.0 * z

    def evaluate(self, shadows, scene, p, N, Ng, self_sph, out, rng, gate, lane=0):
        """AO colour for each lane (zero where ``gate`` is false); see the module docstring.

        ``shadows`` is the integrator's shadow query (its ``trace`` traces the rays), ``rng``
        an ``mi.PCG32`` with one stream per lane (advanced in place), or None: one seeded
        here (``lane``: the camera ray's number under a scalar variant)."""
        n = dr.width(p)
        S = self.samples
        if rng is None:
            rng = backend.rng(n, mi.UInt64(0x853C49E6748FEC1B), lane if backend.scalar() else 0)
        frame = mi.Frame3f(mi.Vector3f(N))
        # opaque: one compiled kernel serves every sample count
        S = dr.opaque(mi.UInt32, S)
        inv_s = dr.opaque(mi.Float, 1.0 / self.samples)
        gate = mi.Bool(gate)

        def trace(local, weight, active):
            wd = frame.to_world(local)
            vis, filt = shadows.trace(scene, p, Ng, wd, mi.Float(dr.inf), self_sph, dr.dot(out, wd) > 0, active)
            return dr.select(vis, weight * filt, 0.0)

        if self.stratified:
            shift1 = rng.next_float32(gate)
            shift2 = rng.next_float32(gate)

            def cond(k, acc):
                return gate & (k < S)

            def body(k, acc):
                kf = mi.Float(k)
                u1 = _frac((kf + 0.5) * inv_s + shift1)
                u2 = _frac(kf * GOLDEN + shift2)
                local, weight = self._direction(u1, u2)
                return k + 1, acc + trace(local, weight, gate & (k < S))

            _, acc = dr.while_loop((dr.zeros(mi.UInt32, n), dr.zeros(mi.Float, n)), cond, body,
                                   label="tachyon_ao")
        else:
            def cond(k, acc, rng):
                return gate & (k < S)

            def body(k, acc, rng):
                u1 = rng.next_float32(gate)
                u2 = rng.next_float32(gate)
                local, weight = self._direction(u1, u2)
                return k + 1, acc + trace(local, weight, gate & (k < S)), rng

            _, acc, rng2 = dr.while_loop((dr.zeros(mi.UInt32, n), dr.zeros(mi.Float, n), rng), cond, body,
                                         label="tachyon_ao")
            rng.state = rng2.state
        self.max_rays += n * self.samples
        acc = dr.select(gate, acc * inv_s, 0.0)
        return mi.Color3f(*self.color) * acc
