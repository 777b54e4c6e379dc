"""TEXFUNC 0–10 (spec §8) and the noise table: Dr.Jit code against numpy transcriptions
written here (independent of the package), and against the real renderer.

The ``tachyon-nox`` tests render a 64×64 orthographic view straight at a plane
(AMBIENT 1, no lights, PPM48), where every pixel's hit point is known exactly
(spec §5), and compare the 16-bit output with the texture function evaluated at
those points.  They are skipped when the binary is absent.
"""
from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")
dr = pytest.importorskip("drjit")
mi.set_variant("llvm_ad_rgb")

from tachyon2mi import model, noise, texfuncs  # noqa: E402
from tachyon2mi.images import mipmap_levels  # noqa: E402  (the pyramid the lookups use)

F64 = dr.llvm.ad.Float64
A3d = dr.llvm.ad.Array3f64
RNG = np.random.default_rng(20261213)
TACHYON = shutil.which("tachyon-nox")
needs_tachyon = pytest.mark.skipif(TACHYON is None, reason="tachyon-nox not installed")

# Measured constants (see tachyon2mi/texfuncs/base.py for the evidence).
TWOPI = 6.28318530718
SPI = 3.1415926


def f32(v):
    return float(np.float32(v))


def tex(texfunc, **kw):
    r3 = lambda v: tuple(f32(x) for x in v)  # the parser stores float32 values (spec §2)
    fields = {k: r3(v) if isinstance(v, tuple) else v for k, v in kw.items()}
    return model.Texture(texfunc=texfunc, **fields)


