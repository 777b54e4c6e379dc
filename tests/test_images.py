"""Texture image loading and MIP maps (spec §8), checked against the real tachyon-nox
where it is installed: the decisive tests render with Tachyon itself."""
import os
import shutil
import struct
import subprocess

import numpy as np
import pytest

from tachyon2mi import imageio as io
from tachyon2mi.images import (StandIn, image_kind, stand_in, load_texture_image, mip_level_count,
                               mip_select, mipmap_levels)

TACHYON = shutil.which("tachyon-nox")
IMAPS = "/usr/share/doc/tachyon/examples/scenes/imaps"
RNG = np.random.default_rng(11)
needs_tachyon = pytest.mark.skipif(TACHYON is None, reason="tachyon-nox is not installed")


def ppm_bytes(img, maxval=255, comment=b""):
    h, w, _ = img.shape
    body = img.astype(">u2").tobytes() if maxval > 255 else img.astype(np.uint8).tobytes()
    return b"P6\n" + comment + b"%d %d\n%d\n" % (w, h, maxval) + body


def tga_bytes(img, desc=0x20, itype=2, depth=24, top_first=True):
    h, w, _ = img.shape
    rows = img if top_first else img[::-1]
    head = struct.pack("<BBBHHBHHHHBB", 0, 0, itype, 0, 0, 0, 0, 0, w, h, depth, desc)
    return head + np.ascontiguousarray(rows[..., ::-1]).tobytes()


# --------------------------------------------------------------------------- orientation


def test_ppm_row0_is_top(tmp_path):
    pic = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    (tmp_path / "p.ppm").write_bytes(ppm_bytes(pic, comment=b"# made by a test\n"))
    got = load_texture_image(tmp_path / "p.ppm")
    assert type(got) is np.ndarray and got.dtype == np.uint8
    assert np.array_equal(got, pic)


def test_tga_0x20_is_flipped_so_row0_is_bottom(tmp_path):
    pic = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)        # row 0 = top of the picture
    (tmp_path / "a.tga").write_bytes(tga_bytes(pic, 0x20, top_first=True))
    (tmp_path / "b.tga").write_bytes(tga_bytes(pic, 0x00, top_first=False))
    assert np.array_equal(load_texture_image(tmp_path / "a.tga"), pic[::-1])
    assert np.array_equal(load_texture_image(tmp_path / "b.tga"), pic[::-1])
    # Descriptor 0x28 (top-left plus alpha bits) is *not* flipped by Tachyon: data order stays.
    (tmp_path / "c.tga").write_bytes(tga_bytes(pic, 0x28, top_first=True))
    assert np.array_equal(load_texture_image(tmp_path / "c.tga"), pic)


def test_our_tga_writer_and_the_loader_agree(tmp_path):
    pic = RNG.random((6, 4, 3))
    io.write_image(str(tmp_path / "w.tga"), pic)
    assert np.array_equal(load_texture_image(tmp_path / "w.tga"), io.quantize(pic)[::-1])


def test_real_distribution_images():
    tga = load_texture_image(os.path.join(IMAPS, "umrpic.tga"))
    if isinstance(tga, StandIn):
        pytest.skip("tachyon-doc example images are not installed")
    with open(os.path.join(IMAPS, "umrpic.tga"), "rb") as fh:
        raw = fh.read()
    assert raw[17] == 0x20 and tga.shape == (256, 256, 3)
    top_file_row = np.frombuffer(raw, np.uint8, 256 * 3, 18).reshape(256, 3)[:, ::-1]
    assert np.array_equal(tga[-1], top_file_row)                   # flipped
    ppm = load_texture_image(os.path.join(IMAPS, "umrlogo.ppm"))
    assert ppm.shape == (174, 179, 3)
    assert np.array_equal(ppm, io.read_ppm(os.path.join(IMAPS, "umrlogo.ppm")))
    island = load_texture_image(os.path.join(IMAPS, "islandpic.tga"))
    assert island.shape == (384, 512, 3) and len(mipmap_levels(island)) == 10


