"""Tachyon's texture functions (TEXFUNC 0–10, spec §8) as Dr.Jit code.

Usage (once per texture, at compile time)::

    tf = texfuncs.build(texture, image)      # image: uint8 (rows, cols, 3) for 7/8/9,
                                              # (z, y, x, 3) for 10, None otherwise
    c = tf.eval(p, opticdist, color, active)  # mi.Point3f world point (Tachyon frame),
                                              # mi.Float path length, mi.Color3f COLOR

``p`` may also be a double-precision point (``dr.float64_array_t(mi.Point3f)``): the
functions compute in double anyway, and a world point formed in double (re-centred hit
point + scene origin) avoids float32 rounding right at cell and wrap borders, which is
where single-precision hit points disagree with Tachyon (it works in double).

``eval`` is pure Dr.Jit arithmetic and gathers on arrays created in ``build``:
no evaluation, no host round trip, so it can run inside a Mitsuba symbolic
loop.  The arithmetic is done in double precision (Tachyon works in double and
several texture functions truncate to int, where single precision would move
the cell borders); the result is a ``mi.Color3f``.

Every texture function object has:

* ``is_constant``: True when the colour is COLOR (TEXFUNC 0 and unlisted numbers);
* ``uses_opticdist``: True when the result depends on ``opticdist`` (MIP-mapped images);
* ``texfunc``: the number it implements.

The table :data:`BUILDERS` maps TEXFUNC numbers to classes; numbers not in it
behave as 0 (spec §3.6: "any number not listed").
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from .base import TexFunc, Constant
from .procedural import Checker3D, Grit, Marble, Wood, GradientNoise, CylChecker
from .imagemaps import CylImage, SphereImage, PlaneImage, VolumeImage
from .mipmap import STANDIN_IMAGE

BUILDERS = {
    0: Constant,
    1: Checker3D,
    2: Grit,
    3: Marble,
    4: Wood,
    5: GradientNoise,
    6: CylChecker,
    7: CylImage,
    8: SphereImage,
    9: PlaneImage,
    10: VolumeImage,
}


def build(texture, image: Optional[np.ndarray] = None) -> TexFunc:
    """The texture function of ``texture`` (a :class:`tachyon2mi.model.Texture`).

    ``image`` is the image for TEXFUNC 7–10; ``None`` there means the image could not be
    loaded, and Tachyon's 4×4 white stand-in is used (spec §8 "Image loading").
    """
    cls = BUILDERS.get(int(texture.texfunc), Constant)
    return cls(texture, image)


__all__ = ["build", "BUILDERS", "TexFunc", "STANDIN_IMAGE"]
