"""The conformance tool: its metrics and bounds on images with known answers, and
end-to-end runs where "ours" is a stand-in command (tachyon-nox itself)."""
import json
import os
import shlex
import shutil

import numpy as np
import pytest

from tachyon2mi import conformance as cf
from tachyon2mi import imageio as io

TACHYON = shutil.which("tachyon-nox")
needs_tachyon = pytest.mark.skipif(TACHYON is None, reason="tachyon-nox is not installed")

BG = (10, 20, 30)


def base_image():
    img = np.empty((10, 10, 3), np.uint8)
    img[:] = BG
    img[2:6, 2:7] = (200, 100, 50)            # 20 foreground pixels
    return img


# --------------------------------------------------------------------------- compare()


def test_compare_identical():
    m = cf.compare(base_image(), base_image(), BG)
    assert m["within"] == 1.0 and m["mae"] == 0.0 and m["max_err"] == 0
    assert m["fg_ref"] == m["fg_ours"] == m["fg_pixels"] == 20 and m["fg_mae"] == 0.0


def test_compare_known_answer():
    ref, ours = base_image(), base_image()
    ours[2, 2] = (203, 100, 50)               # e = 3 (outside the tolerance of 2)
    ours[3, 3] = (202, 99, 50)                # e = 2 (inside)
    ours[9, 9] = (10, 20, 36)                 # a new foreground pixel, e = 6
    m = cf.compare(ref, ours, BG)
    assert m["pixels"] == 100 and m["max_err"] == 6
    assert m["within"] == pytest.approx(98 / 100)
    assert m["mae"] == pytest.approx((3 + 2 + 1 + 6) / 300)
    assert m["fg_ref"] == 20 and m["fg_ours"] == 21 and m["fg_pixels"] == 21
    assert m["fg_within"] == pytest.approx(19 / 21)
    assert m["fg_mae"] == pytest.approx(12 / 63)


def test_compare_foreground_is_either_image():
    ref, ours = base_image(), base_image()
    ours[2:6, 2:7] = BG                       # ours lost the object entirely
    m = cf.compare(ref, ours, BG)
    assert m["fg_ours"] == 0 and m["fg_ref"] == 20 and m["fg_pixels"] == 20
    assert m["fg_within"] == 0.0 and m["within"] == pytest.approx(0.8)


def test_compare_without_background_and_bad_sizes():
    m = cf.compare(base_image(), base_image(), None)
    assert m["fg_pixels"] == 100
    with pytest.raises(ValueError, match="sizes differ"):
        cf.compare(base_image(), base_image()[:5], BG)


# --------------------------------------------------------------------------- bounds_ok()


def metrics(**kw):
    m = dict(within=1.0, mae=0.0, fg_within=1.0, fg_mae=0.0, fg_ref=1000, fg_ours=1000)
    m.update(kw)
    return m


def test_bounds_plain():
    assert cf.bounds_ok(metrics(within=0.99, fg_within=0.99, mae=0.5, fg_mae=0.5, fg_ours=1010), False) == (True, [])
    for bad, word in [(dict(within=0.989), "within"), (dict(fg_within=0.98), "fg_within"),
                      (dict(mae=0.51), "mae"), (dict(fg_mae=0.6), "fg_mae"),
                      (dict(fg_ours=1011), "foreground"), (dict(fg_ours=989), "foreground")]:
        ok, why = cf.bounds_ok(metrics(**bad), False)
        assert not ok and len(why) == 1 and word in why[0], bad


def test_bounds_small_foreground_gets_two_pixels():
    assert cf.bounds_ok(metrics(fg_ref=10, fg_ours=12), False)[0]
    assert not cf.bounds_ok(metrics(fg_ref=10, fg_ours=13), False)[0]


def test_bounds_antialiased_use_the_floor():
    m = metrics(within=0.3, mae=3.0, fg_mae=3.5, fg_ours=500)   # plain bounds would fail
    assert cf.bounds_ok(m, True, 2.4) == (True, [])             # 1.25·2.4 + 0.5 = 3.5
    ok, why = cf.bounds_ok(m, True, {"mae": 2.0, "fg_mae": 2.0})
    assert not ok and len(why) == 1 and why[0].startswith("fg_mae")
    assert not cf.bounds_ok(m, True, None)[0]                   # no floor: strict
    assert cf.bounds_ok(metrics(mae=0.4, fg_mae=0.5), True, None)[0]


