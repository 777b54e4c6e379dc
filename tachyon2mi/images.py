"""Texture images loaded the way Tachyon loads them, and its MIP-map pyramid (spec §8).

Orientation (spec §8 "Image orientation"): texture coordinate v = 0 is data row 0.
For a PPM, row 0 is the *top* row of the file; for a TGA whose descriptor is exactly
0x20 Tachyon flips the rows, so row 0 is the *bottom* of the picture.  The same
picture therefore maps upside down as PPM compared with TGA, and we keep that.

Beyond Tachyon (whose Debian build reads neither): PNG and JPEG are read too, with
row 0 = the top row of the file, exactly like PPM.  (Tachyon itself would show the
white stand-in for them, so scenes using them differ from its renders by design.)
PPM may also carry comments, be ASCII (P3) or grey (P5/P2), or have a maxval other
than 255 (scaled to 0..255 with rounding).

A file that cannot be read is not an error (spec §8 "Image loading"): the result is
a :class:`StandIn` holding the 4×4 white image (``data``) and a ``message`` that the
caller prints as a warning with the scene location.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from typing import Callable, List, Tuple

import numpy as np

from .imageio import read_png, read_ppm

__all__ = ["StandIn", "stand_in", "load_texture_image", "image_kind", "mipmap_levels", "mip_level_count",
           "mip_select"]


@dataclass(frozen=True)
class StandIn:
    """An image Tachyon could not load (spec §8): ``data`` is the 4×4 white stand-in it
    uses instead, ``message`` the warning to print with the scene location."""
    path: str
    message: str
    data: np.ndarray = field(default_factory=lambda: stand_in())


def stand_in() -> np.ndarray:
    """Tachyon's stand-in image: 4×4 white, uint8 (a fresh array each call)."""
    return np.full((4, 4, 3), 255, dtype=np.uint8)


class _Unreadable(Exception):
    """Internal: the reason an image could not be loaded."""


# --------------------------------------------------------------------------- readers
# Each returns uint8 (rows, cols, 3) in Tachyon's row order, or raises.