def evaluate(tf, P, od=0.0, color=(1.0, 1.0, 1.0), double=True):
    """tf.eval at the (N,3) float64 points P, as an (N,3) numpy array."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    if double:      # exact points (the package accepts double-precision points too)
        p = A3d(*(F64(P[:, k]) for k in range(3)))
    else:           # the production path: mi.Point3f
        p = mi.Point3f(*(mi.Float(P[:, k].astype(np.float32)) for k in range(3)))
    odv = mi.Float(np.broadcast_to(np.asarray(od, dtype=np.float32), (len(P),)).copy())
    c = tf.eval(p, odv, mi.Color3f(*color), mi.Bool(True))
    return np.stack([np.broadcast_to(np.array(c[k]), (len(P),)) for k in range(3)], -1)


# --------------------------------------------------------------------------- numpy transcriptions


def np_lcg(seed, count):
    out, s = [], seed
    for _ in range(count):
        s = (1099087573 * s) % 2 ** 32          # step, then read (spec §6.10)
        out.append(s / 2 ** 32)
    return np.array(out)


def np_noise_table():
    raw = np.floor(np_lcg(1234567, 28 ** 3) * 12000).astype(np.int64).reshape(28, 28, 28)
    t = raw.copy()
    t[27, :, :] = t[0, :, :]
    t[:, 27, :] = t[:, 0, :]
    t[:, :, 27] = t[:, :, 0]
    return t


NP_TABLE = np_noise_table()
# One flat C array; reads past index 27 spill into the next row, past the end read 0.
NP_FLAT = np.concatenate([NP_TABLE.reshape(-1), np.zeros(1000, np.int64)])


def np_noise(P):
    a = np.abs(P)
    t = np.trunc(a)
    o = a - t
    i = t.astype(np.int64) % 28
    base = i[:, 0] * 784 + i[:, 1] * 28 + i[:, 2]

    def g(dx, dy, dz):
        return NP_FLAT[base + dx * 784 + dy * 28 + dz].astype(np.float64)

    def lerp(lo, hi, f):
        return lo + np.trunc(f * (hi - lo))

    ox, oy, oz = o.T
    n00, n10 = lerp(g(0, 0, 0), g(1, 0, 0), ox), lerp(g(0, 1, 0), g(1, 1, 0), ox)
    n01, n11 = lerp(g(0, 0, 1), g(1, 0, 1), ox), lerp(g(0, 1, 1), g(1, 1, 1), ox)
    return lerp(lerp(n00, n10, oy), lerp(n01, n11, oy), oz)


def cmod(t, n):
    return np.fmod(t, n)


def np_checker(P, center):
    q = P - center
    bits = np.floor(3 * np.abs(q) + 0.5) % 2
    odd = bits.sum(1) % 2 == 1
    return np.where(odd[:, None], [1, 0.2, 0], [0, 0.2, 1])


def np_marble(P):
    s = P[:, 0] + 0.0006 * np_noise(P)
    s = s * cmod(np.trunc(s), 25)
    i = np.clip(0.1 * np.abs(s - 10 - 20 * (0.05 * np.trunc(s))), 0, 1)
    return np.stack([(1 + np.sin(6.28 * i)) / 2, (1 + np.sin(16.28 * i)) / 2, (1 + np.cos(30.28 * i)) / 2], 1)


def np_wood(P, center, scale):
    w = (P - center) / scale
    with np.errstate(divide="ignore", invalid="ignore"):
        ang = np.where(w[:, 2] == 0, np.pi / 2, np.arctan(w[:, 0] / w[:, 2]))
    rho = np.hypot(w[:, 0], w[:, 2]) + 3 * np.sin(20 * ang + w[:, 1] / 150)
    g = cmod(np.trunc(rho + 0.5), 60)
    return np.where((g < 40)[:, None], [0.8, 1.0, 0.2], [0.0, 0.0, 0.0])


def np_cylu(a, b):
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.arccos(a / np.sqrt(a * a + b * b)) / TWOPI
    return np.where(b < 0, 1 - t, t)


def np_cylchecker(P, center):
    q = P - center
    u = np_cylu(q[:, 0], q[:, 1])
    with np.errstate(invalid="ignore"):
        bu = np.nan_to_num(np.trunc(np.abs(u) * 18) % 2, nan=0.0)
    bv = np.trunc(np.abs(q[:, 2]) * 10) % 2
    odd = (bu + bv) % 2 == 1
    return np.where(odd[:, None], [1, 0.2, 0], [0, 0.2, 1])


def np_wrap(u):
    u = u - np.trunc(u)
    return np.where(u < 0, u + 1, u)


def np_pyramid(img):
    """Levels by spec §8, written as plain loops over texels."""
    levels = max(img.shape[0].bit_length(), img.shape[1].bit_length())
    out = [img.astype(np.int64)]
    for _ in range(levels - 1):
        a = out[-1]
        r, c = a.shape[:2]
        if r > 1 and c > 1:
            b = np.zeros((r // 2, c // 2, 3), np.int64)
            for y in range(r // 2):
                for x in range(c // 2):
                    b[y, x] = (a[2 * y, 2 * x] + a[2 * y + 1, 2 * x]
                               + a[2 * y, 2 * x + 1] + a[2 * y + 1, 2 * x + 1]) >> 2
        elif r == 1:
            b = np.array([[(a[0, 2 * x] + a[0, 2 * x + 1]) >> 1 for x in range(c // 2)]])
        else:
            b = np.array([[(a[2 * y, 0] + a[2 * y + 1, 0]) >> 1] for y in range(r // 2)])
        out.append(b)
    return out


def np_bilinear(lvl, u, v):
    yr, xr = lvl.shape[:2]
    x, y = (xr - 1) * u, (yr - 1) * v
    ix, iy = np.trunc(x).astype(int), np.trunc(y).astype(int)
    px, py = (x - ix)[:, None], (y - iy)[:, None]
    jx, jy = np.minimum(ix + 1, xr - 1), np.minimum(iy + 1, yr - 1)
    a = lvl[iy, ix] + px * (lvl[iy, jx] - lvl[iy, ix])
    b = lvl[jy, ix] + px * (lvl[jy, jx] - lvl[jy, ix])
    return (a + py * (b - a)) / 255


def np_mip(pyr, u, v, m):
    n = len(pyr)
    out = np.zeros((len(u), 3))
    inside = (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    k = np.clip(m, 0, 1) * (n - 0.9999)
    for idx in np.nonzero(inside)[0]:
        fl = int(k[idx])
        uu, vv = u[idx:idx + 1], v[idx:idx + 1]
        if fl < n - 2:
            c1, c2 = np_bilinear(pyr[fl], uu, vv), np_bilinear(pyr[fl + 1], uu, vv)
            out[idx] = (c1 + (k[idx] - fl) * (c2 - c1))[0]
        else:
            out[idx] = np_bilinear(pyr[n - 1], uu, vv)[0]
    return out


def dominant(a, b):
    return a if abs(a) > abs(b) else b


def np_image(texfunc, P, img, center, rot, scale, od, ua=(1, 0, 0), va=(0, 1, 0)):
    q = P - np.array(center)
    r = np.linalg.norm(q, axis=1)
    S = abs(dominant(scale[0], scale[1]))
    if texfunc == 7:
        u, v = np_cylu(q[:, 0], q[:, 2]), q[:, 1]
        m = 0.05 * od * S / (8 * r + 1e-9)
    elif texfunc == 8:
        with np.errstate(invalid="ignore"):
            phi = np.arccos(-q[:, 1] / r)
            t = np.arccos((q[:, 0] / r) / np.sin(phi)) / TWOPI
        u, v = np.where(q[:, 2] > 0, t, 1 - t), phi / SPI
        m = 0.05 * od * S / (8 * r + 1e-9)
    else:
        u, v = q @ np.array(ua), q @ np.array(va)
        m = 0.05 * od * S * np.ones(len(q))
    u = np_wrap(u * scale[0] + rot[0])
    v = np_wrap(v * scale[1] + rot[1])
    return np_mip(np_pyramid(img), u, v, m)


def np_trilinear(vol, u, v, w):
    zr, yr, xr = vol.shape[:3]
    c = [(xr - 1) * u, (yr - 1) * v, (zr - 1) * w]
    lo = [np.trunc(a).astype(int) for a in c]
    fr = [(a - b)[:, None] for a, b in zip(c, lo)]
    hi = [np.minimum(l + 1, r - 1) for l, r in zip(lo, (xr, yr, zr))]
    g = lambda dx, dy, dz: vol[(lo, hi)[dz][2], (lo, hi)[dy][1], (lo, hi)[dx][0]].astype(float)
    lx = lambda dy, dz: g(0, dy, dz) + fr[0] * (g(1, dy, dz) - g(0, dy, dz))
    y0 = lx(0, 0) + fr[1] * (lx(1, 0) - lx(0, 0))
    y1 = lx(0, 1) + fr[1] * (lx(1, 1) - lx(0, 1))
    return (y0 + fr[2] * (y1 - y0)) / 255


def random_points(n, lo=-40.0, hi=40.0):
    return RNG.uniform(lo, hi, (n, 3))


# --------------------------------------------------------------------------- noise


def test_noise_table_matches_transcription_and_named_constants():
    assert noise.LCG_STEP_BEFORE_READ is True and noise.NOISE_SEED == 1234567
    table = noise.noise_table()
    assert table.shape == (28, 28, 28)
    np.testing.assert_array_equal(table, NP_TABLE)
    # first value: the state after one step, ⌊(1099087573·1234567 mod 2^32)/2^32·12000⌋
    assert table[0, 0, 0] == (1099087573 * 1234567 % 2 ** 32) * 12000 // 2 ** 32 == 3114
    assert table.min() >= 0 and table.max() < 12000


def test_noise_lookup_including_the_index_27_spill():
    P = np.concatenate([random_points(3000, -60, 60),
                        RNG.uniform(27, 28, (500, 3)) * RNG.choice([-1, 1], (500, 3)),   # every axis at 27
                        RNG.uniform(-1, 1, (200, 3)) + [27.5, 0, 0]])
    got = np.array(noise.noise_dr(F64(P[:, 0]), F64(P[:, 1]), F64(P[:, 2])))
    np.testing.assert_array_equal(got, np_noise(P))


# --------------------------------------------------------------------------- procedural


def test_constant_and_unlisted_numbers():
    for n in (0, 11, -1):
        tf = texfuncs.build(tex(n, color=(0.3, 0.5, 0.7)))
        assert tf.is_constant and not tf.uses_opticdist
        got = evaluate(tf, random_points(5), color=(0.3, 0.5, 0.7))
        np.testing.assert_allclose(got, np.tile([0.3, 0.5, 0.7], (5, 1)), atol=1e-7)
    assert not texfuncs.build(tex(3)).is_constant


def test_checker():
    P = random_points(4000)
    c = (0.3, -1.25, 2.0)
    got = evaluate(texfuncs.build(tex(1, center=c, scale=(3.0, 0.5, 2.0), rotate=(10.0, 20.0, 30.0))), P)
    np.testing.assert_allclose(got, np_checker(P, np.array(c, dtype=np.float32)), atol=1e-7)


def test_marble():
    P = np.concatenate([random_points(3000), random_points(1000, -300, 300)])
    got = evaluate(texfuncs.build(tex(3, center=(5.0, 5.0, 5.0))), P)
    np.testing.assert_allclose(got, np_marble(P), atol=2e-6)


def test_wood_including_wz_zero():
    c, s = np.array([0.5, -1.0, 2.0], np.float32), np.array([0.7, 1.5, -2.0], np.float32)
    P = random_points(3000)
    P[:200, 2] = c[2]                           # wz = 0: the π/2 branch
    got = evaluate(texfuncs.build(tex(4, center=tuple(c), scale=tuple(s))), P)
    np.testing.assert_allclose(got, np_wood(P, c.astype(float), s.astype(float)), atol=1e-7)


def test_gradient_noise_is_color_except_at_zero_noise():
    col = (0.25, 0.5, 1.0)
    c = np.array([1.5, -2.0, 0.25], np.float32).astype(float)
    P = random_points(2000)
    # a point where the table is 0: the noise there is exactly 0
    zx, zy, zz = np.argwhere(NP_TABLE == 0)[0]
    P[0] = c + [zx, zy, zz]
    f = np.clip(np_noise(P - c), 0.01, 1.0)[:, None]
    got = evaluate(texfuncs.build(tex(5, center=tuple(c))), P, color=col)
    np.testing.assert_allclose(got, f * np.array(col), atol=1e-7)
    np.testing.assert_allclose(got[0], 0.01 * np.array(col), atol=1e-7)


def test_cylindrical_checker_including_the_axis():
    c = np.array([0.1, 0.2, -0.3], np.float32).astype(float)
    P = random_points(3000, -3, 3)
    P[:50, :2] = c[:2]                          # on the Z axis: u is NaN, counts as even
    got = evaluate(texfuncs.build(tex(6, center=tuple(c))), P)
    np.testing.assert_allclose(got, np_cylchecker(P, c), atol=1e-7)


def test_grit_distribution():
    n = 200_000
    tf = texfuncs.build(tex(2))
    P = random_points(n)
    got = evaluate(tf, P, color=(1.0, 0.5, 0.25), double=False)
    r = got[:, 0]
    np.testing.assert_allclose(got[:, 1], 0.5 * r, rtol=1e-6)
    np.testing.assert_allclose(got[:, 2], 0.25 * r, rtol=1e-6)
    assert r.min() >= 0.8 - 1e-7 and r.max() <= 0.8 + 0.2 * 4095 / 4096 + 1e-6
    j = (r.astype(np.float64) - 0.8) / 0.2 * 4096
    assert np.abs(j - np.round(j)).max() < 0.01                  # on the 4096-grid
    assert abs(r.mean() - 0.9) < 1e-3                            # mean 0.9·COLOR
    hist = np.bincount(np.round(j).astype(int) // 256, minlength=16) / n
    assert np.abs(hist - 1 / 16).max() < 0.005                   # uniform
    a = evaluate(tf, P[:1000], double=False)
    tf.set_seed(7)
    b = evaluate(tf, P[:1000], double=False)
    assert np.mean(a[:, 0] != b[:, 0]) > 0.9                     # the seed changes the pattern
    tf.set_seed(0)
    np.testing.assert_array_equal(evaluate(tf, P[:1000], double=False), a)


# --------------------------------------------------------------------------- images


def test_mipmap_levels_odd_sizes():
    for shape in [(3, 5), (1, 7), (6, 1), (8, 8), (5, 9)]:
        img = RNG.integers(0, 256, (*shape, 3)).astype(np.uint8)
        got = mipmap_levels(img)
        want = np_pyramid(img)
        assert len(got) == len(want) == max(shape[0].bit_length(), shape[1].bit_length())
        assert got[-1].shape[:2] == (1, 1)
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)


def test_planar_image_closed_form_at_level_zero():
    # R = 4·column: bilinear is exact, so C_r = 4·(xres−1)·u/255 with u = wrap(x·S + R)
    img = np.zeros((4, 64, 3), np.uint8)
    img[..., 0] = 4 * np.arange(64)
    tf = texfuncs.build(tex(9, scale=(0.125, 1.0, 1.0), rotate=(0.25, 0.0, 0.0)), img)
    P = np.stack([RNG.uniform(-20, 20, 500), RNG.uniform(0, 0.99, 500), np.zeros(500)], 1)
    u = np_wrap(P[:, 0] * 0.125 + 0.25)
    got = evaluate(tf, P, od=0.0)
    np.testing.assert_allclose(got[:, 0], 4 * 63 * u / 255, atol=2e-6)
    # the far end u = 1 (x = xres − 1 exactly) reads the last texel
    tf1 = texfuncs.build(tex(9, scale=(1.0, 1.0, 1.0), rotate=(0.0, 0.0, 0.0)), img)
    np.testing.assert_allclose(evaluate(tf1, [[0.9999999999, 0.5, 0]])[0, 0], 252 / 255, atol=1e-6)


@pytest.mark.parametrize("texfunc", [7, 8, 9])
def test_image_maps_against_transcription(texfunc):
    img = RNG.integers(0, 256, (13, 21, 3)).astype(np.uint8)      # odd sizes, 5 levels
    center, rot, scale = (0.5, -0.25, 1.0), (0.3, -0.7, 0.0), (1.7, -0.6, 1.0)
    ua, va = (0.3, 0.1, -0.2), (-0.1, 0.4, 0.25)
    t = tex(texfunc, center=center, rotate=rot, scale=scale, uaxis=ua, vaxis=va)
    tf = texfuncs.build(t, img)
    assert tf.uses_opticdist
    P = random_points(1500, -6, 6)
    od = RNG.uniform(0, 60, len(P))
    od[:100] = 0.0
    od = od.astype(np.float32).astype(np.float64)
    want = np_image(texfunc, P, img, np.array(t.center), t.rotate, t.scale, od, t.uaxis, t.vaxis)
    np.testing.assert_allclose(evaluate(tf, P, od), want, atol=2e-6)


def test_missing_image_is_white_and_ignores_color():
    tf = texfuncs.build(tex(9), None)
    assert not tf.uses_opticdist                       # uniform: every MIP level is white
    assert not texfuncs.build(tex(7), RNG.integers(0, 256, (2, 2, 3)).astype(np.uint8)).uses_opticdist
    assert texfuncs.build(tex(7), RNG.integers(0, 256, (4, 3, 3)).astype(np.uint8)).uses_opticdist
    np.testing.assert_allclose(evaluate(tf, random_points(20, 0, 1), od=3.0, color=(1, 0, 0)), 1.0, atol=1e-7)


def test_volume_image_trilinear_and_flat_mip():
    vol = RNG.integers(0, 256, (3, 4, 5, 3)).astype(np.uint8)
    axes = dict(uaxis=(0.2, 0.05, 0.0), vaxis=(-0.05, 0.25, 0.1), waxis=(0.1, 0.05, 0.2))
    t = tex(10, center=(0.1, -0.3, 0.2), rotate=(0.1, 0.2, -0.3), scale=(1.5, 0.5, 2.0), **axes)
    tf = texfuncs.build(t, vol)
    assert not tf.uses_opticdist
    P = random_points(1000, -10, 10)
    q = P - np.array(t.center)
    uvw = [np_wrap((q @ np.array(a)) * s + r) for a, s, r in zip((t.uaxis, t.vaxis, t.waxis), t.scale, t.rotate)]
    np.testing.assert_allclose(evaluate(tf, P, od=50.0), np_trilinear(vol, *uvw), atol=2e-6)
    # zres = 1: the 2-D MIP lookup with S = largest |SCALE| (levels from x, y, z)
    flat = vol[:1]
    tf2 = texfuncs.build(t, flat)
    assert tf2.uses_opticdist
    od = RNG.uniform(0, 3, len(P))
    m = 0.05 * od * 2.0
    want = np_mip(np_pyramid(flat[0]), uvw[0], uvw[1], m)
    np.testing.assert_allclose(evaluate(tf2, P, od), want, atol=2e-6)


def test_traceable_inside_a_symbolic_loop():
    img = RNG.integers(0, 256, (8, 8, 3)).astype(np.uint8)
    P = random_points(64, -3, 3).astype(np.float32)
    p = mi.Point3f(*(mi.Float(P[:, k]) for k in range(3)))
    od = mi.Float(np.full(64, 2.0, np.float32))
    col = mi.Color3f(0.5, 0.25, 1.0)
    for n in range(11):
        tf = texfuncs.build(tex(n, center=(0.1, 0.2, 0.3)), img[None] if n == 10 else (img if n >= 7 else None))
        direct = tf.eval(p, od, col, mi.Bool(True))

        def body(i, acc):
            return i + 1, acc + tf.eval(p, od, col, mi.Bool(True))

        _, acc = dr.while_loop((dr.zeros(mi.UInt32, 64), dr.zeros(mi.Color3f, 64)), lambda i, acc: i < 2, body,
                                 mode="symbolic")
        pd = dr.float64_array_t(mi.Point3f)(p)          # a double-precision point works too
        c64 = tf.eval(pd, od, col, mi.Bool(True))
        for k in range(3):
            np.testing.assert_allclose(np.array(acc[k]), 2 * np.broadcast_to(np.array(direct[k]), 64), atol=1e-6)
            np.testing.assert_allclose(np.broadcast_to(np.array(c64[k]), 64), np.broadcast_to(np.array(direct[k]), 64),
                                       atol=1e-6)


# --------------------------------------------------------------------------- against tachyon-nox

W = 64


def write_ppm(path, img):
    with open(path, "wb") as f:
        f.write(b"P6\n%d %d\n255\n" % (img.shape[1], img.shape[0]))
        f.write(np.ascontiguousarray(img, np.uint8).tobytes())


def imagedef(name, data):
    z, y, x = data.shape[:3]
    hexes = " ".join("%02x%02x%02x" % tuple(px) for px in data.reshape(-1, 3))
    return f"IMAGEDEF {name} FORMAT RGB24 RESOLUTION {x} {y} {z} ENCODING HEX {hexes}\n"


def plane_render(tmp_path, texline, cx, cy, cz, Z, zoom=0.25, prelude=""):
    """Ortho camera at (cx,cy,cz) looking +Z at the plane z = Z; returns the 16-bit image
    (rows, cols, 3) as floats in [0,1] and the exact hit point of every pixel (spec §5)."""
    scene = f"""BEGIN_SCENE
