"""Writing rendered images exactly as Tachyon does, and reading them back.

Tachyon's output rules (spec §10): the float buffer is written *linearly* (no gamma),
``-clamp`` clamps at write time, ``-normalize`` maps the global min..max (all pixels,
all channels) to 0..1 and ``-gamma g`` normalizes and then raises to 1/g.  Quantisation
truncates, it does not round: q = trunc(v·255) (16-bit: trunc(v·65535)), clamped.

Every writer here is our own (struct + zlib + numpy) so that output is bit-exact and
needs no imaging library; only EXR and JPEG go through ``mitsuba.Bitmap``, imported lazily
so that this module stays importable (and fast) without Mitsuba.  Of the readers, PNG,
JPEG and EXR go through ``mitsuba.Bitmap`` (libpng and friends), the rest are our own
few lines (docs/design.md, "Hand-written where a kept library exists").

Images are float numpy arrays (H, W, 3), linear, row 0 = the top of the picture; uint8 /
uint16 arrays are taken as samples that are already quantised (written unchanged).
Writes to a regular file (or a new name) are atomic: a temporary file in the target
folder, then ``os.replace``.  A target that exists and is not a regular file (a device
node such as ``/dev/null``, a FIFO, a socket) is opened and written *through*, never
replaced: replacing ``/dev/null`` with a picture, as root, would break the machine.
"""
from __future__ import annotations

import os
import stat
import struct
import tempfile
import zlib
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

__all__ = ["write_image", "encode_image", "quantize", "postprocess", "format_for",
           "FORMATS", "read_ppm", "read_png", "read_image_any"]


# --------------------------------------------------------------------------- pixel values


