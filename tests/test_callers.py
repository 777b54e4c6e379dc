"""What callers written against Tachyon (Sage, VMD) read from the program: compat mode's
stdout and exit status, quiet stderr under our own name, output names without an
extension, writing through devices and FIFOs, JPEG, ``--variant auto``, the Sage
launcher (docs/callers.md)."""
from __future__ import annotations

import os
import re
import stat
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tachyon2mi import cli, compat, imageio
from tachyon2mi import sage as sage_mod

REPO = Path(__file__).resolve().parent.parent
SCENE = REPO / "scenes" / "two_spheres.dat"
SMALL = ("BEGIN_SCENE RESOLUTION 24 16 CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 2 "
         "CENTER 0 0 -4 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA LIGHT CENTER 2 2 -3 RAD 0 COLOR 1 1 1 "
         "SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 "
         "COLOR 1 0.5 0.2 TEXFUNC 0 END_SCENE")          # no final newline, as Sage writes


@pytest.fixture
def fake_backend(monkeypatch):
    def render(scene, opts, **kw):
        w, h = scene.resolution
        img = np.linspace(0, 1, h * w * 3, dtype=np.float32).reshape(h, w, 3)
        return SimpleNamespace(image=img, alpha=None, stats={"compile_s": 0.5, "render_s": 0.25})
    monkeypatch.setattr(cli, "_backend", lambda: (render, imageio.write_image))


def run(capsys, *argv, prog="tachyon2mi"):
    rc = cli.main([str(a) for a in argv], prog=prog)
    out, err = capsys.readouterr()
    return rc, out, err


def launcher(tmp_path, name="tachyon") -> Path:
    """An executable named ``name`` running this checkout's CLI, as an installed script."""
    p = tmp_path / name
    p.write_text(f"#!{sys.executable}\nimport sys\nsys.path.insert(0, {str(REPO)!r})\n"
                 "from tachyon2mi.client import main\nsys.exit(main())\n")
    p.chmod(0o755)
    return p


# --------------------------------------------------------------------------- the mode


@pytest.mark.parametrize("prog, argv, env, want", [
    ("tachyon", [], {}, True), ("/usr/bin/tachyon", ["a.dat"], {}, True),
    ("tachyon.exe", [], {}, True), ("tachyon2mi", ["a.dat"], {}, False),
    ("tachyon-nox", [], {}, False), ("tachyon2mi", ["--tachyon-compat"], {}, True),
    ("tachyon2mi", [], {"TACHYON2MI_COMPAT": "1"}, True),
    ("tachyon2mi", [], {"TACHYON2MI_COMPAT": "0"}, False)])
def test_when_compat_mode_applies(prog, argv, env, want):
    assert compat.wanted(prog, argv, env) is want


def test_no_arguments_prints_banner_and_usage_as_sage_reads_them(capsys):
    rc, out, err = run(capsys, prog="tachyon")
    assert rc == 255 and err == ""
    first = out.splitlines()[0]
    assert re.search(r"Version ([\d.]*)", first).group(1) == "0.99"      # Sage's version()
    assert first.startswith("Tachyon Parallel/Multiprocessor Ray Tracer")
    assert "tachyon modelfile [options]" in out                            # Sage's usage()
    assert "\n\nModel file formats supported:\n  filename.dat " in out


@pytest.mark.parametrize("flag, want", [("-version", "0.99\n"), ("-banner", compat.BANNER)])
def test_single_dash_information(capsys, flag, want):
    rc, out, err = run(capsys, flag, prog="tachyon")
    assert (rc, out, err) == (0, want, "")


def test_single_dash_help(capsys):
    rc, out, err = run(capsys, "-help", prog="tachyon")
    assert rc == 0 and err == "" and "modelfile [options]" in out and "-aasamples" in out


