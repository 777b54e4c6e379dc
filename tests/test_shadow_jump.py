"""Shadow and mirror rays that leave an opaque sphere outward start at the edge of its
proxy's reach (reach_exit, ShadowQuery.jump, ClosestHit: plugins/engine): the skipped
segment is covered by the sphere's inner list (tested analytically) and, for shadows, by the
plane test. The image must be the one the plain loops give (each cover, dropped on purpose,
changed 69–128 pixels here): a small sphere close in front of a big one, lit from the front (its whole
proxy lies in the skipped segment, so only the inner-list test sees it), a stack of
overlapping spheres under a light straight above, a sphere beside a wall with a light behind it (the wall
crosses the skipped segment), a sphere clipped by a clip group, a cylinder into
a sphere, a transparent neighbour (no jump); and a mirror ray that lands inside a
neighbour's proxy (SCENE_OVERLAP)."""
from __future__ import annotations

import numpy as np

from tachyon2mi.options import RenderOptions
from tachyon2mi.parser import parse_string

SCENE = """BEGIN_SCENE
RESOLUTION 96 72
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 4
  CENTER 0 1.2 -6 VIEWDIR 0 -0.2 1 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.2 0.3 0.4
LIGHT CENTER 3 6 -4 RAD 0.05 COLOR 0.6 0.6 0.6
LIGHT CENTER -4 3 -2 RAD 0.05 COLOR 0.5 0.5 0.5
DIRECTIONAL_LIGHT DIRECTION 0.3 -1 0.4 COLOR 0.3 0.3 0.3
LIGHT CENTER 0.2 9 -0.3 RAD 0.05 COLOR 0.5 0.5 0.5
LIGHT CENTER 5 2 -5 RAD 0.05 COLOR 0.5 0.5 0.5
TEXDEF m AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0.2 OPACITY 1.0 PHONG PLASTIC 0.4 PHONG_SIZE 30 COLOR 0.9 0.6 0.3 TEXFUNC 0
TEXDEF b AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0.0 OPACITY 1.0 COLOR 0.2 0.3 1.0 TEXFUNC 0
TEXDEF g AMBIENT 0.1 DIFFUSE 0.5 SPECULAR 0.0 OPACITY 0.5 COLOR 0.3 0.9 0.6 TEXFUNC 0
PLANE CENTER 0 -1 0 NORMAL 0 1 0 b
PLANE CENTER 1.8 0 0 NORMAL 1 0 0 m
LIGHT CENTER 5 0.3 -1.5 RAD 0.05 COLOR 0.7 0.7 0.7
SPHERE CENTER 0 0 0 RAD 1.0 m
SPHERE CENTER 1.2 -0.2 -0.3 RAD 0.45 b
SPHERE CENTER 0.5 0.9 -0.5 RAD 0.3 m
SPHERE CENTER -1.0 -0.55 -0.6 RAD 0.45 m
SPHERE CENTER -1.9 -0.7 0.2 RAD 0.3 b
SPHERE CENTER -2.5 -0.6 0.3 RAD 0.25 g
SPHERE CENTER 0.05 0.3 -1.3 RAD 0.12 b
SPHERE CENTER 0.1 1.35 -0.4 RAD 0.4 b
SPHERE CENTER 0.15 1.95 -0.45 RAD 0.3 m
FCYLINDER BASE 0 0 0 APEX 1.8 1.2 -0.8 RAD 0.08 m
START_CLIPGROUP NUMPLANES 1 1 0 0 1.6 
SPHERE CENTER 1.9 0.5 0.4 RAD 0.5 m
END_CLIPGROUP
END_SCENE
"""


