"""Pixels that no geometry can reach are filled with the background instead of traced
(tachyon2mi.compile.coverage). The filled image must be bit-identical to the traced one —
also with antialiasing, whose jitter streams must not depend on which pixels are traced."""
from __future__ import annotations

import os

import numpy as np
import pytest

from tachyon2mi.compile import coverage
from tachyon2mi.options import RenderOptions
from tachyon2mi.overrides import Overrides, apply
from tachyon2mi.parser import parse, parse_string

CORPUS = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "corpus")
EXAMPLES = "/usr/share/doc/tachyon/examples/scenes"


def _scene(body, camera="", res=(64, 48), aa=0, extra=""):
    cam = camera or ("CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING {aa} RAYDEPTH 4\n"
                     "  CENTER 0 0 -6 VIEWDIR 0 0 1 UPDIR 0 1 0\nEND_CAMERA").format(aa=aa)
    return (f"BEGIN_SCENE\nRESOLUTION {res[0]} {res[1]}\n{cam}\nBACKGROUND 0.2 0.3 0.4\n{extra}\n"
            "LIGHT CENTER 4 5 -8 RAD 0.05 COLOR 1 1 1\n"
            "TEXDEF m AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0.3 OPACITY 1.0 PHONG PLASTIC 0.5 "
            "PHONG_SIZE 30 COLOR 0.9 0.6 0.3 TEXFUNC 0\n"
            "TEXDEF g AMBIENT 0.1 DIFFUSE 0.5 SPECULAR 0.0 OPACITY 0.5 COLOR 0.3 0.9 0.6 TEXFUNC 0\n"
            f"{body}\nEND_SCENE\n")


SPARSE = ("SPHERE CENTER -1.5 0.8 0 RAD 0.3 m\nSPHERE CENTER 1.2 -0.4 1 RAD 0.2 g\n"
          "FCYLINDER BASE 0 0 0 APEX 0.6 0.5 0.2 RAD 0.05 m\n"
          "TRI V0 0.8 0.8 0 V1 1.2 0.9 0 V2 1.0 1.3 0 m\n"
          "BOX MIN -0.5 -1.2 0 MAX -0.2 -0.9 0.3 m")


def _render(sc, monkeypatch=None, masked=True, **opts):
    from tachyon2mi.render import render
    if not masked:
        monkeypatch.setattr(coverage, "pixel_mask", lambda *a, **k: None)
    r = render(sc, RenderOptions(progress="off", **opts))
    if not masked:
        monkeypatch.undo()
    return r


@pytest.mark.parametrize("camera", ["perspective", "orthographic"])
@pytest.mark.parametrize("aa", [0, 4])
def test_filled_pixels_equal_traced_ones(monkeypatch, camera, aa):
    cam = "" if camera == "perspective" else (
        f"CAMERA PROJECTION ORTHOGRAPHIC ZOOM 0.3 ASPECTRATIO 1.0 ANTIALIASING {aa} RAYDEPTH 4\n"
        "  CENTER 0 0 -6 VIEWDIR 0 0 1 UPDIR 0 1 0\nEND_CAMERA")
    sc = parse_string(_scene(SPARSE, camera=cam, aa=aa))
    a = _render(sc)
    b = _render(sc, monkeypatch, masked=False)
    traced = a.stats["traced_pixels"]
    print(f"\n{camera} AA {aa}: traced {traced} of {64 * 48} pixels")
    assert 0 < traced < 0.8 * 64 * 48
    # filled pixels are exact; traced ones may differ in the last bit with antialiasing,
    # where the order in which a pixel's samples are summed follows the lanes' layout
    from tachyon2mi.compile import compile_scene
    mask = compile_scene(sc).integrator.pixel_mask
    np.testing.assert_array_equal(a.image[~mask], b.image[~mask])
    np.testing.assert_allclose(a.image, b.image, rtol=0, atol=0 if aa == 0 else 2e-7)
    np.testing.assert_array_equal(a.alpha, b.alpha)


