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
AMBIENT                no parameter: a white sky of radiance AMBIENT/DIFFUSE
                       (:func:`.lights.ambient_sky`) and interreflection replace it
every surface          ``twosided`` (Tachyon shades both sides)
VCSTRI colours         ``mesh_attribute`` ``vertex_color`` (COLOR·DIFFUSE baked in)
TEXFUNC (colour C)     a Mitsuba texture where one gives Tachyon's C (table below),
                       else COLOR with a warning (``materials="tachyon"`` evaluates it)
=====================  ==================================================================

Texture functions (spec §8) in the physical look. Planar and volume images and the 3-D
checker are affine in the world position, so they become a ``volume`` texture over a
``gridvolume`` whose ``to_world`` is that affine map (``wrap_mode`` repeat): the same
texture on every shape kind (plane, sphere, cylinder, box, mesh), without UVs.

=====  =================  ==============================================================
0      constant           COLOR (exact)
1      3-D checker        2×2×2 grid, nearest, cells 1/3 unit (exact)
2      grit               COLOR × 0.89998, the mean of Tachyon's random factor (exact in
                          expectation over samples; Tachyon redraws it every evaluation)
5      "gradient" noise   COLOR (exact but where the noise is exactly 0, spec §8)
9      planar image       the image as a grid, bilinear, one texel less per axis (below)
10     volume image       the same in 3-D (IMAGEDEF volumes)
3, 4,  marble, wood,      baked into a grid over the box of the primitives using the
6, 7,  cylindrical        texture (:mod:`.texbake`, approximate); COLOR with a warning
8      checker/image,     where a plane, infinite cylinder or SCAPE uses it
       spherical image
=====  =================  ==============================================================

