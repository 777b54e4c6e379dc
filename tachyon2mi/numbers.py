"""Numbers read the way Tachyon reads them: C ``strtof`` (float32, correctly rounded) and ``%d``.

Tachyon scans every float with ``%f`` into a C ``float`` (spec §2), so each value is the
decimal rounded *once* to float32.  Python's ``float()`` rounds to float64 and a second
rounding to float32 can then differ: that happens only when the float64 value lands exactly
on a float32 midpoint (e.g. Sage's ``1.0000000596046448``, which strtof reads as
``1.00000012`` = 0x3f800001).  Those cases are detected and redone with exact rationals.

Two entry points:

* :func:`parse_float` / :func:`parse_int` — one token, exact, ``None`` when the token is not
  a complete number of that kind (the caller reports the location);
* :func:`bulk_floats` — many tokens at once through ``np.fromstring`` plus a vectorised
  midpoint fix-up; it returns the index of the first bad token instead of raising, so the
  parser can report it with a location.

Known difference: glibc's strtof rounds a few *subnormal hexadecimal* inputs (e.g.
``0x1d4ec.a9p-145``) one ulp low; we round those correctly.  Decimal input, subnormal or
not, matches glibc bit for bit (tests/test_numbers.py).

Deliberate narrowing of strtof: ``inf``/``nan`` and values that overflow float32 are
refused (Tachyon would go on with a non-finite value and render garbage).
"""
from __future__ import annotations

import math
import re
import struct
from collections.abc import Sequence
from fractions import Fraction
from typing import List, Optional, Tuple

import numpy as np

# strtof's accepted syntax minus inf/nan; the whole token must match (a trailing remainder
# would be the next fscanf token in Tachyon and a syntax error there).
_DEC = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")
_HEX = re.compile(r"([+-]?)0[xX]([0-9a-fA-F]*)(?:\.([0-9a-fA-F]*))?(?:[pP]([+-]?\d+))?\Z")
_INT = re.compile(r"[+-]?\d+\Z")
_NONFINITE = re.compile(r"[+-]?(?:inf(?:inity)?|nan(?:\([0-9A-Za-z_]*\))?)\Z", re.IGNORECASE)

F32_MAX = float(np.finfo(np.float32).max)
# Decimals at or above FLT_MAX + half an ulp round to infinity (strtof: ERANGE).
_OVERFLOW = 2.0**128 - 2.0**103
_TWO = Fraction(2)
INT_MIN, INT_MAX = -2**31, 2**31 - 1

# Characters that can occur in a plain decimal token; anything else (x, p, i, n, ...) sends
# a bulk conversion to the exact per-token path.
_DECIMAL_CHARS = b"0123456789+-.eE "


def round_fraction_to_f32(x: Fraction) -> float:
    """``x`` rounded to the nearest float32 (ties to even), as a Python float; may be ±inf."""
    if x == 0:
        return 0.0
    sign = -1.0 if x < 0 else 1.0
    a = -x if x < 0 else x
    # exponent e with 2**e <= a < 2**(e+1)
    e = a.numerator.bit_length() - a.denominator.bit_length()
    if Fraction(2) ** e > a:
        e -= 1
    quantum_exp = max(e, -126) - 23          # float32: 24-bit significand, min normal 2**-126
    scaled = a / (Fraction(2) ** quantum_exp)
    n, rem = divmod(scaled.numerator, scaled.denominator)
    twice = 2 * rem
    if twice > scaled.denominator or (twice == scaled.denominator and n & 1):
        n += 1
    value = Fraction(n) * Fraction(2) ** quantum_exp
    if value >= Fraction(2) ** 128:
        return sign * float("inf")
    return sign * float(value)


def _exact_fraction(tok: str) -> Optional[Fraction]:
    """The exact rational value of a strtof-syntax token, or None if it is not one."""
    if _DEC.match(tok):
        return Fraction(tok)
    m = _HEX.match(tok)
    if m:
        sign, ip, fp, ex = m.groups()
        fp = fp or ""
        if not ip and not fp:
            return None
        mant = int(ip + fp, 16)
        e = int(ex) if ex else 0
        if abs(e) > 100000:       # absurd exponents: clamp so Fraction stays small
            e = 100000 if e > 0 else -100000
        val = Fraction(mant) * (_TWO ** (e - 4 * len(fp)))
        return -val if sign == "-" else val
    return None


_SEEN: dict = {}               # token -> value: scene files repeat their numbers
_SEEN_MAX = 1 << 16