# --------------------------------------------------------------------------- small helpers


def test_legacy_header_is_cleaned():
    text = "# c\nBEGIN_SCENE\n  OUTFILE /dev/null\n  RESOLUTION 512 256\n  VERBOSE 0\n\nCAMERA ZOOM 1"
    fixed = cf.legacy_fixed(text)
    assert "OUTFILE" not in fixed and "VERBOSE" not in fixed
    assert fixed.startswith("# c\nBEGIN_SCENE\n  RESOLUTION 512 256\n\nCAMERA ZOOM 1")
    assert cf.legacy_fixed("BEGIN_SCENE RESOLUTION 4 4 CAMERA") is None


def test_stats_line_json_or_key_value():
    assert cf._stats_line('warning: x\n{"parse_s": 0.1, "render_s": 2.5}\n') == {"parse_s": 0.1, "render_s": 2.5}
    assert cf._stats_line("", "out.ppm:\n  render_s: 0.25\n  spp: 4\n") == {"render_s": 0.25, "spp": 4}
    assert cf._stats_line("nothing here") == {}


def test_markdown_table():
    rows = [{"scene": "a", "status": "pass", "within": 0.995, "mae": 0.25, "tachyon_s": 1.0},
            {"scene": "b", "status": "error"}]
    md = cf.markdown_table(rows).splitlines()
    assert len(md) == 4 and md[0].startswith("| scene | status | within %")
    assert "| a | pass | 99.50 | 0.250 |" in md[2] and "| b | error | –" in md[3]


# --------------------------------------------------------------------------- end to end

SCENE = """BEGIN_SCENE RESOLUTION 24 16
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING {aa} RAYDEPTH 3
CENTER 0 0 -3 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA
BACKGROUND 0.2 0.1 0.3
LIGHT CENTER 2 2 -3 RAD 0.1 COLOR 1 1 1
SPHERE CENTER 0.2 0 0 RAD 1
TEXTURE AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 0.7 0.2 TEXFUNC 0
END_SCENE
"""


def run_tool(tmp_path, scenes, *extra):
    out, js = tmp_path / "out", tmp_path / "r.json"
    rc = cf.main([str(s) for s in scenes] + ["--out", str(out), "--json", str(js),
                                              "--markdown", str(tmp_path / "r.md")] + list(extra))
    return rc, json.loads(js.read_text())


@needs_tachyon
def test_tachyon_against_itself_passes(tmp_path, capsys):
    scene = tmp_path / "tiny.dat"
    scene.write_text(SCENE.format(aa=0))
    rc, rows = run_tool(tmp_path, [scene], "--ours-cmd", TACHYON)
    r = rows[0]
    assert rc == 0 and r["status"] == "pass" and not r["antialiased"]
    assert r["within"] == 1.0 and r["mae"] == 0.0 and r["fg_mae"] == 0.0 and r["max_err"] == 0
    assert r["background"] == [51, 25, 76] and 0 < r["fg_ref"] == r["fg_ours"] < 24 * 16
    strip = io.read_image_any(r["cmp_png"])
    assert strip.shape == (16, 72, 3) and not strip[:, 48:].any()          # ref | ours | 8×diff
    assert np.array_equal(strip[:, :24], strip[:, 24:48])
    assert "tiny: PASS" in capsys.readouterr().out
    assert "| tiny | pass | 100.00 | 0.000 |" in (tmp_path / "r.md").read_text()


@needs_tachyon
def test_antialiased_scene_measures_the_floor(tmp_path):
    scene = tmp_path / "aa.dat"
    scene.write_text(SCENE.format(aa=3))
    rc, rows = run_tool(tmp_path, [scene], "--ours-cmd", TACHYON)
    r = rows[0]
    assert rc == 0 and r["antialiased"] and r["status"] == "pass"
    assert r["floor_mae"] > 0                                              # 1 vs 2 threads differ
    # A wrong "ours" (shifted view through --ours-args) must fail the floor bound.
    rc, rows = run_tool(tmp_path, [scene], "--ours-cmd", TACHYON, "--ours-args", "-res 24 16 -raydepth 1 -lowestshade")
    assert rc == 1 and rows[0]["status"] == "fail" and "mae" in rows[0]["reasons"][0]


