"""How a level adds its colours to the image (``Wavefront.add_mode_for``): without atomics
or per-thread copies where no two lanes of a level can meet one pixel, with Dr.Jit's default
mode where they can. The ladder: the mode each case gets; the image is the same bit for bit
whichever mode renders a scene that qualifies; and, lane by lane, no level of a qualifying
scene adds twice to one pixel, while the scenes that do not qualify do."""
from __future__ import annotations

import numpy as np
import pytest

from tachyon2mi.api import load_string

_SCENE = """BEGIN_SCENE
RESOLUTION 48 40
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING {aa} RAYDEPTH 4 CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.1 0.2 0.3
LIGHT CENTER 2 3 -4 RAD 0.01 COLOR 1 1 1
TEXDEF mirror AMBIENT 0.1 DIFFUSE 0.5 SPECULAR 0.5 OPACITY {opacity} COLOR 0.9 0.6 0.3 TEXFUNC 0
TEXDEF matte AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY {opacity} COLOR 0.3 0.8 0.4 TEXFUNC 0
SPHERE CENTER -0.6 0 0 RAD 0.7 mirror
SPHERE CENTER 0.7 0.2 0.5 RAD 0.6 mirror
SPHERE CENTER 0 -0.3 -1.5 RAD 0.3 matte
PLANE CENTER 0 -1 0 NORMAL 0 1 0 matte
END_SCENE
"""


def _scene(aa=0, opacity=1):
    return load_string(_SCENE.format(aa=aa, opacity=opacity))


def _modes():
    import drjit as dr
    return dr.ReduceMode


def _render(ts, mode=None):
    """The image, with the integrator's choice or with ``mode`` forced."""
    integ = ts.compiled.integrator
    cls = type(integ.wavefront)
    if mode is None:
        return ts.numpy(ts.render())
    orig = cls.add_mode_for
    cls.add_mode_for = lambda self, spp: mode
    try:
        return ts.numpy(ts.render())
    finally:
        cls.add_mode_for = orig


def test_conflict_free_adds_only_where_no_two_lanes_meet_a_pixel():
    M = None
    cases = {"opaque mirrors, 1 spp": (_scene(), "NoConflicts"),
             "two samples a pixel": (_scene(aa=1), "Auto"),
             "mirror and straight-through children": (_scene(opacity=0.5), "Auto")}
    for what, (ts, want) in cases.items():
        M = _modes()
        ts.render()
        assert ts.compiled.integrator.wavefront.add_mode == getattr(M, want), what


def test_the_conflict_free_mode_gives_the_same_image_bit_for_bit():
    ts = _scene()
    a = _render(ts)
    b = _render(ts, _modes().Auto)
    assert a.shape == (40, 48, 3) and np.ptp(a) > 0.2
    assert np.array_equal(a, b)


def _pixels_per_level(ts):
    """Each level's pixel indices, one per lane, as the level adds them."""
    integ = ts.compiled.integrator
    cls = type(integ.level)
    orig = cls.__call__
    seen = []

    def level(self, scene, rays, *a, **k):
        seen.append(np.array(rays[-1]))          # (the ray state's last field: the pixel)
        return orig(self, scene, rays, *a, **k)
    cls.__call__ = level
    try:
        ts.render()
    finally:
        cls.__call__ = orig
    return seen


def test_the_mode_rests_on_one_lane_a_pixel_at_every_level():
    # what the conflict-free adds assume, checked lane by lane (Dr.Jit's LLVM backend sums
    # conflicting lanes of one work unit correctly even so; lanes of two threads would race)
    levels = _pixels_per_level(_scene())
    assert len(levels) == 4 and len(levels[1]) > 100
    for pix in levels:
        assert len(np.unique(pix)) == len(pix)
    # and the check sees the cases that do not qualify
    for ts in (_scene(aa=1), _scene(opacity=0.5)):
        levels = _pixels_per_level(ts)
        assert any(len(np.unique(pix)) < len(pix) for pix in levels)