def parse_float(tok: str) -> Optional[float]:
    """strtof(tok) if the whole token is a finite float32 number, else None.

    ``-0`` keeps its sign.  Overflow (e.g. ``1e40``), ``inf`` and ``nan`` give None.
    Values are remembered per token (at most 65,536 of them): lattice.dat's 35,288 numbers
    one at a time are a few hundred distinct tokens.
    """
    f = _SEEN.get(tok)
    if f is None:
        f = _parse_float(tok)
        if f is not None and len(_SEEN) < _SEEN_MAX:
            _SEEN[tok] = f
    return f


def _parse_float(tok: str) -> Optional[float]:
    if len(tok) > 255:
        return None
    if _DEC.match(tok):
        d = float(tok)
        if abs(d) >= _OVERFLOW:
            if abs(d) > _OVERFLOW:
                return None
            f = round_fraction_to_f32(Fraction(tok))
        else:
            f = _to_f32(d)                # -0 and underflow keep their sign here
            if f != d and _is_midpoint(d, f):
                f = round_fraction_to_f32(Fraction(tok))
        return None if abs(f) == float("inf") else f
    fr = _exact_fraction(tok)
    if fr is None:
        return None
    f = round_fraction_to_f32(fr)
    if abs(f) == float("inf"):
        return None
    if f == 0.0 and tok.startswith("-"):
        return -0.0
    return f


_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")
_MIN_SUB = 2.0 ** -149          # the smallest float32 subnormal


def _to_f32(d: float) -> float:
    """float64 → nearest float32 (ties to even, as the C cast), for |d| below _OVERFLOW.
    (struct, not numpy: a numpy scalar costs ~1 µs, which a file of 10⁵ numbers feels.)"""
    return _F32.unpack(_F32.pack(d))[0]


_F64 = struct.Struct("<d")
_U64 = struct.Struct("<Q")
_LOW28 = (1 << 28) - 1


def _is_midpoint(d: float, f: float) -> bool:
    """Is float64 ``d`` exactly halfway between float32 ``f`` and its neighbour beyond d?"""
    # a midpoint has at most 25 significant bits, so the low 28 of a float64 significand
    # are 0: almost every decimal token fails this at once (lattice.dat: 15,806 checks)
    if _U64.unpack(_F64.pack(d))[0] & _LOW28:
        return False
    if f == 0.0:
        nb = _MIN_SUB if d > f else -_MIN_SUB
    else:
        bits = _U32.unpack(_F32.pack(f))[0]
        bits += 1 if (d > f) == (f > 0) else -1      # away from zero: one step up in magnitude
        if bits & 0x7F800000 == 0x7F800000:
            nb = math.copysign(math.inf, f)          # past the largest float32
        else:
            nb = _F32.unpack(_U32.pack(bits))[0]
    return (f + nb) * 0.5 == d


def is_number_syntax(tok: str) -> bool:
    """True if ``tok`` is written as a finite strtof number (its value may still overflow)."""
    return bool(_DEC.match(tok)) or _exact_fraction(tok) is not None


def is_nonfinite_word(tok: str) -> bool:
    """True for the spellings strtof reads as inf/nan (refused here with a clear message)."""
    return bool(_NONFINITE.match(tok))


def parse_int(tok: str) -> Optional[int]:
    """``%d`` of a whole token: optional sign and decimal digits, within C int range."""
    if len(tok) <= 255 and _INT.match(tok):
        v = int(tok)
        if INT_MIN <= v <= INT_MAX:
            return v
    return None


SMALL_RUN = 16


def bulk_floats(tokens: Sequence[str], joined: Optional[bytes] = None
                ) -> Tuple[np.ndarray, int]:
    """Convert many float tokens at once.

    Returns ``(values, bad)``: ``values`` float64 holding float32-rounded numbers, and
    ``bad`` = -1 when every token is fine, else the index of the first bad token (then
    ``values`` is meaningless).  ``joined``: the tokens joined by single spaces, as
    ASCII bytes, if the caller has them (:mod:`tachyon2mi.bulkscan` takes them from the
    file's bytes); ``tokens`` is then read only where a token is needed alone.
    """
    n = len(tokens)
    if n == 0:
        return np.zeros(0), -1
    if n <= SMALL_RUN:
        # a TEXDEF body's dozen numbers: numpy's per-call overhead (~25 µs) is more than the
        # token-by-token path (~1.2 µs a number), which is also the reference for the bulk one
        return _slow_floats(tokens)
    arr, raw = None, joined
    if raw is None:
        try:
            raw = " ".join(tokens).encode("ascii")
        except UnicodeEncodeError:
            raw = None
    if raw is not None and not raw.translate(None, _DECIMAL_CHARS):
        try:
            arr = np.fromstring(raw, dtype=np.float64, sep=" ")
        except ValueError:
            arr = None
        if arr is not None and arr.shape[0] != n:
            arr = None
    if arr is None:
        return _slow_floats(tokens)
    with np.errstate(over="ignore", invalid="ignore"):
        f32 = arr.astype(np.float32)
    if not np.isfinite(f32).all():
        return _slow_floats(tokens)
    back = f32.astype(np.float64)
    inexact = np.nonzero(back != arr)[0]
    if inexact.size:
        a = arr[inexact]
        b = back[inexact]
        toward = np.where(a > b, np.float32(np.inf), np.float32(-np.inf)).astype(np.float32)
        with np.errstate(over="ignore"):
            nb = np.nextafter(f32[inexact], toward).astype(np.float64)
        mids = inexact[(b + nb) * 0.5 == a]
        for k in mids.tolist():
            if len(tokens[k]) > 255:       # exact rationals of huge strings: refuse instead
                return back, k
            back[k] = round_fraction_to_f32(Fraction(tokens[k]))
    return back, -1


