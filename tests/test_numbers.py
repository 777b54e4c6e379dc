"""Numbers exactly as C strtof reads them (spec §2), and %d integers."""
import ctypes
import ctypes.util
import random
import struct

import numpy as np
import pytest

from tachyon2mi.numbers import (bulk_floats, bulk_ints, parse_float, parse_int,
                                round_fraction_to_f32)
from fractions import Fraction


def _libc():
    name = ctypes.util.find_library("c")
    if not name:
        return None
    lib = ctypes.CDLL(name)
    lib.strtof.restype = ctypes.c_float
    lib.strtof.argtypes = [ctypes.c_char_p, ctypes.POINTER(ctypes.c_char_p)]
    return lib


LIBC = _libc()


def bits(x: float) -> int:
    return struct.unpack("<I", struct.pack("<f", x))[0]


def strtof_full(s: str):
    """glibc strtof, or None if it does not consume the whole string."""
    b = s.encode()
    end = ctypes.c_char_p()
    v = LIBC.strtof(b, ctypes.byref(end))
    consumed = ctypes.cast(end, ctypes.c_void_p).value - ctypes.cast(ctypes.c_char_p(b), ctypes.c_void_p).value
    return v, consumed


def test_sage_value_rounds_once():
    # float64 rounds this to exactly a float32 midpoint; strtof rounds the decimal once
    assert bits(parse_float("1.0000000596046448")) == 0x3F800001
    # the naive double route would give 1.0
    assert float(np.float32(float("1.0000000596046448"))) == 1.0
    vals, bad = bulk_floats(["1.0000000596046448", "2"])
    assert bad == -1 and bits(vals[0]) == 0x3F800001


@pytest.mark.parametrize("tok,expected", [
    ("-0", -0.0), ("5.", 5.0), (".5", 0.5), ("+1E-1", float(np.float32(0.1))),
    ("1e-16", float(np.float32(1e-16))), ("0x1p-1", 0.5), ("0X1.8P1", 3.0), ("-0x.8", -0.5),
    ("1e-50", 0.0),
])
def test_forms(tok, expected):
    v = parse_float(tok)
    assert v == expected
    assert np.signbit(v) == np.signbit(expected)


@pytest.mark.parametrize("tok", ["inf", "-Infinity", "nan", "NaN(1)", "1e40", "-3.5e38",
                                 "0x1p200", "abc", "1.0.0", "1e", "1_0", "", "0x", "--1", "#"])
def test_refused(tok):
    assert parse_float(tok) is None


def test_ints():
    assert parse_int("8") == 8 and parse_int("-3") == -3 and parse_int("+07") == 7
    for bad in ("8.0", "1e3", "0x10", "", "2147483648", "x"):
        assert parse_int(bad) is None
    vals, bad = bulk_ints(["1", "2", "30"])
    assert bad == -1 and vals.tolist() == [1, 2, 30]
    assert bulk_ints(["1", "2.0", "3"])[1] == 1
    assert bulk_ints(["1", "-2", "3"]) [0].tolist() == [1, -2, 3]


def test_bulk_reports_first_bad_index():
    for bad_tok in ("nan", "1e40", "x1", "0x1p-1", "1.5.2"):
        toks = ["1", "2.5", bad_tok, "nan", "4"]
        vals, bad = bulk_floats(toks)
        if bad_tok == "0x1p-1":          # hex is valid; the later nan is the first bad one
            assert bad == 3
        else:
            assert bad == 2


def test_round_fraction_ties_to_even():
    one_ulp = Fraction(1, 2 ** 23)
    assert round_fraction_to_f32(1 + one_ulp / 2) == 1.0                      # tie -> even
    assert round_fraction_to_f32(1 + 3 * one_ulp / 2) == float(1 + 2 * one_ulp)
    assert round_fraction_to_f32(Fraction(2) ** 128) == float("inf")
    # subnormal quantum
    assert round_fraction_to_f32(Fraction(3, 2 ** 150)) == 2.0 ** -148


