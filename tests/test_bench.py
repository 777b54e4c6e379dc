"""The benchmark package works (not how fast anything is: benchmarks are scripts, not tests)."""
from __future__ import annotations

import json

import pytest

from tachyon2mi.bench import __main__ as bench_main
from tachyon2mi.bench import common, frames, gen, minimal, scenes
from tachyon2mi.errors import WarningSink
from tachyon2mi.parser import parse

from conftest import REPO_ROOT


def test_help_and_unknown_part(capsys):
    with pytest.raises(SystemExit) as e:
        bench_main.main(["--help"])
    assert e.value.code == 0 and "--parts" in capsys.readouterr().out
    assert bench_main.main(["--parts", "scenes,bogus"]) == 2
    assert "unknown part(s) bogus" in capsys.readouterr().err


@pytest.mark.parametrize("kind,word", [("spheres", "sphere"), ("cylinders", "fcylinder"),
                                       ("triangles", "tri")])
def test_generators_write_parseable_scenes(tmp_path, kind, word):
    p = tmp_path / f"{kind}.dat"
    with open(p, "w") as fh:
        gen.WRITERS[kind](fh, 50, seed=2)
    s = parse(str(p), warn=WarningSink())
    assert s.object_count() == 50 + 2            # two point lights
    assert word in s.features and not s.warnings


def test_parse_stats_blocks():
    text = ('a.png -> x (0.1 s)\n{"target":"a.png","render_s":0.5,"frame":"1/2"}\n'
            '{"target":"b.png","render_s":0.25}\nnot json {\n{"target":"batch","frames":2}\n')
    b = frames.parse_stats(text)
    assert [x["target"] for x in b] == ["a.png", "b.png", "batch"]
    assert b[0]["render_s"] == 0.5 and b[0]["frame"] == "1/2" and b[2]["frames"] == 2


def test_scenes_part_without_matplotlib(tmp_path, monkeypatch, tachyon_nox, capsys):
    monkeypatch.setattr(common, "pyplot", lambda: None)
    rows = scenes.run([REPO_ROOT / "scenes" / "two_spheres.dat"], 1, (32, 24), tmp_path, warm=False)
    r = rows[0]
    assert r["res"] == "32x24" and r["tachyon_s"] > 0 and r["ours_s"] > 0 and r["render_s"] >= 0
    assert r["mae"] is not None and r["process_ratio"] > 0
    assert json.loads((tmp_path / "scenes.json").read_text())[0]["scene"] == "two_spheres"
    assert (tmp_path / "scenes.csv").read_text().startswith("scene,")
    assert not (tmp_path / "scenes.png").exists()
    assert "two_spheres" in common.markdown(rows, scenes.COLS)


def test_minimal_part_reports_switches(tmp_path):
    rows = minimal.run([REPO_ROOT / "scenes" / "two_spheres.dat"], 1, (24, 16), None)
    r = rows[0]
    assert r["error"] is None, r
    assert "spheres" in r["switches"] and "planes(1)" in r["switches"]
    assert r["+clip_adds"] == "clip(1)" and r["+fog_adds"] == "fog(linear)"
    for v in ("+clip", "+ring", "+fog"):
        assert r[f"{v}_mae"] == 0.0, v           # these forced features change no pixel
    # the plane behind the camera shows only in the mirror sphere's backward reflections
    assert r["+plane_mae"] < 1.0


def test_parse_part_reports_mb_s_and_the_cpu(tmp_path):
    from tachyon2mi.bench import parse_bench
    head = parse_bench.cpu_header()
    assert "-wide float32" in head or "SIMD width unknown" in head
    rows = parse_bench.run(n=3000, repeat=1, out=tmp_path)
    big = rows[0]
    assert big["objects"] == 3000 + 2          # the spheres and the two point lights
    assert big["mb_s"] > 0 and big["mb_cpu_s"] > 0 and big["rss_mb"] > 0
    assert abs(big["arrays_mb"] - 3000 * (4 * 8 + 4 + 4 + 4 + 8) / 1e6) < 1e-9
    assert (tmp_path / "parse.csv").exists()


def test_startup_part(tmp_path, tachyon_nox, examples_dir):
    from tachyon2mi.bench import startup
    assert "wide float32" in startup.cpu()
    rows = startup.run(["null"], repeat=1, first_repeat=1, out=tmp_path)
    kinds = {(r["scene"], r["kind"]): r for r in rows}
    for kind in ("first", "later", "in-process"):
        r = kinds[("null", kind)]
        assert r["ours_s"] > 0 and r["tachyon_s"] > 0 and r["n"] == 1, r
    assert kinds[("null", "later")]["meets"] in ("yes", "no")
    assert kinds[("–", "python -c pass")]["ours_s"] > 0
    assert json.loads((tmp_path / "startup.json").read_text())[0]["kind"] == "python -c pass"


