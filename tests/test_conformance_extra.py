"""Conformance beyond what Tachyon 0.99b6 renders directly (helpers: ``tachyon_convert.py``).

1. **TPOLYFILE** (``space``, ``tpolytest``): Tachyon 0.99b6 cannot read TPOLYFILE (spec
   §3.9), so it renders a copy of each scene in which every TPOLYFILE is replaced by the
   equivalent TRI list, made by the converter in ``tachyon_convert.py`` (written from
   §3.9 and the description of InitRot3d, independently of ``tachyon2mi.datafiles``).
   We render the original.  A tiny hand-written tpoly whose rotation has all three angles
   non-zero checks the rotation convention itself, with a negative control: the TRI copy
   made with a *proper* rotation matrix (−sin b in the corner) must NOT match our render.
2. **texture.dat** (old TEXFUNC syntax, spec §0): Tachyon renders a hand-made 0.99-syntax
   copy (``CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1`` added, and a missing image name for
   TEXFUNC 7, which gives Tachyon's white stand-in), we render the original.  These are
   the defaults our parser assumes (``parser.py``: ``_old_texfunc``).  The TBB grammar of
   spec §0 implies no defaults: it *requires* CENTER/ROTATE/SCALE after every TEXFUNC≠0
   and an image name after TEXFUNC≥7, so it cannot read texture.dat either (the file is
   older still).  The identity transform is the neutral choice; in this scene only the
   checker's (TEXFUNC 1) CENTER matters (marble ignores all three, and the stand-in image
   is uniform), and a negative control shows that moving it by half a cell is detected.
3. **Converged references for AO and DOF** (``sc98ao``, ``dnadof``, corpus ``vmd_cubevis``):
   both renderers on reduced-resolution copies (64×64) with raised sample counts, each
   renderer's noise floor (Tachyon: ``-numthreads 1`` against ``2``; ours: ``--seed 0``
   against ``--seed 1``) below 1/255; bound ``mae ≤ 1/255 + both floors``.  The cubevis
   copy is also re-framed on the part of the molecule that is visible (orthographic camera:
   CENTER moved within the image plane, ZOOM 2; shading, AO and planar fog unchanged),
   because at the scene's own framing only ~1000 of 570 000 pixels are not white.  Each
   test also prints both renderers' time and error at the scene's *own* sample counts
   against the converged renders at the same reduced resolution (figures, not asserted).
   The same bound is also asserted over the foreground, whose floors are higher
   (dnadof: 2.19/2.47, sc98ao: 1.19/1.47; the blurred or AO-shaded pixels carry the noise).

Bounds as in ``tachyon2mi.conformance``: ``within`` ≥ 99 %, ``mae`` ≤ 0.5/255 whole and
foreground, foreground counts within 1 %; for antialiased scenes ``mae`` ≤ 1.25 ×
Tachyon's noise floor + 0.5/255.  Run with ``-s`` for the figures.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

import tachyon_convert as tc
from tachyon2mi import conformance as cf

from conftest import shared_dir

def _example(examples_dir: Path, name: str) -> Path:
    p = examples_dir / f"{name}.dat"
    if not p.is_file():
        pytest.skip(f"{p} not found")
    return p


def _write(folder: Path, name: str, text: str, data_from: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    tc.link_data(str(data_from), str(folder))
    p = folder / name
    p.write_text(text)
    return p


def _assert_pair(name: str, row: dict, antialiased: bool) -> None:
    line = tc.summary(name, row)
    print("\n" + line)
    assert row["status"] in ("pass", "fail"), line
    b = cf.Bounds()
    if antialiased:
        for key, fkey in (("mae", "floor_mae"), ("fg_mae", "floor_fg_mae")):
            assert row[key] <= b.floor_factor * row[fkey] + b.mae, line
    else:
        assert row["within"] >= b.within and row["fg_within"] >= b.within, line
        assert row["mae"] <= b.mae and row["fg_mae"] <= b.mae, line
        assert abs(row["fg_ours"] - row["fg_ref"]) <= max(b.fg_count_rel * row["fg_ref"], 2), line
    assert row["status"] == "pass", line


# --------------------------------------------------------------------------- 1. TPOLYFILE

def _tpoly_pair(examples_dir, tachyon_nox, tmp_path, name: str, text=None):
    src = _example(examples_dir, name)
    text = src.read_text() if text is None else text
    conv, ntri = tc.expand_tpolyfiles(text, str(examples_dir))
    assert ntri > 0
    ours = src
    if text != src.read_text():
        ours = _write(tmp_path / "ours", src.name, text, examples_dir)
    ref = _write(tmp_path / "ref", src.name, conv, examples_dir)
    facts = cf.scene_facts(str(src), text)
    aa = facts.antialiasing > 0
    row = tc.check_pair(tachyon_nox, str(ref), str(ours), str(tmp_path), antialiased=aa,
                        background=facts.background_u8)
    print(f"\n{name}: {ntri} triangles from TPOLYFILE")
    return row, aa


@pytest.mark.parametrize("name", [
    "tpolytest",
    # its sky is a RAD 20000 sphere with an image map x18: passes since hits on spheres are
    # computed in double (it missed at 98.74 % within with float32 hit points)
    "space",
])
def test_tpolyfile_scene(name, examples_dir, tachyon_nox, tmp_path):
    row, aa = _tpoly_pair(examples_dir, tachyon_nox, tmp_path, name)
    _assert_pair(name, row, aa)


def test_space_geometry(examples_dir, tachyon_nox, tmp_path):
    """space.dat with the sky sphere made black (texfunc 0, ambient 0): the 7 TPOLYFILEs."""
    text = _example(examples_dir, "space").read_text()
    new, n = re.subn(r"(?is)ambient 1\.0(.*?)texfunc 7 imaps/space\.ppm\s+center\s+\S+\s+\S+\s+\S+"
                     r"\s+rotate\s+\S+\s+\S+\s+\S+\s+scale\s+\S+\s+\S+\s+\S+",
                     r"ambient 0.0\1texfunc 0", text, count=1)
    assert n == 1
    row, aa = _tpoly_pair(examples_dir, tachyon_nox, tmp_path, "space", new)
    _assert_pair("space-geometry", row, aa)


_TINY_TPOLY = """3
-1.0 -0.6 0.2   1.2 -0.8 -0.3   0.1 1.1 0.4
3
0.3 0.2 -0.9   1.4 0.9 0.6   -0.8 0.7 1.0
3
-1.3 0.4 -0.5  -0.2 -1.2 0.9   0.6 0.5 -1.1
"""

_TINY_SCENE = """BEGIN_SCENE
RESOLUTION 96 96
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 4
  CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
