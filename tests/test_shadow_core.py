"""The shadow core (compile/shadow_core.py): polytopes inscribed in opaque solids let one
any-hit query prove a shadow ray blocked. The ladder: the polytopes lie strictly inside their
solids and only admissible solids get one (closed, opaque, unclipped, no light inside); the
image with the core forced on is the image without it, bit for bit, on scenes built around
each rule — and with a rule dropped on purpose (an open tube let in) the image changes, so
the comparison can fail; the first render's probe turns the core on for an enclosed
ball-and-stick lattice and off for an open scene; the API's changes (a texture made
transparent, a light moved into a sphere) switch it off for the renders they affect."""
from __future__ import annotations

import numpy as np
import pytest

from tachyon2mi.api import load_string
from tachyon2mi.compile import shadow_core as SC


def _verdicts():
    """The integrator's memo of probe verdicts (importable once a variant is set)."""
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    from tachyon2mi.plugins.engine import core_gate
    return core_gate.CORE_VERDICTS


def _lattice(n=5, lights=6, extra="", res=128):
    """n³ spheres joined by capless cylinders whose ends lie inside the spheres (as in
    Tachyon's lattice example), lit from all six sides, seen from inside a cell."""
    s = 0.125
    E = s * (n - 1)
    lines = [f"""BEGIN_SCENE
RESOLUTION {res} {res}
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 5
  CENTER 0.1875 0.17 0.1875 VIEWDIR 0.6 0.5 1 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.1 0.1 0.15
TEXDEF ball AMBIENT 0 DIFFUSE 0.5 SPECULAR 0.5 OPACITY 1 COLOR 0.9 0.9 0.9 TEXFUNC 0
TEXDEF stick AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 COLOR 0.9 0.2 0.2 TEXFUNC 0
"""]
    for (x, y, z) in [(2, 0.5, 0.5), (-1, 0.5, 0.5), (0.5, 2, 0.5), (0.5, -1, 0.5), (0.5, 0.5, 2),
                      (0.5, 0.5, -1)][:lights]:
        lines.append(f"LIGHT CENTER {x * E} {y * E} {z * E} RAD 0.002 COLOR 0.5 0.5 0.5\n")
    for i in range(n):
        for j in range(n):
            for k in range(n):
                p = np.array([i, j, k]) * s
                lines.append(f"SPHERE CENTER {p[0]} {p[1]} {p[2]} RAD 0.03125 ball\n")
                for a in range(3):
                    if (i, j, k)[a] + 1 < n:
                        e = np.zeros(3)
                        e[a] = 1
                        b0, b1 = p + e * 0.0154687, p + e * (s - 0.0154687)
                        lines.append(f"FCYLINDER BASE {b0[0]} {b0[1]} {b0[2]} APEX {b1[0]} {b1[1]} {b1[2]}"
                                     f" RAD 0.0078125 stick\n")
    lines.append(extra)
    lines.append("END_SCENE\n")
    return "".join(lines)


def _images(text, force=True):
    """The image with the core as the probe decides, and with it forced on and off (the
    spheres through proxies: a scene of spheres alone would find them through the grid,
    which has no core)."""
    ts = load_string(text, spheres="proxies")
    integ = ts.compiled.integrator
    auto = ts.numpy(ts.render())
    verdict = integ.core_gate.pays
    out = {}
    for on in (True, False):
        integ.core_gate.pays = on
        out[on] = ts.numpy(ts.render())
    integ.core_gate.pays = verdict
    return ts, auto, out


