"""Bond cylinders as curves (tachyon2mi/native/bonds.py): which ends count as hidden, the
silhouettes and hit points against the faithful engine and Mitsuba's own ``cylinder``, the
``cylinder.<i>.*`` keys and the XML export."""
from __future__ import annotations

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")

from tests.test_native import _hits, _write, scene_text, tex  # noqa: E402


def test_hidden_ends_rule():
    from tachyon2mi.native.bonds import hidden_ends
    # spheres: an atom of radius 1 at the origin, a small one (0.1) at x = 5, a transparent one at x = -5
    c = np.array([[0.0, 0, 0], [5, 0, 0], [-5, 0, 0]])
    R = np.array([1.0, 0.1, 1.0])
    sop = np.array([True, True, False])
    base = np.array([[0.0, 0, 0],      # 0: origin -> (2, 0, 0): base inside, apex in the open
                     [0, 0, 0],        # 1: half-bond origin -> (2.5, 0, 0)
                     [5, 0, 0],        # 2: its partner from the small atom (radius 0.1 < 0.2: not hidden)
                     [0, 0, 0],        # 3: origin -> (0, 2.5, 0) (half-bond) ...
                     [0, 5, 0],        # 4: ... partner from an atom at (0, 5, 0) (added below)
                     [-5, 0, 0],       # 5: from the transparent atom
                     [0, 0, 0]])       # 6: bent partner of 3: meets it at (0, 2.5, 0) off its line
    apex = np.array([[2.0, 0, 0], [2.5, 0, 0], [2.5, 0, 0], [0, 2.5, 0], [0, 2.5, 0], [-3, 0, 0],
                     [0, 2.5, 0]])
    base[6] = [1.0, 4.0, 0]
    r = np.full(7, 0.2)
    c = np.vstack([c, [[0, 5, 0]]])
    R, sop = np.append(R, 1.0), np.append(sop, True)
    h = hidden_ends(base, apex, r, np.ones(7, bool), c, R, sop)
    assert h[0].tolist() == [True, False]
    assert h[1].tolist() == [True, False]           # its partner's far end is in the open
    assert h[2].tolist() == [False, True]           # the small atom does not hide its base; 1 hides its apex
    assert h[5].tolist() == [False, False]          # a transparent atom hides nothing
    assert h[6].tolist() == [False, False]
    # 3 and 4 meet at (0, 2.5, 0) along one line, both far ends inside atoms; 6 ends there too,
    # so the joint has three ends and is not a half-bond pair
    assert h[3, 0] and h[4, 0] and not h[3, 1] and not h[4, 1]
    h2 = hidden_ends(base[:5], apex[:5], r[:5], np.ones(5, bool), c, R, sop)
    assert h2[3].tolist() == [True, True] and h2[4].tolist() == [True, True]
    # a licorice bond (atom radius = bond radius) counts: the ball is the atom
    assert hidden_ends(base[:1], apex[:1], [1.0], [True], c[:1], [1.0], [True])[0, 0]
    # an opaque bond only
    assert not hidden_ends(base[:1], apex[:1], r[:1], [False], c, R, sop)[0].any()


ATOMS = [(-1.2, 0.1, 0.3), (0.0, 0.0, 0.0), (1.1, 0.4, -0.2), (0.3, 1.2, 0.5), (-0.4, -1.0, 0.4)]
EDGES = [(0, 1), (1, 2), (1, 3), (1, 4)]


def _molecule(radius=0.35, bond=0.12):
    """A VMD-like molecule: atoms and two half-bonds of the atoms' colours per bond."""
    cols = ["1 0 0", "0.8 0.8 0.8", "0 0 1", "0 1 0", "1 1 0"]
    out = [f"SPHERE CENTER {' '.join(map(str, a))} RAD {radius} {tex(c=cols[i])}" for i, a in enumerate(ATOMS)]
    for i, j in EDGES:
        m = (np.array(ATOMS[i]) + ATOMS[j]) / 2
        for k in (i, j):
            out.append(f"FCYLINDER BASE {' '.join(map(str, ATOMS[k]))} APEX {' '.join(map(str, m))} "
                       f"RAD {bond} {tex(c=cols[k])}")
    out.append(f"FCYLINDER BASE 2 -1 0 APEX 2 1 0.5 RAD 0.1 {tex(c='1 0 1')}")   # a free cylinder
    return "\n".join(out)


