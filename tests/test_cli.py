"""The command line, run in-process with ``main([...])`` (and a few real subprocesses)."""
from __future__ import annotations

import json

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from tachyon2mi import cli
from tachyon2mi.errors import SceneError

REPO = Path(__file__).resolve().parent.parent
SCENE = REPO / "scenes" / "two_spheres.dat"

# Every option of Tachyon 0.99b6's command line (spec §1), spelled as Tachyon spells it.
TACHYON_FLAGS = """+V -V -raydepth -numthreads -nobounding -boundthresh -fullshade -mediumshade
-lowshade -lowestshade -rescale_lights -auto_skylight -add_skylight -skylight_samples
-shade_phong -shade_blinn -shade_blinn_fast -shade_nullphong -trans_orig -trans_raster3d
-trans_vmd -trans_max_surfaces -shadow_filter_on -shadow_filter_off -fog_normal -fog_radial
-fog_vmd -normalfixup -aasamples -res -o -format -clamp -normalize -gamma -camfile -nosave
-spaceball -spaceballport -cropoutput -cropoutputauto""".split()


@pytest.fixture
def fake_backend(monkeypatch):
    """Replace the renderer by one that returns a grey image and records its calls."""
    calls = []

    def render(scene, opts, **kw):
        calls.append((scene, opts))
        w, h = scene.resolution
        return SimpleNamespace(image=np.full((h, w, 3), 0.5, np.float32), alpha=None,
                               stats={"spp": 1})

    from tachyon2mi.imageio import write_image
    monkeypatch.setattr(cli, "_backend", lambda: (render, write_image))
    return calls


def run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


# --------------------------------------------------------------------------- usage errors


def test_every_tachyon_flag_is_known():
    assert [f for f in TACHYON_FLAGS if f not in cli.BY_NAME] == []


@pytest.mark.parametrize("argv, words", [
    (["-aasample", "12", "x.dat"], "unknown option '-aasample' (did you mean -aasamples?)"),
    (["-RES", "10", "10", "x.dat"], "unknown option '-RES'"),           # case-sensitive
    (["--res", "10", "10", "x.dat"], "(did you mean -res?)"),
    (["-spp", "4", "x.dat"], "(did you mean --spp?)"),
    (["x.dat", "-res", "10"], "-res needs X Y"),
    (["x.dat", "-aasamples", "many"], "-aasamples: expected an integer"),
    (["x.dat", "-aasamples", "-1"], "must be >= 0"),
    (["x.dat", "-normalfixup", "on"], "must be one of off, flip, guess"),
    (["x.dat", "-gamma", "0"], "-gamma: must be > 0"),
    (["x.dat", "--spp", "0"], "--spp: must be >= 1"),
    (["x.dat", "--variant", "cuda"], "--variant: must be one of"),
    (["x.dat", "--bvh", "best"], "--bvh: must be one of auto, high, fast"),
    (["x.dat", "--max-memory", "lots"], "not a size"),
    (["x.dat", "-o", "-res"], "-o needs PATH"),
    (["x.dat", "--check=yes"], "does not take '=value'"),
    ([], "no scene file given"),
    (["x.dat", "-cropoutput", "10", "10", "0", "0"], "-cropoutput is not supported yet"),
    (["x.dat", "-cropoutputauto"], "not supported yet"),
    (["x.dat", "-spaceball"], "-spaceball is not supported"),
    (["x.dat", "-spaceballport", "/dev/ttyS0"], "not supported"),
    (["a.dat", "b.dat", "-o", "one.png"], "several scenes need an output folder"),
])
def test_usage_errors_exit_2(capsys, argv, words):
    rc, out, err = run(capsys, *argv)
    assert rc == 2
    assert words in err and "--help" in err