def _srgb_curve(v: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) on linear values in 0..1."""
    v = np.clip(v, 0.0, 1.0)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1.0 / 2.4) - 0.055)


def postprocess(image: np.ndarray, post: str = "clamp", gamma: Optional[float] = None) -> np.ndarray:
    """Tachyon's ``-clamp`` / ``-normalize`` / ``-gamma g`` (spec §10), as float64.

    ``clamp`` leaves values alone here (clamping happens at quantisation); ``normalize``
    maps the global min..max over all pixels and channels to 0..1 (a constant image
    becomes 0 rather than dividing by zero); ``gamma`` implies normalize, then v^(1/g).
    """
    if post not in ("clamp", "normalize"):
        raise ValueError(f"post must be 'clamp' or 'normalize', not {post!r}")
    v = np.asarray(image, dtype=np.float64)
    if post == "normalize" or gamma is not None:
        finite = v[np.isfinite(v)]
        lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 0.0)
        v = (v - lo) / (hi - lo) if hi > lo else np.zeros_like(v)
        if gamma is not None:
            if not gamma > 0:
                raise ValueError(f"gamma must be > 0, not {gamma!r}")
            v = np.power(np.clip(v, 0.0, 1.0), 1.0 / gamma)
    return v


def quantize(v: np.ndarray, bits: int = 8) -> np.ndarray:
    """q = trunc(v·(2^bits − 1)) clamped to 0..2^bits − 1, no rounding (spec §10).

    NaN becomes 0 (what the C float→int conversion and the clamp give on x86).
    Returns uint8 for 8 bits and uint16 for 16 bits.
    """
    top = {8: 255, 16: 65535}[bits]
    v = np.asarray(v)
    out = np.empty(v.shape, np.uint8 if bits == 8 else np.uint16)
    flat_in, flat_out = v.reshape(-1), out.reshape(-1)
    # float64 a chunk at a time, worked in place: a whole 1024² image's float64 copies were
    # 25 MB each, and a fresh process pays a page fault for every new page (write_s
    # 50–120 ms on 820spheres); clip(v, 0, 1)·top equals clip(v·top, 0, top) (a float32
    # times 255 or 65535 is exact in float64).  fmax/fmin take the number over a NaN, so
    # NaN -> 0, +inf -> top, -inf -> 0 without nan_to_num's three extra passes; the cast of
    # a value in [0, top] to the unsigned type truncates, so no trunc pass either
    step = 1 << 16
    w = np.empty(min(step, flat_in.size), np.float64)
    for a in range(0, flat_in.size, step):
        n = min(step, flat_in.size - a)
        c = w[:n]
        c[:] = flat_in[a:a + n]          # to float64 first: a float32 product would round
        np.multiply(c, top, out=c)
        np.fmax(c, 0.0, out=c)
        np.fmin(c, top, out=c)
        flat_out[a:a + n] = c
    return out


# --------------------------------------------------------------------------- encoders
# Each encoder takes q (H, W, C) uint8/uint16 with row 0 = top and returns the file bytes.


def _enc_ppm(q: np.ndarray) -> bytes:
    """PPM P6: maxval 255, or 65535 with big-endian samples for PPM48."""
    h, w, _ = q.shape
    maxval = 255 if q.dtype == np.uint8 else 65535
    body = q[..., :3].astype(">u2").tobytes() if maxval == 65535 else q[..., :3].tobytes()
    return b"P6\n%d %d\n%d\n" % (w, h, maxval) + body


def _enc_tga(q: np.ndarray) -> bytes:
    """TGA type 2, uncompressed 24-bit BGR, descriptor 0x20 = top-left origin."""
    h, w, _ = q.shape
    head = struct.pack("<BBBHHBHHHHBB", 0, 0, 2, 0, 0, 0, 0, 0, w, h, 24, 0x20)
    return head + np.ascontiguousarray(q[..., 2::-1]).tobytes()


def _enc_bmp(q: np.ndarray) -> bytes:
    """Windows BMP, BITMAPINFOHEADER, 24-bit BGR, rows bottom-up padded to 4 bytes."""
    h, w, _ = q.shape
    stride = (3 * w + 3) & ~3
    rows = np.zeros((h, stride), dtype=np.uint8)
    rows[:, :3 * w] = q[::-1, :, 2::-1].reshape(h, 3 * w)
    data = rows.tobytes()
    info = struct.pack("<IiiHHIIiiII", 40, w, h, 1, 24, 0, len(data), 11811, 11811, 0, 0)   # 300 dpi, as Tachyon writes
    head = struct.pack("<2sIHHI", b"BM", 14 + len(info) + len(data), 0, 0, 14 + len(info))
    return head + info + data


def _enc_psd(q: np.ndarray) -> bytes:
    """Photoshop PSD, 16 bits per channel, RGB colour mode, raw planar data, top row first."""
    h, w, _ = q.shape
    head = struct.pack(">4sH6xHIIHH", b"8BPS", 1, 3, h, w, 16, 3)
    sections = struct.pack(">III", 0, 0, 0)   # colour-mode data, image resources, layers: empty
    planes = np.ascontiguousarray(np.moveaxis(q[..., :3], 2, 0)).astype(">u2")
    return head + sections + struct.pack(">H", 0) + planes.tobytes()


def _enc_sgi(q: np.ndarray) -> bytes:
    """SGI RGB, verbatim (uncompressed) 8-bit planar; SGI rows run bottom to top."""
    h, w, _ = q.shape
    head = struct.pack(">hBBHHHHii4x80sI404x", 474, 0, 1, 3, w, h, 3, 0, 255, b"tachyon2mi", 0)
    planes = np.ascontiguousarray(np.moveaxis(q[::-1, :, :3], 2, 0))
    return head + planes.tobytes()


# Tachyon's JPEG writer asks libjpeg for quality 95 (read back from the quantisation
# table of a tachyon-nox ``-format JPEG`` file: it starts 2, 1, 1, 1, 1, 1, 2, 1).
JPEG_QUALITY = 95


def _enc_jpeg(q: np.ndarray) -> bytes:
    """Baseline JPEG at Tachyon's quality, encoded by ``mitsuba.Bitmap`` (libjpeg)."""
    from .llvm import LLVMError, ensure_llvm
    try:
        ensure_llvm()      # before Dr.Jit's first import picks a libLLVM (see llvm.py)
    except LLVMError:
        pass               # Bitmap I/O runs no JIT kernel: any libLLVM, or none, will do
    import mitsuba as mi   # lazy: only JPEG (and EXR) need it
    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    stream = mi.MemoryStream()
    bitmap = mi.Bitmap(np.ascontiguousarray(q[..., :3]), mi.Bitmap.PixelFormat.RGB)
    bitmap.write(stream, mi.Bitmap.FileFormat.JPEG, JPEG_QUALITY)
    stream.seek(0)
    return stream.read(stream.size())


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _enc_png(q: np.ndarray) -> bytes:
    """PNG, 8- or 16-bit RGB/RGBA, filter 0 on every row (simple and exact)."""
    h, w, c = q.shape
    depth = 8 if q.dtype == np.uint8 else 16
    rows = q.astype(">u2").view(np.uint8).reshape(h, -1) if depth == 16 else q.reshape(h, -1)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()
    ihdr = struct.pack(">IIBBBBB", w, h, depth, {3: 2, 4: 6}[c], 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr)
            + _png_chunk(b"IDAT", zlib.compress(raw, 6)) + _png_chunk(b"IEND", b""))


