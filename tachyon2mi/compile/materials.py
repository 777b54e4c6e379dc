"""The texture table: every Tachyon texture of a scene as one row of numpy columns.

One table (and so one BSDF instance) serves the whole scene: per-hit parameters are
gathered by texture index, so a Sage file that gives every face its own texture costs
one more table row, not one more Python BSDF (≈0.3 ms of tracing each per render).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List

import numpy as np

from .. import model


@dataclass
class TextureTable:
    ambient: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray
    opacity: np.ndarray
    phong: np.ndarray
    phong_size: np.ndarray
    metal: np.ndarray            # 1.0 for PHONG METAL
    r3d: np.ndarray              # 1.0 for TRANSMODE R3D
    outline: np.ndarray
    outline_width: np.ndarray
    color: np.ndarray            # (T,3)
    slot: np.ndarray             # (T,) index into ``functions`` (0: constant colour)
    functions: List[model.Texture]   # textures whose colour is a TEXFUNC other than 0
    names: Dict[str, int]        # stable user-facing names -> row

    def __len__(self) -> int:
        return len(self.ambient)


CONSTANT_TEXFUNCS = {0}
KNOWN_TEXFUNCS = set(range(11))


def stable_names(textures) -> Dict[str, int]:
    """TEXDEF names keep their name; inline bodies are ``inline<k>`` in order of first
    appearance; the default texture is ``default``."""
    names: Dict[str, int] = {}
    k = 0
    for i, t in enumerate(textures):
        if i == 0 and t.is_default:
            names["default"] = 0
        elif t.name is not None and t.name not in names:
            names[t.name] = i
        else:
            names[f"inline{k}"] = i
            k += 1
    return names


def build_table(textures) -> TextureTable:
    T = len(textures)
    col = lambda f: np.array([f(t) for t in textures], np.float64)
    functions: List[model.Texture] = []
    slot = np.zeros(T, np.int64)
    for i, t in enumerate(textures):
        if t.texfunc in KNOWN_TEXFUNCS and t.texfunc not in CONSTANT_TEXFUNCS:
            functions.append(t)
            slot[i] = len(functions)
    return TextureTable(
        ambient=col(lambda t: t.ambient), diffuse=col(lambda t: t.diffuse),
        specular=col(lambda t: t.specular), opacity=col(lambda t: t.opacity),
        phong=col(lambda t: t.phong), phong_size=col(lambda t: t.phong_size),
        metal=col(lambda t: 1.0 if t.phong_type == "metal" else 0.0),
        r3d=col(lambda t: 1.0 if t.transmode_r3d else 0.0),
        outline=col(lambda t: t.outline), outline_width=col(lambda t: t.outline_width),
        color=np.array([t.color for t in textures], np.float64).reshape(T, 3),
        slot=slot, functions=functions, names=stable_names(textures))