def _random_bodies(kind, n=14, seed=5):
    # big enough (several pixels) that the mask's margin of 1.5 pixels cannot hide an error
    rng = np.random.default_rng(seed)
    x, y, z = rng.uniform(-2.5, 2.5, n), rng.uniform(-1.8, 1.8, n), rng.uniform(-1, 3, n)
    r = rng.uniform(0.1, 0.3, n) if kind == "spheres" else rng.uniform(0.05, 0.15, n)
    if kind == "spheres":
        # and one close to the camera, off centre: strong perspective, partly off screen
        return "\n".join(f"SPHERE CENTER {a:.4f} {b:.4f} {c:.4f} RAD {q:.4f} m" for a, b, c, q in
                         zip(np.r_[x, -0.3], np.r_[y, 0.2], np.r_[z, -4.6], np.r_[r, 0.5]))
    # capless cylinders of every orientation, some along the axes (a box edge-on)
    ax = rng.normal(size=(n, 3))
    ax[:6] = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1], [1, 1, 0], [0, 1, 1]]
    ax = ax / np.linalg.norm(ax, axis=1, keepdims=True) * rng.uniform(0.3, 1.0, (n, 1))
    return "\n".join(f"FCYLINDER BASE {a:.4f} {b:.4f} {c:.4f} APEX {a + u:.4f} {b + v:.4f} {c + w:.4f} RAD {q:.4f} m"
                     for a, b, c, q, (u, v, w) in zip(x, y, z, r, ax))


@pytest.mark.parametrize("kind", ["spheres", "cylinders"])
def test_the_mask_covers_every_pixel_that_sees_geometry(monkeypatch, kind):
    """Random spheres / cylinders seen at 1 spp: every pixel of the fully traced image that
    is not background lies in the mask (the mask is conservative), and most of the frame
    is skipped."""
    sc = parse_string(_scene(_random_bodies(kind), res=(160, 120)))
    r = _render(sc, monkeypatch, masked=False)
    from tachyon2mi.compile import compile_scene
    mask = compile_scene(sc).integrator.pixel_mask
    bg = np.array([0.2, 0.3, 0.4], np.float32)
    seen = np.abs(r.image - bg).max(axis=2) > 1e-6
    print(f"\n{kind}: {seen.sum()} pixels see geometry, mask holds {mask.sum()}")
    assert seen.sum() > 100
    assert not (seen & ~mask).any()
    assert mask.mean() < 0.75


@pytest.mark.parametrize("what,extra,body", [
    ("a plane", "", SPARSE + "\nPLANE CENTER 0 -2 0 NORMAL 0 1 0 m"),
    ("an infinite cylinder", "", SPARSE + "\nCYLINDER CENTER 3 0 2 AXIS 0 1 0 RAD 0.1 m"),
    ("a gradient background", "BACKGROUND_GRADIENT SKY_SPHERE UPDIR 0 1 0 TOPVAL 1 BOTTOMVAL -1 "
                              "TOPCOLOR 1 1 1 BOTTOMCOLOR 0 0 0", SPARSE),
])
def test_no_mask_where_the_background_is_not_one_constant(what, extra, body):
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    from tachyon2mi.compile import compile_scene
    comp = compile_scene(parse_string(_scene(body, extra=extra)))
    assert comp.integrator.pixel_mask is None, what


def test_depth_of_field_is_traced_everywhere():
    cam = ("CAMERA PROJECTION PERSPECTIVE_DOF FOCALLENGTH 1 APERTURE 0.05 ZOOM 1.0 ASPECTRATIO 1.0\n"
           "  ANTIALIASING 4 RAYDEPTH 4 CENTER 0 0 -6 VIEWDIR 0 0 1 UPDIR 0 1 0\nEND_CAMERA")
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    from tachyon2mi.compile import compile_scene
    assert compile_scene(parse_string(_scene(SPARSE, camera=cam))).integrator.pixel_mask is None


@pytest.mark.skipif(not os.path.isfile(os.path.join(CORPUS, "vmd_gammps_DPP.dat")),
                    reason="../shared/corpus is not beside the checkout")
