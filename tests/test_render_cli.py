"""The command line with the real renderer, in-process (``tachyon2mi.cli.main``).

Unlike ``test_cli.py`` (which replaces the backend), these tests render small scenes for
real and read the written files back with decoders of their own, checking the values
against ``render()``'s float image quantised as Tachyon does (spec §10: trunc(v·255),
trunc(v·65535) for 16 bits).
"""
from __future__ import annotations

import json
import os
import struct
import subprocess
import zlib

import numpy as np
import pytest

import tachyon2mi
from tachyon2mi.cli import main
from tachyon2mi.options import RenderOptions
from tachyon2mi.render import render

SCENE = """BEGIN_SCENE
RESOLUTION {w} {h}
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING {aa} RAYDEPTH 4
  CENTER 0 0 -4 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA
BACKGROUND 0.1 0.2 0.4
LIGHT CENTER 2 2 -3 RAD 0 COLOR 1 1 1
SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0.2 OPACITY 1
  PHONG PLASTIC 0.5 PHONG_SIZE 20 COLOR 1 0.5 0.2 TEXFUNC 0
PLANE CENTER 0 -1 0 NORMAL 0 1 0 TEXTURE AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1
  COLOR 0.9 0.9 0.9 TEXFUNC 0
END_SCENE
"""
W, H = 40, 30
# the user's own setting, read at collection time (before any render in this process pins it)
_USER_LIBLLVM = os.environ.get("DRJIT_LIBLLVM_PATH")


