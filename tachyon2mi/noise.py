"""Tachyon's value-noise table and its 32-bit LCG (spec §6.10, §8 "Noise").

The table is built once in numpy (:func:`noise_table`); the Dr.Jit lookup
(:func:`noise_dr`) gathers from a copy uploaded once per process, so it can be
called inside a Mitsuba symbolic loop.

Facts used (spec §8, checked against ``tachyon-nox`` renders by
``tests/test_texfuncs.py``):

* 28×28×28 shorts, filled with x outermost and z innermost, each entry
  ⌊r·12000⌋ with r the next LCG value (the LCG *steps first*, then its state
  is read: :data:`LCG_STEP_BEFORE_READ`).
* Every entry with index 27 on some axis is then replaced by the entry with
  index 0 on that axis, i.e. ``T[i, j, k] = raw[i % 27, j % 27, k % 27]``.
* The trilinear interpolation runs along x first, then y, then z, and each
  step is ``lo + trunc(o·(hi − lo))``: only the *product* is truncated toward
  zero (an int cast), then added to the int ``lo``.
* A lookup reads the cell corner ``+1`` on each axis.  For a cell index of 27
  that is index 28, one past the end of that axis.  Tachyon's table is one
  flat C array, so "index 28" of the z axis really reads the next y row (flat
  offset +1), and of the y axis the next x slab (offset +28·28); x = 28 reads
  past the end of the array, where the binary finds zeros.  We reproduce that
  flat-memory read with a zero pad (:data:`PAST_END_RULE`); renders of planes at
  |x|, |y|, |z| ∈ [27, 28) match this to 1 LSB of 16 bits (tests/test_texfuncs.py).
"""
from __future__ import annotations

import functools

import numpy as np

NOISE_SIZE = 28                 # entries per axis
NOISE_MAX = 12000.0             # table values are ⌊r·12000⌋, 0 … 11999
NOISE_SEED = 1234567            # LCG seed of the table (spec §8)
LCG_MULTIPLIER = 1099087573     # spec §6.10: s ← 1099087573·s mod 2^32
LCG_STEP_BEFORE_READ = True     # the first value is the state *after* one step
PAST_END_RULE = "flat C-array read; past the end reads 0"
PAST_END_PAD = NOISE_SIZE * NOISE_SIZE + NOISE_SIZE + 1   # the farthest overrun, in entries


def lcg_values(seed: int, count: int, step_first: bool = LCG_STEP_BEFORE_READ) -> np.ndarray:
    """``count`` successive LCG values s/2^32 (float64), in draw order.

    The recurrence is done in Python integers (exact mod 2^32); ``count`` of
    a few ten thousand costs milliseconds.
    """
    out = np.empty(count, dtype=np.float64)
    s = seed & 0xFFFFFFFF
    for i in range(count):
        if step_first:
            s = (LCG_MULTIPLIER * s) & 0xFFFFFFFF
            out[i] = s
        else:
            out[i] = s
            s = (LCG_MULTIPLIER * s) & 0xFFFFFFFF
    return out / 4294967296.0


@functools.lru_cache(maxsize=None)
def noise_table() -> np.ndarray:
    """The final (after the index-27 overwrite) int32 table, shape (28, 28, 28), [x, y, z]."""
    n = NOISE_SIZE
    raw = np.floor(lcg_values(NOISE_SEED, n ** 3) * NOISE_MAX).astype(np.int32).reshape(n, n, n)
    idx = np.arange(n) % (n - 1)            # index 27 → 0, others unchanged
    table = raw[np.ix_(idx, idx, idx)]
    table.setflags(write=False)
    return table


# --------------------------------------------------------------------------- Dr.Jit


_DR_TABLE = {}


def _dr_table(Float):
    """The flat table plus its zero pad as a Dr.Jit array of type ``Float`` (uploaded once per type)."""
    import drjit as dr
    key = (Float.__module__, Float.__name__)
    t = _DR_TABLE.get(key)
    if t is None:
        flat = np.concatenate([noise_table().reshape(-1), np.zeros(PAST_END_PAD, np.int32)])
        if not dr.is_jit_v(Float):          # scalar variants gather from numpy
            t = flat.astype(np.float64)
            _DR_TABLE[key] = t
            return t
        t = Float(flat.astype(np.float64))
        dr.make_opaque(t)
        _DR_TABLE[key] = t
    return t


def _mod(t, n):
    """t mod n for integer-valued t >= 0, computed in floating point so that huge
    coordinates never overflow an int cast (Tachyon's cast would be undefined there)."""
    import drjit as dr
    r = t - n * dr.floor(t / n)
    r = dr.select(r >= n, r - n, r)
    return dr.select(r < 0, r + n, r)


def noise_dr(x, y, z, active=True):
    """Tachyon's ``Noise(x, y, z)`` for Dr.Jit arrays (spec §8).

    Returns the floating type of ``x`` holding integers 0 … 11999.  Pass Float64 for
    bit-faithful truncation (Tachyon works in double).  Vectorised, no evaluation:
    safe inside a symbolic loop.
    """
    import drjit as dr
    from .plugins.backend import gather
    Float = type(x)
    UInt = dr.uint32_array_t(Float) if dr.is_jit_v(Float) else int
    table = _dr_table(Float)
    n = NOISE_SIZE
    x, y, z = dr.abs(x), dr.abs(y), dr.abs(z)
    tx, ty, tz = dr.trunc(x), dr.trunc(y), dr.trunc(z)
    ox, oy, oz = x - tx, y - ty, z - tz
    ix, iy, iz = (UInt(_mod(t, n)) for t in (tx, ty, tz))
    base = (ix * n + iy) * n + iz

    def at(dx, dy, dz):
        # flat C-array addressing: "index 28" spills into the next row (PAST_END_RULE)
        return gather(Float, table, base + ((dx * n + dy) * n + dz), active)

    def lerp(lo, hi, o):
        return lo + dr.trunc(o * (hi - lo))     # only the product is truncated

    n00 = lerp(at(0, 0, 0), at(1, 0, 0), ox)
    n10 = lerp(at(0, 1, 0), at(1, 1, 0), ox)
    n01 = lerp(at(0, 0, 1), at(1, 0, 1), ox)
    n11 = lerp(at(0, 1, 1), at(1, 1, 1), ox)
    return lerp(lerp(n00, n10, oy), lerp(n01, n11, oy), oz)