CAMS = ["CENTER 0.2 0.3 -4 VIEWDIR 0 0 1 UPDIR 0 1 0",
        "CENTER 3 2 -2.5 VIEWDIR -0.7 -0.45 0.55 UPDIR 0 1 0"]


@pytest.mark.parametrize("cam", CAMS)
def test_bond_curves_draw_the_faithful_silhouette(tmp_path, cam):
    """Half-bonds become curves (the free cylinder stays a ``cylinder``); coverage equals the
    faithful engine's and hit points equal those of Mitsuba's own cylinders."""
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.parser import parse
    from tachyon2mi.render import render
    p = _write(tmp_path, scene_text(_molecule(), res=(64, 48), cam=cam))
    b, _, aov = _hits(p)
    assert sorted(b.bond_segments) == list(range(8)) and list(b.cylinder_keys) == [8]
    ref = render(parse(p), RenderOptions(spp=1)).alpha
    assert ref.sum() > 300
    # measured: 0 differing pixels of 3072 for both cameras
    assert np.abs(aov[..., 0] - ref).sum() <= 1
    _, _, cyl = _hits(p, gradients=True)               # gradients: built-in cylinders
    both = (aov[..., 0] > 0) & (cyl[..., 0] > 0)
    # measured: max 3e-6 (float32 of positions about 1 from the origin)
    assert np.abs(aov[both, 1:4] - cyl[both, 1:4]).max() < 1e-4


def test_vmd_scenes_bonds_are_curves_and_exact(shared):
    """VMD's CPK / licorice exports from the corpus: every bond a curve segment, coverage
    the faithful engine's pixel for pixel."""
    from tachyon2mi.native import build
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.parser import parse
    from tachyon2mi.render import render
    for name in ("vmd_enantiomers_vmdscene.dat", "vmd_gammps_DPP.dat", "vmd_cubevis_vmdscene.dat"):
        p = shared / "corpus" / name
        b = build(p)
        assert len(b.bond_segments) == len(b.scene.geometry.cylinders) and not b.cylinder_keys, name
        ref = render(parse(p), RenderOptions(spp=1)).alpha
        _, _, aov = _hits(p)
        # measured: 0 differing pixels (of 5.7-7.0e5) in each
        assert np.abs(aov[..., 0] - ref).sum() <= 2, name


def test_cylinder_keys_drive_the_curve(tmp_path):
    import tachyon2mi
    ts = tachyon2mi.load_string(scene_text(_molecule(), res=(32, 24), cam=CAMS[0]), engine="mitsuba")
    p = ts.params
    key, j = ts.built.bond_segments[2]
    assert np.allclose(np.array(p["cylinder.2.apex"]).ravel(), (np.array(ATOMS[1]) + ATOMS[2]) / 2, atol=1e-6)
    p["cylinder.2.apex"] = mi.Point3f(0.5, 0.5, 0.5)
    p["cylinder.2.radius"] = mi.Float(0.05)
    p.update()
    cp = np.array(mi.traverse(ts.scene)[f"{key}.control_points"]).reshape(-1, 8)
    assert np.allclose(cp[j], [*ATOMS[1], 0.05, 0.5, 0.5, 0.5, 0.05], atol=1e-6)
    others = [jj for jj in range(len(cp)) if jj != j]
    assert np.all(cp[others, 3] > 0.1)              # the other segments keep their radius
    img = ts.render(spp=2, integrator="direct")
    assert np.isfinite(np.array(img)).all()


def test_export_writes_the_curves(tmp_path):
    """The XML references each bond curve as a linearcurve text file beside it and renders
    to the in-process image (mean abs error <= 1/255)."""
    from tachyon2mi.native import build
    from tachyon2mi.native.export import export
    p = _write(tmp_path, scene_text(_molecule(), res=(32, 24), cam=CAMS[1], extra="BACKGROUND 0.3 0.3 0.3\n"
                                    "LIGHT CENTER 4 4 -6 RAD 0 COLOR 1 1 1"))
    b = build(p)
    files = export(b, str(tmp_path / "m.xml"))
    curves = [f for f in files if f.endswith(".txt")]
    assert len(curves) == len(b.bond_curves) == 5
    assert 'type="linearcurve"' in (tmp_path / "m.xml").read_text()
    a = np.array(mi.render(mi.load_dict(b.load_dict()), spp=8, seed=3))
    c = np.array(mi.render(mi.load_file(str(tmp_path / "m.xml")), spp=8, seed=3))
    assert a.shape == c.shape and np.abs(a - c).mean() <= 1 / 255