# ---------------------------------------------------------------- the core's geometry
def test_polytopes_lie_strictly_inside_their_solids():
    ts = load_string(_lattice(n=3, extra="SPHERE CENTER 3 0 0 RAD 0.4 ball\n"))
    core = ts.compiled.integrator.core_gate.core
    assert core is not None
    P = core.positions.astype(np.float64)
    ns, nt = len(core.sphere_radius), len(core.tube_radius)
    assert ns == 28 and nt == 54 and len(core.faces) == 20 * ns + 16 * nt
    sp = P[:12 * ns].reshape(ns, 12, 3)
    d = np.linalg.norm(sp - core.sphere_center[:, None, :], axis=2)
    assert np.all(d < core.sphere_radius[:, None] * (1 - 5e-5))
    assert np.all(d > core.sphere_radius[:, None] * 0.99)           # and not needlessly small
    tp = P[12 * ns:].reshape(nt, 16, 3) - core.tube_base[:, None, :]
    h = np.einsum("tvi,ti->tv", tp, core.tube_axis)
    rho = np.linalg.norm(tp - h[..., None] * core.tube_axis[:, None, :], axis=2)
    assert np.all(rho < core.tube_radius[:, None] * (1 - 5e-5))
    assert np.all((h > 0) & (h < core.tube_len[:, None]))


def test_only_closed_opaque_unclipped_solids_without_a_light_inside_get_a_polytope():
    extra = """TEXDEF glass AMBIENT 0.1 DIFFUSE 0.5 SPECULAR 0 OPACITY 0.5 COLOR 0.2 0.9 0.3 TEXFUNC 0
SPHERE CENTER 0.6 0 0 RAD 0.05 glass
FCYLINDER BASE 0.6 0.1 0 APEX 0.6 0.3 0 RAD 0.01 stick
FCYLINDER BASE 0.0154687 0 0.0 APEX 0.0154687 -0.2 0.0 RAD 0.0078125 stick
START_CLIPGROUP NUMPLANES 1 1 0 0 10
SPHERE CENTER 0.8 0 0 RAD 0.05 ball
END_CLIPGROUP
SPHERE CENTER 0.25 0.7 0.25 RAD 0.1 ball
LIGHT CENTER 0.25 0.72 0.25 RAD 0.001 COLOR 0.2 0.2 0.2
"""
    ts = load_string(_lattice(n=3, extra=extra))
    core = ts.compiled.integrator.core_gate.core
    # the lattice's 27 spheres and 54 sticks; not the transparent sphere, the clipped one,
    # the one holding a light, the open stick, nor the stick sealed at one end only
    assert len(core.sphere_radius) == 27 and len(core.tube_radius) == 54
    assert not np.any(np.isclose(core.sphere_radius, 0.05)) and not np.any(np.isclose(core.sphere_radius, 0.1))
    assert SC.light_inside(np.array([0.25, 0.72, 0.25]) - ts.compiled.origin, core) is False
    assert SC.light_inside(np.zeros(3) - ts.compiled.origin, core) is True


def test_no_core_where_it_would_hold_nothing():
    text = """BEGIN_SCENE
RESOLUTION 32 32
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 2 CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
LIGHT CENTER 0 3 -3 RAD 0.01 COLOR 1 1 1
TEXDEF glass AMBIENT 0.1 DIFFUSE 0.5 SPECULAR 0 OPACITY 0.5 COLOR 0.2 0.9 0.3 TEXFUNC 0
SPHERE CENTER 0 0 0 RAD 1 glass
END_SCENE
"""
    assert load_string(text).compiled.integrator.core_gate.core is None


# ---------------------------------------------------------------- the image
def test_the_core_leaves_the_lattice_image_alone_and_the_probe_turns_it_on():
    _verdicts().clear()
    ts, auto, img = _images(_lattice())
    integ = ts.compiled.integrator
    assert integ.core_gate.pays is True
    blocked, tested = integ.core_gate.probe
    assert tested > 1000 and blocked > 0.5 * tested
    assert auto.std() > 0.05
    assert np.array_equal(img[True], img[False]) and np.array_equal(auto, img[False])


