"""A SCALARVOL in a clip group (spec §3.8, §9.2): what tachyon-nox draws, the faithful
engine against it, and the native scene's cut medium (docs/native-features.md).

tachyon-nox discards the volume box's *face* hits on the clipped side, and the march over
the ray's whole chord does not depend on which face was hit: a ray whose front face is
clipped but whose back face is kept shows one pass over the whole chord (instead of
Tachyon's two), a ray with both clipped shows what lies behind. The native scene cuts its
medium instead (:mod:`tachyon2mi.native.volume_clip`): σ_t is 0 on the clipped side.
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")

import test_volumes as tv   # noqa: E402  (scene writer, tachyon-nox runner, synthetic grids)
from tachyon2mi import model, parser   # noqa: E402
from tachyon2mi.options import RenderOptions   # noqa: E402
from tachyon2mi.render import render   # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PLANES = ["1 0 0 0.1", "0 0 1 0.05", "0 0 -1 0.05", "0.6 0.3 0.74 0.1", "1 0 0 -5"]


def _clipped(path, plane):
    """Put the scene's SCALARVOL of ``path`` in a clip group of one plane."""
    t = path.read_text().replace("SCALARVOL", f"START_CLIPGROUP NUMPLANES 1\n {plane}\nSCALARVOL")
    path.write_text(t.replace("END_SCENE", "END_CLIPGROUP\nEND_SCENE"))
    return path


@pytest.mark.parametrize("plane", PLANES)
def test_faithful_clipped_volume_matches_tachyon(tmp_path, tachyon_nox, plane):
    """A random 16×12×10 volume seen in perspective, cut by planes across the view (front or
    back faces clipped), edge-on-ish, oblique and beyond the box. Measured: max error
    1.5·10⁻⁵ (one 16-bit step) for every plane; before the box's face hits were clipped,
    0.20 to 0.77 with 249 to 549 of 1728 pixels off by more than 1/255."""
    p = _clipped(tv.make_scene(tmp_path, tv.volumes_of_kind("random")), plane)
    nox, _ = tv.nox_render(tachyon_nox, p)
    img = render(parser.parse(str(p)), RenderOptions(spp=1)).image
    assert np.abs(np.clip(img, 0, 1) - nox).max() <= 2 * tv.LSB16


def test_clipped_volume_still_blocks_light(tmp_path, tachyon_nox):
    """Spec §3.8's quirk for a volume box (opacity 1, not a shadow caster): clipped away
    entirely, it still darkens the floor below it to its ambient level in tachyon-nox, and
    in the faithful engine (max error one 16-bit step)."""
    np.zeros((8, 8, 8), np.uint8).tofile(tmp_path / "z.raw")
    floor = "PLANE CENTER 0 -2 0 NORMAL 0 1 0 TEXTURE AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0"
    p = tv.make_scene(tmp_path, None, dim=(8, 8, 8), fname="z.raw", box=("-1 -0.5 -1", "1 0.5 1"),
                      center="0 3 -6", viewdir="0 -0.5 1", res=(32, 32),
                      extra=f"LIGHT CENTER 0 6 0 RAD 0 COLOR 1 1 1\n{floor}")
    p = _clipped(p, "0 1 0 -5")                       # every point of the box is clipped
    nox, _ = tv.nox_render(tachyon_nox, p)
    assert abs(nox[..., 0].min() - 0.1) < 1e-3        # the floor's shadow: ambient only
    img = render(parser.parse(str(p)), RenderOptions(spp=1)).image
    assert np.abs(np.clip(img, 0, 1) - nox).max() <= 2 * tv.LSB16


# --------------------------------------------------------------------------- the native medium

def _constant_volume():
    from tachyon2mi.volumes import load_volume
    vd = load_volume(model.ScalarVol((-1, -1, -1), (1, 1, 1), (16, 12, 10), "x", None, 0))
    vd.data = np.full((10, 12, 16), 150, np.uint8)
    vd.stand_in = False
    return vd


