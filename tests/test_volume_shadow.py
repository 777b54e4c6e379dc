"""A SCALARVOL blocks all direct light behind it whatever its voxels hold (spec §9.2): a
zero-density box between a light and a floor darkens the floor to its ambient level, exactly
as tachyon-nox renders it."""
from __future__ import annotations

import subprocess

import numpy as np

from tachyon2mi import parse
from tachyon2mi.imageio import read_ppm
from tachyon2mi.options import RenderOptions
from tachyon2mi.render import render

SCENE = """BEGIN_SCENE RESOLUTION 48 36
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 6 CENTER 0 3 -6 VIEWDIR 0 -0.5 1 UPDIR 0 1 0 END_CAMERA
BACKGROUND 0.1 0.1 0.2
LIGHT CENTER 0 6 0 RAD 0 COLOR 1 1 1
PLANE CENTER 0 -1 0 NORMAL 0 1 0 TEXTURE AMBIENT 0.2 DIFFUSE 0.7 SPECULAR 0 OPACITY 1 COLOR 0.9 0.8 0.7 TEXFUNC 0
SCALARVOL MIN -1 1 -1 MAX 1 2 1 DIM 8 8 8 FILE zero.raw
  TEXTURE AMBIENT 1 DIFFUSE 0 SPECULAR 0 OPACITY 5.0 COLOR 1 1 1 TEXFUNC 0
END_SCENE
"""


def test_zero_density_box_shadows_the_floor(tmp_path, tachyon_nox):
    (tmp_path / "zero.raw").write_bytes(bytes(8 * 8 * 8))
    (tmp_path / "v.dat").write_text(SCENE)
    subprocess.run([tachyon_nox, "v.dat", "-format", "PPM", "-o", "ref.ppm"], cwd=tmp_path,
                   capture_output=True, check=True)
    ref = read_ppm(str(tmp_path / "ref.ppm")).astype(int)
    img = render(parse(str(tmp_path / "v.dat")), RenderOptions()).image
    ours = np.clip(np.trunc(img * 255), 0, 255).astype(int)
    diff = np.abs(ours - ref).max(axis=2)
    print("max |diff|", diff.max())
    assert diff.max() <= 1
    # the shadow is there: the floor straight below the box sits at the ambient level 0.2·C
    floor_ambient = np.trunc(np.array([0.9, 0.8, 0.7]) * 0.2 * 255)
    assert (np.abs(ref - floor_ambient).max(axis=2) <= 1).sum() > 50