def test_help_and_version(capsys):
    rc, out, _ = run(capsys, "--help")
    assert rc == 0
    for o in cli.OPTIONS:
        assert o.names[0] in out
    assert "no effect" in out and "-boundthresh" in out
    assert "[not supported yet]" in out
    rc, out, _ = run(capsys, "--version")
    assert rc == 0 and out.startswith("tachyon2mi ") and "CPU backend:" in out


# --------------------------------------------------------------------------- parsing into options


def test_vmd_command_line_order():
    """VMD's default: tachyon -aasamples 12 scene.dat -format TARGA -o scene.tga"""
    args = cli.parse_args("-aasamples 12 scene.dat -format TARGA -o scene.tga".split())
    assert args.scenes == ["scene.dat"]
    assert cli.overrides_from(args).aasamples == 12
    spec = cli.output_spec_from(args)
    assert (spec.fmt, spec.target, spec.bits) == ("TARGA", "scene.tga", 8)
    assert cli.output_paths(args.scenes, spec) == ["scene.tga"]


def test_flags_reach_overrides_and_render_options():
    args = cli.parse_args(
        "s.dat -res 320 200 -raydepth 3 -mediumshade -rescale_lights 0.5 -auto_skylight 0.6 "
        "-skylight_samples 32 -shade_phong -trans_vmd -trans_raster3d -trans_max_surfaces 4 "
        "-shadow_filter_off -fog_vmd -normalfixup flip -numthreads 3 --spp=16 --seed 7 "
        "--variant llvm_ad_rgb --max-memory 2G --no-progress --volume physical --bvh high".split())
    ov = cli.overrides_from(args)
    assert ov.res == (320, 200) and ov.raydepth == 3 and ov.shader_mode == "medium"
    assert ov.rescale_lights == 0.5 and ov.auto_skylight == 0.6 and ov.skylight_samples == 32
    assert ov.highlight == "phong" and ov.trans == ("vmd", "raster3d") and ov.trans_max_surfaces == 4
    assert ov.shadow_filter is False and ov.fog_vmd is True and ov.normal_fixup == "flip"
    o = cli.render_options_from(args)
    assert (o.spp, o.seed, o.variant, o.threads, o.max_memory, o.progress, o.volume, o.bvh) == \
        (16, 7, "llvm_ad_rgb", 3, 2 << 30, "off", "physical", "high")


@pytest.mark.parametrize("argv, post, gamma, fmt, bits", [
    ([], "clamp", None, None, 8),
    (["-normalize"], "normalize", None, None, 8),
    (["-gamma", "2.2"], "normalize", 2.2, None, 8),
    (["-format", "ppm48"], "clamp", None, "PPM48", 16),
    (["-format", "tga"], "clamp", None, "TARGA", 8),
])
def test_output_spec(argv, post, gamma, fmt, bits):
    spec = cli.output_spec_from(cli.parse_args(["s.dat", *argv]))
    assert (spec.post, spec.gamma, spec.fmt, spec.bits) == (post, gamma, fmt, bits)


def test_unknown_format_falls_back_to_targa_loudly():
    args = cli.parse_args(["s.dat", "-format", "PNGG"])
    assert cli.output_spec_from(args).fmt == "TARGA"
    assert "did you mean PNG" in args.notes[0]


def test_negative_numbers_are_values():
    assert cli.parse_args(["s.dat", "-rescale_lights", "-0.5"]).get("rescale_lights") == -0.5


def test_readme_documents_every_option():
    # the README, or a page of docs/ that it links to (docs/callers.md: compat and Sage)
    readme = (REPO / "README.md").read_text() + "".join(
        p.read_text() for p in sorted((REPO / "docs").glob("*.md")))
    assert [n for o in cli.OPTIONS for n in o.names if f"`{n}" not in readme] == []


def test_alpha_needs_an_alpha_format(capsys, tmp_path, fake_backend):
    rc, _, err = run(capsys, SCENE, "--alpha", "-format", "TARGA", "-o", tmp_path / "x.tga")
    assert rc == 2 and "TARGA has no alpha channel" in err and fake_backend == []