# From balls.dat: a mirror ray leaves the small sphere A and, after its jump to the edge of
# A's reach, starts inside the proxy of B, whose surface comes next; farther on lies the big
# sphere X (an exact Mitsuba sphere: the tiny spheres far away make it "big"), whose inner
# list does not hold B. A jump that tested only A's inner list up to the edge stopped on X
# (2 px off by 16/255 here, 36 in balls.dat); the proxy-overlap list finds B.
SCENE_OVERLAP = """BEGIN_SCENE
RESOLUTION 96 96
CAMERA ZOOM 160 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 5
  CENTER 2.1 1.3 1.7 VIEWDIR -2.534006 -1.127662 -0.924159 UPDIR -0.482085 -0.298433 0.82373
END_CAMERA
BACKGROUND 0.078 0.361 0.753
LIGHT CENTER 4 3 2 RAD 0.002 COLOR 0.5 0.5 0.5
LIGHT CENTER 1 -4 4 RAD 0.002 COLOR 0.5 0.5 0.5
LIGHT CENTER -3 1 5 RAD 0.002 COLOR 0.5 0.5 0.5
TEXDEF s AMBIENT 0 DIFFUSE 0.5 SPECULAR 0.5 OPACITY 1 PHONG PLASTIC 0.8 PHONG_SIZE 45.2776 COLOR 1 0.9 0.7 TEXFUNC 0
SPHERE CENTER -0.434006 0.172338 0.775841 RAD 0.00617284 s
SPHERE CENTER -0.414778 0.15994 0.766553 RAD 0.0185185 s
SPHERE CENTER -0.3936209 0.220501 0.729516 RAD 0.0555556 s
""" + "".join(f"SPHERE CENTER {5 + i} 5 5 RAD 0.004 s\n" for i in range(10)) + "END_SCENE\n"


def _render(jump: bool, monkeypatch, scene=SCENE):
    from tachyon2mi.render import render
    import tachyon2mi.compile as C
    if not jump:
        orig = C._neighbour_tables

        def no_jump(tables, *a, **k):
            orig(tables, *a, **k)
            tables["has_in_jump"] = False
            tables["has_jl_jump"] = False
        monkeypatch.setattr(C, "_neighbour_tables", no_jump)
    r = render(parse_string(scene), RenderOptions(progress="off", spheres="proxies"))
    monkeypatch.undo()
    return r


def test_a_jump_into_a_neighbours_proxy_still_finds_the_neighbour(monkeypatch):
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    from tachyon2mi.compile import compile_scene
    comp = compile_scene(parse_string(SCENE_OVERLAP), sphere_grid=False)
    t = comp.integrator.t
    assert t.get("has_jl_jump") and len(comp.scene.shapes()) == 2     # mesh + the big sphere
    a = _render(True, monkeypatch, SCENE_OVERLAP).image
    b = _render(False, monkeypatch, SCENE_OVERLAP).image
    q = lambda x: np.trunc(np.clip(x, 0, 1) * 255)
    e = np.abs(q(a) - q(b)).max(axis=2)
    print(f"\njump vs plain loop: {int((e > 1).sum())} px differ by more than 1/255, max {e.max():.0f}")
    assert (e > 1).sum() == 0


def test_jumped_shadow_rays_match_the_plain_loop(monkeypatch):
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    from tachyon2mi.compile import compile_scene
    t = compile_scene(parse_string(SCENE), sphere_grid=False).integrator.t
    assert t.get("has_in_jump")                      # the case is exercised
    a = _render(True, monkeypatch).image
    b = _render(False, monkeypatch).image
    q = lambda x: np.trunc(np.clip(x, 0, 1) * 255)
    e = np.abs(q(a) - q(b)).max(axis=2)
    print(f"\njump vs plain loop: {int((e > 1).sum())} px differ by more than 1/255, max {e.max():.0f}")
    assert (e > 1).sum() == 0