LIGHT CENTER -4 5 -6 RAD 0.1 COLOR 1 1 1
LIGHT CENTER 5 -2 -6 RAD 0.1 COLOR 0.6 0.6 0.8
TEXDEF t AMBIENT 0.15 DIFFUSE 0.8 SPECULAR 0.0 OPACITY 1.0 COLOR 0.9 0.7 0.4 TEXFUNC 0
TPOLYFILE SCALE 1.6 1.2 1.9 ROT 30 40 50 CENTER 0.3 -0.2 1.0 FILE tiny.tpoly t
END_SCENE
"""


def test_tpoly_rotation_convention(tachyon_nox, tmp_path):
    """A non-trivial ROT (30, 40, 50): ours (TPOLYFILE) against Tachyon (TRI copy).

    Negative control: the TRI copy built with a proper rotation (third row
    (−sin b, sin a cos b, cos a cos b)) must differ from our render, so this test can tell
    the two conventions apart."""
    (tmp_path / "tiny.tpoly").write_text(_TINY_TPOLY)
    scene = tmp_path / "tiny.dat"
    scene.write_text(_TINY_SCENE)
    conv, ntri = tc.expand_tpolyfiles(_TINY_SCENE, str(tmp_path))
    assert ntri == 3
    ref = tmp_path / "ref" / "tiny.dat"
    ref.parent.mkdir()
    ref.write_text(conv)
    row = tc.check_pair(tachyon_nox, str(ref), str(scene), str(tmp_path / "ref"), background=(0, 0, 0))
    _assert_pair("tiny-tpoly", row, False)
    assert row["fg_ref"] > 500               # the triangles cover a good part of the frame

    proper = tc.rot3d
    try:
        def rot_proper(angles):
            m = proper(angles)
            b = float(np.float32(angles[1])) * tc.PI_TACHYON / 180.0
            m[2, 0] = -math.sin(b)
            return m
        tc.rot3d = rot_proper
        wrong, _ = tc.expand_tpolyfiles(_TINY_SCENE, str(tmp_path))
    finally:
        tc.rot3d = proper
    assert wrong != conv
    (tmp_path / "wrong").mkdir()
    (tmp_path / "wrong" / "tiny.dat").write_text(wrong)
    bad = tc.check_pair(tachyon_nox, str(tmp_path / "wrong" / "tiny.dat"), str(scene),
                        str(tmp_path / "wrong"), background=(0, 0, 0))
    print("\n" + tc.summary("tiny-tpoly, proper-rotation TRI copy (must fail)", bad))
    assert bad["status"] == "fail"


# --------------------------------------------------------------------------- 2. texture.dat

def test_texture_old_syntax(examples_dir, tachyon_nox, tmp_path):
    src = _example(examples_dir, "texture")
    text = src.read_text()
    conv, n = tc.old_texfunc_to_099(text)
    assert n == 3                               # TEXFUNC 7, 1 and 3 bodies
    assert "TEXFUNC 7 no-such-image.ppm CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1" in conv
    ref = _write(tmp_path / "ref", "texture.dat", conv, examples_dir)
    facts = cf.scene_facts(str(src), text)
    row = tc.check_pair(tachyon_nox, str(ref), str(src), str(tmp_path), antialiased=True,
                        background=facts.background_u8)
    _assert_pair("texture", row, True)


def test_texture_old_syntax_is_sensitive(examples_dir, tachyon_nox, tmp_path):
    """Negative control: a 0.99 copy whose checker (TEXFUNC 1, 1/3-unit cells) CENTER is
    moved by half a cell (0.1667 0 0) must miss the bound (measured: mae 3.58 > 2.33/255).
    The AA bound is loose here: a shift of 0.1 misses it only by 0.4/255 and one of 0.02
    passes (mae 1.67/255), because texture.dat's own noise floor is 1.46/255."""
    src = _example(examples_dir, "texture")
    conv, _ = tc.old_texfunc_to_099(src.read_text())
    wrong = conv.replace("TEXFUNC  1 CENTER 0 0 0", "TEXFUNC  1 CENTER 0.1667 0 0")
    assert wrong != conv
    ref = _write(tmp_path / "ref", "texture.dat", wrong, examples_dir)
    row = tc.check_pair(tachyon_nox, str(ref), str(src), str(tmp_path), antialiased=True, background=(0, 0, 0))
    print("\n" + tc.summary("texture, checker CENTER 0.1667 (must fail)", row))
    assert row["status"] == "fail"