@needs_tachyon
def test_tga_orientation_matches_tachyon(tmp_path):
    """Tachyon renders a TGA exactly like a PPM holding our loader's rows (v = 0 = row 0)."""
    y, x = np.mgrid[0:8, 0:8]
    pic = np.stack([x * 32, y * 32, (x * y) % 256], axis=2).astype(np.uint8)   # no symmetry
    (tmp_path / "pic.tga").write_bytes(tga_bytes(pic, 0x20))
    rows = load_texture_image(tmp_path / "pic.tga")
    (tmp_path / "rows.ppm").write_bytes(ppm_bytes(rows))
    renders = {}
    for name in ("pic.tga", "rows.ppm"):
        (tmp_path / "s.dat").write_text(
            "BEGIN_SCENE RESOLUTION 24 24 CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 2 "
            "CENTER 0.5 0.5 -2 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA "
            "PLANE CENTER 0 0 0 NORMAL 0 0 -1 TEXTURE AMBIENT 1 DIFFUSE 0 SPECULAR 0 OPACITY 1 "
            f"COLOR 1 1 1 TEXFUNC 9 {name} CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1 "
            "UAXIS 1 0 0 VAXIS 0 1 0 END_SCENE\n")
        subprocess.run([TACHYON, "s.dat", "-format", "PPM", "-o", "o.ppm"], cwd=tmp_path,
                       check=True, capture_output=True, timeout=60)
        renders[name] = io.read_ppm(tmp_path / "o.ppm")
    assert renders["pic.tga"].std() > 10                            # the picture is visible
    assert np.array_equal(renders["pic.tga"], renders["rows.ppm"])
    assert not np.array_equal(renders["pic.tga"][::-1], renders["rows.ppm"])


# --------------------------------------------------------------------------- formats and failures


def test_ppm_maxval_scaled_and_ascii(tmp_path):
    pic16 = np.array([[[0, 1000, 65535]]], dtype=np.uint16)
    (tmp_path / "d.ppm").write_bytes(ppm_bytes(pic16, maxval=65535))
    assert load_texture_image(tmp_path / "d.ppm").tolist() == [[[0, 4, 255]]]
    (tmp_path / "e.ppm").write_bytes(b"P3\n1 1\n15\n15 0 7\n")
    assert load_texture_image(tmp_path / "e.ppm").tolist() == [[[255, 0, 119]]]


def test_kind_by_substring():
    assert image_kind("x.tga.bak")[0] == "TGA"          # substring, not extension
    assert image_kind("dir.png/x.ppm")[0] == "PPM"      # only the file name counts
    assert image_kind("pic.jpg")[0] == "JPEG"
    assert image_kind("noext")[0] == "PPM"
    assert image_kind("X.TGA")[0] == "PPM"              # Tachyon's test is case-sensitive


@pytest.mark.parametrize("name,content,why", [
    ("missing.ppm", None, "no such file"),
    ("trunc.ppm", b"P6\n4 4\n255\n\x00\x01", "truncated"),
    ("rle.tga", tga_bytes(np.zeros((2, 2, 3), np.uint8), itype=10), "type 10"),
    ("alpha.tga", b"\0\0\2" + b"\0" * 9 + struct.pack("<HHBB", 1, 1, 32, 0x28) + b"\0" * 4, "32 bits"),
    ("pic.gif", b"GIF89a", "GIF"),
    ("junk.dat", b"hello", "PPM"),
])
def test_stand_in(tmp_path, name, content, why):
    if content is not None:
        (tmp_path / name).write_bytes(content)
    got = load_texture_image(tmp_path / name)
    assert isinstance(got, StandIn) and got.data.shape == (4, 4, 3) and np.all(got.data == 255)
    assert got.data.dtype == np.uint8 and why in got.message and name in got.message
    assert mip_level_count(got.data.shape[1::-1]) == 3 and len(mipmap_levels(got.data)) == 3
    assert np.array_equal(stand_in(), got.data)


def test_png_and_jpeg_read_with_row0_top(tmp_path):
    pic = RNG.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    io.write_image(str(tmp_path / "a.png"), pic / 255 + 1e-6)          # our own PNG writer
    assert np.array_equal(load_texture_image(tmp_path / "a.png"), pic)
    io.write_image(str(tmp_path / "b.png"), pic / 255 + 1e-6, bits=16)
    assert np.array_equal(load_texture_image(tmp_path / "b.png"), pic)
    mi = pytest.importorskip("mitsuba")
    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    smooth = np.zeros((16, 16, 3), np.uint8)
    smooth[:8] = (200, 40, 90)                                          # top half coloured
    mi.Bitmap(smooth).write(str(tmp_path / "c.jpg"), quality=100)
    got = load_texture_image(tmp_path / "c.jpg")
    assert got.shape == (16, 16, 3) and got.dtype == np.uint8
    assert np.abs(got.astype(int) - smooth).max() <= 12
    assert got[0].mean() > got[-1].mean() + 50


