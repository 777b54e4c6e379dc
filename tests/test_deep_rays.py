"""Deep ray trees (docs/deep-rays.md): Sage's "cotangent spheres" scene (four mirror-glass
spheres and a plane, ANTIALIASING 4, RAYDEPTH 12; ``scenes/sage_cotangent_spheres.dat`` is the
scene text Sage's ``Tachyon`` class generates for its docstring example).

The ladder: a handful of spheres gets no grid cells (every ray tests them all) and renders
what its cells rendered, bit for bit; a render traced in batches of pixels adds the same
numbers in the same order as one wavefront, up to the grouping of a packet's adds to one
pixel (last bits); the scene against
tachyon-nox within the conformance bounds of an antialiased scene."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tachyon2mi.api import load_string
from tachyon2mi.compile import sphere_grid as SG

COTANGENT = Path(__file__).resolve().parent.parent / "scenes" / "sage_cotangent_spheres.dat"


def _small(text: str, res=(64, 48), aa=None, depth=None) -> str:
    text = text.replace("resolution 800 600", f"resolution {res[0]} {res[1]}")
    if aa is not None:
        text = text.replace("antialiasing 4", f"antialiasing {aa}")
    if depth is not None:
        text = text.replace("raydepth 12", f"raydepth {depth}")
    return text


def test_a_handful_of_spheres_gets_no_cells():
    c = np.array([[-1, -0.57735, -0.7071], [1, -0.57735, -0.7071], [0, 1.15465, -0.7071], [0, 0, 0.9259]])
    g = SG.build(c, np.ones(4), np.arange(4))
    assert len(g.index) == 0 and g.outliers.tolist() == [0, 1, 2, 3]
    many = SG.FEW_SPHERES + 1
    rng = np.random.default_rng(5)
    g = SG.build(rng.uniform(-1, 1, (many, 3)), np.full(many, 0.1), np.arange(many))
    assert len(g.index) >= many and len(g.outliers) == 0


def test_few_spheres_render_what_their_grid_cells_render(monkeypatch):
    # opaque mirrors over a plane, ray trees 6 deep; the same four spheres walked through
    # the 4³ cells they got before (FEW_SPHERES 0) give the same image, bit for bit.
    # (The proxies' image differs on 38 of 9216 values here, by the cell grid's and by
    # this, near the spheres' points of contact.)
    text = _small(COTANGENT.read_text(), aa=0, depth=6).replace("opacity 0.9", "opacity 1.0")
    few = load_string(text, spheres="grid")
    assert few.compiled.info["spheres"] == "grid"
    assert few.compiled.integrator.t["grid_geometry"]["entries"] == 0
    monkeypatch.setattr(SG, "FEW_SPHERES", 0)
    cells = load_string(text, spheres="grid")
    assert cells.compiled.integrator.t["grid_geometry"]["entries"] > 4
    a, b = few.numpy(few.render()), cells.numpy(cells.render())
    assert np.ptp(a) > 0.3
    np.testing.assert_array_equal(a, b)


def _one_thread_render(text, batch, monkeypatch):
    from tachyon2mi.plugins.engine import wavefront
    monkeypatch.setattr(wavefront, "BATCH_LANES", batch)
    ts = load_string(text)
    return ts, np.array(ts.compiled.integrator.render_image(ts.compiled.scene))


def test_batches_add_what_one_wavefront_adds(monkeypatch):
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    import drjit as dr
    from tachyon2mi.plugins.engine import wavefront
    text = _small(COTANGENT.read_text(), res=(40, 30), aa=2)
    parts = []
    orig = wavefront.Wavefront.batches

    def counted(self, pixels, spp):
        for part in orig(self, pixels, spp):
            parts.append(dr.width(part))
            yield part
    monkeypatch.setattr(wavefront.Wavefront, "batches", counted)
    threads = dr.thread_count()
    dr.set_thread_count(1)                       # the adds in one order, not racing
    try:
        ts, whole = _one_thread_render(text, 1 << 30, monkeypatch)
        assert parts == [40 * 30] and ts.compiled.integrator.last_levels == 12
        parts.clear()
        ts, batched = _one_thread_render(text, 16 * 5 * 3, monkeypatch)    # 5 tiles a batch
        assert len(parts) == 15 and sum(parts) == 40 * 30 and set(parts) == {80}
        assert ts.compiled.integrator.last_levels == 12
        # the same rays and the same adds; where several lanes of one 8-wide packet add to
        # one pixel Dr.Jit sums them first, and a batch's packets group the lanes
        # differently after the first level: the last bits differ, nothing more
        np.testing.assert_allclose(batched, whole, rtol=1e-5, atol=1e-6)
        # (a batch that traced a pixel twice and left another out would show)
        assert np.abs(whole.reshape(30, 40, 3)[:, :20] - whole.reshape(30, 40, 3)[:, 20:]).max() > 0.1
    finally:
        dr.set_thread_count(threads)


@pytest.mark.skipif(not COTANGENT.is_file(), reason="scenes/sage_cotangent_spheres.dat missing")
def test_cotangent_spheres_match_tachyon(tachyon_nox, tmp_path):
    from tachyon2mi import conformance as cf
    # 200×150: a sixteenth of the rays, every level of the tree
    opt = cf.Options(tachyon=tachyon_nox, out=str(tmp_path / "cmp"), res=(200, 150), timeout=600)
    row = cf.check_scene(str(COTANGENT), opt, "sage_cotangent_spheres")
    line = cf.summary_line(row)
    print("\n" + line)
    b = cf.Bounds()
    assert row["antialiased"] and row.get("floor_mae") is not None, line
    for key, fkey in (("mae", "floor_mae"), ("fg_mae", "floor_fg_mae")):
        limit = b.floor_factor * row[fkey] + b.mae
        assert row[key] <= limit, f"{key} {row[key]:.3f} > {limit:.3f}: {line}"
    assert row["status"] == "pass", f"{'; '.join(row['reasons'])}: {line}"


def test_the_bench_part_times_both_renderers(tachyon_nox, examples_dir):
    from tachyon2mi.bench import deep_rays
    assert deep_rays.SCENE == COTANGENT
    scene = examples_dir / "2balls.dat"
    if not scene.is_file():
        pytest.skip(f"{scene} not found")
    (row,) = deep_rays.run(pairs=1, scene=scene)
    assert row["scene"] == "2balls" and row["levels"] >= 1
    for key in ("tachyon_wall", "ours_wall", "tachyon_cpu", "ours_cpu", "render_s", "ours_mb"):
        assert row[key] > 0, key
    assert row["cpu_ratio"] == pytest.approx(row["ours_cpu"] / row["tachyon_cpu"])
