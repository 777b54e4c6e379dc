"""The native engine: a Tachyon scene compiled to a genuine Mitsuba 3 scene.

Beside the faithful engine (:mod:`tachyon2mi.compile`, the default, which reproduces
tachyon-nox pixel for pixel with its own integrator), this target builds a scene of
Mitsuba's own shapes, BSDFs, emitters and sensor that any Mitsuba integrator renders
(``path``, ``volpath``, ``prb``, ``direct_projective``, ``aov``...), that ``mi.traverse``
lists, that exports to Mitsuba XML, and whose positions have gradients.

.. code-block:: python

    import mitsuba as mi, tachyon2mi
    ts = tachyon2mi.load("scene.dat", engine="mitsuba")
    img = ts.render(spp=64, integrator={"type": "path", "max_depth": 8})
    d = tachyon2mi.to_mitsuba("scene.dat")           # the dict for mi.load_dict

Modules: :mod:`.compiler` (the compiler and :class:`NativeOptions`), :mod:`.camera`,
:mod:`.shapes`, :mod:`.materials`, :mod:`.lights`, :mod:`.plugins` (the opt-in
Tachyon-look BSDF and falloff-free lights), :mod:`.scene` (the ``TachyonScene`` API and
``ts.params``), :mod:`.export` (XML + PLY). docs/native.md is the user's guide.
"""
from __future__ import annotations

import dataclasses

ENGINES = ("faithful", "mitsuba")


def options_from(kwargs: dict):
    from .compiler import NativeOptions
    names = {f.name for f in dataclasses.fields(NativeOptions)}
    bad = sorted(set(kwargs) - names)
    if bad:
        raise TypeError(f"unknown native option(s): {', '.join(bad)} (known: {', '.join(sorted(names))})")
    return NativeOptions(**kwargs).check()


def _model(path_or_model, warn=None):
    from .. import model
    if isinstance(path_or_model, model.Scene):
        return path_or_model
    from ..parser import parse
    return parse(path_or_model, warn=warn)


def build(path_or_model, *, variant: str = "auto", warn=None, **options):
    """Parse (if given a path) and compile; returns a :class:`.compiler.Built`."""
    from ..render import select_variant
    select_variant(variant)
    from .compiler import build as _build
    return _build(_model(path_or_model, warn), options_from(options), warn)


def to_mitsuba(path_or_model, *, variant: str = "auto", warn=None, integrator=None, **options) -> dict:
    """The scene as a dict for ``mi.load_dict`` (options: :class:`.compiler.NativeOptions`)."""
    b = build(path_or_model, variant=variant, warn=warn, **options)
    return b.load_dict(integrator)