Images (9, 10): Tachyon looks up at x = (N−1)·u on texels 0..N−1 (texel centres on the
integer lattice, spec §8), so one period of u spans N−1 texel spacings; a repeating grid
spans as many spacings as it has texels. The grid therefore holds texels 0..N−2, offset by
half a texel: the lookup is Tachyon's bilinear one everywhere except in the last spacing
of each period, which blends texel N−2 with texel 0 (Tachyon: with texel N−1). Tachyon's
MIP-map blending (its level grows with the ray's path length) is not reproduced: the grid
is the full-resolution level. DIFFUSE is baked into the grid's values (AMBIENT for a
self-lit texture's emitter).

BSDFs are shared: textures that give the same dict get one ``bsdf_<k>`` entry that
shapes reference, so a VMD scene with 10⁴ spheres of 20 colours has 20 BSDFs.
"""
from __future__ import annotations

import hashlib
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


# Tachyon's grit factor 0.8 + 0.2·(rand() mod 4096)/4096 (spec §8), its mean
GRIT_MEAN = 0.8 + 0.2 * (4095 / 2) / 4096
# texture functions whose colour is COLOR × a constant (gradient noise: spec §8, "in practice")
CONSTANT_FACTOR = {0: 1.0, 2: GRIT_MEAN, 5: 1.0}
CHECKER_COLOURS = ((0.0, 0.2, 1.0), (1.0, 0.2, 0.0))     # even, odd cell (spec §8, TEXFUNC 1)


def _affine_to_world(A: np.ndarray, b: np.ndarray, center) -> list:
    """The 4×4 ``to_world`` of a grid whose local coordinates are l = A·(p − center) + b."""
    m = np.eye(4)
    m[:3, :3] = A
    m[:3, 3] = b - A @ np.asarray(center, np.float64)
    return np.linalg.inv(m).tolist()


def _grid(data: np.ndarray, to_world, nearest: bool = False, clip: bool = True, wrap: str = "repeat") -> dict:
    import mitsuba as mi
    if clip:
        data = np.clip(data, 0.0, 1.0)
    return {"type": "volume", "volume": {
        "type": "gridvolume", "data": mi.TensorXf(np.ascontiguousarray(data, np.float32)),
        "filter_type": "nearest" if nearest else "trilinear", "wrap_mode": wrap, "raw": True,
        "to_world": mi.ScalarTransform4f(to_world)}}


def _checker(tex: model.Texture, factor: float, clip: bool) -> dict:
    """TEXFUNC 1: cell index round(3·q_k) per axis (⌊3|q_k| + ½⌋ has its parity), so a
    2×2×2 grid with local coordinate l = 1.5·q + 0.25 and nearest lookup is exact."""
    i = np.indices((2, 2, 2)).sum(0) % 2
    data = np.asarray(CHECKER_COLOURS, np.float64)[i] * factor
    return _grid(data, _affine_to_world(1.5 * np.eye(3), np.full(3, 0.25), tex.center), nearest=True, clip=clip)


def _image_grid(tex: model.Texture, image: np.ndarray, factor: float, clip: bool) -> Optional[dict]:
    """TEXFUNC 9 (uint8 (rows, cols, 3)) and 10 ((z, y, x, 3)) as a grid texture (module
    docstring); None where the axes are degenerate."""
    img = np.asarray(image, np.float64) / 255.0 * factor
    if img.ndim == 3:
        img = img[None]
    for ax in range(3):                       # drop the last texel of each axis (N > 1)
        if img.shape[ax] > 1:
            img = np.take(img, range(img.shape[ax] - 1), axis=ax)
    M = np.array([img.shape[2], img.shape[1], img.shape[0]], np.float64)    # x, y, z
    U, V = np.asarray(tex.uaxis, np.float64), np.asarray(tex.vaxis, np.float64)
    S, R = np.asarray(tex.scale, np.float64), np.asarray(tex.rotate, np.float64)
    if tex.texfunc == 10:
        rows = [S[0] * U, S[1] * V, S[2] * np.asarray(tex.waxis, np.float64)]
        off = R + 0.5 / M
    else:                                     # w: any direction off the (u, v) plane
        n = np.cross(U, V)
        rows = [S[0] * U, S[1] * V, n / max(np.linalg.norm(n), 1e-300)]
        off = np.array([R[0] + 0.5 / M[0], R[1] + 0.5 / M[1], 0.5])
    A = np.array(rows)
    if not np.all(np.isfinite(A)) or abs(np.linalg.det(A)) < 1e-12 * max(np.abs(A).max(), 1e-300) ** 3:
        return None
    return _grid(img, _affine_to_world(A, off, tex.center), clip=clip)


def texture_colour(tex: model.Texture, factor: float, image=None, clip: bool = True,
                   box=None) -> Optional[dict]:
    """Tachyon's texture colour C × ``factor`` as a Mitsuba texture dict (values clipped to
    [0, 1] with ``clip``: a reflectance), or None where the physical look has none for this
    TEXFUNC (module docstring). ``box``: the bounding box of the primitives using the
    texture, for the baked ones (:mod:`.texbake`)."""
    f = int(tex.texfunc)
    if f in CONSTANT_FACTOR or f not in range(1, 11):
        c = np.asarray(tex.color, np.float64) * CONSTANT_FACTOR.get(f, 1.0) * factor
        return _rgb(c) if clip else {"type": "rgb", "value": [float(x) for x in c]}
    if f == 1:
        return _checker(tex, factor, clip)
    if f in (9, 10) and image is not None:
        return _image_grid(tex, image, factor, clip)
    from .texbake import bake
    baked = bake(tex, image, box, factor)
    if baked is not None:
        return _grid(baked[0], baked[1], clip=clip, wrap="clamp")
    return None


def texture_image(tex: model.Texture, images, warn=None):
    """The image a TEXFUNC 7..10 texture looks up (uint8, Tachyon's row order), as the
    faithful engine loads it; None for other texture functions."""
    if tex.texfunc not in (7, 8, 9, 10):
        return None
    from ..compile import _texture_image
    return _texture_image(tex, {im.name: im for im in images}, warn)


def _scaled(t: dict, k: float) -> dict:
    """A reflectance texture dict (rgb, ``volume`` grid, ``mesh_attribute``) times k."""
    import mitsuba as mi
    if t["type"] == "rgb":
        return {"type": "rgb", "value": [float(x) * k for x in t["value"]]}
    if t["type"] == "mesh_attribute":
        return {**t, "scale": float(t.get("scale", 1.0)) * k}
    vol = dict(t["volume"])
    vol["data"] = mi.TensorXf(np.clip(np.asarray(vol["data"]) * k, 0.0, 1.0).astype(np.float32))
    return {**t, "volume": vol}


# reflectance textures whose mean() roughplastic can take: constants, and the many-sphere
# curves' per-segment colours (:data:`.sphere_groups.COLOUR_SLOT`, a registered texture)
_HAS_MEAN = ("rgb", "tachyon_segment_colors")


def _textured_plastic(refl: dict, rho_max: float, spec: np.ndarray, alpha: float) -> dict:
    """PHONG over a textured diffuse colour. Mitsuba's ``roughplastic`` needs the mean of
    its diffuse texture, which ``volume`` and ``mesh_attribute`` textures do not give, so
    the two lobes are summed through a ``blendbsdf`` of weight w: (1 − w)·diffuse(C/(1 − w))
    + w·roughplastic(no diffuse, specular/w) = diffuse(C) + the highlight, with w between
    the specular weight s and 1 − max C where that interval exists (else w = s and the
    diffuse clipped to 1; Mitsuba refuses reflectances above 1). Differs from one ``roughplastic`` in that the diffuse lobe is not
    reduced by the coat's Fresnel transmission."""
    spec = np.clip(np.asarray(spec, np.float64), 0.0, 1.0)     # as _rgb clips it elsewhere
    s = float(np.max(spec))
    lo, hi = s, 1.0 - rho_max
    w = min(max((lo + hi) / 2 if lo <= hi else s, 1e-3), 1 - 1e-3)
    coat = {"type": "roughplastic", "distribution": "beckmann", "alpha": alpha,
            "diffuse_reflectance": _rgb((0.0, 0.0, 0.0)), "specular_reflectance": _rgb(spec / w)}
    return {"type": "blendbsdf", "weight": w,
            "bsdf_0": {"type": "diffuse", "reflectance": _scaled(refl, 1.0 / (1.0 - w))}, "bsdf_1": coat}


def physical_bsdf(tex: model.Texture, reflectance: Optional[dict] = None, image=None, box=None) -> dict:
    """The BSDF dict of one texture; ``reflectance`` replaces C × DIFFUSE (a
    ``mesh_attribute`` texture for vertex colours); ``image``: what TEXFUNC 7..10 looks up;
    ``box``: where its primitives lie (:func:`texture_colour`)."""
    col = np.asarray(tex.color, np.float64)
    if reflectance is not None:
        refl = reflectance
    else:
        refl = (texture_colour(tex, float(tex.diffuse), image, box=box) if tex.diffuse > 0 else None) \
            or _rgb(col * tex.diffuse)
    if tex.phong > 0:
        spec = col * tex.phong if tex.phong_type == "metal" else np.full(3, tex.phong)
        alpha = beckmann_alpha(tex.phong_size)
        if refl["type"] in _HAS_MEAN:
            base = {"type": "roughplastic", "distribution": "beckmann", "alpha": alpha,
                    "diffuse_reflectance": refl, "specular_reflectance": _rgb(spec)}
        else:
            base = _textured_plastic(refl, min(max(float(tex.diffuse), 0.0), 1.0), spec, alpha)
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


def _has_no_texture(tex, image, box) -> bool:
    from .texbake import BAKED
    if tex.texfunc in BAKED:
        return box is None
    return texture_colour(tex, 1.0, image) is None


def _key(obj) -> str:
    """What identifies a non-JSON value of a BSDF dict (grid data by its bytes)."""
    try:
        a = np.asarray(obj)
        if a.dtype != object:
            return hashlib.sha1(a.tobytes()).hexdigest() + str(a.shape)
    except Exception:
        pass
    return str(obj)


def physical_maker(images=(), boxes=None, warn=None):
    """The physical look's BSDF maker for :class:`BSDFTable`: image TEXFUNCs read from the
    scene's ``images``, baked ones over ``boxes[texture index]`` (:mod:`.texbake`), and a
    warning where a texture function is drawn with its COLOR."""
    boxes = boxes or {}

    def make(tex: model.Texture, index=None) -> dict:
        image = texture_image(tex, images, warn)
        box = boxes.get(index)
        if warn is not None and _has_no_texture(tex, image, box):
            warn(f"native engine: texture function {tex.texfunc} is drawn with the texture's "
                 "COLOR in the physical look (materials='tachyon' evaluates it)", tex.loc)
        return physical_bsdf(tex, image=image, box=box)
    return make


class BSDFTable:
    """Deduplicated BSDF dicts made by ``make(texture, texture index)``. :meth:`ref` gives the reference a
    shape puts under ``bsdf``; :meth:`entries` the top-level ``bsdf_<k>`` entries of the
    scene dict."""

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
        d = self._make(textures[index], index)
        key = json.dumps(d, sort_keys=True, default=_key)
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


def vertex_colour_bsdf(tex: model.Texture, index=None) -> dict:
    """A mesh's BSDF when its colours come from the ``vertex_color`` attribute."""
    return physical_bsdf(tex, {"type": "mesh_attribute", "name": "vertex_color"})


def emission(tex: model.Texture, images, box=None) -> dict:
    """A self-lit texture's ``area`` emitter radiance: C × AMBIENT (C as in the table;
    COLOR × AMBIENT where the physical look has no texture for it)."""
    image = texture_image(tex, images, None)
    return texture_colour(tex, float(tex.ambient), image, clip=False, box=box) or \
        {"type": "rgb", "value": [float(tex.ambient * c) for c in tex.color]}


def is_transparent(tex: model.Texture) -> Tuple[bool, float]:
    return tex.opacity < 1.0, float(tex.opacity)
