"""One built-in Mitsuba ``sphere`` per Tachyon SPHERE: exact, fine for small scenes.

:func:`sphere_shapes` has the signature of the many-sphere representation
(``tachyon2mi.native.spheres.sphere_shapes``); :mod:`tachyon2mi.native.compiler` calls
whichever it is given in one place.
"""
from __future__ import annotations

from typing import Dict, Optional

import numpy as np


def sphere_shapes(centers: np.ndarray, radii: np.ndarray, colors: Optional[np.ndarray] = None, *,
                  bsdf: Optional[dict] = None, opaque: bool = True, variant: str = "",
                  keys=None) -> Dict[str, dict]:
    """``{key: sphere dict}``; ``keys`` names them (default ``sphere_<j>``).
    ``colors`` (per-sphere reflectance) replaces the BSDF with a ``diffuse`` of that
    colour when given."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    out = {}
    for j in range(len(radii)):
        d = {"type": "sphere",
             "to_world": T().translate([float(x) for x in centers[j]]).scale(float(radii[j]))}
        if colors is not None:
            d["bsdf"] = {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {
                "type": "rgb", "value": [float(x) for x in colors[j]]}}}
        elif bsdf is not None:
            d["bsdf"] = bsdf
        out[keys[j] if keys is not None else f"sphere_{j}"] = d
    return out
