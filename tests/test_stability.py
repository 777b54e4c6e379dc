"""Where methods fail: self-intersection, tiny things, degenerate and extreme input.

The cases live in :data:`tachyon2mi.bench.stability.CASES` (``python -m
tachyon2mi.bench.stability`` prints the measured table).  Each is one small scene, run in
this process and, where it renders, also by tachyon-nox from the same text:

* ``compare`` cases must meet the conformance bounds (``within`` ≥ 99 %, ``mae`` ≤ 0.5/255,
  whole and foreground, foreground count within 1 %);
* ``render`` cases must render (never a refusal, a crash or a NaN pixel: the float image
  is finite and ``stats`` has no ``nonfinite_pixels``), with Tachyon's image where Tachyon's
  answer is sensible, otherwise with the outcome stated in the case (e.g. a STRI with
  zero normals is shaded as the TRI with the same vertices);
* ``error`` cases must be refused with a SceneError that gives ``line:col``.

The cases that miss today are ``xfail(strict=True)`` with the measured figures (48×48
unless stated).
"""
from __future__ import annotations

import numpy as np
import pytest

from tachyon2mi import conformance as cf
from tachyon2mi import memory
from tachyon2mi.bench import stability as st

XFAIL = {}

COMPARE = [n for n, c in st.CASES.items() if c.kind == "compare"]
RENDER = [n for n, c in st.CASES.items() if c.kind == "render"]
ERROR = [n for n, c in st.CASES.items() if c.kind == "error"]

# render cases whose outcome is Tachyon's (compared with the conformance bounds)
AS_TACHYON = [n for n in RENDER if "as Tachyon" in st.CASES[n].what]


def _params(names):
    return [pytest.param(n, id=n, marks=[pytest.mark.xfail(strict=True, reason=XFAIL[n])] if n in XFAIL else [])
            for n in names]


def _line(r):
    if "within" not in r:
        return f"{r['case']}: {r['outcome']}: {r.get('ours_error') or r.get('ref_error')}"
    return (f"{r['case']}: within {100 * r['within']:.2f}% mae {r['mae']:.3f} fg within "
            f"{100 * r['fg_within']:.2f}% fg mae {r['fg_mae']:.3f} fg px {r['fg_ref']}/{r['fg_ours']} "
            f"max {r['max_err']}")


def _rendered_finite(r):
    assert r["outcome"] == "rendered", f"refused: {r.get('ours_error')}"
    assert r["finite"], f"non-finite pixels in the float image: {r['case']}"
    assert not r["stats"].get("nonfinite_pixels"), r["stats"]


def _as_tachyon(r):
    assert "within" in r, f"Tachyon rendered nothing: {r.get('ref_error')}"
    line = _line(r)
    print("\n" + line)
    ok, reasons = cf.bounds_ok(r, antialiased=False)
    assert ok, f"{'; '.join(reasons)}: {line}"


@pytest.mark.parametrize("name", _params(COMPARE))
def test_matches_tachyon(name, examples_dir, tachyon_nox):
    r = st.run_case(name)
    _rendered_finite(r)
    _as_tachyon(r)


@pytest.mark.parametrize("name", _params(AS_TACHYON))
def test_degenerate_input_renders_as_tachyon(name, tachyon_nox):
    r = st.run_case(name)
    _rendered_finite(r)
    _as_tachyon(r)


def _ours(text, **opts):
    r = st.render_ours(text, **opts)
    assert r.error is None, r.error
    assert np.isfinite(r.image).all() and not r.stats.get("nonfinite_pixels")
    return r