class _Texts(Sequence):
    """Tokens ``text[s:e]``, each made when it is read (most never are)."""

    def __init__(self, text: str, starts: List[int], ends: List[int]):
        self.text, self.starts, self.ends = text, starts, ends

    def __len__(self) -> int:
        return len(self.starts)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[j] for j in range(*k.indices(len(self)))]
        return self.text[self.starts[k]:self.ends[k]]


def _joined(data: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> bytes:
    """The bytes data[s:e] of the tokens joined by single spaces (one gather, no strings)."""
    L = ends - starts
    width = L + 1                                      # each token and a space
    at = np.cumsum(width) - width                      # where each token goes
    src = np.arange(int(at[-1] + width[-1]), dtype=np.int64)
    src -= np.repeat(at - starts, width)               # the byte each output byte copies
    out = data[src]
    out[at + L] = 32
    return out[:-1].tobytes()


def floats_at(text: str, data: np.ndarray, starts: np.ndarray, ends: np.ndarray
              ) -> Tuple[np.ndarray, np.ndarray]:
    """strtof of the tokens ``text[s:e]`` (``data``: the text's ASCII bytes, uint8):
    ``(values, ok)``.  All at once through :func:`bulk_floats`, given the tokens' bytes
    joined (token strings are made only where one is needed alone); when some token is
    not a number, each through :func:`parse_float` (``ok`` False where it is None)."""
    toks = _Texts(text, starts.tolist(), ends.tolist())
    n = len(toks)
    v, first_bad = bulk_floats(toks, _joined(data, starts, ends) if n > SMALL_RUN else None)
    if first_bad < 0:
        return v, np.ones(n, bool)
    vals, ok = np.zeros(n), np.zeros(n, bool)
    for k, tok in enumerate(toks):
        x = parse_float(tok)
        if x is not None:
            vals[k], ok[k] = x, True
    return vals, ok


def _slow_floats(tokens: Sequence[str]) -> Tuple[np.ndarray, int]:
    out = np.empty(len(tokens))
    for k, t in enumerate(tokens):
        v = parse_float(t)
        if v is None:
            return out, k
        out[k] = v
    return out, -1


def bulk_ints(tokens: Sequence[str]) -> Tuple[np.ndarray, int]:
    """Like :func:`bulk_floats` for ``%d`` tokens; int64 values."""
    n = len(tokens)
    if n == 0:
        return np.zeros(0, dtype=np.int64), -1
    joined = " ".join(tokens)
    try:
        raw = joined.encode("ascii")
    except UnicodeEncodeError:
        raw = b"x"
    if not raw.translate(None, b"0123456789 ") and max(map(len, tokens)) <= 9:
        # digits only (no signs, so "1-2" cannot slip through): safe for fromstring
        try:
            arr = np.fromstring(joined, dtype=np.int64, sep=" ")
        except ValueError:
            arr = None
        if arr is not None and arr.shape[0] == n and (arr <= INT_MAX).all():
            return arr, -1
    out = np.empty(n, dtype=np.int64)
    for k, t in enumerate(tokens):
        v = parse_int(t)
        if v is None:
            return out, k
        out[k] = v
    return out, -1


# ---------------------------------------------------------------- short decimals, vectorised
_U = np.uint64
_ONES = _U(0x0101010101010101)
_HIGHS = _U(0x8080808080808080)
_ZEROS = _U(0x3030303030303030)
_DOTS = _U(0x2E2E2E2E2E2E2E2E)
_NINES_UP = _U(0x4646464646464646)          # + 0x46 per byte: a byte above '9' sets bit 7
# BYTES[k]: the low k bytes of a word set (k = 0..8)
_BYTES = np.array([(1 << (8 * k)) - 1 for k in range(9)], dtype=np.uint64)
_POW10 = 10.0 ** np.arange(23)               # exact in float64 up to 10**22
_LOW29 = _U((1 << 29) - 1)
_MID = _U(1 << 28)


_PAD = _ZEROS & ~_BYTES                       # PAD[k]: '0' in bytes k..7
_THREE = _U(3)
_SIGN = np.array([1.0, -1.0])
# elements per pass: bounds the temporaries' memory.  Not smaller: each pass costs ~45
# numpy calls, and below ~10^5 elements their fixed cost outweighs the cache's gain
# (a 512 KiB chunk of bulkscan has ~37,000 numbers: 0.84 ms in one pass, 1.33 ms in
# three of 2^14)
_BLOCK = 1 << 16


def short_decimals(words: np.ndarray, lengths: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """strtof of many short decimal tokens at once, without strtod.

    ``words`` holds each token's first 8 bytes as a little-endian uint64 (bytes past the
    token are ignored), ``lengths`` the token lengths (>= 1).  A token is *fast* when it
    is at most 8 characters of the form ``[-]digits[.digits]`` (at least one digit, at
    most one dot, no exponent, no '+').  Returns ``(values, ok)``: float64 holding the float32
    values of the fast tokens, and ``ok`` False for every token left to
    :func:`parse_float` — the other forms, and the rare values whose float64 rounding
    lands exactly on a float32 midpoint (there rounding twice could differ from strtof's
    single rounding).

    Why this is exact: a fast token is ``M / 10**p`` with ``M < 10**8`` and ``p <= 8``
    (the digits read as 8 with zeros appended); both are exact float64 numbers, so the
    one IEEE division rounds the decimal correctly to float64 (the classic exact case of
    decimal conversion), and float64 -> float32 then differs from rounding once only on a
    float32 midpoint, which is sent back.
    """
    n = len(words)
    if n <= _BLOCK:
        return _short_decimals(words, lengths)
    vals = np.empty(n)
    ok = np.empty(n, bool)
    for a in range(0, n, _BLOCK):
        vals[a:a + _BLOCK], ok[a:a + _BLOCK] = _short_decimals(words[a:a + _BLOCK],
                                                              lengths[a:a + _BLOCK])
    return vals, ok


def _short_decimals(words: np.ndarray, lengths: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    ok = lengths <= 8
    Lc = np.minimum(lengths, 8)
    v = words & _BYTES[Lc]
    neg = (v & _U(0xFF)) == _U(45)
    negb = neg.view(np.uint8)
    # '-' -> '0' (0x2D + 3): a leading zero, so the digits keep their value and the
    # sign is put back at the end; a sign alone is no digit (nd > negb below)
    v += negb * _THREE
    # the dot: the lowest byte equal to '.', found with the zero-byte trick on v ^ '....'
    x = v ^ _DOTS
    z = x - _ONES
    z &= ~x
    z &= _HIGHS          # no mask to the token: its zero padding is 0x2E in x, never flagged,
    z &= -z              # and borrows flag bytes only above a true '.' (the lowest is exact)
    has_dot = z != 0
    z >>= _U(7)                                        # 2**(8q), q the dot's byte (0: none)
    # the dot's byte index: 2**(8q) * 0x0001020304050607 has q in its top byte
    q = np.where(has_dot, ((z * _U(0x0001020304050607)) >> _U(56)).astype(np.int64), Lc)
    keep = z - _U(1)                                   # bytes before the dot (none: all)
    v = (v & keep) | ((v >> _U(8)) & ~keep)            # drop the dot byte
    nd = Lc - has_dot                                  # digits left, the sign's '0' included
    ok &= nd > negb
    v |= _PAD[nd]                                      # pad with '0' to 8 digits
    ok &= (((v + _NINES_UP) | (v - _ZEROS)) & _HIGHS) == 0   # all eight are digits
    # 8 ASCII digits -> integer (byte 0 is the most significant digit)
    v -= _ZEROS
    v = v * _U(10) + (v >> _U(8))
    v = (((v & _U(0x000000FF000000FF)) * _U(100 + (1000000 << 32)))
         + (((v >> _U(16)) & _U(0x000000FF000000FF)) * _U(1 + (10000 << 32)))) >> _U(32)
    # digits before the dot: q; the value is (8-digit integer) / 10**(8 - q): the same
    # rational, and so the same correctly rounded quotient, with or without the sign's '0'
    val = v.astype(np.float64)
    val /= _POW10[8 - q]
    val *= _SIGN[negb]                                 # exact; -0 stays -0
    back = val.astype(np.float32).astype(np.float64)
    # a fast token's value is 0 or a normal float32 (1e-7 <= |v| < 1e8), so the float64
    # bits below float32's 24-bit significand are the low 29: a float32 midpoint is
    # exactly bit 28 set among them
    ok &= (val.view(np.uint64) & _LOW29) != _MID
    return back, ok