def test_scaling_sizes_and_the_generated_section(tmp_path):
    from tachyon2mi.bench import scaling
    # 10⁷ spheres only when asked for
    assert scaling.sizes("spheres", 10 ** 6) == [10 ** 3, 10 ** 4, 10 ** 5, 10 ** 6]
    assert scaling.sizes("spheres", 10 ** 6, 10 ** 7)[-1] == 10 ** 7
    assert scaling.sizes("spheres", 10 ** 4, 10 ** 7) == [10 ** 3, 10 ** 4, 10 ** 7]
    assert scaling.sizes("cylinders", 10 ** 6, 10 ** 7) == [10 ** 3, 10 ** 4, 10 ** 5]
    page = tmp_path / "scale.md"
    scaling.write_doc(page, "| a |\n")                          # absent page: the block alone
    assert page.read_text() == f"{scaling.BEGIN}\n| a |\n{scaling.END}\n"
    page.write_text(f"# Scale\n\nbefore\n\n{scaling.BEGIN}\nold\n{scaling.END}\n\nafter\n")
    scaling.write_doc(page, "| b |")
    assert page.read_text() == f"# Scale\n\nbefore\n\n{scaling.BEGIN}\n| b |\n{scaling.END}\n\nafter\n"
    assert not list(tmp_path.glob("*.tmp"))


def test_compile_phase_times_the_grid_and_the_mask(tmp_path):
    pytest.importorskip("mitsuba")
    from tachyon2mi.bench import compile_phase
    path = tmp_path / "s.dat"
    with open(path, "w") as fh:
        gen.write_spheres(fh, 2000)
    d = compile_phase.measure(str(path), repeat=1)
    assert d["spheres"] == 2000 and d["entries"] >= 2000 and 0 < d["traced"] <= 512 * 512
    assert d["grid_cpu_s"] > 0 and d["mask_cpu_s"] > 0


def test_native_part_times_every_phase_of_three_renderers(tmp_path, tachyon_nox):
    """--parts native at a small size: the native target's phases (wall and CPU), the
    faithful engine and tachyon-nox in the same run, ratios, and the generated section."""
    pytest.importorskip("mitsuba")
    from tachyon2mi import docs_tables
    from tachyon2mi.bench import native
    from tachyon2mi.bench.__main__ import docs_section
    from tachyon2mi.native import spheres
    assert native.sizes(1e6) == [10 ** 3, 10 ** 4, 10 ** 5, 10 ** 6] and native.sizes(1e4) == [10 ** 3, 10 ** 4]
    n = spheres.FEW + 20
    rows = native.run(1e6, tmp_path, timeout=600, sizes_list=[n], res=(32, 32))
    r = rows[0]
    assert r["n"] == n and r["curves"] == 1 and not r["n_error"] and not r["f_error"] and not r["t_error"], r
    for k in ("n_parse_s", "n_compile_s", "n_load_s", "n_direct_s", "n_path_s"):
        assert r[k] is not None and r[k] >= 0 and r[k.replace("_s", "_cpu")] >= 0, k
    assert r["n_build_s"] == r["n_compile_s"] + r["n_load_s"]
    assert r["n_process_s"] > r["n_build_s"] and r["n_rss_mb"] > 0 and r["t_rss_mb"] > 0 and r["f_rss_mb"] > 0
    assert r["process_vs_tachyon"] == r["n_process_s"] / r["t_process_s"]
    assert r["n_cpu_s"] > r["n_build_cpu"] and r["cpu_vs_tachyon"] == r["n_cpu_s"] / r["t_cpu_s"]
    assert json.loads((tmp_path / "native.json").read_text())[0]["n"] == n
    md = native.markdown(rows)
    assert f"| {n} | 1 |" in md and "tachyon-nox process s" in md and "CPU native / tachyon" in md
    page = tmp_path / "native-bench.md"
    docs_tables.write_section(page, docs_section("native"), md)
    assert docs_tables.read_section(page, docs_section("native")).strip() == md.strip()


def test_sage_part_skips_with_its_reason_without_sage(tmp_path, monkeypatch, capsys):
    """Without a Sage environment the part prints why and returns no rows (and touches
    nothing); a Python that is not there counts as none."""
    from tachyon2mi.bench import sage_doctests
    import importlib.util
    if importlib.util.find_spec("sage") is not None:
        pytest.skip("this Python has Sage: the skip path cannot be seen here")
    monkeypatch.delenv("TACHYON2MI_SAGE_PYTHON", raising=False)
    assert sage_doctests.run(None, out=tmp_path) == []
    assert "sage: skipped: no Sage (passagemath) found" in capsys.readouterr().out
    py, why = sage_doctests.find_sage_python(str(tmp_path / "no-such-python"))
    assert py is None and "--sage-python" in why
    assert not list(tmp_path.iterdir())


def test_sage_verdict_reads_the_ratios():
    from tachyon2mi.bench import sage_doctests
    rows = [{"program": "tachyon-nox", "wall_ratio": 1.0, "cpu_ratio": 1.0},
            {"program": "tachyon2mi", "wall_ratio": 1.49, "cpu_ratio": 1.57}]
    assert sage_doctests.verdict(rows) == ("tachyon2mi / tachyon-nox: wall 1.49 (met), "
                                           "CPU 1.57 (not met); target ≤ 1.5")
    assert sage_doctests.verdict(rows[:1]) == ""
