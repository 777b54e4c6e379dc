"""Which SPHEREs of a native scene become ``linearcurve`` spheres, and the world scale that needs.

:mod:`.spheres` measured the representation (docs/native-spheres.md); this module applies it
to a Tachyon scene for :mod:`.compiler`:

* a sphere is *eligible* for a curve when its texture is opaque (OPACITY 1: a curve culls
  back faces, so a ray that starts inside a transparent sphere would miss it), not self-lit
  (an area emitter on a curve is not what Tachyon draws), not clipped (a clipped sphere shows
  its inside), and its radius is positive;
* with at least :data:`.spheres.FEW` eligible spheres (``sphere_shapes="auto"``; ``"curve"``
  asks for curves whatever the count, ``"builtin"`` never), the scene is built ``k`` times
  larger (:mod:`.world_scale`), ``k`` the power of two that brings the smallest eligible
  radius into [8, 16) (``world_scale=`` overrides it), and every eligible sphere that then
  passes :func:`.spheres.curve_mask` goes into a ``linearcurve``: one per BSDF once its
  colour is taken out (:func:`curve_groups`; the colour is per segment);
* the rest are built-in ``sphere`` shapes, one each, as before.

``gradients=True`` keeps built-in spheres: Mitsuba 3.9.1's gradients with respect to a
curve's control points are wrong (the sign of a sphere's x gradient flipped against finite
differences; docs/native-spheres.md), so :mod:`.params` passes curve keys detached.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np

from .. import model
from . import spheres as S
from .world_scale import allowed

SPHERE_SHAPES = ("auto", "curve", "builtin")


@dataclass(frozen=True)
class CurveGroup:
    """One ``linearcurve`` shape: segment j is input sphere ``index[j]`` of texture
    ``textures[j]``; ``centers`` and ``radii`` in the scaled world; ``colors`` (float32 (n, 3))
    the per-segment reflectance its BSDF reads through ``mesh_attribute`` (None: the BSDF
    holds the colour)."""
    key: str
    bsdf_id: str
    index: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    textures: np.ndarray
    colors: Optional[np.ndarray] = None


#: Where a curve BSDF's reflectance goes: :func:`with_colors` puts the curve's per-segment
#: colour texture (:class:`.spheres` ``PrimitiveColorTexture``, gathered by ``si.prim_index``)
#: there when the BSDF is loaded. (``mesh_attribute`` cannot stand in: ``roughplastic`` asks its
#: diffuse texture for ``mean()``, which ``mesh_attribute`` does not implement.)
COLOUR_SLOT = {"type": "tachyon_segment_colors"}


def with_colors(d, texture):
    """``d`` (a BSDF dict) with :data:`COLOUR_SLOT` replaced by ``texture`` (a loaded object)."""
    if isinstance(d, dict):
        if d == COLOUR_SLOT:
            return texture
        return {k: with_colors(v, texture) for k, v in d.items()}
    return d


def curve_groups(scene: model.Scene, by_texture: Dict[int, np.ndarray], bsdf_ref,
                 materials: str) -> Tuple[List[CurveGroup], Dict[str, dict]]:
    """The curves for the spheres ``by_texture`` (texture index -> sphere indices) and the
    BSDF entries they add. The physical look gives one curve per BSDF *without* its colour
    (textures differing only in COLOR × DIFFUSE share it; the colour is per segment,
    :data:`COLOUR_SLOT`): fewer BSDFs to load (a ``roughplastic`` costs ~0.06 CPU
    s to build) and fewer shapes. The Tachyon look keeps one curve per texture BSDF."""
    from .materials import physical_bsdf
    attr = dict(COLOUR_SLOT)
    order: Dict[str, list] = {}
    dicts: Dict[str, Optional[dict]] = {}
    for t, idx in by_texture.items():
        tex = scene.textures[t]
        if materials == "physical":
            d = physical_bsdf(tex, attr)
            key = json.dumps(d, sort_keys=True)
            dicts[key] = d
        else:
            ref = bsdf_ref(t)
            key = ref["id"]
            dicts[key] = None
        order.setdefault(key, []).append((t, idx))
    s = scene.geometry.spheres
    groups, bsdfs = [], {}
    for g, (key, parts) in enumerate(order.items()):
        idx = np.concatenate([i for _, i in parts])
        tx = np.concatenate([np.full(len(i), t, np.int32) for t, i in parts])
        o = np.argsort(idx, kind="stable")
        idx, tx = idx[o], tx[o]
        colors = None
        if dicts[key] is not None:
            bid = f"bsdf_spheres_{g}"
            bsdfs[bid] = dicts[key]
            table = np.array([np.clip(np.asarray(scene.textures[t].color, np.float64) * scene.textures[t].diffuse,
                                      0.0, 1.0) if t in by_texture else np.zeros(3)
                              for t in range(int(tx.max()) + 1)], np.float32)
            colors = table[tx]
        else:
            bid = key
        groups.append(CurveGroup(f"spheres_{g}", bid, idx, s.center[idx], s.radius[idx], tx, colors))
    return groups, bsdfs


def _self_lit(tex: model.Texture) -> bool:
    return tex.ambient > 0 and tex.diffuse <= 0 and tex.specular <= 0 and tex.phong <= 0


def eligible(scene: model.Scene) -> np.ndarray:
    """(N,) bool: spheres a curve may draw (module docstring), before the radius range."""
    s = scene.geometry.spheres
    if not len(s):
        return np.zeros(0, bool)
    ok_tex = np.array([t.opacity >= 1.0 and not _self_lit(t) for t in scene.textures], bool)
    tex = s.texture.astype(np.int64)
    good = (tex >= 0) & (tex < len(ok_tex))
    out = np.zeros(len(s), bool)
    out[good] = ok_tex[tex[good]]
    return out & (s.radius > 0) & (s.clip < 0)


def scale_for(scene: model.Scene, mode: str, gradients: bool, materials: str,
              override: Optional[float] = None) -> Optional[float]:
    """The world scale k the scene is built with, or None when no sphere becomes a curve
    (the scene is then built unscaled)."""
    if mode == "builtin" or gradients or not allowed(scene, materials):
        return None
    el = eligible(scene)
    n = int(el.sum())
    if n == 0 or (mode == "auto" and n < S.FEW):
        return None
    if override is not None:
        return float(override)
    rmin = float(scene.geometry.spheres.radius[el].min())
    return float(2.0 ** math.ceil(math.log2(S.CURVE_RADIUS / rmin)))


def curve_selection(scene_scaled: model.Scene, el: np.ndarray) -> np.ndarray:
    """(N,) bool: eligible spheres the curve draws exactly in the scaled world."""
    s = scene_scaled.geometry.spheres
    out = el.copy()
    if out.any():
        idx = np.nonzero(out)[0]
        out[idx] = S.curve_mask(s.center[idx], s.radius[idx])
    return out


def check_power_of_two(k: float) -> float:
    from ..errors import SceneError
    m, _ = math.frexp(float(k))
    if not (k > 0 and math.isfinite(k) and m == 0.5):
        raise SceneError(f"native engine: world_scale={k!r} must be a positive power of two")
    return float(k)