def test_render_reports_on_stdout_only(capsys, tmp_path, fake_backend):
    scene = tmp_path / "s.dat"
    scene.write_text(SMALL)
    out_file = tmp_path / "noext"                    # Sage's tmp_filename(): no extension
    rc, out, err = run(capsys, scene, "-o", out_file, prog="tachyon")
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert lines[0].startswith("Tachyon Parallel/Multiprocessor Ray Tracer   Version 0.99")
    assert "Scene contains 2 objects." in lines               # one sphere, one point light
    assert re.search(r"^Scene Parsing Time: +\d+\.\d{4} seconds$", out, re.M)
    assert "Preprocessing Time:     0.5000 seconds" in lines
    assert "  Ray Tracing Time:     0.2500 seconds" in lines
    assert re.search(r"^    Image I/O Time: +\d+\.\d{4} seconds$", out, re.M)
    assert out_file.read_bytes()[2] == 2 and imageio._read_tga(out_file).shape == (16, 24, 3)


def test_default_output_is_tachyons_outfile(capsys, tmp_path, fake_backend, monkeypatch):
    scene = tmp_path / "s.dat"
    scene.write_text(SMALL)
    monkeypatch.chdir(tmp_path)
    assert run(capsys, scene, prog="tachyon")[0] == 0
    assert run(capsys, scene, "-format", "PPM", prog="tachyon")[0] == 0
    assert (tmp_path / "outfile.tga").exists() and (tmp_path / "outfile.ppm").exists()


def test_parse_error_aborts_on_stdout_with_status_0(capsys, tmp_path, fake_backend):
    scene = tmp_path / "bad.dat"
    scene.write_text("BEGIN_SCENE\n RESOLUTION 10 10\n FOO bar\nEND_SCENE\n")
    rc, out, err = run(capsys, scene, "-o", tmp_path / "x.tga", prog="tachyon")
    assert rc == 0 and err == ""
    assert out.rstrip().endswith("Aborting render.")                     # Sage's test
    assert f"{scene}:3:2: error:" in out and "syntax error" in out
    assert not (tmp_path / "x.tga").exists()
    rc, out, err = run(capsys, tmp_path / "none.dat", prog="tachyon")
    assert (rc, err) == (0, "") and "nonexistent input file" in out and "Aborting render." in out


def test_own_name_keeps_exit_1_and_file_line_col(capsys, tmp_path):
    scene = tmp_path / "bad.dat"
    scene.write_text("BEGIN_SCENE\n RESOLUTION 10 10\n FOO bar\nEND_SCENE\n")
    rc, out, err = run(capsys, scene, "-o", tmp_path / "x.tga")
    assert rc == 1 and out == "" and f"{scene}:3:2: error:" in err


def test_verbose_counts_match_tachyon(capsys, examples_dir, tachyon_nox, tmp_path, fake_backend,
                                      monkeypatch):
    """+V: ``Scene contains N objects.`` and ``... K non-gridded objects`` as tachyon-nox
    prints them (parsed here; the renderer is replaced)."""
    monkeypatch.chdir(examples_dir)
    for name in ("2balls", "balls", "dna", "teapot", "lattice"):
        ref = subprocess.run([tachyon_nox, "+V", f"{name}.dat", "-res", "8", "8", "-o",
                              str(tmp_path / "r.tga")], capture_output=True, text=True).stdout
        rc, out, err = run(capsys, "+V", f"{name}.dat", "-res", "8", "8", "-o",
                           tmp_path / "o.tga", prog="tachyon")
        want = re.findall(r"^Scene contains .*$", ref, re.M)[:2]
        assert rc == 0 and re.findall(r"^Scene contains .*$", out, re.M) == want, name


@pytest.mark.parametrize("spheres", [14, 15])
def test_verbose_grid_line_starts_above_boundthresh(capsys, tachyon_nox, tmp_path, fake_backend,
                                                    spheres):
    """SMALL plus 14 spheres is 16 objects: no grid, no line; plus 15 is 17: the line
    (both as tachyon-nox prints them)."""
    body = "".join(f"SPHERE CENTER {0.3 * i - 2} 0 0 RAD 0.1 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 "
                   "SPECULAR 0 OPACITY 1 COLOR 1 0.5 0.2 TEXFUNC 0\n" for i in range(spheres))
    scene = tmp_path / "g.dat"
    scene.write_text(SMALL.replace("SPHERE", body + "SPHERE", 1))
    ref = subprocess.run([tachyon_nox, "+V", str(scene), "-o", str(tmp_path / "r.tga")],
                         capture_output=True, text=True).stdout
    rc, out, _ = run(capsys, "+V", scene, "-o", tmp_path / "o.tga", prog="tachyon")
    assert rc == 0
    assert re.findall(r"^Scene contains .*$", out, re.M) == re.findall(r"^Scene contains .*$",
                                                                       ref, re.M)[:2]


