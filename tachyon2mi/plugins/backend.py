"""The few operations that differ between the JIT variants and ``scalar_rgb``.

The integrator, BSDF, camera and texture code is written once against Mitsuba's types.
Under ``llvm_ad_rgb`` / ``cuda_ad_rgb`` those are Dr.Jit arrays (one lane per ray);
under ``scalar_rgb`` they are Python ``float``/``int``/``bool`` and static 3-vectors, and
the same code runs one ray at a time (``--variant scalar_rgb``: a debugging aid, about
three orders of magnitude slower).  Three things do not carry over by themselves:

* ``dr.gather`` has no scalar form: tables are numpy arrays there and :func:`gather`
  indexes them;
* ``~mask`` on a Python ``bool`` is integer negation (``~True == -2``, which is truthy):
  masks are negated with :func:`NOT`;
* a shape's id cannot be reinterpreted from its pointer: :func:`shape_base` looks the
  shape up by name.
"""
from __future__ import annotations

import math
import struct

import drjit as dr
import mitsuba as mi
import numpy as np


def scalar() -> bool:
    """True under a scalar variant (``mi.Float`` is the Python ``float``)."""
    return not dr.is_jit_v(mi.Float)


def NOT(m):
    """Logical not of a mask, for JIT masks and Python bools alike."""
    if isinstance(m, (bool, np.bool_)):
        return not m
    return ~m


def gather(T, source, index, active=True):
    """``dr.gather(T, source, index, active)``; under scalar variants ``source`` is a flat
    numpy array and a vector type reads its components from ``index·size`` on."""
    if dr.is_jit_v(T):
        return dr.gather(T, source, index, active)
    if not active:
        return dr.zeros(T)
    i = int(index)
    if T in (float, int, bool):
        return T(source[i])
    n = dr.size_v(T)
    return T(*[float(v) for v in source[n * i:n * i + n]])


def gather_pair(T, source, index, active=True):
    """Entries 2·index and 2·index + 1 of a 32-bit column ``source``, as one packet read.
    On an AVX2 CPU without fast gathers (AMD Zen 2) LLVM turns a masked gather into a
    branch and a load per lane, and in a symbolic loop every gather is masked by the
    loop; Dr.Jit's packet read of a pair points inactive lanes at a safe address
    instead: no branch."""
    if not dr.is_jit_v(T):
        i = 2 * int(index)
        return (gather(T, source, i, active), gather(T, source, i + 1, active))
    p = dr.gather(_PAIRS[T], source, index, active)
    return p[0], p[1]


class _PairTypes(dict):
    """T → Dr.Jit's 2-vector of T from the same backend module (a Mitsuba ``Vector2u``
    is not read as a packet; the plain Dr.Jit array is)."""

    def __missing__(self, T):
        import importlib
        mod = importlib.import_module(T.__module__)
        name = {dr.VarType.UInt32: "Array2u", dr.VarType.Int32: "Array2i",
                dr.VarType.Float32: "Array2f"}[dr.type_v(T)]
        self[T] = getattr(mod, name)
        return self[T]


_PAIRS = _PairTypes()


def column(values, dtype):
    """A table column: a Dr.Jit array of ``dtype`` (float32, float64, uint32, int32) under
    JIT variants, a flat numpy array under scalar ones; at least two entries (an unused zero
    is appended to a one-entry column). Dr.Jit loads a one-entry array into a kernel as a
    single value, aligned as its buffer happens to be: the kernel's code then depended on
    where the allocator put it, and a camera path recompiled the level kernel at every other
    view (2balls.dat: a mirror sphere's one-entry neighbour list)."""
    a = np.ascontiguousarray(np.asarray(values).ravel(), dtype=dtype)
    if a.size < 2:
        a = np.concatenate([a, np.zeros(2 - a.size, a.dtype)])
    if scalar():
        return a
    if a.ctypes.data % COLUMN_ALIGN:
        a = _aligned_copy(a)
    return {np.dtype(np.float32): mi.Float, np.dtype(np.float64): mi.Float64,
            np.dtype(np.uint32): mi.UInt32, np.dtype(np.int32): mi.Int32}[np.dtype(dtype)](a)


# Dr.Jit maps a numpy column's memory as it is, and reads several adjacent entries as one
# packet (gather_pair, common.sphere_cr) only from memory aligned to its vector (32 bytes
# here); from other memory it falls back to one gather per entry. Which of the two a kernel
# holds then followed the allocator, and a camera path, whose tables are re-centred at
# every view, recompiled its level kernels at random views (test_batch's camera paths).
COLUMN_ALIGN = 64


def _aligned_copy(a):
    buf = np.empty(a.nbytes + COLUMN_ALIGN, np.uint8)
    off = (-buf.ctypes.data) % COLUMN_ALIGN
    out = buf[off:off + a.nbytes].view(a.dtype)
    out[...] = a
    return out


def float_bits(x):
    """The IEEE bits of a float32 value (``dr.reinterpret_array(mi.UInt32, x)``)."""
    if scalar():
        return struct.unpack("<I", struct.pack("<f", float(x)))[0]
    return dr.reinterpret_array(mi.UInt32, mi.Float(x))


def shape_base(shape, table, by_name, active=True):
    """First global primitive id of ``shape`` (an intersection's shape pointer)."""
    if scalar():
        return by_name.get(shape.id(), 0) if (active and shape is not None) else 0
    sid = dr.reinterpret_array(mi.UInt32, shape)
    return dr.gather(mi.UInt32, table, sid, active)


def rng(n, state, seq):
    """A PCG32 per lane. Under JIT, lane i gets what Dr.Jit's sized constructor gives it:
    state + i and stream ``seq`` + 2i (the constructor adds the lane index to both
    arguments, and the stream argument is ``seq`` + i). Under scalar variants ``seq`` is
    the lane, and :func:`lane_pcg` reproduces that lane's generator."""
    if scalar():
        return lane_pcg(int(state), 0, int(seq))
    return mi.PCG32(size=n, initstate=state, initseq=mi.UInt64(seq) + dr.arange(mi.UInt64, n))


def lane_pcg(state, seq, lane):
    """The scalar PCG32 equal to lane ``lane`` of ``mi.PCG32(size=n, initstate=state,
    initseq=seq + dr.arange(mi.UInt64, n))``."""
    return mi.PCG32(initstate=(int(state) + lane) % 2 ** 64, initseq=(int(seq) + 2 * lane) % 2 ** 64)


def div(a, b):
    """``a / b`` with IEEE semantics also where ``b`` is a Python float (x/0 → ±inf, 0/0 →
    nan, where Python raises; ``a`` may be a float or a vector); for Dr.Jit arrays exactly
    ``a / b``."""
    if isinstance(b, (float, int)) and not isinstance(b, bool) and b == 0:
        return a * math.copysign(math.inf, b)
    return a / b