def _chord_integral(vd, planes, xs=None, n=4000):
    """∫ s dz along the rays x, y = const through the box [-1, 1]³ (x, y on the grid
    ``xs``², by default 32 cell centres over [-1, 1]), read from the σ_t ``gridvolume`` the
    native scene loads (nearest filter: n midpoint samples are exact to 1/n of a cell)."""
    import drjit as dr
    from tachyon2mi.native.volume_clip import clip_medium
    from tachyon2mi.plugins.tachyon_volume import medium_dict
    med = medium_dict(vd, None, albedo="heat")
    if planes:
        med = clip_medium(med, vd, planes)
    vol = mi.load_dict(med["sigma_t"])
    xs = (np.arange(32) + 0.5) / 32 * 2 - 1 if xs is None else np.asarray(xs, np.float64)
    gx, gy = np.meshgrid(xs, xs)
    zs = (np.arange(n) + 0.5) / n * 2 - 1
    P = np.stack(np.broadcast_arrays(gx[..., None], gy[..., None], zs[None, None, :]), -1).reshape(-1, 3)
    it = dr.zeros(mi.Interaction3f, len(P))
    it.p = mi.Point3f(*[mi.Float(P[:, a]) for a in range(3)])
    s = np.asarray(vol.eval_1(it)).reshape(len(xs), len(xs), n)
    return gx, gy, s.mean(-1) * 2


CUTS = [  # plane, exact chord length inside it for the ray (x, y), measured max error
    ((1, 0, 0, 0.1), lambda x, y: np.where(x <= 0.1, 2.0, 0.0), 0.0),
    ((0, 0, 1, 0.0), lambda x, y: np.ones_like(x), 0.0),
    ((1, 0, 1, 0.3), lambda x, y: np.clip(1.3 - x, 0, 2), 0.0216),
    ((0.6, 0.3, 0.74, 0.1), lambda x, y: np.clip((0.1 - 0.6 * x - 0.3 * y) / 0.74 + 1, 0, 2), 0.0257),
]


@pytest.mark.parametrize("plane,exact,measured", CUTS)
def test_native_volume_cut_chord_lengths(plane, exact, measured):
    """The cut σ_t grid's chord length per ray against the exact one. Axis-aligned planes:
    0 here. z = 0 lies on a boundary of the split cells; x = 0.1 does not (the cut falls at
    x = 0.1034), but no ray of this grid passes between the two. Oblique
    planes: the error stays within cut_error/|n_z| (0.0165/0.707 = 0.023 and
    0.0196/0.74 = 0.026) and was measured at 0.0216 and 0.0257 (mean 0.007). Unclipped, the
    error is the whole clipped part of the chord (up to 2)."""
    from tachyon2mi.native import volume_clip as vc
    vd = _constant_volume()
    gx, gy, L = _chord_integral(vd, [plane])
    err = np.abs(L / (150 / 255) - exact(gx, gy))
    f = vc.split_factors(vd, [plane])
    n = np.asarray(plane[:3], float)
    bound = vc.cut_error(vd, [plane], f) * np.linalg.norm(n) / abs(n[2]) if n[2] else 0.0
    assert err.max() <= max(measured * 1.05, 1e-6)
    assert err.max() <= bound + 1e-6


def _native_scene(tmp_path, plane):
    np.full((10, 12, 16), 150, np.uint8).tofile(tmp_path / "c.raw")
    p = tv.make_scene(tmp_path, None, proj="ORTHOGRAPHIC", dim=(16, 12, 10), fname="c.raw",
                      box=("-1 -1 -1", "1 1 1"), center="0 0 -3", viewdir="0 0 1", res=(32, 32),
                      background="0.2 0.3 0.4")
    return _clipped(p, plane) if plane else p


def _pixel_x(b):
    """World x of each pixel centre's ray (one row; the camera looks along z)."""
    d = b.load_dict({"type": "aov", "aovs": "pp:position"})
    d["sensor"]["sampler"] = {"type": "stratified", "sample_count": 1, "jitter": False}
    a = np.array(mi.render(mi.load_dict(d), spp=1, seed=0))
    return a[16, :, 0]


