"""Precision far from the origin: Tachyon's example scenes moved by 10², 10⁴ and 10⁶.

Every *position* in the scene text (camera CENTER, lights, geometry, texture CENTERs,
clip planes) is moved by d·(1, 0.7, −0.45) with :func:`tachyon2mi.bench.stability.translate`,
and our render of that copy is compared with **tachyon-nox's render of the same copy**, so
both read the same float32 numbers and any difference is our float32 arithmetic (the
compiler re-centres the scene on the camera in float64 first).  96×96 (``-res``) keeps
the 24 pairs of renders at about 10 s on the 2-core VM.

Targets (the issue): at 10² and 10⁴ the conformance bounds (``within`` ≥ 99 % and
``mae`` ≤ 0.5/255, whole image and foreground, foreground count within 1 %); at 10⁶
≥ 95 % of the pixels within 2/255.  Measured at 96×96 (whole within % / fg within % / mae in 1/255):

scene        10²                       10⁴                       10⁶
balls        99.58 / 99.58 / 0.031     99.71 / 99.71 / 0.024     98.61 / 98.61 / 0.427
teapot       99.99 / 99.98 / 0.002     100.00 / 100.00 / 0.000   99.74 / 99.58 / 0.017
dna          100.00 / 100.00 / 0.000   100.00 / 100.00 / 0.000   99.36 / 97.51 / 0.274
lattice      99.72 / 99.67 / 0.013     99.72 / 99.67 / 0.013     99.60 / 99.53 / 0.025
spotlight    100.00 / 100.00 / 0.000   100.00 / 100.00 / 0.000   99.98 / 99.95 / 0.000
transtest    100.00 / 100.00 / 0.000   100.00 / 100.00 / 0.000   100.00 / 100.00 / 0.001
820spheres   100.00 / 100.00 / 0.000   100.00 / 100.00 / 0.000   99.85 / 99.73 / 0.010
tetra        100.00 / 100.00 / 0.000   100.00 / 100.00 / 0.000   100.00 / 100.00 / 0.000

(at 10⁷, outside the targets, it breaks: at 96×96 lattice fg within 0 %, dna fg within
76.4 %, 820spheres fg within 83.0 %, balls within 95.6 %;
``python -m tachyon2mi.bench.stability --offsets 1e7``).
"""
from __future__ import annotations

import numpy as np
import pytest

from tachyon2mi import conformance as cf
from tachyon2mi.bench import stability as st
from tachyon2mi.errors import WarningSink
from tachyon2mi.parser import parse_string

OFFSETS = [1e2, 1e4, 1e6]


# --------------------------------------------------------------------------- the translator

def _parse(text):
    return parse_string(text, warn=WarningSink())


SMALL = """BEGIN_SCENE RESOLUTION 8 8
# CENTER 1 2 3 stays: a comment
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 3
  CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA
LIGHT CENTER 1 2 3 RAD 0.5 COLOR 1 1 1
DIRECTIONAL_LIGHT DIRECTION 0 -1 0 COLOR 1 1 1
SPOTLIGHT CENTER 0 5 0 RAD 0.2 DIRECTION 0 -1 0 FALLOFF_START 20 FALLOFF_END 40 COLOR 1 1 1
TEXDEF t AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 1 1
  TEXFUNC 1 CENTER 1 1 1 ROTATE 0 0 0 SCALE 1 1 1
START_CLIPGROUP NUMPLANES 1 0 0 1 2
sphere center 1 2 3 rad 0.25 t
END_CLIPGROUP
PLANE CENTER 0 -1 0 NORMAL 0 1 0 t
RING CENTER 0 0 1 NORMAL 0 0 1 INNER 0.1 OUTER 0.2 t
CYLINDER CENTER 0 0 0 AXIS 0 1 0 RAD 0.1 t
FCYLINDER BASE 0 0 0 APEX 0 1 0 RAD 0.1 t
POLYCYLINDER POINTS 3 0 0 0 1 0 0 1 1 0 RAD 0.05 t
TRI V0 0 0 0 V1 1 0 0 V2 0 1 0 t
STRI V0 0 0 0 V1 1 0 0 V2 0 1 0 N0 0 0 1 N1 0 0 1 N2 0 0 1 t
BOX MIN -1 -1 -1 MAX 1 1 1 t
VERTEXARRAY NUMVERTS 3 COORDS 0 0 0 1 0 0 0 1 0 NORMALS 0 0 1 0 0 1 0 0 1
  TEXTURE AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0
  TRIMESH 1 0 1 2 END_VERTEXARRAY
END_SCENE
"""