RESOLUTION {W} {W}
CAMERA PROJECTION ORTHOGRAPHIC ZOOM {zoom} ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 1
 CENTER {cx} {cy} {cz} VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0 0 0
{prelude}
PLANE CENTER 0 0 {Z} NORMAL 0 0 -1
 TEXTURE AMBIENT 1 DIFFUSE 0 SPECULAR 0 OPACITY 1 COLOR 1 1 1 {texline}
END_SCENE
"""
    (tmp_path / "s.dat").write_text(scene)
    subprocess.run([TACHYON, "s.dat", "-format", "PPM48", "-o", "o.ppm", "-numthreads", "1"],
                   cwd=tmp_path, capture_output=True, check=True, timeout=60)
    data = (tmp_path / "o.ppm").read_bytes()
    head = data.split(b"\n", 3)
    img = np.frombuffer(head[3], dtype=">u2").reshape(W, W, 3) / 65535.0
    half = 1.0 / f32(zoom) / 2
    d = 2 * half / W
    cols, rows = np.arange(W), np.arange(W)
    X = f32(cx) + (-half + (cols + 1) * d)      # lattice x = 1…W, file column x − 1
    Y = f32(cy) + (-half + (W - rows) * d)      # lattice y = 1…H, file row H − y
    XX, YY = np.meshgrid(X, Y)
    P = np.stack([XX, YY, np.full_like(XX, f32(Z))], -1).reshape(-1, 3)
    return img.reshape(-1, 3), P, f32(Z) - f32(cz)


def texparams(t):
    s = "CENTER %r %r %r ROTATE %r %r %r SCALE %r %r %r" % (*t.center, *t.rotate, *t.scale)
    if t.texfunc >= 9:
        s += " UAXIS %r %r %r VAXIS %r %r %r" % (*t.uaxis, *t.vaxis)
    if t.texfunc == 10:
        s += " WAXIS %r %r %r" % t.waxis
    return s


def max_lsb_error(tf, img, P, od):
    """Largest difference in 16-bit steps, after Tachyon's trunc(v·65535) quantisation."""
    q = np.clip(np.floor(evaluate(tf, P, od) * 65535), 0, 65535)
    return np.abs(q - np.round(img * 65535)).max()


