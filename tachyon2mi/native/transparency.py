"""Tachyon's transparency modes (spec §6.1, §6.5) for the native scene's two looks.

Tachyon shades a surface of opacity α < 1 as its own colour plus (1 − α') × what lies
straight behind it, α' = α, or with RASTER3D (scene flag ``-trans_raster3d``/TRANS_RASTER3D
or the texture's TRANSMODE R3D) α' = ¼(1 + cos(π(1 − α)·(N·d)))², which goes to 1 at
silhouettes. ``orig`` (the default) leaves the surface colour unscaled (so a surface of
opacity 0.3 shows its full shading plus 0.7 × behind it: more light than arrives); VMD
(``-trans_vmd``) scales everything the surface itself shows, highlights and mirror
included, by α'. Shadow rays ignore the modes: each crossing of a surface of opacity
below 0.99999 multiplies the light by (1 − α) (with shadow filtering on; off, such
surfaces cast no shadow), and opacities from 1 − MINCONTRIB up are shaded as opaque.
``-trans_max_surfaces n`` makes a ray skip every transparent surface after the n-th.

``tachyon_look`` (``materials="tachyon"``) implements all of this per hit from
:func:`look_properties`: surface lobes × s, mirror × s·SPECULAR, a straight-through (null)
lobe of weight 1 − α', s = α' in VMD mode and 1 otherwise; its null transmission (what
``volpath``'s shadow rays multiply by) is Tachyon's shadow factor. The one thing a
stateless BSDF cannot count is how many transparent surfaces a path has crossed:
``-trans_max_surfaces 0`` is exact (transparent surfaces are invisible to camera and
bounce rays but still filter shadows), n ≥ 1 is ignored with a warning.

The physical look's ``mask`` is α·surface + (1 − α)·behind: VMD's weighting with α' = α.
So the physical look always weights as VMD does with α' = α (a physically based
surface cannot show more light than arrives; docs/native-features.md says so, no
warning); RASTER3D and ``-trans_max_surfaces`` are not represented there (one warning
each, naming ``materials="tachyon"``).
"""
from __future__ import annotations

import math
from typing import Callable, Iterable

from .. import model

MINCONTRIB = 0.001959
SHADOW_OPAQUE = 0.99999          # a texture casts full shadows only from this opacity up


def r3d_alpha(opacity, cos_view):
    """Raster3D's α' for |N·d| = ``cos_view`` (floats or numpy arrays)."""
    import numpy as np
    return 0.25 * (1.0 + np.cos(math.pi * (1.0 - opacity) * cos_view)) ** 2


def shadow_factor(opacity: float, shadow_filter: bool = True) -> float:
    """What one crossing of a surface multiplies a shadow ray's light by (spec §6.5)."""
    if opacity >= SHADOW_OPAQUE:
        return 0.0
    return 1.0 - opacity if shadow_filter else 1.0


def look_properties(tex: model.Texture, settings: model.Settings) -> dict:
    """The transparency and outline properties of one ``tachyon_look``."""
    d = {}
    if tex.opacity < 1.0:
        d["vmd"] = bool(settings.trans_vmd)
        d["r3d"] = bool(settings.trans_raster3d or tex.transmode_r3d)
        d["shadow_filter"] = bool(settings.shadow_filter)
        if settings.trans_max_surfaces is not None and settings.trans_max_surfaces < 1:
            d["skip"] = True
    if tex.outline > 0:
        d["outline"] = float(tex.outline)
        d["outline_width"] = float(tex.outline_width)
    return d


def warn_unrepresented(scene: model.Scene, textures: Iterable[int], materials: str,
                       warn: Callable) -> None:
    """One warning per Tachyon feature the chosen look does not draw (``textures``: the
    indices of the textures the scene's shapes use)."""
    if warn is None:
        return
    used = [scene.textures[t] for t in sorted(set(textures))]
    s = scene.settings
    transparent = [t for t in used if t.opacity < 1.0]
    n = s.trans_max_surfaces
    if transparent and n is not None and n >= 1:
        warn(f"native engine: -trans_max_surfaces {n} is not represented (a BSDF cannot count "
             "the transparent surfaces a path crossed; only 0 is exact)", None)
    if materials == "tachyon":
        return
    hint = "(materials='tachyon' draws it)"
    if any(t.outline > 0 for t in used):
        warn(f"native engine: OUTLINE is not drawn in the physical look {hint}",
             next(t.loc for t in used if t.outline > 0))
    if transparent and (s.trans_raster3d or any(t.transmode_r3d for t in transparent)):
        warn(f"native engine: RASTER3D transparency is drawn as plain opacity in the physical look {hint}",
             next((t.loc for t in transparent if t.transmode_r3d), None))
    if transparent and n is not None and n < 1:
        warn(f"native engine: -trans_max_surfaces 0 is not represented in the physical look {hint}", None)


def lets_light_through(bsdf: dict) -> bool:
    """Whether a BSDF dict has a null (straight-through) part: a ``mask`` (OPACITY < 1,
    clip groups) or a ``tachyon_look`` of OPACITY < 1, at any depth."""
    if not isinstance(bsdf, dict):
        return False
    if bsdf.get("type") == "mask":
        return True
    if bsdf.get("type") == "tachyon_look" and float(bsdf.get("opacity", 1.0)) < 1.0:
        return True
    return any(lets_light_through(v) for v in bsdf.values() if isinstance(v, dict))
