"""The faithful core against the real Tachyon, scene by scene (``tachyon2mi.conformance``).

For each scene both renderers run at the scene's own resolution (every scene here takes
under 5 s with ours at full size, 35-70 s for all of them on a contended 2-core VM, so
nothing is reduced) and :func:`tachyon2mi.conformance.check_scene` compares the 8-bit images.
The bounds of the issue are then checked here once more, explicitly:

* without antialiasing: ``within`` ≥ 99 % and ``mae`` ≤ 0.5/255 over the whole image and
  over the foreground, and our foreground pixel count within 1 % (or 2 px) of Tachyon's;
* with antialiasing: ``mae`` ≤ 1.25 × Tachyon's own noise floor + 0.5/255 (whole and
  foreground).

Scenes that miss them today are ``xfail(strict=True)`` with the measured figures, so the
suite stays green and a fix shows up as an XPASS.  Run with ``-s`` for one summary line
per scene (within, mae, foreground figures and both wall times).

Skipped, with the reason, when tachyon-nox, Tachyon's examples or the shared corpus are
absent.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from tachyon2mi import conformance as cf

from conftest import shared_dir

EXAMPLES = ["820spheres", "attenuation", "balls", "dna", "gridtest", "janbadoutput", "lattice",
            "null", "null2", "polycyl", "smallballs", "spotlight", "teapot", "tetra", "transtest",
            "trypsin4pti"]
CORPUS = ["vmd_gammps_DPP", "tbb_trypsin4pti", "sage_g3d_spheres_tube", "sage_g3d_torus_solids",
          "sage_twisted_cubic"]

# Scenes that miss the bounds today: name -> the measured figures (xfail strict).
# At the last measurement (git f99db29 + the working tree of 12:00 UTC) every scene passed.
XFAIL: dict = {}


def _params():
    out = []
    for kind, names in (("examples", EXAMPLES), ("corpus", CORPUS)):
        for name in names:
            marks = []
            if name in XFAIL:
                marks.append(pytest.mark.xfail(strict=True, reason=XFAIL[name]))
            out.append(pytest.param(kind, name, id=f"{kind}-{name}", marks=marks))
    return out


def _scene(kind: str, name: str, request) -> Path:
    if kind == "examples":
        folder = request.getfixturevalue("examples_dir")
    else:
        folder = shared_dir() / "corpus"
    path = folder / f"{name}.dat"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    return path


@pytest.mark.parametrize("kind,name", _params())
def test_scene_conforms(kind, name, request, tachyon_nox, tmp_path):
    path = _scene(kind, name, request)
    opt = cf.Options(tachyon=tachyon_nox, out=str(tmp_path / "cmp"), timeout=600)
    row = cf.check_scene(str(path), opt, name)
    line = cf.summary_line(row)
    print("\n" + line)
    assert row["status"] in ("pass", "fail"), line           # error / reference-error
    b = cf.Bounds()
    if row["antialiased"]:
        assert row.get("floor_mae") is not None, f"noise floor not measured: {line}"
        for key, fkey in (("mae", "floor_mae"), ("fg_mae", "floor_fg_mae")):
            limit = b.floor_factor * row[fkey] + b.mae
            assert row[key] <= limit, f"{key} {row[key]:.3f} > {limit:.3f}: {line}"
    else:
        for key in ("within", "fg_within"):
            assert row[key] >= b.within, f"{key} {100 * row[key]:.2f}% < 99%: {line}"
        for key in ("mae", "fg_mae"):
            assert row[key] <= b.mae, f"{key} {row[key]:.3f}/255 > 0.5: {line}"
        slack = max(b.fg_count_rel * row["fg_ref"], b.fg_count_abs)
        assert abs(row["fg_ours"] - row["fg_ref"]) <= slack, f"foreground count: {line}"
    assert row["status"] == "pass", f"{'; '.join(row['reasons'])}: {line}"