def test_existing_folder_as_output(capsys, tmp_path, fake_backend):
    rc, _, err = run(capsys, SCENE, "-o", tmp_path, "-V")
    assert rc == 0 and (tmp_path / "two_spheres.png").is_file()
    assert err == ""                    # -V: quiet
    rc, _, err = run(capsys, SCENE, "-o", tmp_path, "+V")
    assert "two_spheres.png" in err and "CPU backend" in err


def test_output_paths(tmp_path):
    spec = cli.output_spec_from(cli.parse_args(["a.dat", "-o", f"{tmp_path}/"]))
    assert cli.output_paths(["x/a.dat", "b.dat"], spec) == [str(tmp_path / "a.png"),
                                                          str(tmp_path / "b.png")]
    spec = cli.output_spec_from(cli.parse_args(["a.dat", "-format", "BMP"]))
    assert cli.output_paths(["dir/a.dat"], spec) == ["a.bmp"]


# --------------------------------------------------------------------------- scene errors


def test_missing_file_exit_1(capsys, tmp_path):
    rc, out, err = run(capsys, tmp_path / "nope.dat", "--check")
    assert rc == 1
    assert f"{tmp_path / 'nope.dat'}: error: cannot open" in err and "No such file" in err


def test_missing_file_render_path_exit_1(capsys, tmp_path, fake_backend):
    rc, _, err = run(capsys, tmp_path / "nope.dat", "-o", tmp_path / "x.png")
    assert rc == 1 and "cannot open" in err and fake_backend == []


def test_syntax_error_is_formatted(capsys, tmp_path):
    bad = tmp_path / "bad.dat"
    bad.write_text("BEGIN_SCENE\nRESOLUTION 8 8\nSPHERE CENTER 0 0 zero RAD 1 t\nEND_SCENE\n")
    rc, _, err = run(capsys, bad, "--check")
    assert rc == 1 and f"{bad}:3:" in err and "error:" in err


def test_unwritable_output_exit_1(capsys, tmp_path, fake_backend):
    rc, _, err = run(capsys, SCENE, "-o", tmp_path / "no" / "such" / "x.png")
    assert rc == 1 and "folder does not exist" in err
    rc, _, err = run(capsys, SCENE, "-o", "/etc/passwd/x.png")
    assert rc == 1 and "cannot write" in err
    assert fake_backend == []          # refused before rendering


def test_never_overwrites_the_input(capsys, tmp_path, fake_backend):
    scene = tmp_path / "s.dat"
    scene.write_bytes(SCENE.read_bytes())
    rc, _, err = run(capsys, scene, "-format", "PNG", "-o", scene)
    assert rc == 2 and "is the input scene" in err
    assert scene.read_bytes() == SCENE.read_bytes()


def test_scene_error_from_the_renderer(capsys, tmp_path, monkeypatch):
    def render(scene, opts, **kw):
        raise SceneError("FOG OFF is not supported yet", file=scene.path)
    monkeypatch.setattr(cli, "_backend", lambda: (render, None))
    rc, _, err = run(capsys, SCENE, "-o", tmp_path / "x.png")
    assert rc == 1 and "error: FOG OFF is not supported yet" in err
    assert not (tmp_path / "x.png").exists()


def test_internal_error_has_no_traceback(capsys, tmp_path, monkeypatch):
    def render(scene, opts, **kw):
        raise RuntimeError("boom")
    monkeypatch.setattr(cli, "_backend", lambda: (render, None))
    monkeypatch.delenv("TACHYON2MI_TRACEBACK", raising=False)
    rc, _, err = run(capsys, SCENE, "-o", tmp_path / "x.png")
    assert rc == 1 and "internal error: RuntimeError: boom" in err