@dataclass(frozen=True)
class Format:
    """One output format: its Tachyon ``-format`` name, extension, bit depths and encoder."""
    name: str
    ext: str
    bits: tuple                    # allowed depths; the first is the default
    alpha: bool
    encode: Optional[Callable]     # None: float format written by mitsuba (EXR)


FORMATS = {f.name: f for f in (
    Format("TARGA", ".tga", (8,), False, _enc_tga),
    Format("BMP", ".bmp", (8,), False, _enc_bmp),
    Format("PPM", ".ppm", (8,), False, _enc_ppm),
    Format("PPM48", ".ppm", (16,), False, _enc_ppm),
    Format("PSD48", ".psd", (16,), False, _enc_psd),
    Format("RGB", ".rgb", (8,), False, _enc_sgi),
    Format("PNG", ".png", (8, 16), True, _enc_png),
    Format("EXR", ".exr", (32, 8, 16), True, None),   # always float32, whatever bits says
    Format("JPEG", ".jpg", (8,), False, _enc_jpeg),
)}

_BY_EXT = {".tga": "TARGA", ".bmp": "BMP", ".ppm": "PPM", ".psd": "PSD48",
           ".rgb": "RGB", ".png": "PNG", ".exr": "EXR", ".jpg": "JPEG", ".jpeg": "JPEG"}
# A 16-bit request promotes an 8-bit format to its 48-bit sibling (``-o x.ppm`` + 16 bits).
_DEEPER = {"PPM": "PPM48"}


def format_for(path: str, fmt: Optional[str] = None, bits: int = 8) -> Format:
    """The :class:`Format` for an explicit ``fmt`` name (case-insensitive) or else the extension."""
    if fmt is not None:
        name = fmt.upper()
        name = {"TGA": "TARGA", "SGI": "RGB", "JPG": "JPEG"}.get(name, name)
        if name not in FORMATS:
            raise ValueError(f"unknown image format {fmt!r}; known: {', '.join(FORMATS)}")
    else:
        ext = os.path.splitext(path)[1].lower()
        if ext not in _BY_EXT:
            raise ValueError(f"cannot tell the image format from {path!r}; use an extension of "
                             f"{', '.join(sorted(_BY_EXT))} or a format of {', '.join(FORMATS)}")
        name = _BY_EXT[ext]
    if bits == 16 and name in _DEEPER:
        name = _DEEPER[name]
    f = FORMATS[name]
    if bits not in f.bits and len(f.bits) > 1:
        raise ValueError(f"{name} supports {' or '.join(map(str, f.bits))} bits, not {bits}")
    if bits not in f.bits and bits != 8:
        raise ValueError(f"{name} is a {f.bits[0]}-bit format; {bits} bits requested")
    return f


def _check_image(image, alpha):
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"image must be (H, W, 3), got shape {img.shape}")
    if alpha is not None:
        alpha = np.asarray(alpha, dtype=np.float64)
        if alpha.ndim == 3 and alpha.shape[2] == 1:
            alpha = alpha[..., 0]
        if alpha.shape != img.shape[:2]:
            raise ValueError(f"alpha must be (H, W) = {img.shape[:2]}, got {alpha.shape}")
    return img, alpha