@needs_tachyon
def test_errors_are_reported_per_scene(tmp_path, capsys):
    good = tmp_path / "good.dat"
    good.write_text(SCENE.format(aa=0))
    broken = tmp_path / "broken.dat"
    broken.write_text("BEGIN_SCENE RESOLUTION 8 8 CAMERA ZOOM oops END_SCENE\n")
    rc, rows = run_tool(tmp_path, [broken, good], "--ours-cmd", TACHYON)
    assert [r["status"] for r in rows] == ["reference-error", "pass"] and rc == 0
    assert "Parse" in rows[0]["reasons"][0] or "Expected" in rows[0]["reasons"][0]
    rc, rows = run_tool(tmp_path, [good], "--ours-cmd", "false")
    assert rc == 1 and rows[0]["status"] == "error" and "exit status 1" in rows[0]["reasons"][0]
    rc, rows = run_tool(tmp_path, [good], "--ours-cmd", "no-such-renderer-xyz")
    assert rc == 1 and "command not found" in rows[0]["reasons"][0]
    assert "Traceback" not in capsys.readouterr().err


@needs_tachyon
def test_legacy_header_scene_renders_from_a_copy(tmp_path):
    """Tachyon gets a cleaned copy that sees the scene folder's data through symlinks."""
    folder = tmp_path / "scenes"
    (folder / "imaps").mkdir(parents=True)
    tex = np.random.default_rng(5).integers(0, 256, (4, 4, 3), dtype=np.uint8)
    (folder / "imaps" / "t.ppm").write_bytes(b"P6\n4 4\n255\n" + tex.tobytes())
    body = ("CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 3 CENTER 0 0 -3 VIEWDIR 0 0 1 "
            "UPDIR 0 1 0 END_CAMERA PLANE CENTER 0 0 0 NORMAL 0 0 -1 TEXTURE AMBIENT 1 DIFFUSE 0 "
            "SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 9 imaps/t.ppm CENTER 0 0 0 ROTATE 0 0 0 "
            "SCALE 1 1 1 UAXIS 0.5 0 0 VAXIS 0 0.5 0 END_SCENE\n")
    legacy = folder / "old.dat"
    legacy.write_text("BEGIN_SCENE\n OUTFILE /dev/null\n RESOLUTION 12 12\n VERBOSE 0\n" + body)
    modern = tmp_path / "modern.dat"                   # outside the folder; data paths are cwd-relative
    modern.write_text("BEGIN_SCENE RESOLUTION 12 12 " + body)
    before = sorted(os.listdir(folder))
    # The stand-in renders the modern text from the scene folder, whatever scene it is given.
    script = f'shift; exec {TACHYON} {modern} "$@"'
    stand_in = f"sh -c {shlex.quote(script)} sh"
    rc, rows = run_tool(tmp_path, [legacy], "--ours-cmd", stand_in)
    r = rows[0]
    assert r["legacy_copy"] and r["status"] == "pass" and rc == 0, r
    assert r["mae"] == 0.0 and r["fg_ref"] > 100                       # the image map was found
    assert sorted(os.listdir(folder)) == before                       # nothing written there


def test_missing_reference_renderer_is_a_usage_error(tmp_path, capsys):
    scene = tmp_path / "s.dat"
    scene.write_text(SCENE.format(aa=0))
    assert cf.main([str(scene), "--tachyon", "no-such-tachyon-xyz", "--out", str(tmp_path)]) == 2
    assert "not found" in capsys.readouterr().err


@needs_tachyon
def test_runs_as_a_module(tmp_path):
    import subprocess
    import sys
    scene = tmp_path / "m.dat"
    scene.write_text(SCENE.format(aa=0))
    root = os.path.dirname(os.path.dirname(os.path.abspath(cf.__file__)))
    env = dict(os.environ, PYTHONPATH=root)
    p = subprocess.run([sys.executable, "-m", "tachyon2mi.conformance", str(scene), "--ours-cmd", TACHYON,
                        "--out", str(tmp_path / "o"), "--res", "12", "8"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "m: PASS  within 100.00%" in p.stdout and (tmp_path / "o" / "m_cmp.png").exists()
    assert io.read_image_any(tmp_path / "o" / "m_cmp.png").shape == (8, 36, 3)