def test_memory_refusal(capsys, tmp_path, fake_backend):
    rc, _, err = run(capsys, SCENE, "-res", "100000", "100000", "--max-memory", "1G",
                     "-o", tmp_path / "x.png")
    assert rc == 1 and "RESOLUTION 100000 100000" in err and "--max-memory" in err
    assert "RESOLUTION 320 240" not in err       # -res, not the file, asked for it
    assert fake_backend == []
    rc, _, err = run(capsys, SCENE, "--max-memory", "1k", "-o", tmp_path / "x.png")
    assert rc == 1 and f"{SCENE}:8:1: error: RESOLUTION 320 240" in err


# --------------------------------------------------------------------------- Ctrl-C


def test_ctrl_c_during_render_exit_130(capsys, tmp_path, monkeypatch):
    def render(scene, opts, **kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(cli, "_backend", lambda: (render, None))
    rc, _, err = run(capsys, SCENE, "-o", tmp_path / "x.png")
    assert rc == 130 and "interrupted" in err
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_while_writing_leaves_no_partial_file(capsys, tmp_path, fake_backend, monkeypatch):
    from tachyon2mi import imageio

    def interrupted_replace(src, dst):
        raise KeyboardInterrupt
    monkeypatch.setattr(imageio.os, "replace", interrupted_replace)
    rc, _, _ = run(capsys, SCENE, "-o", tmp_path / "x.png")
    assert rc == 130
    assert list(tmp_path.iterdir()) == []          # neither x.png nor its temporary file


# --------------------------------------------------------------------------- rendering (fake backend)


def test_render_writes_default_name_in_cwd(capsys, tmp_path, monkeypatch, fake_backend):
    monkeypatch.chdir(tmp_path)
    rc, _, err = run(capsys, SCENE, "-aasamples", "5", "-res", "40", "30", "--spp", "3")
    assert rc == 0
    assert (tmp_path / "two_spheres.png").is_file()
    scene, opts = fake_backend[0]
    assert scene.camera.antialiasing == 5 and scene.resolution == (40, 30) and opts.spp == 3
    from tachyon2mi.imageio import read_png
    assert read_png(tmp_path / "two_spheres.png").shape == (30, 40, 3)


def test_tachyon_style_targa(capsys, tmp_path, monkeypatch, fake_backend):
    monkeypatch.chdir(tmp_path)
    rc, _, _ = run(capsys, "-aasamples", "12", SCENE, "-format", "TARGA", "-o", "scene.tga")
    assert rc == 0
    data = (tmp_path / "scene.tga").read_bytes()
    assert data[2] == 2 and fake_backend[0][0].camera.antialiasing == 12


def test_batch_into_a_new_folder(capsys, tmp_path, fake_backend):
    other = tmp_path / "other.dat"
    other.write_bytes(SCENE.read_bytes())
    rc, _, _ = run(capsys, SCENE, other, "-o", f"{tmp_path}/renders/", "-format", "PPM")
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "renders").iterdir()) == ["other.ppm", "two_spheres.ppm"]


def test_batch_continues_after_a_bad_scene(capsys, tmp_path, fake_backend):
    rc, _, err = run(capsys, tmp_path / "missing.dat", SCENE, "-o", f"{tmp_path}/")
    assert rc == 1 and "cannot open" in err
    assert (tmp_path / "two_spheres.png").is_file()


def test_nosave_and_stats(capsys, tmp_path, monkeypatch, fake_backend):
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(capsys, SCENE, "-nosave", "--stats")
    stats = [json.loads(l) for l in err.splitlines() if l.startswith("{")]
    assert rc == 0 and list(tmp_path.iterdir()) == [] and len(stats) == 1 and stats[0]["spp"] == 1


def test_camfile_renders_one_file_per_frame(capsys, tmp_path, fake_backend):
    cam = tmp_path / "path.cam"
    cam.write_text("0 0 1 0 1 0 0 1 -6\n0 0 1 0 1 0 0.5 1 -6\n")
    rc, _, _ = run(capsys, SCENE, "-camfile", cam, "-o", tmp_path / "f.png")
    assert rc == 0
    assert (tmp_path / "f.0000.png").is_file() and (tmp_path / "f.0001.png").is_file()
    assert [s.camera.center for s, _ in fake_backend] == [(0, 1, -6), (0.5, 1, -6)]


