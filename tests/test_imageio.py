"""Output images: Tachyon's quantisation (spec §10), every writer, atomic writes.

The strongest checks compare our bytes with files written by the real ``tachyon-nox``
for the same pixels, and read our PNG/BMP/PPM back with Mitsuba's independent readers.
"""
import os
import shutil
import subprocess

import numpy as np
import pytest

from tachyon2mi import imageio as io

TACHYON = shutil.which("tachyon-nox")
RNG = np.random.default_rng(7)
IMG = RNG.random((9, 13, 3)) * 1.2 - 0.1        # values beyond 0..1 on purpose


# --------------------------------------------------------------------------- values


@pytest.mark.parametrize("bits", [8, 16])
def test_quantize_equals_the_float64_formula_at_every_edge(bits):
    """Against trunc(clip(v, 0, 1)·top) worked in float64 with NaN as 0 (spec §10), over
    random values beyond both ends, ±inf, NaN, and each step's float32 neighbours; more
    than one 65536-value chunk, and float32 input, as the renderer hands it over."""
    top = (1 << bits) - 1
    rng = np.random.default_rng(3)
    steps = (np.arange(top + 1, dtype=np.float64) / top).astype(np.float32)
    v = np.concatenate([(rng.random(150_000) * 1.4 - 0.2).astype(np.float32), steps,
                        np.nextafter(steps, np.float32(-1)), np.nextafter(steps, np.float32(2)),
                        np.array([np.nan, np.inf, -np.inf, -0.0], np.float32)])
    w = np.nan_to_num(v.astype(np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    want = np.trunc(np.clip(w, 0.0, 1.0) * top)
    assert np.array_equal(io.quantize(v, bits), want), bits


def test_quantize_truncates_and_clamps():
    v = np.array([-0.5, 0.0, 0.999 / 255, 1 / 255, 0.5, 254.999 / 255, 1.0, 7.0, np.nan])
    assert io.quantize(v).tolist() == [0, 0, 0, 1, 127, 254, 255, 255, 0]
    assert io.quantize(np.array([0.5, 1.0, 65534.5 / 65535]), 16).tolist() == [32767, 65535, 65534]
    assert io.quantize(v).dtype == np.uint8 and io.quantize(v, 16).dtype == np.uint16


def test_normalize_and_gamma():
    img = np.array([[[1.0, 2.0, 3.0], [5.0, 1.0, 1.0]]])
    n = io.postprocess(img, "normalize")
    assert n.min() == 0.0 and n.max() == 1.0 and n[0, 0, 1] == pytest.approx(0.25)
    g = io.postprocess(img, gamma=2.0)       # gamma implies normalize, then v^(1/g)
    assert g[0, 0, 1] == pytest.approx(0.5)
    assert np.all(io.postprocess(np.ones((2, 2, 3)), "normalize") == 0.0)
    c = io.postprocess(img)                   # clamp: untouched until quantisation
    assert np.array_equal(c, img)
    with pytest.raises(ValueError):
        io.postprocess(img, "bogus")


def test_srgb_curve_applied_before_quantising():
    img = np.full((1, 1, 3), 0.5)
    lin = io.encode_image(img, "PPM")
    srgb = io.encode_image(img, "PPM", srgb=True)
    assert lin[-3:] == bytes([127] * 3)
    assert srgb[-3:] == bytes([187] * 3)     # 1.055·0.5^(1/2.4) − 0.055 = 0.7354 → 187


# --------------------------------------------------------------------------- format choice


@pytest.mark.parametrize("path,fmt,bits,want", [
    ("a.png", None, 8, "PNG"), ("a.PPM", None, 8, "PPM"), ("a.ppm", None, 16, "PPM48"),
    ("a.tga", None, 8, "TARGA"), ("a.bmp", None, 8, "BMP"), ("a.exr", None, 8, "EXR"),
    ("a.psd", None, 8, "PSD48"), ("a.rgb", None, 8, "RGB"),
    ("a.png", "targa", 8, "TARGA"), ("x", "Ppm48", 8, "PPM48"), ("x", "ppm", 16, "PPM48"),
])
def test_format_choice(path, fmt, bits, want):
    assert io.format_for(path, fmt, bits).name == want


def test_unknown_format_lists_the_known_ones():
    with pytest.raises(ValueError, match="TARGA.*PPM48.*EXR"):
        io.format_for("a.png", "JPEG2000")
    with pytest.raises(ValueError, match=".png"):
        io.format_for("a.gif")
    with pytest.raises(ValueError):
        io.format_for("a.tga", None, 16)


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("fmt,bits", [("TARGA", 8), ("BMP", 8), ("PPM", 8), ("PPM48", 16),
                                      ("PSD48", 16), ("RGB", 8), ("PNG", 8), ("PNG", 16)])
def test_round_trip(tmp_path, fmt, bits):
    p = str(tmp_path / ("x" + io.FORMATS[fmt].ext))
    assert io.write_image(p, IMG, fmt, bits=bits) == p
    got = io.read_image_any(p)
    assert got.dtype == (np.uint8 if bits == 8 else np.uint16)
    assert np.array_equal(got, io.quantize(IMG, bits))


def test_png_alpha(tmp_path):
    alpha = RNG.random(IMG.shape[:2])
    p = io.write_image(str(tmp_path / "a.png"), IMG, alpha=alpha, bits=16)
    got = io.read_png(p)
    assert got.shape == IMG.shape[:2] + (4,)
    assert np.array_equal(got[..., 3], io.quantize(alpha, 16))
    with pytest.raises(ValueError, match="alpha"):
        io.write_image(str(tmp_path / "a.ppm"), IMG, alpha=alpha)
    assert not os.path.exists(tmp_path / "a.ppm")


def test_ppm_header_with_comments(tmp_path):
    p = tmp_path / "c.ppm"
    p.write_bytes(b"P6\n# a comment\n2 1 # trailing\n255\n" + bytes([1, 2, 3, 4, 5, 6]))
    assert io.read_ppm(p).tolist() == [[[1, 2, 3], [4, 5, 6]]]
    p.write_bytes(b"P3 2 1 1000 0 500 1000 1 2 3")
    got = io.read_ppm(p)
    assert got.dtype == np.uint16 and got.tolist() == [[[0, 500, 1000], [1, 2, 3]]]


# --------------------------------------------------------------------------- independent readers


@pytest.fixture(scope="module")
def mi():
    mitsuba = pytest.importorskip("mitsuba")
    if mitsuba.variant() is None:
        mitsuba.set_variant("scalar_rgb")
    return mitsuba


@pytest.mark.parametrize("fmt,bits", [("PNG", 8), ("PNG", 16), ("BMP", 8), ("PPM", 8)])
def test_mitsuba_reads_our_files(tmp_path, mi, fmt, bits):
    p = io.write_image(str(tmp_path / ("x" + io.FORMATS[fmt].ext)), IMG, fmt, bits=bits)
    assert np.array_equal(np.array(mi.Bitmap(p)), io.quantize(IMG, bits))


def test_exr_keeps_linear_floats_and_alpha(tmp_path, mi):
    alpha = RNG.random(IMG.shape[:2])
    p = io.write_image(str(tmp_path / "x.exr"), IMG, alpha=alpha)
    got = io.read_image_any(p)
    assert got.dtype == np.float32 and got.shape == IMG.shape[:2] + (4,)
    assert np.array_equal(got[..., :3], IMG.astype(np.float32))     # no clamp, no curve
    assert np.array_equal(got[..., 3], alpha.astype(np.float32))


def test_read_png_shapes_and_errors(tmp_path, mi):
    # read_png is libpng through mitsuba.Bitmap: grey keeps one channel, errors are ValueErrors.
    y, x = np.mgrid[0:40, 0:50]
    grey = ((x * 5 + y) % 256).astype(np.uint8)
    p = str(tmp_path / "grey.png")
    mi.Bitmap(grey[..., None]).write(p)
    got = io.read_png(p)
    assert got.shape == (40, 50, 1) and np.array_equal(got[..., 0], grey)
    (tmp_path / "fake.png").write_bytes(b"P6 1 1 255 abc")
    with pytest.raises(ValueError, match="not a PNG"):
        io.read_png(tmp_path / "fake.png")
    (tmp_path / "cut.png").write_bytes(open(p, "rb").read()[:60])
    with pytest.raises(ValueError):
        io.read_png(tmp_path / "cut.png")


@pytest.mark.skipif(TACHYON is None, reason="tachyon-nox is not installed")
def test_bytes_match_tachyons_own_writers(tmp_path):
    scene = tmp_path / "s.dat"
    scene.write_text("BEGIN_SCENE RESOLUTION 7 5 CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 "
                     "RAYDEPTH 4 CENTER 0 0 -3 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA "
                     "BACKGROUND 0.1 0.2 0.3 LIGHT CENTER 2 2 -3 RAD 0.1 COLOR 1 1 1 "
                     "SPHERE CENTER 0.3 0.1 0 RAD 1 TEXTURE AMBIENT 0.2 DIFFUSE 0.8 SPECULAR 0 "
                     "OPACITY 1 COLOR 1 0.5 0.2 TEXFUNC 0 END_SCENE\n")
    ref = {}
    for fmt in ("TARGA", "BMP", "PPM", "PPM48", "PSD48", "RGB"):
        out = tmp_path / fmt
        subprocess.run([TACHYON, str(scene), "-format", fmt, "-o", str(out)], cwd=tmp_path,
                       check=True, capture_output=True, timeout=60)
        ref[fmt] = out.read_bytes()
    p16 = io.read_ppm(tmp_path / "PPM48")
    img = (p16 + 0.5) / 65535                 # a float image that quantises to Tachyon's samples
    assert np.array_equal(io.quantize(img), io.read_ppm(tmp_path / "PPM"))
    for fmt in ("TARGA", "PPM", "PPM48", "PSD48"):
        assert io.encode_image(img, fmt) == ref[fmt], fmt
    # SGI: Tachyon leaves stack garbage in the header's unused fields; compare the rest.
    ours = io.encode_image(img, "RGB")
    assert ours[:24] == ref["RGB"][:24] and ours[512:] == ref["RGB"][512:]
    # BMP: Tachyon's row padding bytes are whatever follows in its buffer; compare the
    # headers and the pixels through the reader.
    assert io.encode_image(img, "BMP")[:54] == ref["BMP"][:54]
    assert np.array_equal(io.read_image_any(tmp_path / "BMP"), io.quantize(img))
    assert np.array_equal(io.read_image_any(tmp_path / "RGB"), io.quantize(img))


# --------------------------------------------------------------------------- atomic writes


def test_failure_leaves_old_file_and_no_temp(tmp_path, monkeypatch):
    p = tmp_path / "out.ppm"
    p.write_bytes(b"old")

    def interrupted(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(io.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        io.write_image(str(p), IMG)
    assert os.listdir(tmp_path) == ["out.ppm"] and p.read_bytes() == b"old"


def test_encoder_failure_leaves_nothing(tmp_path):
    with pytest.raises(ValueError):
        io.write_image(str(tmp_path / "x.png"), np.zeros((4, 4)))   # not (H, W, 3)
    assert os.listdir(tmp_path) == []


def test_refuses_to_overwrite_the_scene(tmp_path):
    scene = tmp_path / "scene.dat"
    scene.write_text("BEGIN_SCENE")
    link = tmp_path / "same.ppm"
    os.symlink(scene, link)
    for target in (scene, link):
        with pytest.raises(ValueError, match="refusing"):
            io.write_image(str(target), IMG, "PPM", protect=str(scene))
    assert scene.read_text() == "BEGIN_SCENE"
    assert io.write_image(str(tmp_path / "ok.ppm"), IMG, protect=str(scene))


def test_written_file_has_ordinary_permissions(tmp_path):
    p = io.write_image(str(tmp_path / "x.tga"), IMG)
    umask = os.umask(0)
    os.umask(umask)
    assert os.stat(p).st_mode & 0o777 == 0o666 & ~umask


def test_integer_images_are_written_as_samples(tmp_path):
    q = io.quantize(IMG)
    p = io.write_image(str(tmp_path / "q.png"), q)
    assert np.array_equal(io.read_png(p), q)
    q16 = io.quantize(IMG, 16)
    assert np.array_equal(io.read_ppm(io.write_image(str(tmp_path / "q.ppm"), q16, "PPM48")), q16)
    with pytest.raises(ValueError, match="16 bits"):
        io.write_image(str(tmp_path / "bad.png"), q16)
    with pytest.raises(ValueError, match="float"):
        io.write_image(str(tmp_path / "bad.png"), q, post="normalize")
    assert sorted(os.listdir(tmp_path)) == ["q.png", "q.ppm"]


@pytest.mark.skipif(TACHYON is None, reason="tachyon-nox is not installed")
@pytest.mark.parametrize("flags,gamma", [(["-normalize"], None), (["-gamma", "2.2"], 2.2)])
def test_normalize_and_gamma_match_tachyon(tmp_path, flags, gamma):
    """Tachyon's 16-bit clamp render, post-processed by us, gives its -normalize/-gamma
    8-bit output (to 1 LSB where the 16-bit input is not exact)."""
    scene = tmp_path / "s.dat"
    scene.write_text("BEGIN_SCENE RESOLUTION 32 24 CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 "
                     "RAYDEPTH 4 CENTER 0 0 -3 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA "
                     "BACKGROUND 0.1 0.2 0.3 LIGHT CENTER 2 2 -3 RAD 0.1 COLOR 1 1 1 "
                     "SPHERE CENTER 0.3 0.1 0 RAD 1 TEXTURE AMBIENT 0.2 DIFFUSE 0.7 SPECULAR 0 "
                     "OPACITY 1 COLOR 1 0.5 0.2 TEXFUNC 0 END_SCENE\n")
    run = dict(cwd=tmp_path, check=True, capture_output=True, timeout=60)
    subprocess.run([TACHYON, str(scene), "-format", "PPM48", "-o", "lin.ppm"], **run)
    subprocess.run([TACHYON, str(scene), *flags, "-format", "PPM", "-o", "post.ppm"], **run)
    lin = (io.read_ppm(tmp_path / "lin.ppm") + 0.5) / 65535
    assert lin.max() < 1.0                       # nothing clipped: the 16-bit file holds the buffer
    ours = io.quantize(io.postprocess(lin, "normalize", gamma)).astype(int)
    d = np.abs(ours - io.read_ppm(tmp_path / "post.ppm"))
    assert d.max() <= 1 and np.count_nonzero(d) <= d.size // 200
