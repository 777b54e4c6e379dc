"""Files a scene names: images, volumes, TPOLYFILE meshes, INCLUDEs; and IMAGEDEF hex data.

Path rule (a deliberate departure from Tachyon, which opens every name relative to the
*current directory* only, spec §0/§2): a relative name is looked up first next to the file
that names it, then in the current directory.  So a scene renders the same wherever it is
run from, and scenes that work with Tachyon (run from their own folder) still work.
"""
from __future__ import annotations

import math
import os
from typing import Optional, Sequence, Tuple

import numpy as np

from .numbers import bulk_floats, parse_int

_HEXDIGITS = b"0123456789abcdefABCDEF"


def resolve(name: str, base_dir: str) -> Optional[str]:
    """The existing file ``name`` refers to, or None (see the module docstring for the rule)."""
    if not name:
        return None
    try:
        if os.path.isabs(name):
            return name if os.path.isfile(name) else None
        for d in (base_dir, os.getcwd()):
            p = os.path.join(d, name)
            if os.path.isfile(p):
                return os.path.normpath(p)
    except (OSError, ValueError):      # e.g. embedded NUL bytes in a junk name
        return None
    return None


# --------------------------------------------------------------------------- IMAGEDEF

_SHIFT = {3: None, 6: 0, 9: 4, 12: 8}     # hex digits per colour -> right shift to 8 bits


def decode_hex_colors(tokens: Sequence[str]) -> Tuple[np.ndarray, int]:
    """IMAGEDEF colours (spec §3.6): 3, 6, 9 or 12 hex digits per pixel -> (N,3) uint8.

    4-bit channels are widened by repeating the nibble (0xA -> 0xAA); 12- and 16-bit ones
    keep their top 8 bits.  Returns ``(rgb, bad)`` with ``bad`` the index of the first
    malformed token, or -1.
    """
    n = len(tokens)
    out = np.zeros((n, 3), dtype=np.uint8)
    if n == 0:
        return out, -1
    joined = "".join(tokens)
    try:
        raw = joined.encode("ascii")
    except UnicodeEncodeError:
        raw = None
    if raw is not None and not raw.translate(None, _HEXDIGITS) and len(raw) == 6 * n:
        lens_ok = all(len(t) == 6 for t in tokens)
        if lens_ok:
            out[:] = np.frombuffer(bytes.fromhex(joined), dtype=np.uint8).reshape(n, 3)
            return out, -1
    for k, t in enumerate(tokens):
        d = len(t)
        if d not in _SHIFT:
            return out, k
        try:
            if not t.isascii() or t.translate({ord(c): None for c in "0123456789abcdefABCDEF"}):
                return out, k
        except Exception:
            return out, k
        w = d // 3
        ch = [int(t[j * w:(j + 1) * w], 16) for j in range(3)]
        s = _SHIFT[d]
        if s is None:
            ch = [c | (c << 4) for c in ch]
        else:
            ch = [(c >> s) & 0xFF for c in ch]
        out[k] = ch
    return out, -1


# --------------------------------------------------------------------------- TPOLYFILE

def rotation_matrix(rot_degrees) -> np.ndarray:
    """TPOLYFILE's rotation (spec §3.9): angles in degrees (converted with pi ~ 3.1415926,
    as Tachyon does), matrix rows as Tachyon's InitRot3d lays them out, applied as
    ``v' = R @ v``.

    With a, b, c the angles about x, y, z::

        R = [[cb*cc,  sa*sb*cc - ca*sc,  sa*sc + ca*cc*sb],
             [cb*sc,  ca*cc + sa*sb*sc,  ca*sb*sc - sa*cc],
             [sb,     sa*cb,             ca*cb          ]]

    The first two rows are Rz(c)·Ry(b)·Rx(a); the last row has +sin(b) where a proper
    rotation has -sin(b).  We keep Tachyon's row as written (it is what the distribution's
    tpoly scenes were modelled with), so for b != 0 the matrix is not orthogonal.
    """
    a, b, c = (float(v) * 3.1415926 / 180.0 for v in rot_degrees)
    sa, ca, sb, cb, sc, cc = math.sin(a), math.cos(a), math.sin(b), math.cos(b), math.sin(c), math.cos(c)
    return np.array([
        [cb * cc, sa * sb * cc - ca * sc, sa * sc + ca * cc * sb],
        [cb * sc, ca * cc + sa * sb * sc, ca * sb * sc - sa * cc],
        [sb, sa * cb, ca * cb],
    ])


class TPolyError(Exception):
    """A malformed tpoly file; the parser turns it into a SceneError at the TPOLYFILE."""


def read_tpoly(path: str, scale, rot, center) -> np.ndarray:
    """Triangles of a tpoly file as (N,3,3) vertices, transformed and re-ordered.

    The file is a stream of ``3 x y z x y z x y z`` records (spec §3.9); reading stops at
    the first count that is not 3 (or at the end).  Each vertex is scaled, rotated
    (:func:`rotation_matrix`) and translated, and the triangle is stored as (v1, v0, v2).
    """
    with open(path, "rb") as fh:
        toks = fh.read().decode("latin-1").split()
    nums = []
    k = 0
    n = len(toks)
    while k < n:
        if parse_int(toks[k]) != 3:
            break
        if k + 10 > n:
            raise TPolyError(f"truncated triangle record at token {k + 1} of {path}")
        nums.extend(toks[k + 1:k + 10])
        k += 10
    vals, bad = bulk_floats(nums)
    if bad >= 0:
        raise TPolyError(f"expected a number in {path}, found '{nums[bad][:40]}'")
    v = vals.reshape(-1, 3, 3)
    v = v * np.asarray(scale, dtype=np.float64)
    v = v @ rotation_matrix(rot).T
    v = v + np.asarray(center, dtype=np.float64)
    return v[:, [1, 0, 2], :]
