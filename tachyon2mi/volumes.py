"""SCALARVOL voxel files (spec §9.2): loading, Tachyon's fall-backs, derived constants.

A SCALARVOL file is X·Y·Z raw unsigned bytes with no header, x varying fastest, then y,
then z (byte index x + X·(y + Y·z)).  Tachyon's behaviour, which :func:`load_volume`
reproduces and reports:

* a missing or short file is not an error: the box is drawn flat in the texture COLOR
  (ambient 1, unlit, opaque) — :attr:`VolumeData.stand_in` with :attr:`VolumeData.color`;
* a longer file is read for its first X·Y·Z bytes (Tachyon's own ``voltest.dat`` reads a
  109-slice file with ``DIM 256 256 100``);
* the texture's OPACITY is the density scale; its COLOR is only the stand-in colour.

Nothing here imports Mitsuba or Dr.Jit.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Callable, List, Optional, Tuple

import numpy as np

from . import model
from .errors import SceneError

Warn = Optional[Callable[[str, object], None]]


@dataclass
class VolumeData:
    """One SCALARVOL ready to render (world coordinates, float64 host values).

    ``data`` is the voxel grid as uint8 with numpy shape (Z, Y, X) (``data[z, y, x]``), or
    None for the stand-in.  ``opacity`` is the texture's OPACITY (density scale) and
    ``color`` its COLOR (used only by the stand-in).
    """
    lo: np.ndarray
    hi: np.ndarray
    dim: Tuple[int, int, int]
    data: Optional[np.ndarray]
    opacity: float = 1.0
    color: np.ndarray = field(default_factory=lambda: np.ones(3))
    stand_in: bool = False
    texture: int = 0
    clip: int = -1
    loc: object = None
    file: str = ""

    # ---- the constants of Tachyon's march (spec §9.2)
    @property
    def n_diag(self) -> float:
        """N = sqrt(X² + Y² + Z²), the voxel count along the diagonal."""
        X, Y, Z = self.dim
        return math.sqrt(float(X) * X + float(Y) * Y + float(Z) * Z)

    @property
    def dt(self) -> float:
        """The world step |MAX − MIN| / N, the same for every ray."""
        return float(np.linalg.norm(self.hi - self.lo)) / self.n_diag

    @property
    def k(self) -> float:
        """Opacity added per step by a voxel of value 1: OPACITY / N."""
        return float(self.opacity) / self.n_diag

    def density(self) -> np.ndarray:
        """s = byte / 255 as float32, shape (Z, Y, X) (zeros for the stand-in)."""
        if self.data is None:
            return np.zeros((1, 1, 1), np.float32)
        return self.data.astype(np.float32) * np.float32(1.0 / 255.0)


def _check_dim(vol: model.ScalarVol) -> Tuple[int, int, int]:
    dim = tuple(int(v) for v in vol.dim)
    if len(dim) != 3 or min(dim) <= 0:
        raise SceneError(f"SCALARVOL DIM must be three positive integers, found "
                         f"{' '.join(str(v) for v in vol.dim)}", vol.loc)
    return dim


def load_volume(vol: model.ScalarVol, warn: Warn = None, *,
                texture: Optional[model.Texture] = None) -> VolumeData:
    """Read ``vol``'s voxel file (at most X·Y·Z bytes) and return a :class:`VolumeData`.

    ``warn(message, loc)`` receives the non-fatal outcomes (short, longer or unreadable
    file).  A file the parser could not find (``vol.path is None``) was already reported
    by the parser and gives the stand-in without a second warning.  DIM with a zero or
    negative entry raises :class:`SceneError` at ``vol.loc`` (the parser refuses it too).
    ``texture`` (the volume's texture) supplies OPACITY and COLOR; without it they are
    1 and white.
    """
    X, Y, Z = _check_dim(vol)
    n = X * Y * Z
    opacity = float(texture.opacity) if texture is not None else 1.0
    color = np.asarray(texture.color if texture is not None else (1.0, 1.0, 1.0), np.float64)
    base = dict(lo=np.asarray(vol.min, np.float64), hi=np.asarray(vol.max, np.float64),
                dim=(X, Y, Z), opacity=opacity, color=color, texture=int(vol.texture),
                clip=int(vol.clip), loc=vol.loc, file=vol.file)

    def stand_in(message: Optional[str]) -> VolumeData:
        if message is not None and warn is not None:
            warn(message, vol.loc)
        return VolumeData(data=None, stand_in=True, **base)

    if vol.path is None:
        return stand_in(None)
    try:
        size = os.path.getsize(vol.path)
        if size < n:
            return stand_in(f"volume file '{vol.file}' has {size} bytes, DIM {X} {Y} {Z} needs {n}: "
                            f"the box shows the texture COLOR (as in Tachyon)")
        with open(vol.path, "rb") as fh:
            data = np.fromfile(fh, dtype=np.uint8, count=n)
    except (OSError, ValueError) as e:
        why = getattr(e, "strerror", None) or str(e)
        return stand_in(f"cannot read volume file '{vol.file}' ({why}): the box shows the "
                        f"texture COLOR (as in Tachyon)")
    if data.size < n:          # the file shrank between the size check and the read
        return stand_in(f"volume file '{vol.file}' is shorter than DIM {X} {Y} {Z} needs ({n} bytes): "
                        f"the box shows the texture COLOR (as in Tachyon)")
    if size > n and warn is not None:
        warn(f"volume file '{vol.file}' has {size} bytes, more than DIM {X} {Y} {Z} needs ({n}): "
             f"using the first {n} (as Tachyon does)", vol.loc)
    return VolumeData(data=data.reshape(Z, Y, X), **base)


def load_volumes(scene: model.Scene, warn: Warn = None) -> List[VolumeData]:
    """:func:`load_volume` for every SCALARVOL of ``scene``, with its texture."""
    out = []
    for v in scene.geometry.volumes:
        tex = scene.textures[v.texture] if 0 <= v.texture < len(scene.textures) else None
        out.append(load_volume(v, warn, texture=tex))
    return out


def heat_ramp(s: np.ndarray) -> np.ndarray:
    """Tachyon's VoxelColor (spec §9.2) in numpy: s clamped to [0, 1] → RGB, shape (..., 3)."""
    s = np.clip(np.asarray(s, np.float64), 0.0, 1.0)
    r = np.where(s < 0.25, 4.0 * s, 1.0)
    g = np.where(s < 0.25, 0.0, np.where(s < 0.75, 2.0 * (s - 0.25), 1.0))
    b = np.where(s < 0.75, 0.0, 4.0 * (s - 0.75))
    return np.stack([r, g, b], axis=-1)
