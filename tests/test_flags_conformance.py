"""Tachyon's rendering flags against tachyon-nox on real scenes (spec §1, §6.3, §6.5, §6.9,
§7.3): each flag is passed to both renderers and the conformance bounds must hold.
Reduced resolution (128²) to keep CI quick; the scenes are chosen so each flag matters."""
from __future__ import annotations

from pathlib import Path

import pytest

from tachyon2mi import conformance as cf

EXAMPLES = Path("/usr/share/doc/tachyon/examples/scenes")

CASES = [
    ("teapot", ["-normalfixup", "flip"]),      # STRIs: the winding rule reversed
    ("teapot", ["-normalfixup", "guess"]),
    ("teapot", ["-shade_phong"]),
    ("teapot", ["-shade_blinn_fast"]),
    ("teapot", ["-shade_nullphong"]),
    ("transtest", ["-trans_vmd"]),
    ("transtest", ["-trans_raster3d"]),
    ("transtest", ["-shadow_filter_off"]),
    ("balls", ["-mediumshade"]),
    ("balls", ["-lowshade"]),
    ("balls", ["-lowestshade"]),
    ("balls", ["-raydepth", "2"]),
    ("spotlight", ["-rescale_lights", "0.5"]),
    ("fog", ["-fog_vmd", "-aasamples", "0"]),     # planar fog on an EXP-fogged scene
]


@pytest.mark.parametrize("scene,flags", CASES, ids=[f"{s}{''.join(f)}" for s, f in CASES])
def test_flag_conforms(scene, flags, tachyon_nox, examples_dir, tmp_path):
    path = examples_dir / f"{scene}.dat"
    opt = cf.Options(tachyon=tachyon_nox, out=str(tmp_path / "cmp"), res=(128, 128), args=flags,
                     floor=False, timeout=300)
    row = cf.check_scene(str(path), opt, scene)
    assert row["status"] == "pass", (row["status"], row.get("reasons"), {k: row.get(k) for k in
                                     ("within", "mae", "fg_within", "fg_mae", "max_err")})