# --------------------------------------------------------------------------- --check


def test_check_prints_the_summary(capsys):
    rc, out, _ = run(capsys, SCENE, "--check", "-res", "100", "50", "-aasamples", "2")
    assert rc == 0
    fields = dict(line.split(None, 1) for line in out.splitlines() if not line.startswith(" "))
    assert fields["resolution"] == "100 x 50"
    assert fields["camera"].startswith("perspective, zoom 1, aspect 1, AA 2 (3 samples/pixel), raydepth 6")
    assert fields["primitives"] == "sphere 2, plane 1"
    assert fields["objects"].startswith("4 ")
    assert fields["textures"].startswith("3 (3 distinct), texfuncs 0, 1")
    assert fields["lights"] == "2 point, 0 spot, 0 directional"
    assert fields["warnings"] == "0"
    for key in ("bbox", "features", "shading", "memory"):
        assert key in fields
    assert "  center    (0, 1.2, -6)" in out


def test_check_warnings_go_to_stderr(capsys, tmp_path):
    s = tmp_path / "w.dat"
    s.write_text("BEGIN_SCENE RESOLUTION 8 8\nSPHERE CENTER 0 0 5 RAD 1 undefined_tex\nEND_SCENE\n")
    rc, out, err = run(capsys, s, "--check")
    assert rc == 0
    assert f"{s}:2:" in err and "warning:" in err
    assert dict(l.split(None, 1) for l in out.splitlines() if l[:1] != " ")["warnings"] == "1"


def _check_in_subprocess(scene) -> str:
    code = ("import sys; from tachyon2mi.cli import main; "
            f"rc = main(['--check', {str(scene)!r}]); "
            "print('RC', rc, 'mitsuba' in sys.modules, 'drjit' in sys.modules)")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=60)
    return r.stdout + r.stderr


def test_check_imports_no_mitsuba_or_drjit():
    """--check must stay fast: it may not load Mitsuba or Dr.Jit."""
    assert "RC 0 False False" in _check_in_subprocess(SCENE)


def test_check_balls_imports_no_mitsuba_or_drjit(examples_dir):
    """The same on Tachyon's 520 KB balls.dat (--check measured 0.3 s as a process)."""
    assert "RC 0 False False" in _check_in_subprocess(examples_dir / "balls.dat")


def test_check_several_scenes(capsys):
    rc, out, _ = run(capsys, SCENE, SCENE, "--check", "--max-memory", "1M")
    assert rc == 0 and out.count("resolution  320 x 240") == 2
    assert "over the limit" in out


def test_python_dash_m(tmp_path, cli_env):
    r = subprocess.run([sys.executable, "-m", "tachyon2mi", "--bogus"], capture_output=True,
                       text=True, env=cli_env, timeout=300)
    assert r.returncode == 2 and "unknown option '--bogus'" in r.stderr


def test_ctrl_c_inside_a_traced_loop_is_an_interruption(capsys):
    """A Ctrl-C that lands while Dr.Jit traces a loop reaches us as the loop's RuntimeError
    (the KeyboardInterrupt is its cause): exit 130 and 'interrupted', not an internal error."""
    dr = pytest.importorskip("drjit")
    from drjit.llvm import Int

    def traced():
        def body(i):
            raise KeyboardInterrupt
        dr.while_loop((Int(0, 1),), lambda i: i < 10, body)
        return 0

    def bug():
        raise RuntimeError("a plain bug")

    assert cli.guarded(traced) == cli.EXIT_INTERRUPT
    assert capsys.readouterr().err.strip() == "tachyon2mi: interrupted"
    assert cli.guarded(bug) == cli.EXIT_SCENE
    assert "internal error: RuntimeError: a plain bug" in capsys.readouterr().err