def _random_tokens(rng: random.Random, n: int):
    out = []
    for _ in range(n):
        kind = rng.random()
        if kind < 0.3:      # float32 midpoints written with many digits (the hard cases)
            f = np.float32(rng.uniform(-1e6, 1e6))
            nb = np.nextafter(f, np.float32(np.inf))
            mid = (Fraction(float(f)) + Fraction(float(nb))) / 2
            mid += Fraction(rng.choice([-1, 0, 1]), 10 ** rng.randint(17, 30))
            out.append(f"{float(mid):.{rng.randint(15, 25)}g}" if rng.random() < 0.5
                       else format(mid.numerator / mid.denominator, ".17g"))
        elif kind < 0.6:
            out.append(f"{rng.uniform(-1000, 1000):.{rng.randint(1, 12)}f}")
        elif kind < 0.8:
            out.append(f"{rng.uniform(-1, 1) * 10 ** rng.randint(-45, 38):.{rng.randint(1, 20)}e}")
        else:
            out.append(rng.choice(["-0", "5.", ".5", "+.25", "1E+2", "-1e-3"]))
    return out


@pytest.mark.skipif(LIBC is None, reason="no libc found for ctypes strtof")
def test_against_glibc_strtof():
    rng = random.Random(12345)
    toks = _random_tokens(rng, 20000)
    # exact decimal strings of float32 midpoints: the worst case for double rounding
    for _ in range(2000):
        f = np.float32(rng.uniform(-100, 100))
        nb = np.nextafter(f, np.float32(np.inf))
        mid = (Fraction(float(f)) + Fraction(float(nb))) / 2
        toks.append(str(mid.numerator / mid.denominator) if rng.random() < 0.5 else
                    _exact_decimal(mid + Fraction(rng.choice([-1, 1]), 10 ** 40)))
    vals, bad = bulk_floats(toks)
    assert bad == -1
    mismatches = 0
    for t, v in zip(toks, vals):
        ref, consumed = strtof_full(t)
        assert consumed == len(t.encode())
        one = parse_float(t)
        if np.isinf(ref):
            assert one is None
            continue
        assert bits(one) == bits(ref), t
        mismatches += bits(float(v)) != bits(ref)
    assert mismatches == 0


def _exact_decimal(fr: Fraction) -> str:
    """A decimal string for ``fr`` with 45 fractional digits (truncated)."""
    sign = "-" if fr < 0 else ""
    fr = abs(fr)
    ip = fr.numerator // fr.denominator
    frac = fr - ip
    digits = (frac * 10 ** 45).numerator // (frac * 10 ** 45).denominator
    return f"{sign}{ip}.{digits:045d}"


@pytest.mark.skipif(LIBC is None, reason="no libc found for ctypes strtof")
def test_hex_against_glibc():
    # Exponents stay in the normal float32 range: glibc 2.x rounds a few *subnormal* hex
    # inputs (e.g. 0x1d4ec.a9p-145) down where correct rounding goes up; we round
    # correctly there (a documented, practically irrelevant difference).
    rng = random.Random(7)
    for _ in range(3000):
        mant = "".join(rng.choice("0123456789abcdef") for _ in range(rng.randint(1, 16)))
        frac = "".join(rng.choice("0123456789abcdef") for _ in range(rng.randint(0, 10)))
        t = f"{rng.choice(['', '-', '+'])}0x{mant}.{frac}p{rng.randint(-120, 60)}"
        ref, consumed = strtof_full(t)
        assert consumed == len(t)
        got = parse_float(t)
        if np.isinf(ref):
            assert got is None
        else:
            assert bits(got) == bits(ref), t


def test_remembered_tokens_give_the_same_values():
    """parse_float remembers converted tokens: a second reading is the first one's value
    bit for bit (-0 keeps its sign), and refused tokens stay refused."""
    import math
    for tok in ["-0", "0.1", "1e-45", "3.4028235e38", "0x1.8p1", "0.0154687", "16777217"]:
        a, b = parse_float(tok), parse_float(tok)
        assert struct.pack("<d", a) == struct.pack("<d", b)
        assert math.copysign(1.0, a) == math.copysign(1.0, float(tok) if "x" not in tok else 1.0)
    for tok in ["1e40", "nan", "1.2.3", "inf"]:
        assert parse_float(tok) is None and parse_float(tok) is None
