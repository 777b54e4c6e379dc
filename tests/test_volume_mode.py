"""``--volume physical`` goes through the CLI and ``render()`` (the look itself is tested in
tests/test_volumes.py): a different image from Tachyon's march, finite, same size."""
from __future__ import annotations

import json

import numpy as np

from tachyon2mi import cli, parse_string
from tachyon2mi.options import RenderOptions
from tachyon2mi.render import render

SCENE = """BEGIN_SCENE RESOLUTION 24 16
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 4 CENTER 0 0 -3 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA
BACKGROUND 0.1 0.1 0.2
SCALARVOL MIN -1 -1 -1 MAX 1 1 1 DIM 4 4 4 FILE vol.raw
  TEXTURE AMBIENT 1 DIFFUSE 0 SPECULAR 0 OPACITY 3.0 COLOR 1 1 1 TEXFUNC 0
END_SCENE
"""


def _scene(tmp_path):
    (tmp_path / "vol.raw").write_bytes(bytes(range(0, 256, 4)))
    (tmp_path / "v.dat").write_text(SCENE)
    return tmp_path / "v.dat"


def test_physical_mode_renders_through_render(tmp_path):
    path = _scene(tmp_path)
    scene = parse_string(path.read_text(), base_dir=str(tmp_path))
    march = render(scene, RenderOptions()).image
    phys = render(scene, RenderOptions(volume="physical", spp=4)).image
    assert phys.shape == march.shape == (16, 24, 3)
    assert np.isfinite(phys).all()
    assert np.abs(phys - march).max() > 0.01            # a different look, not the march
    # outside the box both show the background
    assert np.allclose(phys[0, 0], [0.1, 0.1, 0.2], atol=1e-3)


def test_physical_mode_from_the_cli(tmp_path, capsys):
    path = _scene(tmp_path)
    rc = cli.main([str(path), "--volume", "physical", "--spp", "2", "-o", str(tmp_path / "p.png"),
                   "--stats", "-V"])
    err = capsys.readouterr().err
    assert rc == 0, err
    stats = [json.loads(l) for l in err.splitlines() if l.startswith("{")]
    assert stats and stats[0]["spp"] == 2 and (tmp_path / "p.png").is_file()


def test_api_refuses_the_physical_look_it_cannot_differentiate():
    import pytest
    import tachyon2mi
    from tachyon2mi.errors import SceneError
    with pytest.raises(SceneError, match="only 'tachyon'"):
        tachyon2mi.load_string(SCENE, volume="physical")