# (texfunc, texture fields, camera (cx, cy, cz), plane Z): the noise-wrap region, negative
# coordinates, non-unit SCALE and an off-origin CENTER are all in here.
PROCEDURAL_CASES = [
    (1, dict(center=(0.3, -0.2, 0.5)), (3.3, -7.1, 6.7), 11.7),
    (3, dict(), (0.0, 0.0, 0.0), 5.0),
    (3, dict(), (27.5, -27.5, 0.4), 5.4),              # |x|, |y| ∈ [27, 28): past-the-end reads
    (3, dict(), (5.0, 3.0, 22.5), 27.5),               # z index 27: flat-memory spill
    (3, dict(), (-30.0, 55.5, -32.3), -27.3),
    (4, dict(center=(0.3, -0.2, 0.5), scale=(0.7, -1.3, 2.1)), (-1000.3, 77.7, -295.1), -290.1),
    (4, dict(), (0.0, 0.0, 0.0), 5.0),
    (6, dict(), (0.0, 0.0, 0.0), 5.0),                 # includes the qy = 0 line (TWO_PI)
    (6, dict(center=(0.3, -0.2, 0.5), scale=(0.7, 1.3, 2.1)), (3.3, -7.1, 6.7), 11.7),
]


@needs_tachyon
@pytest.mark.parametrize("texfunc,fields,cam,Z", PROCEDURAL_CASES)
def test_procedural_matches_tachyon(tmp_path, texfunc, fields, cam, Z):
    t = tex(texfunc, **fields)
    zoom = 0.25 if abs(cam[0]) < 100 else 0.05         # a wider window far from the origin
    img, P, od = plane_render(tmp_path, f"TEXFUNC {texfunc} {texparams(t)}", *cam, Z, zoom=zoom)
    assert img.std() > 0.05                             # the view is not blank
    assert max_lsb_error(texfuncs.build(t), img, P, od) <= 2


