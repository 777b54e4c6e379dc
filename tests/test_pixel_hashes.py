"""The bit-identity helper (tachyon2mi.bench.pixel_hashes): its hashes see one ulp, a
second render of a scene gives the same hash, and --check fails on a changed one; the
render-phase profiler (tachyon2mi.bench.render_profile) runs and leaves the engine as it was."""
from __future__ import annotations

import numpy as np

from tachyon2mi.bench import pixel_hashes as ph


def test_digest_sees_one_ulp_and_the_shape():
    img = np.linspace(0, 1, 48, dtype=np.float32).reshape(4, 4, 3)
    one_ulp = img.copy()
    one_ulp[2, 1, 0] = np.nextafter(one_ulp[2, 1, 0], np.float32(2))
    assert ph.pixel_digest(img) == ph.pixel_digest(img.copy())
    assert ph.pixel_digest(img) != ph.pixel_digest(one_ulp)
    assert ph.pixel_digest(img) != ph.pixel_digest(img.reshape(2, 8, 3))


def test_write_then_check_then_a_changed_hash(tmp_path, capsys, examples_dir):
    tsv = str(tmp_path / "h.tsv")
    assert ph.main(["--scenes", "tetra,null2", "--write", tsv]) == 0
    rows = ph.read_tsv(tsv)
    assert sorted(rows) == ["null2", "tetra"] and all(len(v) == 64 for v in rows.values())
    assert (tmp_path / "h.tsv.d" / "tetra.npy").is_file()
    capsys.readouterr()
    assert ph.main(["--scenes", "tetra,null2", "--check", tsv]) == 0
    out = capsys.readouterr().out
    assert out.count(" same") == 2
    # another hash over the same values (a TSV written by another version): not a change
    text = (tmp_path / "h.tsv").read_text()
    (tmp_path / "h.tsv").write_text(text.replace(rows["tetra"], "f" * 64))
    assert ph.main(["--scenes", "tetra", "--check", tsv]) == 0
    assert "same values, another hash" in capsys.readouterr().out
    (tmp_path / "h.tsv").write_text(text)
    # a stored image one ulp off: the check names the scene and how many values differ
    ref = np.load(tmp_path / "h.tsv.d" / "tetra.npy")
    ref.flat[0] = np.nextafter(ref.flat[0], np.float32(2))
    np.save(tmp_path / "h.tsv.d" / "tetra.npy", ref)
    text = (tmp_path / "h.tsv").read_text().replace(rows["tetra"], "0" * 64)
    (tmp_path / "h.tsv").write_text(text)
    assert ph.main(["--scenes", "tetra", "--check", tsv]) == 1
    cap = capsys.readouterr()
    assert "tetra" in cap.out and "DIFFERENT" in cap.out and "1 values differ" in cap.out
    assert "1 scene(s) changed: tetra" in cap.err


def test_render_profile_reports_levels_and_restores_the_engine(capsys, examples_dir):
    from tachyon2mi.bench import render_profile as rp
    from tachyon2mi.plugins import tachyon_integrator as TI
    from tachyon2mi.plugins.engine import level as LV, shadows as SH
    before = (TI.TachyonIntegrator.render_image, LV.WavefrontLevel.__call__, SH.ShadowQuery.trace)
    assert rp.main(["--scenes", "tetra", "--repeat", "1", "--no-tachyon", "--no-shadows"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("tetra: render CPU ") and " levels (rays: kernel ms) " in out
    # one warm-up render before the measured ones: its kernels came from a cache or were compiled
    assert "warm-up render's kernels {'compiled'" in out
    assert (TI.TachyonIntegrator.render_image, LV.WavefrontLevel.__call__, SH.ShadowQuery.trace) == before


def test_loop_counts_of_a_sphere_grid_scene(capsys, examples_dir):
    import drjit as dr
    from tachyon2mi.bench import render_profile as rp
    from tachyon2mi.plugins.engine import grid_walk
    # balls.dat: a sphere grid (2balls.dat has too few spheres for one: every ray tests both)
    assert rp.main(["--scenes", "balls", "--loops"]) == 0
    lines = dict(l.strip().split(": ", 1) for l in capsys.readouterr().out.splitlines()[1:])
    entering, called = map(int, lines["tachyon_grid"].split(",")[0].split("/"))
    # every camera ray at 256x256 asks the grid once, and so does every child ray
    assert called >= 256 * 256
    assert 0 < entering <= called
    assert float(lines["tachyon_grid"].split(", ")[1]) >= 1.0
    use = float(lines["tachyon_grid"].split(", ")[3].rstrip(" %"))
    assert 0 < use <= 100
    assert grid_walk.dr is dr