def test_stri_with_zero_normals_is_shaded_as_its_triangle():
    # Tachyon normalises the zero normal to NaN and shows ambient only (fg mae 78.6/255
    # against ours); we use the face normal, i.e. what a TRI with these vertices gives
    c = st.CASES["STRI with zero vertex normals"]
    a = _ours(c.text)
    b = _ours(c.text.replace("STRI V0 -1.5 -0.8 0 V1 0 -0.8 0 V2 -0.75 0.8 0 N0 0 0 0 N1 0 0 0 N2 0 0 0",
                             "TRI V0 -1.5 -0.8 0 V1 0 -0.8 0 V2 -0.75 0.8 0"))
    assert (a.u8 != st.background_u8(c.text)).any(axis=2).sum() > 50       # it is drawn
    np.testing.assert_array_equal(a.u8, b.u8)


def test_zero_radius_cylinders_are_not_drawn():
    # Tachyon draws a 1-pixel ambient line where a pixel's ray meets the axis exactly
    # (within 97.79%, fg within 95.55%, max 188 at 48x48): not a sensible outcome
    c = st.CASES["zero radius FCYLINDER and CYLINDER"]
    a = _ours(c.text)
    b = _ours(st.scene(st.FLOOR))
    np.testing.assert_array_equal(a.u8, b.u8)


def test_zero_length_fcylinder_warns():
    r = _ours(st.CASES["zero-length FCYLINDER (BASE = APEX)"].text)
    assert any("BASE = APEX" in w and ":13:" in w for w in r.warnings), r.warnings


@pytest.mark.parametrize("name", ["UPDIR parallel to VIEWDIR", "UPDIR zero"])
def test_degenerate_updir_warns_and_picks_a_perpendicular(name):
    c = st.CASES[name]
    r = _ours(c.text)
    assert any("UPDIR" in w and "warning" in w and ":4:" in w for w in r.warnings), r.warnings
    # VIEWDIR is +z: the up chosen is +y, so the image is the one with UPDIR 0 1 0
    ref = _ours(st.scene(st.TREE))
    np.testing.assert_array_equal(r.u8, ref.u8)


def test_antialiasing_1000_renders_in_passes(monkeypatch, tachyon_nox):
    calls = []
    real = memory.passes

    def spy(*a, **k):
        plan = real(*a, **k)
        calls.append(plan)
        return plan

    monkeypatch.setattr(memory, "passes", spy)
    name = "ANTIALIASING 1000, 4x4, --max-memory 2M"
    r = st.run_case(name)
    _rendered_finite(r)
    assert calls and sum(calls[-1]) == 1001 and len(calls[-1]) > 1, calls
    assert r["stats"]["passes"] == len(calls[-1]) and r["stats"]["spp"] == 1001, r["stats"]
    # Tachyon's own noise floor (1 thread against 2: different jitter streams)
    text = st.CASES[name].text
    one, _ = st.render_tachyon(text, args=["-numthreads", "1"])
    two, _ = st.render_tachyon(text, args=["-numthreads", "2"])
    floor = cf.compare(one, two)
    ok, reasons = cf.bounds_ok(r, antialiased=True, floor=floor)
    assert ok, f"{reasons}: {_line(r)}"          # measured: mae 0.521, floor 0.396


def test_every_render_case_is_finite():
    # the cases above with a stated outcome of their own, and all the rest, never refused
    # and never NaN (Tachyon not needed)
    for name in RENDER:
        r = st.render_ours(st.CASES[name].text, **st.CASES[name].opts)
        assert r.error is None, f"{name}: {r.error}"
        assert np.isfinite(r.image).all() and not r.stats.get("nonfinite_pixels"), name


@pytest.mark.parametrize("name", ERROR)
def test_refused_with_location(name):
    c = st.CASES[name]
    r = st.render_ours(c.text, **c.opts)
    assert r.error is not None and r.image is None, f"{name} rendered"
    assert st._LOCATED.search(r.error), r.error
    assert "^" in r.error                          # the source line with a caret