# --------------------------------------------------------------------------- MIP maps


def test_mip_levels_by_hand():
    img = np.zeros((3, 5, 3), np.uint8)
    img[..., 0] = [[1, 2, 3, 4, 250], [5, 6, 7, 8, 250], [250] * 5]
    lv = mipmap_levels(img)
    assert len(lv) == 3 and [l.shape for l in lv] == [(3, 5, 3), (1, 2, 3), (1, 1, 3)]
    assert lv[1][..., 0].tolist() == [[3, 5]]          # (1+2+5+6)>>2 = 3, (3+4+7+8)>>2 = 5; odd row/col dropped
    assert lv[2][..., 0].tolist() == [[4]]             # 1 row: pairs, (3+5+3+5)>>2 = 4
    assert lv[0].dtype == np.float32
    assert mipmap_levels(img, normalize=True)[1][0, 0, 0] == np.float32(3) / np.float32(255)


def test_mip_one_pixel_wide_is_averaged_in_pairs():
    col = np.array([10, 21, 30, 45, 99], np.uint8)[:, None, None].repeat(3, axis=2)   # 5 rows, 1 col
    lv = mipmap_levels(col)
    assert [l.shape[:2] for l in lv] == [(5, 1), (2, 1), (1, 1)]
    assert lv[1][:, 0, 0].tolist() == [15, 37] and lv[2][0, 0, 0] == 26


def test_mip_volume_keeps_z():
    vol = RNG.integers(0, 256, (6, 4, 4, 3), dtype=np.uint8)
    lv = mipmap_levels(vol)
    assert len(lv) == 3 and lv[1].shape == (6, 2, 2, 3)


def test_mip_select():
    assert mip_select(0.0, 9) == (0, 1, 0.0)
    lo, hi, t = mip_select(0.5, 9)                     # k = 0.5·8.0001 = 4.00005
    assert (lo, hi) == (4, 5) and t == pytest.approx(0.00005, abs=1e-9)
    assert mip_select(1.0, 9) == (8, 8, 0.0)           # floor(k) = 8 ≥ levels − 2: coarsest alone
    assert mip_select(7.2 / 8.0001, 9) == (8, 8, 0.0)  # floor(k) = 7 = levels − 2: coarsest alone
    assert mip_select(-3, 9) == (0, 1, 0.0)


@needs_tachyon
@pytest.mark.parametrize("shape", [(5, 6), (1, 9), (13, 17)])
def test_coarsest_level_matches_tachyon(tmp_path, shape):
    """With m ≥ 1 Tachyon shows the 1×1 level alone: the whole >>2 chain, odd drops included."""
    tex = RNG.integers(0, 256, shape + (3,), dtype=np.uint8)
    (tmp_path / "t.ppm").write_bytes(ppm_bytes(tex))
    (tmp_path / "s.dat").write_text(
        "BEGIN_SCENE RESOLUTION 4 4 CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 2 "
        "CENTER 0 0 -3 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA "
        "PLANE CENTER 0 0 0 NORMAL 0 0 -1 TEXTURE AMBIENT 1 DIFFUSE 0 SPECULAR 0 OPACITY 1 "
        "COLOR 1 1 1 TEXFUNC 9 t.ppm CENTER 0 0 0 ROTATE 0 0 0 SCALE 100 100 1 "
        "UAXIS 1 0 0 VAXIS 0 1 0 END_SCENE\n")                # m = 0.05·3·100 → clamped to 1
    subprocess.run([TACHYON, "s.dat", "-format", "PPM48", "-o", "o.ppm"], cwd=tmp_path,
                   check=True, capture_output=True, timeout=60)
    out = io.read_ppm(tmp_path / "o.ppm").reshape(-1, 3).astype(np.float64)
    want = mipmap_levels(load_texture_image(tmp_path / "t.ppm"))[-1][0, 0]
    assert np.abs(out / 65535 * 255 - want).max() < 0.01