def encode_image(image, fmt: str, *, bits: int = 8, srgb: bool = False, alpha=None,
                 post: str = "clamp", gamma: Optional[float] = None) -> bytes:
    """The bytes of an integer-format file (everything except EXR); see :func:`write_image`."""
    f = format_for("", fmt, bits)
    if f.encode is None:
        raise ValueError(f"{f.name} is written through mitsuba; use write_image")
    img, alpha = _check_image(image, alpha)
    if alpha is not None and not f.alpha:
        raise ValueError(f"{f.name} has no alpha channel (PNG and EXR have)")
    depth = f.bits[0] if bits not in f.bits else bits
    if img.dtype in (np.uint8, np.uint16):
        return f.encode(_prequantized(img, alpha, depth, srgb, post, gamma))
    # plain clamping needs no float64 copy of the image (quantize converts chunk by chunk)
    v = img if (post == "clamp" and gamma is None and not srgb) else postprocess(img, post, gamma)
    if srgb:
        v = _srgb_curve(v)
    if alpha is not None:
        v = np.concatenate([v, alpha[..., None]], axis=2)   # alpha stays linear
    return f.encode(quantize(v, depth))


def _prequantized(img, alpha, depth, srgb, post, gamma) -> np.ndarray:
    """uint8/uint16 input is taken as already quantised samples (e.g. a comparison strip)."""
    want = np.uint8 if depth == 8 else np.uint16
    if img.dtype != want:
        raise ValueError(f"a {img.dtype} image can only be written at {8 if img.dtype == np.uint8 else 16} bits")
    if srgb or post != "clamp" or gamma is not None:
        raise ValueError("srgb/post/gamma apply to float images only")
    if alpha is None:
        return img
    return np.concatenate([img, quantize(alpha, depth)[..., None]], axis=2)