IMAGE_CASES = [
    (9, dict(uaxis=(0.25, 0, 0), vaxis=(0, 0.25, 0)), (0, 0, 0), 0.01),         # level 0
    (9, dict(uaxis=(0.25, 0, 0), vaxis=(0, 0.25, 0)), (0, 0, 0), 16.6),         # blend levels 4, 5
    (9, dict(uaxis=(0.25, 0, 0), vaxis=(0, 0.25, 0)), (0, 0, 0), 17.5),         # k ≥ levels−2: 1×1 alone
    (9, dict(uaxis=(0.2, 0.1, 0), vaxis=(-0.1, 0.3, 0), center=(0.1, 0.2, 0), rotate=(0.3, 0.6, 0),
             scale=(0.5, -0.7, 1)), (0, 0, 0), 7.7),
    (7, dict(center=(0.3, -0.4, 7), scale=(2.5, 0.3, 1), rotate=(0.1, -0.2, 0)), (0, 0, 4.9), 5.0),
    (7, dict(center=(0, 0, 5), scale=(-1.5, 3, 1)), (0, 0, 0), 25.0),
    (8, dict(center=(0, 0, 3)), (0, 0, 0), 5.0),
    (8, dict(center=(0.1, 0.2, 3), scale=(1, 1e6, 1)), (0, 0, 4.999999), 5.0),  # SPHERE_PI
]


