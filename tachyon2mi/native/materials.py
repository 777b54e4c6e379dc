"""Tachyon textures as Mitsuba BSDF dicts: the physical look (``materials="physical"``).

The table (one row per Tachyon field; docs/native.md repeats it):

=====================  ==================================================================
Tachyon                Mitsuba
=====================  ==================================================================
COLOR × DIFFUSE        ``diffuse.reflectance`` (or ``roughplastic.diffuse_reflectance``),
                       clamped to [0, 1]
PHONG > 0              ``roughplastic`` (Beckmann) with ``specular_reflectance`` = PHONG
                       (PLASTIC) or PHONG × COLOR (METAL)
PHONG_SIZE e           ``alpha`` = sqrt(2 / (e + 2)) (Blinn exponent -> Beckmann roughness)
SPECULAR s > 0         ``blendbsdf`` of the above (1 − s) and a perfect ``conductor`` mirror (s)
OPACITY o < 1          ``mask`` with ``opacity`` = o (straight-through, as Tachyon)
AMBIENT                no parameter: indirect light and the environment replace it
every surface          ``twosided`` (Tachyon shades both sides)
VCSTRI colours         ``mesh_attribute`` ``vertex_color`` (COLOR·DIFFUSE baked in)
TEXFUNC 1..10          the texture's COLOR, with a warning (``materials="tachyon"``
                       evaluates the texture function)
=====================  ==================================================================

BSDFs are shared: textures that give the same dict get one ``bsdf_<k>`` entry that
shapes reference, so a VMD scene with 10⁴ spheres of 20 colours has 20 BSDFs.
"""
from __future__ import annotations

import json
import math
from typing import Dict, Optional, Tuple

import numpy as np

from .. import model


def _rgb(c) -> dict:
    return {"type": "rgb", "value": [float(x) for x in np.clip(np.asarray(c, np.float64), 0.0, 1.0)]}


def beckmann_alpha(phong_size: float) -> float:
    """Blinn–Phong exponent e → Beckmann roughness: the usual equivalence
    e = 2/α² − 2 (Walter et al. 2007)."""
    return float(min(1.0, math.sqrt(2.0 / (max(float(phong_size), 0.0) + 2.0))))


def physical_bsdf(tex: model.Texture, reflectance: Optional[dict] = None) -> dict:
    """The BSDF dict of one texture; ``reflectance`` replaces COLOR × DIFFUSE (a
    ``mesh_attribute`` texture for vertex colours)."""
    col = np.asarray(tex.color, np.float64)
    refl = reflectance if reflectance is not None else _rgb(col * tex.diffuse)
    if tex.phong > 0:
        spec = col * tex.phong if tex.phong_type == "metal" else np.full(3, tex.phong)
        base = {"type": "roughplastic", "distribution": "beckmann",
                "alpha": beckmann_alpha(tex.phong_size),
                "diffuse_reflectance": refl, "specular_reflectance": _rgb(spec)}
    else:
        base = {"type": "diffuse", "reflectance": refl}
    if tex.specular > 0:
        s = float(min(tex.specular, 1.0))
        base = {"type": "blendbsdf", "weight": s, "bsdf_0": base,
                "bsdf_1": {"type": "conductor", "material": "none"}}
    bsdf = {"type": "twosided", "bsdf": base}
    if tex.opacity < 1.0:
        bsdf = {"type": "mask", "opacity": float(max(tex.opacity, 0.0)), "bsdf": bsdf}
    return bsdf


class BSDFTable:
    """Deduplicated BSDF dicts. :meth:`ref` gives the reference a shape puts under
    ``bsdf``; :meth:`entries` the top-level ``bsdf_<k>`` entries of the scene dict."""

    def __init__(self, make, prefix: str = "bsdf"):
        self._make = make
        self._prefix = prefix
        self._by_key: Dict[str, str] = {}
        self._dicts: Dict[str, dict] = {}
        self._of_texture: Dict[int, str] = {}
        self.texture_of: Dict[str, int] = {}      # id -> the first texture index that made it

    def id_for(self, textures, index: int, warn=None) -> str:
        if index in self._of_texture:
            return self._of_texture[index]
        tex = textures[index]
        if tex.texfunc not in (0,) and warn is not None and self._make is physical_bsdf:
            warn(f"native engine: texture function {tex.texfunc} is drawn with the texture's "
                 "COLOR in the physical look (materials='tachyon' evaluates it)", tex.loc)
        d = self._make(tex)
        key = json.dumps(d, sort_keys=True, default=str)
        if key not in self._by_key:
            k = f"{self._prefix}_{len(self._by_key)}"
            self._by_key[key] = k
            self._dicts[k] = d
            self.texture_of[k] = index
        self._of_texture[index] = self._by_key[key]
        return self._of_texture[index]

    def ref(self, textures, index: int, warn=None) -> dict:
        return {"type": "ref", "id": self.id_for(textures, index, warn)}

    def entries(self) -> Dict[str, dict]:
        return dict(self._dicts)

    def dict_of(self, bsdf_id: str) -> dict:
        return self._dicts[bsdf_id]


def vertex_colour_bsdf(tex: model.Texture) -> dict:
    """A mesh's BSDF when its colours come from the ``vertex_color`` attribute."""
    return physical_bsdf(tex, {"type": "mesh_attribute", "name": "vertex_color"})


def is_transparent(tex: model.Texture) -> Tuple[bool, float]:
    return tex.opacity < 1.0, float(tex.opacity)