# --------------------------------------------------------------------------- 3. AO and DOF

# name -> (scene, reduced res, raised ANTIALIASING, raised AO SAMPLES, camera edits).
# Measured floors (whole-image mae /255, Tachyon 1-vs-2 threads / ours seed 0-vs-1) at 64x64:
#   sc98ao  own (AA 16, AO 16) 2.24/2.42 at 96x96; AA 63/AO 32 1.38/1.45; AA 127/AO 32
#           1.00/0.99; AA 191/AO 16 0.84/0.84; AA 255/AO 8 0.76/0.78; AA 255/AO 4 0.82/0.97;
#           AA 383/AO 4 0.66/0.81 (chosen: the cheapest with margin; AA, not AO, dominates)
#   dnadof  own (AA 128) 1.99/2.16 at 96x96; AA 639 0.99/1.14; AA 1023 0.81/0.91 (chosen)
#   cubevis own (AA 12, AO 12) 0.07/0.08 (fg 1.19/1.40); AA 63/AO 24 0.04/0.04 (fg 0.62/0.60);
#           AA 127/AO 6 0.03/0.02 (fg 0.48/0.40, chosen)
CONVERGED = {
    "sc98ao": ("examples", "sc98ao.dat", 64, 383, 4, None),
    "dnadof": ("examples", "dnadof.dat", 64, 1023, None, None),
    "vmd_cubevis": ("corpus", "vmd_cubevis_vmdscene.dat", 64, 127, 6,
                    {"center": (0.29, -0.278, -2.0), "zoom": 2.0}),
}


def _fmt(d: dict) -> str:
    return "  ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in d.items()
                     if k != "images")


@pytest.mark.parametrize("name", [pytest.param(n, id=f"{n}-res64") for n in CONVERGED])
def test_converged_reference(name, request, tachyon_nox, tmp_path):
    kind, fname, res, aa, ao, cam = CONVERGED[name]
    folder = request.getfixturevalue("examples_dir") if kind == "examples" else shared_dir() / "corpus"
    scene = folder / fname
    if not scene.is_file():
        pytest.skip(f"{scene} not found")
    row = tc.converged_pair(tachyon_nox, str(scene), str(tmp_path / "conv"), (res, res), aa, ao,
                            camera=cam)
    print(f"\n{name} converged ({res}x{res}, ANTIALIASING {aa}, AO SAMPLES {ao}): {_fmt(row)}")
    # the scene's own sample counts, same resolution and framing: figures only
    own = tc.converged_pair(tachyon_nox, str(scene), str(tmp_path / "own"), (res, res), camera=cam,
                            floors=False)
    conv_t, conv_o = row["images"]["t2"], row["images"]["o0"]
    own_t, own_o = own["images"]["t2"], own["images"]["o0"]
    print(f"{name} own settings: Tachyon {own['tachyon_s']:.2f} s, mae vs converged Tachyon "
          f"{cf.compare(conv_t, own_t)['mae']:.3f}/255; ours {own['ours_s']:.2f} s "
          f"(render_s {own['ours_render_s']}), mae vs converged ours "
          f"{cf.compare(conv_o, own_o)['mae']:.3f}/255, vs converged Tachyon "
          f"{cf.compare(conv_t, own_o)['mae']:.3f}/255")
    assert row["floor_tachyon"] < 1.0, _fmt(row)
    assert row["floor_ours"] < 1.0, _fmt(row)
    limit = 1.0 + row["floor_tachyon"] + row["floor_ours"]
    assert row["mae"] <= limit, f"mae {row['mae']:.3f} > {limit:.3f}: {_fmt(row)}"
    # the same bound over the foreground (its floors are not below 1/255: figures above)
    limit = 1.0 + row["fg_floor_tachyon"] + row["fg_floor_ours"]
    assert row["fg_mae"] <= limit, f"fg_mae {row['fg_mae']:.3f} > {limit:.3f}: {_fmt(row)}"