def test_translate_moves_positions_only():
    d = 1e4
    t = np.array(st.DIRECTION) * d
    a, b = _parse(SMALL), _parse(st.translate(SMALL, d))
    assert "# CENTER 1 2 3 stays: a comment" in st.translate(SMALL, d)
    close = lambda x, y: np.testing.assert_allclose(np.asarray(y, float), np.asarray(x, float) + t,
                                                    rtol=0, atol=1e-3)
    close(a.camera.center, b.camera.center)
    assert a.camera.viewdir == b.camera.viewdir and a.camera.updir == b.camera.updir
    ga, gb = a.geometry, b.geometry
    close(ga.spheres.center, gb.spheres.center)
    np.testing.assert_array_equal(ga.spheres.radius, gb.spheres.radius)
    close(ga.planes.center, gb.planes.center)
    np.testing.assert_array_equal(ga.planes.normal, gb.planes.normal)
    close(ga.rings.center, gb.rings.center)
    close(ga.infinite_cylinders.center, gb.infinite_cylinders.center)
    np.testing.assert_array_equal(ga.infinite_cylinders.axis, gb.infinite_cylinders.axis)
    close(ga.cylinders.base, gb.cylinders.base)          # FCYLINDER and POLYCYLINDER segments
    close(ga.cylinders.apex, gb.cylinders.apex)
    assert len(ga.cylinders.base) == 3
    close(ga.boxes.min, gb.boxes.min)
    close(ga.boxes.max, gb.boxes.max)
    close(ga.triangles.vertices.reshape(-1, 3), gb.triangles.vertices.reshape(-1, 3))
    np.testing.assert_array_equal(ga.triangles.normals, gb.triangles.normals)
    lights_a = [l for l in a.lights if getattr(l, "center", None) is not None]
    lights_b = [l for l in b.lights if getattr(l, "center", None) is not None]
    assert len(lights_a) == 2
    for la, lb in zip(lights_a, lights_b):
        close(la.center, lb.center)
        assert la.spot_direction == lb.spot_direction
    dirs = [[l.direction for l in sc.lights if hasattr(l, "direction")] for sc in (a, b)]
    assert dirs[0] == dirs[1] and len(dirs[0]) == 1
    # the clip plane z <= 2 follows the sphere: d' = d + a·t
    (pa,), (pb,) = a.clip_groups[0].planes, b.clip_groups[0].planes
    assert pb[3] == pytest.approx(pa[3] + t[2], abs=1e-3)
    # texture CENTERs move too
    ca = [x.center for x in a.textures if x.texfunc == 1]
    cb = [x.center for x in b.textures if x.texfunc == 1]
    assert ca and len(ca) == len(cb)
    close(ca[0], cb[0])


@pytest.mark.parametrize("name", st.PRECISION_SCENES)
def test_translated_examples_parse_with_the_same_counts(name, examples_dir):
    text = st.read_example(name)
    a, b = _parse(text), _parse(st.translate(text, 1e6))
    for kind in ("spheres", "cylinders", "triangles", "planes"):
        ka, kb = getattr(a.geometry, kind), getattr(b.geometry, kind)
        assert len(ka.texture) == len(kb.texture), kind
    assert np.linalg.norm(np.subtract(b.camera.center, a.camera.center)) > 0.9e6


# --------------------------------------------------------------------------- against Tachyon

def _params():
    return [pytest.param(n, d, id=f"{n}-1e{int(np.log10(d))}") for n in st.PRECISION_SCENES for d in OFFSETS]


def _line(r):
    return (f"{r['case']}: within {100 * r['within']:.2f}% mae {r['mae']:.3f} fg within "
            f"{100 * r['fg_within']:.2f}% fg mae {r['fg_mae']:.3f} fg px {r['fg_ref']}/{r['fg_ours']} "
            f"max {r['max_err']}")


@pytest.mark.parametrize("name,offset", _params())
def test_far_from_origin_matches_tachyon(name, offset, examples_dir, tachyon_nox):
    r = st.precision_row(name, offset)
    assert r.get("ours_error") is None and r.get("ref_error") is None, r
    line = _line(r)
    print("\n" + line)
    assert not r["stats"].get("nonfinite_pixels"), line
    if offset <= 1e4:
        ok, reasons = cf.bounds_ok(r, antialiased=False)
        assert ok, f"{'; '.join(reasons)}: {line}"
    else:
        assert r["within"] >= 0.95, line
