"""Batches of frames: ``tachyon2mi a.dat b.dat c.dat -o DIR/`` in one process.

Behaviour under test (documented in cli.py, ``_Batch`` and ``_run``):

* every frame is written to ``DIR/<stem>.<ext>``; exit 0;
* a bad frame in the middle is reported as ``file:line:col: error: ...``, the frames
  before and after it are still rendered and written, a final line names the failed
  frames, and the exit status is 1;
* ``--stats`` gives each frame ``frame: k/N``, ``frame_s`` and the Dr.Jit kernel counts,
  and a ``batch:`` block; frames 2..N of one structure compile no kernel (they reuse
  frame 1's from Dr.Jit's in-process cache);
* the progress line ``frame k/N`` appears on a terminal only, never on a pipe.
"""
from __future__ import annotations

import io
import re
import sys

import pytest

from tachyon2mi import cli
from tachyon2mi.bench.frames import parse_stats

from conftest import REPO_ROOT

sys.path.insert(0, str(REPO_ROOT / "scenes"))
import gen_frames  # noqa: E402

TINY = """BEGIN_SCENE
RESOLUTION 16 12
CAMERA
  ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 3
  CENTER 0 0 -5  VIEWDIR 0 0 1  UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.1 0.1 0.2
LIGHT CENTER 4 4 -6 RAD 0.1 COLOR 1 1 1
TEXDEF t AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 0.9 0.2 0.1 TEXFUNC 0
Sphere
  Center -0.5 0 0
  Rad 0.6 t
SPHERE CENTER 0.7 0.1 0.5 RAD 0.5 t
END_SCENE
"""


@pytest.fixture
def frames(tmp_path):
    src = tmp_path / "tiny.dat"
    src.write_text(TINY)
    return [tmp_path / p for p in gen_frames.write_frames(str(src), 3, str(tmp_path / "in"), seed=3)]


def run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_gen_frames_changes_only_the_sphere_centres(tmp_path, frames):
    texts = [p.read_text() for p in frames]
    assert len(set(texts)) == 3                       # distinct frames
    num = gen_frames._NUM
    blank = [gen_frames.SPHERE_CENTER.sub(lambda m: m.group(1) + "X" + m.group(3) + "X" + m.group(5) + "X", t)
             for t in texts + [TINY]]
    assert len(set(blank)) == 1                       # every other byte identical
    moved = [float(x) for x in re.findall(rf"Center ({num})", texts[0])]
    assert abs(moved[0] + 0.5) <= 0.004 + 1e-9


def test_batch_of_three_frames(capsys, tmp_path, frames):
    rc, out, err = run(capsys, *frames, "-o", f"{tmp_path}/out/", "--stats", "-V")
    assert rc == 0, err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == \
        [f"tiny.{k:04d}.png" for k in range(3)]
    blocks = parse_stats(err)
    per_frame = [b for b in blocks if b["target"] != "batch"]
    assert [b["frame"] for b in per_frame] == ["1/3", "2/3", "3/3"]
    assert all(b["frame_s"] > 0 and b["render_s"] >= 0 for b in per_frame)
    # frames 2 and 3 have frame 1's structure: Dr.Jit reuses its kernels
    for b in per_frame[1:]:
        assert b["kernels"]["compiled"] == 0 and b["kernel_cache"] == "warm", b["kernels"]
    batch = blocks[-1]
    assert batch["target"] == "batch" and batch["frames"] == 3 and batch["failed"] == 0
    assert "frame 1/3" not in err                     # no progress line on a pipe


def _camera_path_compiles(capsys, tmp_path, text, views):
    """Kernels per view of a -camfile path (views: camera centres) that were not frame 1's:
    compiled, or loaded from the disk cache (a kernel of frame 1 comes from memory)."""
    scene = tmp_path / "path.dat"
    scene.write_text(text)
    cam = tmp_path / "path.cam"
    cam.write_text("".join(f"0 0 1  0 1 0  {x} {y} {z}\n" for x, y, z in views))
    rc, _, err = run(capsys, scene, "-camfile", cam, "-o", f"{tmp_path}/out/", "--stats")
    assert rc == 0, err
    per_frame = [b for b in parse_stats(err) if b["target"] != "batch"]
    assert len(per_frame) == len(views)
    return [b["kernels"]["compiled"] + b["kernels"]["disk_cache"] for b in per_frame]


