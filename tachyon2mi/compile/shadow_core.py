"""The shadow core: polytopes inscribed in the opaque solids, for an any-hit query that
proves a shadow ray blocked before the usual search.

The proxy mesh encloses each sphere and cylinder, so a proxy face a shadow ray meets says
nothing yet: the integrator has to find the face nearest along the ray and solve the
primitive behind it, face after face (``TachyonIntegrator.shadow``). A polytope *inside* a
solid S turns that around: if the segment from a shading point to a light passes a point of
it, the segment holds a point inside S, and a light outside S can only be reached by
crossing S's surface on the way — the ray is blocked by an opaque surface, whichever face
Embree happens to report first (``mi.Scene.ray_test``, an any-hit query). Only rays the core
does not stop go on to the exact search, which decides them as before, so the image is the
same bit for bit (tests/test_shadow_core.py).

That argument needs S to be a closed solid whose whole surface blocks:

* spheres with an opaque texture and no clip group;
* FCYLINDERs (capless tubes) likewise, and only where each end disk lies inside such a
  sphere, as in VMD-style ball-and-stick models and the lattice example: an open tube can be
  entered through its end, and a ray inside it that leaves the inscribed prism need not meet
  the wall;
* no light (point or spot) inside S or on its surface: a light inside a solid is reached
  without crossing anything (the integrator checks moved lights again at each render, and a
  texture made transparent through the API switches the core off for that render).

Each polytope sits strictly inside its solid: an icosahedron with its corners on a sphere
shrunk by ``1e-4·r`` plus ``1e-5`` of the scene's extent (float32 vertices and Embree's
edge tests round by ~1e-7 of the coordinates), an uncapped 8-sided prism inside a tube shrunk
the same way, radially and at both ends. Solids too small for that margin stay out. (An
octahedron, 8 faces instead of 20, stops fewer rays: lattice.dat renders 3–5 % slower.)

Whether the core pays depends on the scene: a shadow ray it does not stop costs one more
(empty) traversal. The integrator decides at its first render with a probe (see
``plugins/engine/core_gate.py``); measured with the core always on (in-process A/B, same
period): lattice −19 to −23 % of the render (75 % of its shadow rays are blocked), balls
+1–5 %, 820spheres, dna and the VMD exports within ±3 %.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .geometry import _ICO_F, _ICO_V, OPAQUE

PRISM_SIDES = 8             # (12: no faster on lattice.dat, A/B ×2)
# more core faces than this per camera sample: no core. Its build costs ~0.3 µs a face here
# (numpy and Embree's fast build), a render at least that per sample; lattice.dat has 0.17
# (45,684 faces at 512²), 10⁵ random spheres at 512² would have 8 (0.6 s of build for shadow
# rays that mostly come out clear there)
MAX_FACES_PER_SAMPLE = 0.5


@dataclass
class ShadowCore:
    """The core mesh and what the integrator needs to keep it valid."""
    positions: np.ndarray          # (V, 3) float32, local frame
    faces: np.ndarray              # (F, 3) uint32
    sphere_center: np.ndarray      # (S, 3) float64: the spheres in the core
    sphere_radius: np.ndarray      # (S,)
    tube_base: np.ndarray          # (C, 3) float64: the tubes in the core
    tube_axis: np.ndarray          # (C, 3) unit
    tube_len: np.ndarray           # (C,)
    tube_radius: np.ndarray        # (C,)
    textures: np.ndarray           # texture ids the core's solids use (must stay opaque)
    margin: float                  # absolute shrink margin (1e-5 of the scene's extent)
    extent: float                  # that extent: the largest |coordinate| of the solids and lights


def _spheres_holding(pos, center, radius, margin) -> np.ndarray:
    """Which spheres hold the point ``pos`` inside or on them (within the core's margins)."""
    return np.linalg.norm(center - pos, axis=1) <= radius * (1 + 1e-3) + margin


def _tubes_holding(pos, base, axis, length, radius, margin) -> np.ndarray:
    """Which finite tubes (as solid cylinders) hold ``pos`` inside or on them (margins)."""
    v = pos - base
    h = np.einsum("ij,ij->i", v, axis)
    rho = np.linalg.norm(v - h[:, None] * axis, axis=1)
    pad = 1e-3 * radius + margin
    return (rho <= radius + pad) & (h >= -pad) & (h <= length + pad)


def light_inside(pos, core: "ShadowCore") -> bool:
    """Whether the point ``pos`` (local frame) lies inside or on any of the core's solids,
    with the margins the core was built with."""
    pos = np.asarray(pos, np.float64)
    return bool(np.any(_spheres_holding(pos, core.sphere_center, core.sphere_radius, core.margin))
                or np.any(_tubes_holding(pos, core.tube_base, core.tube_axis, core.tube_len,
                                         core.tube_radius, core.margin)))


def build_core(g, built, opacity: np.ndarray, light_positions, samples: int) -> Optional[ShadowCore]:
    """The shadow core of a scene, or None where it would hold nothing or too much.

    ``g``: the scene's geometry; ``built``: :func:`geometry.build`'s result (local frame);
    ``opacity``: per texture; ``light_positions``: (L, 3) local positions of the point and
    spot lights; ``samples``: camera samples per render (W·H·spp), which caps the core's size."""
    S = len(g.spheres)
    C = len(built.cyl_rad)
    if S == 0:
        return None
    sr = g.spheres.radius.astype(np.float64)
    stex = g.spheres.texture.astype(np.int64)
    drawn = np.zeros(S, bool)
    drawn[built.opaque_spheres] = True
    drawn[built.single_spheres] = True
    s_ok = drawn & (sr > 0) & (g.spheres.clip < 0) & (opacity[stex] >= OPAQUE)
    if len(_ICO_F) * np.count_nonzero(s_ok) > MAX_FACES_PER_SAMPLE * samples:
        return None                         # (before any per-sphere work: 10⁶ spheres)
    sc = g.spheres.center.astype(np.float64) - built.origin
    lights = np.asarray(light_positions, np.float64).reshape(-1, 3)
    ext = max(float(np.abs(sc[s_ok]).max(initial=0.0) + sr[s_ok].max(initial=0.0)),
              float(np.abs(lights).max(initial=0.0)), 1e-30)
    margin_abs = 1e-5 * ext
    s_in = sr * (1 - 1e-4) - margin_abs
    s_ok &= s_in > 0.5 * sr
    for L in lights:
        s_ok &= ~_spheres_holding(L, sc, sr, margin_abs)
    # tubes: opaque, unclipped, each end disk inside a core sphere
    t_ok = np.zeros(C, bool)
    if C:
        ctex = g.cylinders.texture.astype(np.int64)
        trad = built.cyl_rad.astype(np.float64)
        tl = built.cyl_len.astype(np.float64)
        t_ok = (trad > 0) & (tl > 0) & (g.cylinders.clip < 0) & (opacity[ctex] >= OPAQUE)
        t_in = trad * (1 - 1e-4) - margin_abs
        t_ok &= (t_in > 0.5 * trad) & (tl > 8 * margin_abs)
        tb = built.cyl_base.astype(np.float64)
        ta = built.cyl_axis.astype(np.float64)
        ta = ta / np.maximum(np.linalg.norm(ta, axis=1), 1e-300)[:, None]
        for L in lights:
            t_ok &= ~_tubes_holding(L, tb, ta, tl, trad, margin_abs)
        if np.any(t_ok):
            t_ok &= _sealed(tb, ta, tl, trad, sc, sr, s_ok, t_ok)
    ns, nt = int(np.count_nonzero(s_ok)), int(np.count_nonzero(t_ok))
    if ns + nt == 0 or len(_ICO_F) * ns + 2 * PRISM_SIDES * nt > MAX_FACES_PER_SAMPLE * samples:
        return None
    pos, faces = [], []
    si = np.nonzero(s_ok)[0]
    P = sc[si, None, :] + s_in[si, None, None] * _ICO_V[None]       # (corners at radius 1)
    pos.append(P.reshape(-1, 3))
    faces.append((_ICO_F[None] + len(_ICO_V) * np.arange(ns)[:, None, None]).reshape(-1, 3))
    base = len(_ICO_V) * ns
    ti = np.nonzero(t_ok)[0]
    if nt:
        u = ta[ti]
        pick = np.where(np.abs(u[:, 0]) < 0.9, 0, 1)
        e = np.zeros_like(u)
        e[np.arange(nt), pick] = 1.0
        v1 = np.cross(u, e)
        v1 /= np.linalg.norm(v1, axis=1)[:, None]
        v2 = np.cross(u, v1)
        ang = 2 * np.pi * np.arange(PRISM_SIDES) / PRISM_SIDES
        ring = (np.cos(ang)[None, :, None] * v1[:, None, :] + np.sin(ang)[None, :, None] * v2[:, None, :]) \
            * t_in[ti, None, None]
        b0 = tb[ti] + u * margin_abs
        b1 = tb[ti] + u * (tl[ti] - margin_abs)[:, None]
        pos.append(np.concatenate([b0[:, None, :] + ring, b1[:, None, :] + ring], 1).reshape(-1, 3))
        k = np.arange(PRISM_SIDES)
        k1 = (k + 1) % PRISM_SIDES
        quad = np.concatenate([np.stack([k, k1, k + PRISM_SIDES], 1),
                               np.stack([k1, k1 + PRISM_SIDES, k + PRISM_SIDES], 1)])
        faces.append((quad[None] + base + 2 * PRISM_SIDES * np.arange(nt)[:, None, None]).reshape(-1, 3))
    used = np.unique(np.r_[stex[si], g.cylinders.texture.astype(np.int64)[ti] if nt else np.zeros(0, np.int64)])
    return ShadowCore(
        positions=np.ascontiguousarray(np.concatenate(pos), np.float32),
        faces=np.ascontiguousarray(np.concatenate(faces), np.uint32),
        sphere_center=sc[si], sphere_radius=sr[si],
        tube_base=tb[ti] if nt else np.zeros((0, 3)), tube_axis=ta[ti] if nt else np.zeros((0, 3)),
        tube_len=tl[ti] if nt else np.zeros(0), tube_radius=trad[ti] if nt else np.zeros(0),
        textures=used, margin=margin_abs, extent=ext)


def _sealed(tb, ta, tl, trad, sc, sr, s_ok, t_ok) -> np.ndarray:
    """For each tube, whether both end disks lie inside some core sphere (h² + (ρ + r)² < R²
    with h, ρ the axial and radial offsets of the sphere's centre from the end's centre).
    A sphere that holds an end holds its centre: a grid of the spheres' centres with cells
    as wide as the largest radius finds the candidates among each end's 27 cells."""
    out = np.zeros(len(t_ok), bool)
    ti = np.nonzero(t_ok)[0]
    si = np.nonzero(s_ok)[0]
    if len(ti) == 0 or len(si) == 0:
        return out
    ends = np.concatenate([tb[ti], tb[ti] + ta[ti] * tl[ti, None]])       # (2T, 3)
    axis = np.concatenate([ta[ti], ta[ti]])
    r = np.concatenate([trad[ti], trad[ti]])
    c, R = sc[si], sr[si]
    h = max(float(R.max()), 1e-30)
    lo = np.minimum(c.min(0), ends.min(0)) - h
    dims = np.floor((np.maximum(c.max(0), ends.max(0)) + h - lo) / h).astype(np.int64) + 1
    if int(np.prod(dims)) > 8_000_000:
        return out                          # radii far apart: the tubes stay out
    # a dense grid (cell → first sphere in cell order): a lookup per neighbour cell
    lin = lambda cell: (cell[..., 0] * dims[1] + cell[..., 1]) * dims[2] + cell[..., 2]
    ckey = lin(np.floor((c - lo) / h).astype(np.int64))
    order = np.argsort(ckey, kind="stable")
    start = np.r_[0, np.cumsum(np.bincount(ckey, minlength=int(np.prod(dims))))]
    ecell = np.floor((ends - lo) / h).astype(np.int64)
    offs = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)], np.int64)
    q = lin(ecell[:, None, :] + offs[None]).ravel()       # (the margin keeps these in range)
    first = start[q]
    cnt = start[q + 1] - first
    tot = int(cnt.sum())
    sealed_end = np.zeros(len(ends), bool)
    if 0 < tot <= 20_000_000:               # (more: radii far apart, the tubes stay out)
        e_i = np.repeat(np.arange(len(ends)).repeat(len(offs)), cnt)
        s_j = order[np.repeat(first - np.cumsum(np.r_[0, cnt[:-1]]), cnt) + np.arange(tot)]
        v = c[s_j] - ends[e_i]
        ax = axis[e_i]
        hh = np.einsum("ij,ij->i", v, ax)
        rho = np.linalg.norm(v - hh[:, None] * ax, axis=1)
        inside = hh * hh + (rho + r[e_i]) ** 2 < (R[s_j] * (1 - 1e-4)) ** 2
        sealed_end[e_i[inside]] = True
    out[ti] = sealed_end[:len(ti)] & sealed_end[len(ti):]
    return out