def test_earlier_duplicates_keeps_the_last_copy_of_each_group():
    from tachyon2mi.compile.geometry import _dedupe, earlier_duplicates
    rows = np.array([[0.0, 1, 2], [5, 5, 5], [-0.0, 1, 2], [0.0, 1, 2.0000001], [5, 5, 5]])
    dropped, kept = earlier_duplicates(rows, np.ones(5, bool))
    assert dropped.tolist() == [True, True, False, False, False]      # -0.0 == 0.0
    assert kept.tolist() == [2, 4, 2, 3, 4]
    # an ineligible copy neither drops nor is dropped
    dropped, _ = earlier_duplicates(rows, np.array([True, True, False, True, True]))
    assert dropped.tolist() == [False, True, False, False, False]
    # casting and filtering copies are grouped apart; a dropped filtering copy's 1 - opacity
    # moves to the kept one
    casts = np.array([False, True, False, True, True])
    op = np.array([0.25, 1.0, 0.5, 1.0, 1.0])
    dropped, factor = _dedupe(rows, np.ones(5, bool), casts, op)
    assert dropped.tolist() == [True, True, False, False, False]
    np.testing.assert_allclose(factor, [1, 1, 0.75, 1, 1])


@pytest.mark.parametrize("spread,n,n_big", [(1.0, 400, 5), (1e6, 400, 5), (1.0, 3000, 120)])
def test_proxy_neighbours_equals_brute_force(spread, n, n_big):
    """The grid (a spatial hash) and the big-sphere path find exactly the pairs a brute
    force finds, also for a scene a million cells wide, with entries that reach nowhere,
    and with enough big ones to take several blocks of distances."""
    from tachyon2mi.compile.geometry import proxy_neighbours
    rng = np.random.default_rng(7)
    c = rng.uniform(-1, 1, (n, 3)) * np.array([spread, 1, 1])
    r = rng.uniform(0.01, 0.08, n)
    r[:5] = [0.9, 0.0, 0.0, 0.5, 2.0]          # big ones, and two that are not drawn
    r[5:n_big] = rng.uniform(0.4, 0.9, max(n_big - 5, 0))
    ext = r * 1.8
    src = rng.uniform(size=n) < 0.7
    start, index = proxy_neighbours(c, r, ext, src)
    got = {(a, int(b)) for a in range(n) for b in index[start[a]:start[a + 1]]}
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    live = r + ext > 0
    ok = (d < r[:, None] + ext[None, :]) & src[:, None] & live[:, None] & live[None, :]
    np.fill_diagonal(ok, False)
    want = set(zip(*(x.tolist() for x in np.nonzero(ok))))
    assert got == want


@pytest.mark.parametrize("n,n_big", [(10, 0), (8001, 0), (2000, 300)])
def test_sphere_proxies_enclose_their_spheres_tightly(n, n_big):
    """Every proxy face lies on a plane tangent to its sphere (plus the float margin) or
    outside it, the proxies are closed, each sphere's reach is its farthest vertex, and
    the icosahedron (up to ICO_MAX spheres) spans 1.0705 r along each axis. ``n_big``
    spheres 20× larger get 320-face geodesic proxies (too many for exact sphere shapes)."""
    from tachyon2mi.compile.geometry import ICO_MAX, sphere_proxies
    rng = np.random.default_rng(3)
    c = rng.uniform(-5, 5, (n + n_big, 3))
    r = np.r_[rng.uniform(0.2, 0.4, n), rng.uniform(0.2, 0.4, n_big) * 20]
    pos, faces, owner, reach = sphere_proxies(c, r)
    per = 20 if n <= ICO_MAX else 8
    assert len(faces) == per * n + 320 * n_big
    n_small, n = n, n + n_big
    tri = pos[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    plane = np.abs(np.einsum("ij,ij->i", nrm, tri[:, 0] - c[owner]))
    rel = plane / r[owner]
    assert rel.min() >= 1.0
    # a geodesic sphere's faces are not all tangent (its smallest in-radius is scaled to r)
    geo = (np.arange(n) >= n_small)[owner]
    assert rel[~geo].max() < 1.0 + 2e-4 and (rel[geo].max() < 1.004 if geo.any() else True)
    # closed: every edge is shared by exactly two faces
    e = np.sort(np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], 1).reshape(-1, 2), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert (counts == 2).all()
    far = np.zeros(n)
    np.maximum.at(far, np.repeat(owner, 3), np.linalg.norm(pos[faces.ravel()] - c[np.repeat(owner, 3)], axis=1))
    assert np.all(reach >= far) and np.all(reach < far * (1 + 1e-6) + 3e-6)
    if per == 20 and n_big == 0:
        lo = np.full((n, 3), np.inf)
        np.minimum.at(lo, np.repeat(owner, 3), pos[faces.ravel()])
        phi = (1 + 5 ** 0.5) / 2
        # standard orientation: the vertices (0, ±1, ±φ)·s and their cyclic permutations,
        # s chosen so that the faces are tangent to the unit sphere
        box = phi / np.sqrt(1 + phi * phi) * 1.2584085723648189
        np.testing.assert_allclose(c - lo, np.repeat(r[:, None], 3, 1) * box, rtol=2e-4, atol=1e-6)