@needs_tachyon
@pytest.mark.parametrize("texfunc,fields,cam,Z", IMAGE_CASES)
def test_image_maps_match_tachyon(tmp_path, texfunc, fields, cam, Z):
    yy, xx = np.mgrid[0:64, 0:64]
    image = np.stack([xx * 4, yy * 4, ((xx * 7 + yy * 13) % 64) * 4], -1).astype(np.uint8)
    write_ppm(tmp_path / "img.ppm", image)              # PPM: file row 0 is v = 0 (spec §8)
    t = tex(texfunc, **fields)
    img, P, od = plane_render(tmp_path, f"TEXFUNC {texfunc} img.ppm {texparams(t)}", *cam, Z)
    assert img.mean() > 0.1                             # the image was found and mapped
    assert max_lsb_error(texfuncs.build(t, image), img, P, od) <= 2


@needs_tachyon
@pytest.mark.parametrize("shape", [(3, 4, 5), (1, 8, 8)])
def test_volume_image_matches_tachyon(tmp_path, shape):
    data = np.random.default_rng(1).integers(0, 256, (*shape, 3)).astype(np.uint8)
    t = tex(10, center=(0.1, -0.3, 0.2), rotate=(0.1, 0.2, -0.3), scale=(1.5, 0.5, 2.0),
            uaxis=(0.2, 0.05, 0.0), vaxis=(-0.05, 0.25, 0.0), waxis=(0.1, 0.05, 0.3))
    img, P, od = plane_render(tmp_path, f"TEXFUNC 10 vt {texparams(t)}", 0, 0, 4.5, 5.0,
                              prelude=imagedef("vt", data))
    assert img.std() > 0.05
    assert max_lsb_error(texfuncs.build(t, data), img, P, od) <= 2