# --------------------------------------------------------------------------- own name: quiet


def test_own_name_is_quiet_on_a_pipe(capsys, tmp_path, fake_backend):
    scene = tmp_path / "s.dat"
    scene.write_text(SMALL)                                   # no final newline
    rc, out, err = run(capsys, scene, "-o", tmp_path / "x.png")
    assert (rc, out, err) == (0, "", "")
    rc, out, err = run(capsys, scene, "-o", tmp_path / "x.png", "+V")
    assert rc == 0 and "does not end with a newline" in err and " -> " in err
    rc, out, err = run(capsys, "--check", scene)
    assert rc == 0 and "does not end with a newline" in err     # --check still tells it
    assert "no_final_newline" in out


# --------------------------------------------------------------------------- output names


@pytest.mark.parametrize("prog", ["tachyon2mi", "tachyon"])
@pytest.mark.parametrize("name, fmt, magic", [
    ("noext", None, b"\x00\x00\x02"), ("x.dat.out", None, b"\x00\x00\x02"),
    ("noext", "PPM", b"P6"), ("x.jpg", None, b"\xff\xd8"), ("y", "JPEG", b"\xff\xd8"),
    ("x.png", None, b"\x89PNG")])
def test_output_names_without_a_known_extension(capsys, tmp_path, fake_backend, prog, name, fmt,
                                                magic):
    scene = tmp_path / "s.dat"
    scene.write_text(SMALL)
    extra = ["-format", fmt] if fmt else []
    rc, _, err = run(capsys, scene, "-o", tmp_path / name, *extra, prog=prog)
    assert rc == 0 and err == ""
    assert (tmp_path / name).read_bytes().startswith(magic)


def test_jpeg_is_tachyons_quality_and_decodes_close(tmp_path):
    img = np.linspace(0, 1, 32 * 48 * 3).reshape(32, 48, 3)
    data = imageio.encode_image(img, "JPEG")
    i = data.find(b"\xff\xdb")
    # libjpeg's luminance table at quality 95, as read from a tachyon-nox JPEG
    assert list(data[i + 5:i + 13]) == [2, 1, 1, 1, 1, 1, 2, 1]
    p = tmp_path / "x.jpg"
    p.write_bytes(data)
    back = imageio.read_image_any(p).astype(float)
    want = imageio.quantize(img, 8).astype(float)
    assert np.abs(back - want).mean() < 1.5                       # lossy, but close


# --------------------------------------------------------------------------- write-through


IMG = np.full((4, 6, 3), 0.5)


def test_fifo_is_written_through(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    imageio.write_image(fifo, IMG, "PPM")
    reader.join(30)
    assert got and got[0] == imageio.encode_image(IMG, "PPM")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)                     # still a FIFO
    assert [p.name for p in tmp_path.iterdir()] == ["pipe"]          # no temporary left