def test_a_camera_path_reuses_the_kernels(capsys, tmp_path):
    # the local frame follows the camera: plane offsets, the frame origin (textures),
    # clip planes and infinite cylinders must not be baked into the kernels as literals
    text = TINY.replace("END_SCENE", "PLANE CENTER 0 -1 0 NORMAL 0 1 0 t\n"
                        "CYLINDER CENTER 2 0 3 AXIS 0 1 0 RAD 0.2 t\n"
                        "SPHERE CENTER 0 0 1 RAD 0.3 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 "
                        "SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 1 CENTER 0 0 0 "
                        "ROTATE 0 0 0 SCALE 0.2 0.2 0.2\nEND_SCENE")
    compiled = _camera_path_compiles(capsys, tmp_path, text, [(0.05 * k, 0.02 * k, -5) for k in range(4)])
    assert compiled[1:] == [0, 0, 0], compiled


# 2balls.dat's layout: two touching big spheres, the left one a mirror, so its neighbour
# list has exactly one entry (a one-entry Dr.Jit array entered the level kernel as a single
# value aligned as its buffer happened to be, and the kernel recompiled at every other view)
TWO_BALLS = """BEGIN_SCENE
RESOLUTION 32 32
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 4
  CENTER 0 0 -6 VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
LIGHT CENTER -5 0 -4 RAD 0.2 COLOR 0 0.3 0.7
LIGHT CENTER 4 5 -4 RAD 0.2 COLOR 0.7 0.3 0
SPHERE CENTER 2 0 5 RAD 2 TEXTURE AMBIENT 0 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0
SPHERE CENTER -2 0 5 RAD 2 TEXTURE AMBIENT 0 DIFFUSE 0.2 SPECULAR 0.8 OPACITY 1 COLOR 1 1 1 TEXFUNC 0
PLANE CENTER 0 -5 0 NORMAL 0 1 0 TEXTURE AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0
END_SCENE
"""


def test_one_entry_tables_are_padded():
    from tachyon2mi.api import load_string
    from tachyon2mi.plugins import backend
    import drjit as dr
    import numpy as np
    col = backend.column(np.array([7], np.uint32), np.uint32)
    assert dr.width(col) == 2 and int(col[0]) == 7 and int(col[1]) == 0
    integ = load_string(TWO_BALLS, spheres="proxies").compiled.integrator
    assert integ.t["has_neighbours"] and dr.width(integ.t["nb_index"]) >= 2


def test_a_camera_path_past_a_one_entry_list_reuses_the_kernels(capsys, tmp_path):
    compiled = _camera_path_compiles(capsys, tmp_path, TWO_BALLS, [(-0.01 * k * k, 0, -6) for k in range(6)])
    assert compiled[1:] == [0] * 5, compiled


def test_bad_frame_in_the_middle(capsys, tmp_path, frames):
    frames[1].write_text(frames[1].read_text().replace("SPHERE CENTER", "SPHERE CENTRE", 1))
    rc, _, err = run(capsys, *frames, "-o", f"{tmp_path}/out/", "-V")
    assert rc == 1
    assert f"{frames[1]}:" in err and "error:" in err
    assert "1 of 3 frames failed" in err
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["tiny.0000.png", "tiny.0002.png"]


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_line_only_on_a_terminal():
    tty, pipe = _Tty(), io.StringIO()
    for stream in (tty, pipe):
        b = cli._Batch(3, "auto", False, stream=stream)
        b.done = 1
        b.show()
        b.finish()
    assert "frame 1/3" in tty.getvalue() and pipe.getvalue() == ""
    forced = io.StringIO()
    b = cli._Batch(3, "on", False, stream=forced)
    b.done = 2
    b.show()
    assert "frame 2/3" in forced.getvalue()
    off = _Tty()
    b = cli._Batch(3, "off", False, stream=off)
    b.show()
    assert off.getvalue() == ""


def test_cuda_variant_fails_clearly_without_a_gpu(capsys, tmp_path, frames):
    import drjit as dr
    if dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("a CUDA device is present")
    rc, _, err = run(capsys, frames[0], "-o", tmp_path / "x.png", "--variant", "cuda_ad_rgb")
    assert rc == 1
    assert "cuda_ad_rgb" in err and "no working CUDA device" in err and "Traceback" not in err
    assert not (tmp_path / "x.png").exists()