def test_native_clipped_volume_render(tmp_path):
    """``volpath`` through the cut medium, orthographic along z, no lights, BACKGROUND as a
    constant environment: the volume's albedo for byte 150 has blue 0, so the blue channel
    is 0.4·exp(−σ_t·L) in expectation (σ_t = 150/255 · 2.5/|MAX − MIN|, L the chord inside
    the plane). Plane x ≤ 0.12 (the split grid cuts at x = 0.1207): L = 2 left of it, 0
    right of it (the unclipped medium gives L = 2 everywhere). 256 stratified samples a
    pixel, mean over the 288 pixels wholly left and the 208 wholly right of the cut:
    measured errors 3·10⁻⁵ (left; pixel-to-pixel spread 8·10⁻⁴) and 10⁻⁷ (right)."""
    from tachyon2mi.errors import WarningSink
    from tachyon2mi.native import build
    p = _native_scene(tmp_path, "1 0 0 0.12")
    sink = WarningSink()
    b = build(parser.parse(str(p)), warn=sink.warn, background="emitter")
    assert not [str(w) for w in sink.items]            # no "not clipped" warning any more
    d = b.load_dict({"type": "volpath", "max_depth": 64})
    d["sensor"]["sampler"] = {"type": "stratified", "sample_count": 256}
    img = np.array(mi.render(mi.load_dict(d), spp=256, seed=5))[..., 2]
    x = _pixel_x(b)
    half = (x[1] - x[0]) / 2
    left = img[8:24][:, x < 0.12 - half]
    right = img[8:24][:, x > 0.1207 + half]
    assert left.size == 288 and right.size == 208
    sigma = 150 / 255 * 2.5 / np.sqrt(12)
    assert abs(left.mean() - 0.4 * np.exp(-2 * sigma)) < 5e-4, left.mean()
    assert abs(right.mean() - 0.4) < 1e-5, right.mean()


def test_native_cut_agrees_with_tachyon_where_the_plane_is_edge_on(tmp_path, tachyon_nox):
    """Seen edge-on (the plane's normal across the rays), Tachyon's rule (a ray shows the
    volume when its entry or exit point is kept) and the cut medium show the volume at the
    same pixels: 0 of 1024 differ for x ≤ 0.12 (unclipped: 416 would). Seen face-on
    (z ≤ 0), Tachyon shows one pass over the whole chord at every pixel of the box, the cut
    medium half the chord (docs/native-features.md)."""
    from tachyon2mi.native import build
    p = _native_scene(tmp_path, "1 0 0 0.12")
    nox, _ = tv.nox_render(tachyon_nox, p)
    seen_nox = np.abs(nox - [0.2, 0.3, 0.4]).max(-1) > 1e-3
    x = _pixel_x(build(parser.parse(str(p)), background="emitter"))
    _, _, L = _chord_integral(_constant_volume(), [(1, 0, 0, 0.12)], xs=x)
    assert seen_nox.sum() == 19 * 32                   # the left 19 columns
    assert (seen_nox != (L > 0)).sum() == 0


def test_export_of_a_clipped_volume(tmp_path):
    """``--export`` writes the cut σ_t grid as a .vol file beside the XML (no plugin
    needed); the XML renders to the in-process image exactly (mean abs error 0, 16 spp,
    the same seed). Before, any SCALARVOL failed to export (Mitsuba's XML writer cannot
    write an ``mi.VolumeGrid``)."""
    from tachyon2mi.native import build
    p = _native_scene(tmp_path, "1 0 1 0.3")
    out = tmp_path / "out"
    out.mkdir()
    r = subprocess.run([sys.executable, "-m", "tachyon2mi", str(p), "--export", str(out / "scene.xml")],
                       capture_output=True, text=True, env={**os.environ, "PYTHONPATH": REPO})
    assert r.returncode == 0, r.stderr
    vols = sorted(n for n in os.listdir(out) if n.endswith(".vol"))
    assert len(vols) == 2 and 'type="tachyon' not in (out / "scene.xml").read_text()
    shapes = sorted([int(v) for v in mi.VolumeGrid(str(out / n)).size()] for n in vols)
    assert shapes == [[16, 12, 10], [128, 12, 80]]     # albedo; σ_t split 8× in x, z
    a = np.array(mi.render(mi.load_dict(build(parser.parse(str(p))).load_dict()), spp=16, seed=7))
    c = np.array(mi.render(mi.load_file(str(out / "scene.xml")), spp=16, seed=7))
    assert a.shape == c.shape and np.abs(a - c).mean() <= 1 / 255
