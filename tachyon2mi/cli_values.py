"""The value types of the command line's option table (:data:`tachyon2mi.cli.OPTIONS`):
each turns one argument into a value or raises ValueError with what was expected."""
from __future__ import annotations

from .errors import did_you_mean


def _int(lo: int = 0):
    def conv(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise ValueError(f"expected an integer, found {s!r}") from None
        if v < lo:
            raise ValueError(f"must be >= {lo}, found {v}")
        return v
    conv.__name__ = f"integer >= {lo}"
    return conv


def _float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise ValueError(f"expected a number, found {s!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise ValueError(f"expected a finite number, found {s!r}")
    return v


def _positive_float(s: str) -> float:
    v = _float(s)
    if v <= 0:
        raise ValueError(f"must be > 0, found {s}")
    return v


def _choice(*allowed: str):
    def conv(s: str) -> str:
        if s not in allowed:
            hint = did_you_mean(s, allowed)
            raise ValueError(f"must be one of {', '.join(allowed)}, found {s!r}"
                             + (f" (did you mean {hint}?)" if hint else ""))
        return s
    return conv


def _size(s: str) -> int:
    from .memory import parse_size
    return parse_size(s)


def _text(s: str) -> str:
    return s