def test_the_probe_leaves_it_off_in_an_open_scene():
    text = """BEGIN_SCENE
RESOLUTION 96 96
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 3 CENTER 0 0.5 -6 VIEWDIR 0 -0.05 1 UPDIR 0 1 0
END_CAMERA
LIGHT CENTER 2 5 -6 RAD 0.01 COLOR 1 1 1
LIGHT CENTER -3 2 -5 RAD 0.01 COLOR 0.4 0.4 0.4
TEXDEF m AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0.2 OPACITY 1 COLOR 0.9 0.5 0.3 TEXFUNC 0
SPHERE CENTER 0 0 0 RAD 1 m
SPHERE CENTER 1.8 -0.5 0.5 RAD 0.5 m
SPHERE CENTER -1.7 -0.4 0.3 RAD 0.6 m
SPHERE CENTER 0.3 1.3 -0.2 RAD 0.3 m
END_SCENE
"""
    _verdicts().clear()
    ts, auto, img = _images(text)
    assert ts.compiled.integrator.core_gate.pays is False
    assert np.array_equal(img[True], img[False]) and np.array_equal(auto, img[False])


# an open tube as an aperture: the light on its axis behind the far end lights a disk of
# the wall through it (shadow rays entering at the rim, between the inscribed prism and the
# wall, cross a prism face); a ball-and-stick pair (sealed); a sphere with a light inside;
# a transparent sphere and a clipped one
EDGE = """BEGIN_SCENE
RESOLUTION 160 160
CAMERA ZOOM 1.4 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 4
  CENTER 0.55 0.35 0.75 VIEWDIR -0.55 -0.35 -0.85 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.1 0.1 0.15
TEXDEF m AMBIENT 0.1 DIFFUSE 0.6 SPECULAR 0.3 OPACITY 1 COLOR 0.9 0.6 0.3 TEXFUNC 0
TEXDEF wall AMBIENT 0.05 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 COLOR 0.8 0.8 0.8 TEXFUNC 0
TEXDEF glass AMBIENT 0.1 DIFFUSE 0.5 SPECULAR 0 OPACITY 0.4 COLOR 0.2 0.9 0.3 TEXFUNC 0
PLANE CENTER 0 0 -0.1 NORMAL 0 0 1 wall
FCYLINDER BASE 0 0 0 APEX 0 0 0.3 RAD 0.1 m
LIGHT CENTER 0 0 0.5 RAD 0 COLOR 0.8 0.8 0.8
LIGHT CENTER 0.6 0.8 0.6 RAD 0 COLOR 0.3 0.3 0.3
SPHERE CENTER 0.3 -0.1 0.05 RAD 0.05 m
SPHERE CENTER 0.3 0.15 0.05 RAD 0.05 m
FCYLINDER BASE 0.3 -0.08 0.05 APEX 0.3 0.13 0.05 RAD 0.02 m
SPHERE CENTER -0.25 0.15 0.1 RAD 0.06 m
LIGHT CENTER -0.25 0.15 0.1 RAD 0 COLOR 0.3 0.3 0.3
SPHERE CENTER 0.42 0.3 0.25 RAD 0.06 glass
START_CLIPGROUP NUMPLANES 1 0 1 0 0.05
SPHERE CENTER 0.15 0.05 0.3 RAD 0.05 m
END_CLIPGROUP
END_SCENE
"""


def test_the_core_leaves_edge_cases_alone():
    ts, auto, img = _images(EDGE)
    assert ts.compiled.integrator.core_gate.core is not None
    assert np.array_equal(img[True], img[False]) and np.array_equal(auto, img[False])


def test_an_open_tube_let_into_the_core_changes_the_image(monkeypatch):
    """The comparisons above can fail: with every tube counted as sealed, the open stick's
    inscribed prism blocks light that passes through its open end (spec-wise, nothing does)."""
    text = EDGE
    ts0, _, img0 = _images(text)
    monkeypatch.setattr(SC, "_sealed", lambda tb, ta, tl, trad, sc, sr, s_ok, t_ok: t_ok.copy())
    ts1, _, img1 = _images(text)
    r0, r1 = ts0.compiled.integrator.core_gate.core.tube_radius, ts1.compiled.integrator.core_gate.core.tube_radius
    assert not np.any(np.isclose(r0, 0.1)) and np.any(np.isclose(r1, 0.1))     # the open tube
    assert np.array_equal(img1[False], img0[False])
    assert int(np.count_nonzero(np.any(img1[True] != img1[False], axis=2))) > 0