def _write_exr(tmp: str, img, alpha, post, gamma) -> None:
    import mitsuba as mi   # lazy: only EXR needs it
    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    v = np.asarray(img, dtype=np.float64)
    if img.dtype in (np.uint8, np.uint16):
        v = v / np.iinfo(img.dtype).max
    if post != "clamp" or gamma is not None:
        v = postprocess(v, post, gamma)
    # EXR keeps linear floats as rendered: no clamp and no sRGB curve (that is its purpose).
    chans = [v] if alpha is None else [v, alpha[..., None]]
    data = np.ascontiguousarray(np.concatenate(chans, axis=2), dtype=np.float32)
    pf = mi.Bitmap.PixelFormat.RGB if alpha is None else mi.Bitmap.PixelFormat.RGBA
    mi.Bitmap(data, pf).write(tmp, mi.Bitmap.FileFormat.OpenEXR)


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def _write_through(path: str) -> bool:
    """Whether ``path`` is an existing non-regular file (device, FIFO, socket) that must be
    opened and written, not replaced.  Symbolic links are followed: a link to a device
    is the device."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return False                 # a new name (or a dangling link): the atomic write
    return not stat.S_ISREG(mode) and not stat.S_ISDIR(mode)


def _write_into(path: str, data: Optional[bytes], img, alpha, post, gamma) -> None:
    """Write the encoded image through an existing non-regular target.  EXR, which
    Mitsuba writes to a file name, is encoded in a private temporary folder first."""
    if data is None:
        with tempfile.TemporaryDirectory(prefix="tachyon2mi-") as d:
            tmp = os.path.join(d, "image.exr")
            _write_exr(tmp, img, alpha, post, gamma)
            with open(tmp, "rb") as fh:
                data = fh.read()
    with open(path, "wb") as fh:     # a FIFO blocks here until a reader opens it, as in Tachyon
        fh.write(data)


def write_image(path, image, fmt: Optional[str] = None, *, bits: int = 8, srgb: bool = False,
                alpha=None, post: str = "clamp", gamma: Optional[float] = None,
                protect=None) -> str:
    """Write ``image`` (float (H, W, 3), linear, row 0 = top) the way Tachyon writes it.

    A uint8 (uint16) image is written as those very samples at 8 (16) bits.
    ``fmt``: a Tachyon ``-format`` name (TARGA, BMP, PPM, PPM48, PSD48, RGB) or PNG/EXR,
    case-insensitive; without it the extension decides.  ``bits=16`` selects 16-bit PNG,
    or PPM48 for PPM.  ``srgb`` applies the sRGB curve before quantising (Tachyon never
    does).  ``alpha`` (H, W) in 0..1 adds an alpha channel (PNG, EXR).  ``post`` and
    ``gamma`` are Tachyon's ``-clamp``/``-normalize``/``-gamma`` (spec §10).
    ``protect``: a path (the input scene) that must never be overwritten.

    A regular file appears atomically or not at all; an existing non-regular target (a
    device, a FIFO) is written through (see the module docstring).  Returns the path.
    """
    path = os.fspath(path)
    f = format_for(path, fmt, bits)
    if protect is not None and os.path.exists(path) and _same_file(path, os.fspath(protect)):
        raise ValueError(f"refusing to overwrite the input file {path!r}")
    img, alpha = _check_image(image, alpha)
    if alpha is not None and not f.alpha:
        raise ValueError(f"{f.name} has no alpha channel (PNG and EXR have)")
    data = None if f.encode is None else encode_image(img, f.name, bits=bits, srgb=srgb,
                                                      alpha=alpha, post=post, gamma=gamma)
    if _write_through(path):
        _write_into(path, data, img, alpha, post, gamma)
        return path
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        if data is not None:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
        else:
            os.close(fd)
            _write_exr(tmp, img, alpha, post, gamma)
        # mkstemp creates 0600; give the file the mode an ordinary open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:          # includes KeyboardInterrupt: never leave a half file behind
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


# --------------------------------------------------------------------------- readers


def _netpbm_header(data: bytes):
    """Parse 'P6 w h maxval' with '#' comments; returns (magic, w, h, maxval, offset)."""
    fields, i, n = [], 2, len(data)
    while len(fields) < 3:
        while i < n and data[i:i + 1].isspace():
            i += 1
        if i < n and data[i:i + 1] == b"#":
            while i < n and data[i:i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        j = i
        while j < n and data[j:j + 1].isdigit():
            j += 1
        if j == i:
            raise ValueError("bad PPM header")
        fields.append(int(data[i:j]))
        i = j
    return data[:2], fields[0], fields[1], fields[2], i + 1   # one whitespace byte ends the header


def read_ppm(path, with_maxval: bool = False):
    """Read a binary PPM/PGM (P6/P5) or ASCII (P3/P2): uint8 for maxval < 256, else uint16.

    Returns (H, W, 3) with row 0 = the top row of the file; grey images are repeated to RGB.
    Sample values are returned as stored (not scaled to the maxval); ``with_maxval``
    returns ``(image, maxval)``.
    """
    with open(path, "rb") as fh:
        data = fh.read()
    magic = data[:2]
    if magic not in (b"P6", b"P5", b"P3", b"P2"):
        raise ValueError(f"{path}: not a PPM/PGM file")
    _, w, h, maxval, off = _netpbm_header(data)
    if not (0 < maxval < 65536) or w <= 0 or h <= 0:
        raise ValueError(f"{path}: bad PPM size or maxval")
    c = 3 if magic in (b"P6", b"P3") else 1
    dtype = np.uint8 if maxval < 256 else np.uint16
    count = w * h * c
    if magic in (b"P3", b"P2"):
        vals = np.array(data[off:].split()[:count], dtype=np.int64)
    else:
        vals = np.frombuffer(data, dtype=np.uint8 if maxval < 256 else ">u2", count=-1, offset=off)[:count]
    if vals.size < count:
        raise ValueError(f"{path}: truncated PPM ({vals.size} of {count} samples)")
    img = vals.astype(dtype).reshape(h, w, c)
    img = np.repeat(img, 3, axis=2) if c == 1 else img
    return (img, maxval) if with_maxval else img


def read_png(path) -> np.ndarray:
    """Read a PNG through ``mitsuba.Bitmap`` (libpng: every bit depth, colour type, filter and
    interlacing): (H, W, C) uint8/uint16 as stored, row 0 = top; palettes come back as RGB(A).
    Imports Mitsuba, so only the render path and the tests read PNGs (the conformance tool
    reads PPM); raises ValueError for a file that is not a readable PNG."""
    with open(path, "rb") as fh:
        if fh.read(8) != b"\x89PNG\r\n\x1a\n":
            raise ValueError(f"{path}: not a PNG file")
    try:
        img = _read_via_mitsuba(path)
    except RuntimeError as e:            # Mitsuba's own message: the last line says what failed
        lines = str(e).strip().splitlines()
        raise ValueError(f"{path}: {lines[-1] if lines else 'unreadable PNG'}") from None
    return img.reshape(img.shape[0], img.shape[1], -1)


def _read_tga(path) -> np.ndarray:
    """Uncompressed 24/32-bit TGA as (H, W, 3) uint8, row 0 = top of the picture."""
    with open(path, "rb") as fh:
        data = fh.read()
    idlen, cmtype, itype = data[0], data[1], data[2]
    w, h, depth, desc = struct.unpack("<HHBB", data[12:18])
    if itype != 2 or cmtype != 0 or depth not in (24, 32):
        raise ValueError(f"{path}: only uncompressed 24/32-bit TGA is read")
    c = depth // 8
    px = np.frombuffer(data, np.uint8, count=w * h * c, offset=18 + idlen).reshape(h, w, c)
    img = px[..., 2::-1]
    return img if desc & 0x20 else img[::-1]     # bit 5: origin at the top


def _read_bmp(path) -> np.ndarray:
    with open(path, "rb") as fh:
        data = fh.read()
    off, = struct.unpack("<I", data[10:14])
    w, h, _, bpp = struct.unpack("<iiHH", data[18:30])
    if bpp != 24:
        raise ValueError(f"{path}: only 24-bit BMP is read")
    stride = (3 * w + 3) & ~3
    rows = np.frombuffer(data, np.uint8, count=stride * abs(h), offset=off).reshape(abs(h), stride)
    img = rows[:, :3 * w].reshape(abs(h), w, 3)[..., ::-1]
    return img[::-1] if h > 0 else img


def _read_psd(path) -> np.ndarray:
    with open(path, "rb") as fh:
        data = fh.read()
    sig, _, chans, h, w, depth, _ = struct.unpack(">4sH6xHIIHH", data[:26])
    if sig != b"8BPS" or depth not in (8, 16):
        raise ValueError(f"{path}: not a raw 8/16-bit PSD")
    pos = 26
    for _ in range(3):                     # skip the three length-prefixed sections
        n, = struct.unpack(">I", data[pos:pos + 4])
        pos += 4 + n
    if struct.unpack(">H", data[pos:pos + 2])[0] != 0:
        raise ValueError(f"{path}: compressed PSD not supported")
    dt = ">u2" if depth == 16 else np.uint8
    planes = np.frombuffer(data, dt, count=chans * w * h, offset=pos + 2).reshape(chans, h, w)
    return np.moveaxis(planes[:3], 0, 2).astype(np.uint16 if depth == 16 else np.uint8)


def _read_sgi(path) -> np.ndarray:
    with open(path, "rb") as fh:
        data = fh.read()
    magic, storage, bpc, _, w, h, z = struct.unpack(">hBBHHHH", data[:12])
    if magic != 474 or storage != 0 or bpc != 1:
        raise ValueError(f"{path}: only verbatim 8-bit SGI RGB is read")
    planes = np.frombuffer(data, np.uint8, count=z * w * h, offset=512).reshape(z, h, w)
    img = np.moveaxis(planes, 0, 2)[::-1]       # SGI rows run bottom to top
    return np.repeat(img, 3, axis=2) if z == 1 else img[..., :3]


def _read_via_mitsuba(path) -> np.ndarray:
    import mitsuba as mi
    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    return np.array(mi.Bitmap(os.fspath(path)))


_READERS = {".ppm": read_ppm, ".pgm": read_ppm, ".pnm": read_ppm, ".png": read_png,
            ".tga": _read_tga, ".bmp": _read_bmp, ".psd": _read_psd, ".rgb": _read_sgi,
            ".exr": _read_via_mitsuba, ".jpg": _read_via_mitsuba, ".jpeg": _read_via_mitsuba}
_MAGIC = ((b"P6", read_ppm), (b"P5", read_ppm), (b"P3", read_ppm), (b"\x89PNG", read_png),
          (b"BM", _read_bmp), (b"8BPS", _read_psd), (b"\x01\xda", _read_sgi),
          (b"v/1\x01", _read_via_mitsuba), (b"\xff\xd8", _read_via_mitsuba))


def read_image_any(path) -> np.ndarray:
    """Read any format written here (and JPEG): integer formats as stored (uint8/uint16),
    EXR as float32; row 0 = top.  The file's magic wins over its extension (Tachyon
    writes TGA to ``x.ppm`` unless told ``-format PPM``, spec §1)."""
    with open(path, "rb") as fh:
        head = fh.read(4)
    for magic, reader in _MAGIC:
        if head.startswith(magic):
            return reader(path)
    reader = _READERS.get(os.path.splitext(os.fspath(path))[1].lower(), _read_tga)
    return reader(path)