def test_device_node_is_written_through_not_replaced(tmp_path, capsys, fake_backend):
    dev = tmp_path / "null"
    try:
        os.mknod(dev, 0o666 | stat.S_IFCHR, os.makedev(1, 3))      # a copy of /dev/null
    except (PermissionError, OSError) as e:
        pytest.skip(f"cannot make a device node here ({e}); needs root")
    scene = tmp_path / "s.dat"
    scene.write_text(SMALL)
    for prog in ("tachyon2mi", "tachyon"):
        assert run(capsys, scene, "-o", dev, "-format", "PNG", prog=prog)[0] == 0
        assert run(capsys, scene, "-o", dev, prog=prog)[0] == 0     # os.devnull, as Sage passes
        st = os.stat(dev)
        assert stat.S_ISCHR(st.st_mode) and st.st_rdev == os.makedev(1, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["null", "s.dat"]


# --------------------------------------------------------------------------- real processes


def test_vmd_command_through_a_tachyon_link(tmp_path):
    """VMD runs ``tachyon -aasamples 12 scene.dat -format TARGA -o scene.tga``; here
    through a symbolic link named tachyon, with the real renderer."""
    target = launcher(tmp_path, "tachyon2mi-launcher")
    link = tmp_path / "bin" / "tachyon"
    link.parent.mkdir()
    link.symlink_to(target)
    (tmp_path / "scene.dat").write_text(SMALL)
    r = subprocess.run([str(link), "-aasamples", "12", "scene.dat", "-format", "TARGA", "-o",
                        "scene.tga"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert "Scene contains 2 objects." in r.stdout
    img = imageio._read_tga(tmp_path / "scene.tga")
    assert img.shape == (16, 24, 3) and img.max() > 0


def test_sage_launcher_comes_before_passagemaths_binary(tmp_path):
    """The mechanism of --install-sage, on a stand-in site folder: a ``sage_wheels/bin``
    that holds passagemath's tachyon, then our portion placed ahead of it by the .pth."""
    site = tmp_path / "site"
    theirs = site / "sage_wheels" / "bin" / "tachyon"
    theirs.parent.mkdir(parents=True)
    theirs.write_text("#!/bin/sh\n")
    theirs.chmod(0o755)
    ours = sage_mod.install(str(site), python=sys.executable)
    ask = ("import site, sys, os, shutil; site.addsitedir(sys.argv[1]); import sage_wheels; "
           "print(shutil.which('tachyon', path=os.pathsep.join(os.path.join(p, 'bin') "
           "for p in sage_wheels.__path__)))")          # Sage's Executable.absolute_filename
    found = lambda: subprocess.run([sys.executable, "-c", ask, str(site)], capture_output=True,
                                   text=True, check=True).stdout.strip()
    assert found() == ours
    r = subprocess.run([ours], capture_output=True, text=True, env={**os.environ,
                       "PYTHONPATH": str(REPO)})
    assert r.returncode == 255 and "modelfile [options]" in r.stdout and r.stderr == ""
    assert sage_mod.uninstall(str(site)) and found() == str(theirs)
    assert sorted(p.name for p in site.iterdir()) == ["sage_wheels"]


@pytest.mark.parametrize("mode", ["off", "on"])
def test_sage_launcher_starts_without_site_and_still_renders(tmp_path, mode):
    """The launcher runs Python with -S (no site: its .pth files cost more than the client)
    and finds the package where the installer found it, with no $PYTHONPATH; rendering
    in-process then imports site itself (Mitsuba lives in site-packages)."""
    ours = Path(sage_mod.install(str(tmp_path / "site"), python=sys.executable))
    assert ours.read_text().splitlines()[0] == f"#!{sys.executable} -S"
    (tmp_path / "s.dat").write_text(SMALL)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["TACHYON2MI_SERVER"] = mode
    r = subprocess.run([str(ours), "s.dat", "-format", "PPM", "-o", "s.ppm"], cwd=tmp_path,
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert "Scene contains 2 objects." in r.stdout
    assert imageio.read_ppm(tmp_path / "s.ppm").shape[:2] == (16, 24)
    if mode == "off":       # the package no longer where the installer found it: site finds it
        ours.write_text(ours.read_text().replace(repr(sage_mod.PARENT), repr(str(tmp_path / "gone"))))
        user = tmp_path / "user"        # a user site whose .pth holds the package's folder
        pth = user / "lib" / f"python{sys.version_info[0]}.{sys.version_info[1]}" / "site-packages"
        pth.mkdir(parents=True)
        (pth / "t2mi.pth").write_text(str(REPO) + "\n")
        r = subprocess.run([str(ours), "s.dat", "-format", "PPM", "-o", "t.ppm"], cwd=tmp_path,
                           capture_output=True, text=True, env={**env, "PYTHONUSERBASE": str(user)},
                           timeout=600)
        assert r.returncode == 0 and r.stderr == "", r.stderr
        assert imageio.read_ppm(tmp_path / "t.ppm").shape[:2] == (16, 24)


# --------------------------------------------------------------------------- variant


def test_auto_means_the_cpu_even_where_cuda_works(monkeypatch):
    from tachyon2mi import render
    assert render.CUDA_VERIFIED is False
    monkeypatch.setattr(render, "_cuda_works", lambda: True)
    assert render.select_variant("auto") == "llvm_ad_rgb"