def test_a_vmd_export_traces_a_fraction_and_is_unchanged(monkeypatch):
    sc = apply(parse(os.path.join(CORPUS, "vmd_gammps_DPP.dat")), Overrides(res=(168, 212), aasamples=3))
    a = _render(sc)
    b = _render(sc, monkeypatch, masked=False)
    frac = a.stats["traced_pixels"] / (168 * 212)
    print(f"\nvmd_gammps_DPP 168x212 AA 3: traced {100 * frac:.1f} % of the pixels")
    assert frac < 0.3
    np.testing.assert_allclose(a.image, b.image, rtol=0, atol=2e-7)


def test_gradients_reach_the_background_of_filled_pixels():
    """The fill is built in Dr.Jit: d(image)/d(background) is the same as when every pixel
    is traced (AD against central differences, 1 spp, a scene whose mask is active)."""
    import tachyon2mi
    from test_ad import ad_vs_fd
    ts = tachyon2mi.load_string(_scene(SPARSE), spp=1)
    assert ts.compiled.integrator.pixel_mask is not None
    for comp in range(3):
        g, fd = ad_vs_fd(ts, "background", comp, 1e-2)
        print(f"\nbackground[{comp}]: AD {g:.4f} FD {fd:.4f}")
        assert abs(g - fd) <= 0.02 * abs(fd)

def test_a_surface_reaching_behind_the_camera_is_clipped_not_dropped(monkeypatch):
    """A cylinder from behind the camera into the view, a sphere wholly behind it: the
    part in front still masks its pixels, and the image equals the traced one."""
    body = SPARSE + ("\nFCYLINDER BASE 1.0 0.4 -9 APEX 1.0 0.4 -3 RAD 0.15 m"
                     "\nSPHERE CENTER 0 0 -9 RAD 0.5 m")
    sc = parse_string(_scene(body))
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    from tachyon2mi.compile import compile_scene
    mask = compile_scene(sc).integrator.pixel_mask
    assert mask is not None and 0 < mask.mean() < 0.9
    a = _render(sc)
    b = _render(sc, monkeypatch, masked=False)
    np.testing.assert_array_equal(a.image, b.image)
    bg = np.array([0.2, 0.3, 0.4], np.float32)
    seen = np.abs(b.image - bg).max(axis=2) > 1e-6
    assert not (seen & ~mask).any()


def test_filled_pixels_in_passes(monkeypatch):
    """A memory cap splits the samples into passes (each with its own jitter streams):
    each pass fills its own share, and the sum equals the traced passes'."""
    sc = parse_string(_scene(SPARSE, aa=7))
    a = _render(sc, max_memory=4_000_000)
    b = _render(sc, monkeypatch, masked=False, max_memory=4_000_000)
    assert a.stats["passes"] > 1
    np.testing.assert_allclose(a.image, b.image, rtol=0, atol=2e-7)


def test_a_masked_level_runs_its_search_once():
    """The background-filled image is evaluated before the first level: a scatter into a lazy
    image would evaluate it there, and with it the pending coverage count — the whole
    closest-hit search — which the level's kernel would then run again (one kernel of the
    traced rays' size per level, not two)."""
    import drjit as dr
    from tachyon2mi.render import render, select_variant
    select_variant("llvm_ad_rgb")
    sc = parse_string(_scene(_random_bodies("spheres"), res=(160, 120)))
    r = render(sc, RenderOptions(progress="off"))          # compiles; the second run is timed
    dr.kernel_history()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        r = render(sc, RenderOptions(progress="off"))
        hist = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    traced = r.stats["traced_pixels"]
    assert 0 < traced < 160 * 120
    # (the traced pixels' tile order, a kernel of a few dozen operations, is made once per
    # mask: not a search)
    level0 = [h for h in hist if h.get("type") == dr.KernelType.JIT and h["size"] == traced
              and h.get("operation_count", 0) > 200]
    assert len(level0) == 1, [(h["size"], h.get("operation_count")) for h in level0]