@needs_tachyon
def test_two_level_image_is_always_its_average(tmp_path):
    # 2×2 has 2 levels, so ⌊k⌋ < levels − 2 never holds: the 1×1 level is used even up close
    image = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8)
    write_ppm(tmp_path / "img.ppm", image)
    t = tex(9, uaxis=(0.25, 0, 0), vaxis=(0, 0.25, 0))
    img, P, od = plane_render(tmp_path, f"TEXFUNC 9 img.ppm {texparams(t)}", 0, 0, 0, 0.01)
    np.testing.assert_allclose(img, 127 / 255, atol=1e-4)
    assert max_lsb_error(texfuncs.build(t, image), img, P, od) <= 2


@needs_tachyon
def test_gradient_noise_matches_tachyon_at_a_zero_of_the_table(tmp_path):
    # Put a zero table entry exactly under the pixel that hits (0, 0, 5): only there is C = 0.01·COLOR,
    # which also shows that TEXFUNC 5 looks the noise up at q = P − CENTER.
    zx, zy, zz = (float(v) for v in np.argwhere(NP_TABLE == 0)[0])
    t = tex(5, center=(-zx, -zy, 5.0 - zz))
    img, P, od = plane_render(tmp_path, f"TEXFUNC 5 {texparams(t)}", 0, 0, 0, 5.0)
    dark = np.nonzero(img[:, 0] < 0.5)[0]
    assert len(dark) == 1 and np.allclose(P[dark[0]], [0, 0, 5])
    assert max_lsb_error(texfuncs.build(t), img, P, od) <= 2