def test_the_fast_bvh_gives_the_same_image():
    """Many triangles per camera sample: the compiler builds the BVH in Embree's robust mode
    (no spatial splits; 10⁶ spheres 15 → 2.7 s) — chosen here for 8000 spheres at
    32², and the image is the very image of the high-quality BVH."""
    from tachyon2mi.render import render, select_variant
    from tachyon2mi.options import RenderOptions
    select_variant("llvm_ad_rgb")
    import drjit as dr
    from tachyon2mi.compile import compile_scene
    rng = np.random.default_rng(5)
    c = rng.uniform(-1, 1, (8000, 3))
    body = "".join(f"SPHERE CENTER {x:.6f} {y:.6f} {z:.6f} RAD 0.03 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 "
                   f"SPECULAR 0.2 OPACITY 1 COLOR 0.9 0.5 0.2 TEXFUNC 0\n" for x, y, z in c)
    text = ("BEGIN_SCENE RESOLUTION 32 32\nCAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 3 "
            "CENTER 0 0 -4 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA\n"
            "LIGHT CENTER 3 4 -5 RAD 0.1 COLOR 1 1 1\n" + body + "END_SCENE\n")
    scene = parse_string(text)
    # (spheres alone go through the grid unless proxies are asked for: then the mesh)
    P = "proxies"
    assert render(scene, RenderOptions(progress="off", spheres=P)).stats["bvh"] == "fast"
    # the choice can be forced either way (--bvh, RenderOptions.bvh, load(bvh=...))
    assert render(scene, RenderOptions(progress="off", bvh="high", spheres=P)).stats["bvh"] == "high"
    import tachyon2mi
    assert tachyon2mi.load_string(text, bvh="high", spheres=P).compiled.info["bvh"] == "high"
    assert tachyon2mi.load_string(text, spheres=P).compiled.info["bvh"] == "fast"
    imgs = []
    for fast in (True, False):
        comp = compile_scene(scene, fast_bvh=fast, sphere_grid=False)
        img = comp.integrator.render_image(comp.scene)
        dr.eval(img)
        imgs.append(np.array(img))
    assert np.count_nonzero(imgs[0]) > 100
    np.testing.assert_array_equal(imgs[0], imgs[1])


LIGHTS = """BEGIN_SCENE
RESOLUTION 64 48
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 3
  CENTER 0 1.2 -6 VIEWDIR 0 -0.2 1 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.2 0.3 0.4
LIGHT CENTER 3 6 -4 RAD 0.05 COLOR 0.6 0.6 0.6
DIRECTIONAL_LIGHT DIRECTION 0.3 -1 0.4 COLOR 0.3 0.3 0.3
SPOTLIGHT CENTER -2 4 -3 RAD 0.05 DIRECTION 0.4 -1 0.6 FALLOFF_START 10 FALLOFF_END 25 COLOR 0.8 0.7 0.5
LIGHT CENTER -4 3 -2 RAD 0.05 ATTENUATION CONSTANT 0.5 LINEAR 0.2 QUADRATIC 0.05 COLOR 0.9 0.9 0.9
SPOTLIGHT CENTER 2 3 -4 RAD 0.05 DIRECTION -0.3 -0.6 1 FALLOFF_START 15 FALLOFF_END 15 COLOR 0.4 0.5 0.9
DIRECTIONAL_LIGHT DIRECTION -0.5 -0.7 0.2 COLOR 0.2 0.25 0.2
TEXDEF m AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0.2 OPACITY 1.0 PHONG PLASTIC 0.4 PHONG_SIZE 30 COLOR 0.9 0.6 0.3 TEXFUNC 0
TEXDEF g AMBIENT 0.1 DIFFUSE 0.5 SPECULAR 0.0 OPACITY 0.5 PHONG METAL 0.5 PHONG_SIZE 12 COLOR 0.3 0.9 0.6 TEXFUNC 0
PLANE CENTER 0 -1 0 NORMAL 0 1 0 m
SPHERE CENTER 0 0 0 RAD 1.0 m
SPHERE CENTER 1.2 -0.2 -0.3 RAD 0.45 g
FCYLINDER BASE -1.5 -1 0 APEX -1 1 0.5 RAD 0.2 m
END_SCENE
"""


def test_the_lights_loop_gives_the_unrolled_image():
    """With more than one light, every light runs through one symbolic loop (traced once);
    with symbolic loops off (as for gradients) each light has its own code. Point,
    directional, spot (with a zero-width falloff too) and attenuated lights, mixed: the
    two images are identical bit for bit."""
    import drjit as dr
    from tachyon2mi.render import render, select_variant
    select_variant("llvm_ad_rgb")
    sc = parse_string(LIGHTS)
    assert len(sc.lights) == 6
    loop = render(sc, RenderOptions(progress="off")).image
    with dr.scoped_set_flag(dr.JitFlag.SymbolicLoops, False):
        unrolled = render(sc, RenderOptions(progress="off")).image
    assert np.array_equal(loop, unrolled)
    assert loop.std() > 0.05