@pytest.fixture
def scene(tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    p = d / "ball.dat"
    p.write_text(SCENE.format(w=W, h=H, aa=0))
    return p


@pytest.fixture
def aa_scene(tmp_path):
    d = tmp_path / "in"
    d.mkdir(exist_ok=True)
    p = d / "ball_aa.dat"
    p.write_text(SCENE.format(w=W, h=H, aa=4))
    return p


@pytest.fixture(scope="module")
def reference():
    """render()'s float image of the AA-0 scene (what every file must hold)."""
    sc = tachyon2mi.parse_string(SCENE.format(w=W, h=H, aa=0))
    return render(sc, RenderOptions()).image.astype(np.float64)


def q(img, bits=8):
    return np.clip(np.trunc(np.asarray(img, np.float64) * (2 ** bits - 1)), 0, 2 ** bits - 1).astype(np.int64)


def run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


# --------------------------------------------------------------------------- decoders


def read_ppm(path):
    data = open(path, "rb").read()
    fields, pos = [], 0
    while len(fields) < 4:                    # magic, width, height, maxval
        while data[pos:pos + 1].isspace():
            pos += 1
        start = pos
        while not data[pos:pos + 1].isspace():
            pos += 1
        fields.append(data[start:pos])
    pos += 1                                   # exactly one whitespace byte before the samples
    assert fields[0] == b"P6"
    w, h, maxval = (int(x) for x in fields[1:])
    dt = np.dtype(">u2") if maxval > 255 else np.uint8
    return np.frombuffer(data, dt, count=w * h * 3, offset=pos).reshape(h, w, 3).astype(np.int64), maxval


def read_tga(path):
    data = open(path, "rb").read()
    idlen, cmap, kind = data[0], data[1], data[2]
    w, h = struct.unpack("<HH", data[12:16])
    bpp, desc = data[16], data[17]
    assert (cmap, kind, bpp) == (0, 2, 24)
    px = np.frombuffer(data, np.uint8, count=w * h * 3, offset=18 + idlen).reshape(h, w, 3)[..., ::-1]
    if not desc & 0x20:                        # bottom-left origin
        px = px[::-1]
    return px.astype(np.int64)


def read_png(path):
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, ihdr = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    w, h, depth, ctype, _, _, interlace = ihdr
    assert interlace == 0 and ctype in (2, 6)
    ch = 3 if ctype == 2 else 4
    bpp = ch * depth // 8
    stride = w * bpp
    raw = zlib.decompress(idat)
    out = np.zeros((h, stride), np.int64)
    prev = np.zeros(stride, np.int64)
    for y in range(h):
        ft = raw[y * (stride + 1)]
        line = np.frombuffer(raw, np.uint8, count=stride, offset=y * (stride + 1) + 1).astype(np.int64)
        cur = np.zeros(stride, np.int64)
        for i in range(stride):
            a = cur[i - bpp] if i >= bpp else 0
            b = prev[i]
            c = prev[i - bpp] if i >= bpp else 0
            if ft == 0:
                pred = 0
            elif ft == 1:
                pred = a
            elif ft == 2:
                pred = b
            elif ft == 3:
                pred = (a + b) // 2
            else:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
            cur[i] = (line[i] + pred) & 0xFF
        out[y] = cur
        prev = cur
    if depth == 16:
        out = out.reshape(h, w * ch, 2)
        out = out[..., 0] * 256 + out[..., 1]
    return out.reshape(h, w, ch), depth


# --------------------------------------------------------------------------- exit statuses


@pytest.mark.parametrize("argv,words", [
    (["{s}", "-bogusflag"], ["-bogusflag"]),
    (["{s}", "--no-such-option"], ["--no-such-option"]),
    (["{s}", "--spp", "many"], ["--spp"]),
    (["{s}", "-res", "40"], ["-res"]),
    (["{s}", "--variant", "opengl"], ["variant"]),
    ([], ["scene"]),
])
def test_bad_flags_exit_2(capsys, scene, argv, words):
    rc, out, err = run(capsys, *[a.format(s=scene) for a in argv])
    assert rc == 2, err
    assert "error" in err and "--help" in err
    for w in words:
        assert w in err
    assert "Traceback" not in err + out


def test_missing_scene_exit_1(capsys, tmp_path):
    missing = tmp_path / "nope.dat"
    rc, out, err = run(capsys, missing, "-o", tmp_path / "x.png")
    assert rc == 1
    assert "nope.dat" in err and "Traceback" not in err + out
    assert not (tmp_path / "x.png").exists()


def test_unwritable_output_exit_1(capsys, tmp_path, scene):
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    rc, out, err = run(capsys, scene, "-o", blocker / "x.png")       # parent is a file
    assert rc == 1, err
    assert "cannot write" in err and "Traceback" not in err + out
    rc, out, err = run(capsys, scene, "-o", tmp_path / "missing_dir" / "x.png")
    assert rc == 1 and "Traceback" not in err + out


# --------------------------------------------------------------------------- Tachyon is never called


def test_renders_without_tachyon_on_path(capsys, tmp_path, scene, monkeypatch, reference):
    empty = tmp_path / "emptybin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    calls = []
    real_popen = subprocess.Popen

    def spy(args, *a, **kw):
        calls.append(args)
        return real_popen(args, *a, **kw)

    monkeypatch.setattr(subprocess, "Popen", spy)
    out = tmp_path / "o.ppm"
    rc, _, err = run(capsys, scene, "-o", out)
    assert rc == 0, err
    assert not any("tachyon" in str(c).lower() and "tachyon2mi" not in str(c) for c in calls), calls
    img, maxval = read_ppm(out)
    assert maxval == 255 and (img == q(reference)).all()


def test_fresh_process_without_tachyon_on_path(tmp_path, scene, reference, cli_env):
    """The same in a new process, so that the libLLVM search and Mitsuba's start-up
    also run with an empty PATH (in-process, and through the render server)."""
    import sys
    empty = tmp_path / "emptybin"
    empty.mkdir()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {k: v for k, v in os.environ.items() if k not in ("PATH", "PYTHONPATH", "DRJIT_LIBLLVM_PATH")}
    env.update(PATH=str(empty), PYTHONPATH=root, TACHYON2MI_SERVER=cli_env["TACHYON2MI_SERVER"])
    if _USER_LIBLLVM:
        env["DRJIT_LIBLLVM_PATH"] = _USER_LIBLLVM
    out = tmp_path / "fresh.ppm"
    p = subprocess.run([sys.executable, "-m", "tachyon2mi", str(scene), "-o", str(out)],
                       env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    img, _ = read_ppm(out)
    assert (img == q(reference)).all()


# --------------------------------------------------------------------------- formats


@pytest.mark.parametrize("name,extra,reader,bits", [
    ("o.png", [], "png", 8),
    ("o.ppm", [], "ppm", 8),
    ("o.ppm", ["-format", "PPM48"], "ppm", 16),
    ("o.img", ["-format", "PPM48"], "ppm", 16),
    ("o.tga", [], "tga", 8),
    ("o.dat_out", ["-format", "TARGA"], "tga", 8),
    ("o.out", ["-format", "PNG"], "png", 8),
])
def test_output_formats_hold_the_render(capsys, tmp_path, scene, reference, name, extra, reader, bits):
    out = tmp_path / name
    rc, _, err = run(capsys, scene, "-o", out, *extra)
    assert rc == 0, err
    if reader == "ppm":
        img, maxval = read_ppm(out)
        assert maxval == 2 ** bits - 1
    elif reader == "tga":
        img = read_tga(out)
    else:
        img, depth = read_png(out)
        assert depth == bits
        img = img[..., :3]
    want = q(reference, bits)
    assert img.shape == (H, W, 3)
    d = int(np.abs(img - want).max())
    print(f"\n{name} {extra}: max |file - trunc(v*{2 ** bits - 1})| = {d}")
    assert d == 0


def _exr(capsys, tmp_path, scene):
    import mitsuba as mi
    out = tmp_path / "o.exr"
    rc, _, err = run(capsys, scene, "-o", out, "--alpha")
    assert rc == 0, err
    return np.array(mi.Bitmap(str(out)), dtype=np.float64), err


def test_exr_holds_the_float_render(capsys, tmp_path, scene, reference):
    arr, _ = _exr(capsys, tmp_path, scene)
    assert arr.shape[:2] == (H, W)
    d = float(np.abs(arr[..., :3] - reference).max())
    print(f"\nexr: max |file - render()| = {d:.3g}, channels {arr.shape[2]}")
    assert d <= 1e-6


def _coverage(reference):
    """Pixels whose primary ray hits something: in this scene exactly those whose colour is
    not the background's (the sphere and the plane never shade to the sky colour)."""
    bg = q(np.array([0.1, 0.2, 0.4]))
    return (q(reference) != bg).any(axis=2)


def test_exr_alpha_channel_is_coverage(capsys, tmp_path, scene, reference):
    arr, err = _exr(capsys, tmp_path, scene)
    assert arr.shape[2] == 4, f"--alpha wrote {arr.shape[2]} channels; stderr: {err.strip()}"
    a = arr[..., 3]
    cov = _coverage(reference)
    assert set(np.unique(a)) <= {0.0, 1.0}
    assert ((a == 1.0) == cov).all()
    assert a[0].max() == 0.0 and a[-1].min() == 1.0     # sky above the horizon, floor below


def test_png_alpha_channel_is_coverage(capsys, tmp_path, scene, reference):
    out = tmp_path / "a.png"
    rc, _, err = run(capsys, scene, "-o", out, "--alpha")
    assert rc == 0, err
    img, depth = read_png(out)
    assert depth == 8 and img.shape == (H, W, 4)
    assert (img[..., :3] == q(reference)).all()
    assert set(np.unique(img[..., 3])) <= {0, 255}
    assert ((img[..., 3] == 255) == _coverage(reference)).all()


# --------------------------------------------------------------------------- seeds


def test_seed_changes_antialiasing_only(capsys, tmp_path, scene, aa_scene):
    def go(sc, seed, name):
        out = tmp_path / name
        rc, _, err = run(capsys, sc, "-o", out, "-format", "PPM48", "--seed", seed)
        assert rc == 0, err
        return read_ppm(out)[0]

    a1, a1b, a2 = go(aa_scene, 1, "a1.ppm"), go(aa_scene, 1, "a1b.ppm"), go(aa_scene, 2, "a2.ppm")
    assert (a1 == a1b).all(), "same seed, different AA image"
    changed = int((a1 != a2).any(axis=2).sum())
    with capsys.disabled():
        print(f"\nAA 4: seed 1 vs 2 differ in {changed} of {W * H} px")
    assert changed > 0
    n1, n2 = go(scene, 1, "n1.ppm"), go(scene, 7, "n2.ppm")
    assert (n1 == n2).all(), "1 spp must not depend on the seed"


# --------------------------------------------------------------------------- files


def test_atomic_write_leaves_only_the_output(capsys, tmp_path, scene):
    outdir = tmp_path / "out"
    outdir.mkdir()
    rc, _, err = run(capsys, scene, "-o", outdir / "r.png")
    assert rc == 0, err
    assert sorted(os.listdir(outdir)) == ["r.png"]
    assert sorted(os.listdir(scene.parent)) == [scene.name]


def test_failed_write_leaves_nothing(capsys, tmp_path, scene, monkeypatch):
    outdir = tmp_path / "out"
    outdir.mkdir()

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device", str(dst))

    monkeypatch.setattr(os, "replace", broken_replace)
    rc, out, err = run(capsys, scene, "-o", outdir / "r.png")
    assert rc == 1, err
    assert "Traceback" not in out + err
    assert os.listdir(outdir) == [], os.listdir(outdir)


def test_never_writes_over_the_input(capsys, tmp_path, scene):
    before = scene.read_bytes()
    rc, _, err = run(capsys, scene, "-o", scene, "-format", "PPM")
    assert rc != 0 and "Traceback" not in err
    link = tmp_path / "alias.ppm"
    link.symlink_to(scene)
    rc, _, err = run(capsys, scene, "-o", link)
    assert rc != 0 and "Traceback" not in err
    assert scene.read_bytes() == before
    assert sorted(os.listdir(scene.parent)) == [scene.name]


def test_default_output_is_scene_name_png_in_cwd(capsys, tmp_path, scene, monkeypatch, reference):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    rc, _, err = run(capsys, scene)
    assert rc == 0, err
    assert os.listdir(cwd) == ["ball.png"]
    img, depth = read_png(cwd / "ball.png")
    assert depth == 8 and (img[..., :3] == q(reference)).all()
    assert sorted(os.listdir(scene.parent)) == [scene.name]


# --------------------------------------------------------------------------- --stats

STATS_KEYS = {"parse_s", "compile_s", "render_s", "kernel_s", "write_s", "spp", "variant",
              "shapes", "primitives", "kernel_cache"}


def test_stats_is_one_json_line_on_stderr(capsys, tmp_path, scene):
    rc, out, err = run(capsys, scene, "-o", tmp_path / "s.png", "--stats")
    assert rc == 0, err
    lines = [l for l in err.splitlines() if l.strip().startswith("{")]
    assert len(lines) == 1, err
    stats = json.loads(lines[0])
    assert STATS_KEYS <= set(stats), STATS_KEYS - set(stats)
    assert stats["spp"] == 1 and stats["primitives"] >= 1
    assert all(stats[k] >= 0 for k in ("parse_s", "compile_s", "render_s", "kernel_s", "write_s"))
    assert "{" not in out