@pytest.mark.parametrize("n", [50, 8001])
def test_rays_in_axis_planes_through_centres_never_slip_through_a_proxy(n):
    """Rays that lie exactly in an axis-aligned plane through a sphere's centre (a camera
    row level with a row of spheres, a light on a lattice axis) cross proxy edges that lie
    in that plane. Embree's triangle test is not watertight: with the 44-face truncated
    cube 1020 of 1.2 M such rays slipped between the triangles on both sides and missed
    every proxy (so the sphere). Every one of these rays meets its sphere."""
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    import mitsuba as mi
    from tachyon2mi.compile.geometry import sphere_proxies
    rng = np.random.default_rng(7)
    c = rng.uniform(-5, 5, (n, 3))
    r = rng.uniform(0.05, 0.3, n) if n < 1000 else rng.uniform(0.01, 0.03, n)
    pos, faces, owner, reach = sphere_proxies(c, r)
    m = mi.Mesh("proxies", len(pos), len(faces))
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float(pos.astype(np.float32).ravel())
    p["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    p.update()
    scene = mi.load_dict({"type": "scene", "m": m})
    k = 100_000
    for ax in range(3):
        a1, a2 = (ax + 1) % 3, (ax + 2) % 3
        i = rng.integers(0, n, k)
        ang = rng.uniform(0, 2 * np.pi, k)
        d = np.zeros((k, 3))
        d[:, a1], d[:, a2] = np.cos(ang), np.sin(ang)
        perp = np.zeros((k, 3))
        perp[:, a1], perp[:, a2] = -np.sin(ang), np.cos(ang)
        o = c[i] + perp * (rng.uniform(-0.99, 0.99, k) * r[i])[:, None] - d * rng.uniform(1, 20, k)[:, None]
        o[:, ax] = c[i, ax]                       # exactly in the plane (as the proxies' vertices)
        o, d = o.astype(np.float32), d.astype(np.float32)
        d[:, ax] = 0
        ray = mi.Ray3f(mi.Point3f(*(mi.Float(o[:, j]) for j in range(3))),
                       mi.Vector3f(*(mi.Float(d[:, j]) for j in range(3))))
        hit = np.array(scene.ray_intersect_preliminary(ray).is_valid())
        assert hit.all(), f"{np.count_nonzero(~hit)} of {k} rays in planes x{ax} = c slipped through"


def test_search_segments_end_at_their_maxt():
    """The integrator's rays carry their length to Embree: ``mi.Ray3f(o, d, x)`` would be the
    (o, d, time) overload and leave maxt infinite (every shadow ray then ran to the end of
    the scene)."""
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    import mitsuba as mi
    from tachyon2mi.plugins.engine.common import segment as _segment
    m = mi.Mesh("m", 3, 1)
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float([-1, -1, 3, 1, -1, 3, 0, 1, 3])
    p["faces"] = mi.UInt32([0, 1, 2])
    p.update()
    scene = mi.load_dict({"type": "scene", "m": m})
    o, d = mi.Point3f(0, 0, 0), mi.Vector3f(0, 0, 1)
    assert not scene.ray_intersect_preliminary(_segment(o, d, mi.Float(2.0))).is_valid()[0]
    assert scene.ray_intersect_preliminary(_segment(o, d, mi.Float(4.0))).is_valid()[0]
    assert not scene.ray_test(_segment(o, d, mi.Float(2.9)))[0]


@pytest.mark.xfail(strict=True, reason="known limit (README): the open prism misses steep rays "
                   "that meet the wall just above an end")
def test_steep_rays_into_a_cylinder_near_its_end_meet_its_proxy():
    """A ray that meets a capless cylinder's wall just above an end, nearly along the axis,
    comes in through the thin gap between prism and wall at the open end and leaves through
    the other end: it crosses no facet of the open prism (2141 of these 4000 rays miss; 1 of
    200,000 random steep rays through cylinder axes did). Closing the prism with squares at
    the ends caught them all, but a square lies in the plane of a RING that caps the
    cylinder (VMD's caps, room.dat's tabletop), and a search that steps past the square's
    proxy hit steps past the ring too (room, umr, msti lost 4–6 % of their pixels)."""
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    import mitsuba as mi
    from tachyon2mi.compile.geometry import _unit, tube_triangles
    rng = np.random.default_rng(11)
    n = 40
    base = 10.0 * np.stack(np.unravel_index(np.arange(n), (4, 5, 2)), 1) + rng.uniform(-1, 1, (n, 3))
    axis = _unit(rng.normal(size=(n, 3)))      # (10 apart: no ray meets another proxy first)
    axis[:10] = np.eye(3)[rng.integers(0, 3, 10)]          # some axis-aligned ones
    length = rng.uniform(0.5, 2.0, n)
    r = rng.uniform(0.02, 0.2, n)
    nseg = rng.choice([8, 17, 34, 64], n)
    faces, owner = tube_triangles(base, axis * length[:, None], r, nseg)
    m = mi.Mesh("tubes", 3 * len(faces), len(faces))
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float(faces.reshape(-1).astype(np.float32))
    p["faces"] = mi.UInt32(np.arange(3 * len(faces), dtype=np.uint32))
    p.update()
    scene = mi.load_dict({"type": "scene", "m": m})
    k = 4000
    i = rng.integers(0, n, k)
    a = axis[i]
    e1 = _unit(np.cross(a, rng.normal(size=(k, 3))))
    e2 = np.cross(a, e1)
    th = rng.uniform(0, 2 * np.pi, k)
    radial = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2
    gap = r[i] * (1 / np.cos(np.pi / nseg[i]) - 1)
    z_hit = rng.uniform(0.05, 0.4, k) * gap / (0.5 * r[i] / length[i])   # enters through the gap
    hit = base[i] + r[i, None] * radial + z_hit[:, None] * a
    d = _unit(a - 0.5 * (r[i] / length[i])[:, None] * radial)             # inward, nearly axial
    o = hit - d * (z_hit + 0.5)[:, None]
    ray = mi.Ray3f(mi.Point3f(*(mi.Float(o[:, j].astype(np.float32)) for j in range(3))),
                   mi.Vector3f(*(mi.Float(d[:, j].astype(np.float32)) for j in range(3))))
    pi = scene.ray_intersect_preliminary(ray)
    got = np.array(pi.is_valid()) & (owner[np.array(pi.prim_index).astype(np.int64) % len(owner)] == i)
    assert got.all(), f"{np.count_nonzero(~got)} of {k} steep rays missed their cylinder's proxy"
