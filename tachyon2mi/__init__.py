"""tachyon2mi: read Tachyon ray-tracer scenes (.dat) and render them with Mitsuba 3.

Parsing (``parse``, ``parse_string``) imports neither Mitsuba nor Dr.Jit; rendering
and the differentiable API (``load``, ``load_string``) import them on first use.
"""
from __future__ import annotations

__version__ = "0.1.0"

# The error types are imported on first use too: the ``tachyon2mi`` command's first step
# (:mod:`tachyon2mi.client`) must start in milliseconds, and ``errors`` pulls in dataclasses.
_ERRORS = ("SceneError", "SceneWarning", "SourceLoc")


def parse(path, **kwargs):
    """Parse a Tachyon scene file into a :class:`tachyon2mi.model.Scene`."""
    from .parser import parse as _parse
    return _parse(path, **kwargs)


def parse_string(text, base_dir=".", **kwargs):
    """Parse scene text (e.g. Sage's ``Tachyon.str()``); data files resolve against ``base_dir``."""
    from .parser import parse_string as _parse_string
    return _parse_string(text, base_dir=base_dir, **kwargs)


def __getattr__(name):
    if name in _ERRORS:
        from . import errors
        return getattr(errors, name)
    # The Mitsuba-facing API is imported lazily so that ``--check`` stays fast.
    if name in ("load", "load_string", "TachyonScene"):
        from . import api
        return getattr(api, name)
    if name == "to_mitsuba":
        from .native import to_mitsuba
        return to_mitsuba
    raise AttributeError(name)