def _to_u8(img: np.ndarray, maxval: int) -> np.ndarray:
    if maxval == 255 and img.dtype == np.uint8:
        return img
    return ((img.astype(np.int64) * 255 + maxval // 2) // maxval).astype(np.uint8)


def _load_ppm(path: str) -> np.ndarray:
    """P6 (Tachyon's only kind) plus P3/P5/P2; row 0 = top row of the file."""
    try:
        img, maxval = read_ppm(path, with_maxval=True)
    except (ValueError, IndexError) as e:
        raise _Unreadable(str(e)) from None
    return _to_u8(img, maxval)


def _load_tga(path: str) -> np.ndarray:
    """Uncompressed 24-bit type-2 TGA only; flipped when the descriptor is exactly 0x20."""
    with open(path, "rb") as fh:
        data = fh.read()
    if len(data) < 18:
        raise _Unreadable("truncated TGA header")
    idlen, cmtype, itype = data[0], data[1], data[2]
    w, h, depth, desc = struct.unpack("<HHBB", data[12:18])
    if itype != 2 or cmtype != 0 or depth != 24:
        raise _Unreadable(f"TGA type {itype}, {depth} bits per pixel: only uncompressed 24-bit "
                          "type 2 is read (as Tachyon does)")
    need = 18 + idlen + w * h * 3
    if w == 0 or h == 0 or len(data) < need:
        raise _Unreadable(f"truncated TGA ({len(data)} of {need} bytes)")
    rows = np.frombuffer(data, np.uint8, count=w * h * 3, offset=18 + idlen).reshape(h, w, 3)
    rgb = rows[..., ::-1]
    # Why the odd test: Tachyon flips only for this exact value (spec §8); with it the
    # file is top-first, so after the flip row 0 is the bottom of the picture.
    return np.ascontiguousarray(rgb[::-1] if desc == 0x20 else rgb)


def _load_png(path: str) -> np.ndarray:
    """PNG, row 0 = top, through :func:`tachyon2mi.imageio.read_png` (libpng via Mitsuba)."""
    try:
        img = read_png(path)
    except ImportError:
        raise _Unreadable("reading PNG images needs mitsuba") from None
    except ValueError as e:
        raise _Unreadable(str(e)) from None
    return _rgb8(img, 65535 if img.dtype == np.uint16 else 255)


def _rgb8(img: np.ndarray, maxval: int) -> np.ndarray:
    """Grey, grey+alpha, RGB or RGBA → RGB uint8 (alpha dropped: Tachyon has no alpha maps)."""
    c = img.shape[2]
    rgb = np.repeat(img[..., :1], 3, axis=2) if c in (1, 2) else img[..., :3]
    return np.ascontiguousarray(_to_u8(rgb, maxval))


def _load_with_mitsuba(path: str) -> np.ndarray:
    """JPEG (and unusual PNGs) through ``mitsuba.Bitmap``; row 0 = top, values as stored."""
    try:
        import mitsuba as mi
    except ImportError:
        raise _Unreadable("reading this format needs mitsuba") from None
    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    try:
        bmp = mi.Bitmap(path)
        # Same gamma flag in and out: no transfer curve, only the channel layout changes.
        bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, bmp.srgb_gamma())
    except Exception as e:          # mitsuba raises RuntimeError with its own text
        raise _Unreadable(str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__) from None
    return np.ascontiguousarray(np.array(bmp, dtype=np.uint8).reshape(bmp.height(), bmp.width(), 3))


def _rejected(kind: str) -> Callable[[str], np.ndarray]:
    def load(path: str) -> np.ndarray:
        raise _Unreadable(f"{kind} images are not supported by Tachyon")
    return load


# Tachyon picks the reader by a case-sensitive *substring* of the name, in this order;
# anything else is tried as PPM (spec §8 "Image loading").  ".jpeg" is ours.
_KINDS: Tuple[Tuple[str, str, Callable[[str], np.ndarray]], ...] = (
    (".ppm", "PPM", _load_ppm),
    (".tga", "TGA", _load_tga),
    (".jpg", "JPEG", _load_with_mitsuba),
    (".jpeg", "JPEG", _load_with_mitsuba),
    (".png", "PNG", _load_png),
    (".gif", "GIF", _rejected("GIF")),
    (".tiff", "TIFF", _rejected("TIFF")),
    (".rgb", "SGI RGB", _rejected("SGI RGB")),
    (".xpm", "XPM", _rejected("XPM")),
)


def image_kind(path: str) -> Tuple[str, Callable[[str], np.ndarray]]:
    """(kind name, loader) chosen from the file name the way Tachyon chooses it."""
    name = os.path.basename(os.fspath(path))
    for sub, kind, loader in _KINDS:
        if sub in name:
            return kind, loader
    return "PPM", _load_ppm


def load_texture_image(path):
    """Load a texture image as uint8 (rows, cols, 3) in Tachyon's row order (v = 0 is row 0).

    Never raises for a bad file: returns a :class:`StandIn` instead (its ``data`` is the
    4×4 white image, its ``message`` the warning).
    """
    path = os.fspath(path)
    kind, loader = image_kind(path)
    try:
        img = loader(path)
        if img.ndim != 3 or img.shape[2] != 3 or img.size == 0:
            raise _Unreadable(f"unexpected image shape {img.shape}")
        return img
    except FileNotFoundError:
        reason = "no such file"
    except (OSError, _Unreadable) as e:
        reason = str(e) if isinstance(e, _Unreadable) else (e.strerror or str(e))
    hint = ""
    low = os.path.basename(path).lower()
    for sub, k, _ in _KINDS:
        if sub in low and k != kind:
            hint = f"; the name has {sub!r} only in another case, so Tachyon reads it as {kind}"
            break
    return StandIn(path, f"cannot load {kind} image {path!r} ({reason}{hint}); "
                         "using a 4x4 white stand-in, as Tachyon does")


# --------------------------------------------------------------------------- MIP maps


def mip_level_count(shape) -> int:
    """Levels = the largest bit length of xres, yres (and zres) (spec §8)."""
    return max(int(n).bit_length() for n in shape)


def _halve(a: np.ndarray) -> np.ndarray:
    """One level down: floor halves, 2×2 integer average ``>> 2``; odd last row/col dropped;
    a 1-pixel-wide dimension is not split, so its pixel counts twice (pairs averaged)."""
    def pair(x: np.ndarray, axis: int) -> np.ndarray:
        n = x.shape[axis]
        if n < 2:
            return x + x
        even = np.take(x, np.arange(0, 2 * (n // 2), 2), axis=axis)
        odd = np.take(x, np.arange(1, 2 * (n // 2), 2), axis=axis)
        return even + odd
    return pair(pair(a, a.ndim - 2), a.ndim - 3) >> 2


def mipmap_levels(img: np.ndarray, normalize: bool = False) -> List[np.ndarray]:
    """Tachyon's MIP pyramid of a (rows, cols, 3) image or a (z, rows, cols, 3) volume.

    Returns float32 arrays, level 0 first and the coarsest last.  Values are the exact
    integers 0..255 (Tachyon interpolates on them and divides by 255 afterwards); with
    ``normalize`` they are divided by 255 here.  A volume is halved in x and y only:
    with zres > 1 Tachyon turns MIP-mapping off, so only level 0 is ever used.
    """
    a = np.asarray(img)
    if a.ndim not in (3, 4) or a.shape[-1] != 3:
        raise ValueError(f"expected (rows, cols, 3) or (z, rows, cols, 3), got {a.shape}")
    cur = a.astype(np.int32)
    dims = (a.shape[-2], a.shape[-3]) + ((a.shape[0],) if a.ndim == 4 else ())
    levels = [cur]
    for _ in range(mip_level_count(dims) - 1):
        cur = _halve(cur)
        levels.append(cur)
    out = [lv.astype(np.float32) for lv in levels]
    return [lv / np.float32(255.0) for lv in out] if normalize else out


def mip_select(m: float, levels: int) -> Tuple[int, int, float]:
    """Which levels a lookup with MIP parameter ``m`` blends (spec §8 "Image lookup").

    Returns (lo, hi, t): colour = (1 − t)·level[lo] + t·level[hi].  m is clamped to
    [0, 1]; k = m·(levels − 0.9999); below levels − 2 two neighbours are blended by
    the fraction of k, otherwise the coarsest level is used alone.
    """
    m = min(max(float(m), 0.0), 1.0)
    k = m * (levels - 0.9999)
    lo = int(np.floor(k))
    if lo < levels - 2:
        return lo, lo + 1, k - lo
    return levels - 1, levels - 1, 0.0