# ---------------------------------------------------------------- the API's changes
def test_a_texture_made_transparent_switches_the_core_off():
    ts, _, _ = _images(_lattice())
    integ = ts.compiled.integrator
    assert integ.core_gate.pays is True
    ts.params["texture.stick.opacity"] = 0.5
    ts.params.update()
    img = ts.numpy(ts.render())
    assert integ.core_gate.now is False
    integ.core_gate.pays = None                 # even a fresh verdict may not bring it back
    assert np.array_equal(ts.numpy(ts.render()), img) and integ.core_gate.now is False


def test_a_light_moved_into_a_sphere_switches_the_core_off():
    ts, _, _ = _images(_lattice())
    integ = ts.compiled.integrator
    ts.render()
    assert integ.core_gate.now is True
    ts.params["light.0.position"] = [0.125, 0.125, 0.125]     # a sphere's centre (world)
    ts.params.update()
    img = ts.numpy(ts.render())
    assert integ.core_gate.now is False
    ts.params["light.0.position"] = [0.7, 0.125, 0.125]
    ts.params.update()
    ts.render()
    assert integ.core_gate.now is True
    assert img.std() > 0.01


def test_frames_of_one_structure_share_the_verdict():
    _verdicts().clear()
    a = load_string(_lattice())
    a.render()
    assert a.compiled.integrator.core_gate.pays is True and a.compiled.integrator.core_gate.probe is not None
    b = load_string(_lattice().replace("CENTER 0.1875 0.17 0.1875", "CENTER 0.19 0.171 0.1875"))
    b.render()
    assert b.compiled.integrator.core_gate.pays is True and b.compiled.integrator.core_gate.probe is None


INSIDE = """BEGIN_SCENE
RESOLUTION 96 96
CAMERA {proj} ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 4
  CENTER {cam} VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.1 0.1 0.2
TEXDEF m AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0.3 OPACITY 1 COLOR 0.9 0.6 0.3 TEXFUNC 0
TEXDEF w AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 COLOR 0.8 0.8 0.8 TEXFUNC 0
{lights}
SPHERE CENTER 0 0 2 RAD 0.6 m
SPHERE CENTER 0.9 0.3 2.5 RAD 0.4 m
SPHERE CENTER -0.8 -0.4 1.8 RAD 0.3 m
SPHERE CENTER 0 0 0 RAD 6 w
END_SCENE
"""


@pytest.mark.parametrize("proj, cam, lights, n_core", [
    # shading points inside a core solid (the big sphere): its lights outside, so any ray
    # from inside must cross its surface; lights inside: the big sphere stays out of the core
    ("", "0 0 -2", "LIGHT CENTER 1 2 -9 RAD 0 COLOR 0.8 0.8 0.8\nDIRECTIONAL_LIGHT DIRECTION 0 -1 0.3 COLOR 0.3 0.3 0.3", 4),
    ("", "0 0 -2", "LIGHT CENTER 1 2 -1 RAD 0 COLOR 0.8 0.8 0.8\nLIGHT CENTER -2 1 0 RAD 0 COLOR 0.4 0.4 0.4", 3),
    # a light on a sphere's surface keeps that sphere out
    ("", "0 0 -2", "LIGHT CENTER 0 0.6 2 RAD 0 COLOR 0.8 0.8 0.8\nLIGHT CENTER 2 2 -1 RAD 0 COLOR 0.4 0.4 0.4", 2),
    # orthographic rays start on the view plane, inside the spheres it cuts
    ("PROJECTION ORTHOGRAPHIC", "0 0 2.2", "LIGHT CENTER 1 2 -1 RAD 0 COLOR 0.8 0.8 0.8\nLIGHT CENTER -2 1 0 RAD 0 COLOR 0.4 0.4 0.4", 3),
])
def test_the_core_leaves_points_inside_solids_alone(proj, cam, lights, n_core):
    ts, auto, img = _images(INSIDE.format(proj=proj, cam=cam, lights=lights))
    assert len(ts.compiled.integrator.core_gate.core.sphere_radius) == n_core
    assert np.array_equal(img[True], img[False]) and np.array_equal(auto, img[False])
