"""SCAPE (spec §9.1): the mesh against a numpy transcription written here, and against
the real renderer (SCAPE vs the same mesh written out as explicit STRIs)."""
from __future__ import annotations

import math
import shutil
import subprocess
import time

import numpy as np
import pytest

from tachyon2mi.model import Scape
from tachyon2mi.scape import scape_heights, scape_mesh, subdividing_cells

TACHYON = shutil.which("tachyon-nox")


def reference(m, n, wx, wy, c):
    """§9.1 transcribed literally, with real recursion; returns (heights[j][i], resets)."""
    state = [m * n]
    field = [[0.0] * m for _ in range(n)]          # field[y][x]
    resets = [0]
    clamped = set()

    def rnd():
        state[0] = (1099087573 * state[0]) % 2 ** 32
        return state[0] / 2 ** 32

    for (x, y) in ((0, 0), (m - 1, 0), (0, n - 1), (m - 1, n - 1)):
        field[y][x] = rnd()

    def adjust(a, p, b):
        if field[p[1]][p[0]] != 0.0:
            return
        resets[0] += p in clamped
        dist = (abs(a[0] - b[0]) / m) * wx + (abs(a[1] - b[1]) / n) * wy
        h = (field[a[1]][a[0]] + field[b[1]][b[0]]) / 2 \
            + ((rnd() - 0.5) * dist / 4) * (math.sqrt(wx * wx + wy * wy) / 16)
        h = min(max(h, 0.0), m + n)
        if h == 0.0:
            clamped.add(p)
        field[p[1]][p[0]] = h

    def subdivide(x1, y1, x2, y2):
        if x2 - x1 < 2 and y2 - y1 < 2:
            return
        x, y = (x1 + x2) // 2, (y1 + y2) // 2
        adjust((x1, y1), (x, y1), (x2, y1))
        adjust((x2, y1), (x2, y), (x2, y2))
        adjust((x1, y2), (x, y2), (x2, y2))
        adjust((x1, y1), (x1, y), (x1, y2))
        if field[y][x] == 0.0:
            field[y][x] = (field[y1][x1] + field[y1][x2] + field[y2][x1] + field[y2][x2]) / 4
        subdivide(x1, y1, x, y)
        subdivide(x, y1, x2, y)
        subdivide(x, y, x2, y2)
        subdivide(x1, y, x, y2)

    subdivide(0, 0, m - 1, n - 1)
    return np.array(field), resets[0]


CASES = [(3, 3, 40.0, 40.0, (0.0, 0.0, 0.0)),
         (5, 4, 30.0, 20.0, (1.0, -2.0, 5.0)),
         (11, 11, 50.0, 50.0, (0.0, -4.0, 20.0))]


@pytest.mark.parametrize("m,n,wx,wy,c", CASES)
def test_mesh_against_transcription(m, n, wx, wy, c):
    v, nrm, f = scape_mesh(Scape(res=(m, n), scale=(wx, wy), center=c, texture=0))
    h, _ = reference(m, n, wx, wy, c)
    assert v.shape == (m * n, 3) and nrm.shape == (m * n, 3) and f.shape == (2 * (m - 1) * (n - 1), 3)
    k = np.arange(m * n)
    i, j = k % m, k // m
    np.testing.assert_array_equal(v[:, 1], c[1] + h[j, i])
    np.testing.assert_allclose(v[:, 0], c[0] - wx / 2 + i * wx / (m - 1), rtol=0, atol=1e-12)
    np.testing.assert_allclose(v[:, 2], c[2] - wy / 2 + j * wy / (n - 1), rtol=0, atol=1e-12)
    assert (h >= 0).all() and (h <= m + n).all()
    # normals: interior central differences, border +Y, vertex (0,0) never written = 0
    dx, dz = wx / (m - 1), wy / (n - 1)
    for kk in range(m * n):
        a, b = i[kk], j[kk]
        if kk == 0:
            want = np.zeros(3)
        elif a in (0, m - 1) or b in (0, n - 1):
            want = np.array([0.0, 1.0, 0.0])
        else:
            g = np.array([-(h[b, a + 1] - h[b, a - 1]) / (2 * dx), 1.0, -(h[b + 1, a] - h[b - 1, a]) / (2 * dz)])
            want = g / np.linalg.norm(g)
        np.testing.assert_allclose(nrm[kk], want, atol=1e-12)
    # winding: (a, a+m+1, a+1) and (a, a+m, a+m+1) per cell, geometric normal +Y
    cells = {tuple(t) for t in f.tolist()}
    for b in range(n - 1):
        for a in range(m - 1):
            q = b * m + a
            assert (q, q + m + 1, q + 1) in cells and (q, q + m, q + m + 1) in cells
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    assert (np.cross(e1, e2)[:, 1] > 0).all()


def test_clamped_zero_heights_are_set_again():
    # lscapes.dat's landscape: 17 heights clamp to 0 and are later drawn again (spec §9.1)
    h, resets = reference(11, 11, 50.0, 50.0, (0, 0, 0))
    assert resets == 17
    v, _, _ = scape_mesh(Scape(res=(11, 11), scale=(50.0, 50.0), center=(0.0, 0.0, 0.0), texture=0))
    np.testing.assert_array_equal(v[:, 1], h.reshape(-1))


# Sizes for the bit-for-bit check: the smallest, thin strips both ways, odd and even,
# non-square, island.dat's 160×160 at its SCALE 40 and model4.dat's 161×161.
BIT_CASES = [(2, 2, 1.0, 1.0), (2, 3, 1.0, 1.0), (2, 7, 3.0, 5.0), (9, 2, 5.0, 3.0), (3, 200, 1.0, 9.0),
             (5, 4, 30.0, 20.0), (37, 5, 12.5, 80.0), (64, 65, 100.0, 10.0), (257, 33, 7.0, 300.0),
             (160, 160, 40.0, 40.0), (161, 161, 1000.0, 1000.0)]


@pytest.mark.parametrize("m,n,wx,wy", BIT_CASES)
def test_heights_bit_for_bit_against_transcription(m, n, wx, wy):
    want, resets = reference(m, n, wx, wy, (0.0, 0.0, 0.0))
    got = scape_heights(m, n, wx, wy)
    assert got.shape == (n, m) and got.dtype == np.float64
    np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64))
    if (m, n) in ((160, 160), (161, 161)):
        assert resets > 0               # the "0.0 is unset" redraws are exercised


def recursion_cells(m, n):
    out = []

    def walk(x1, y1, x2, y2):
        if x2 - x1 < 2 and y2 - y1 < 2:
            return
        out.append((x1, y1, x2, y2))
        x, y = (x1 + x2) // 2, (y1 + y2) // 2
        walk(x1, y1, x, y)
        walk(x, y1, x2, y)
        walk(x, y, x2, y2)
        walk(x1, y, x, y2)

    walk(0, 0, m - 1, n - 1)
    return out


@pytest.mark.parametrize("m,n", [(2, 2), (3, 2), (2, 9), (4, 4), (7, 12), (33, 17), (160, 160)])
def test_cells_come_in_the_recursions_order(m, n):
    cells = subdividing_cells(m, n)
    assert cells.shape[0] == 4 and cells.dtype == np.int64
    assert [tuple(c) for c in cells.T.tolist()] == recursion_cells(m, n)


def test_degenerate_and_fast():
    v, nrm, f = scape_mesh(Scape(res=(1, 5), scale=(1.0, 1.0), center=(0.0, 0.0, 0.0), texture=0))
    assert len(f) == 0
    t0 = time.perf_counter()
    v, nrm, f = scape_mesh(Scape(res=(160, 160), scale=(1000.0, 1000.0), center=(0.0, 0.0, 0.0), texture=0))
    assert time.perf_counter() - t0 < 2.0
    assert len(v) == 25600 and len(f) == 50562 and np.isfinite(v).all()


# --------------------------------------------------------------------------- tachyon-nox

TEX = "TEXTURE AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 0"


def render(tmp_path, body, name):
    scene = f"""BEGIN_SCENE
RESOLUTION 96 96
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 1
 CENTER 0 12 -40 VIEWDIR 0 -0.4 1 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.1 0.1 0.1
LIGHT CENTER 30 40 -20 RAD 1 COLOR 1 1 1
DIRECTIONAL_LIGHT DIRECTION -0.3 -1 0.2 COLOR 0.4 0.4 0.4
{body}
END_SCENE
"""
    (tmp_path / f"{name}.dat").write_text(scene)
    subprocess.run([TACHYON, f"{name}.dat", "-format", "PPM48", "-o", f"{name}.ppm", "-numthreads", "1"],
                   cwd=tmp_path, capture_output=True, check=True, timeout=60)
    data = (tmp_path / f"{name}.ppm").read_bytes()
    return np.frombuffer(data.split(b"\n", 3)[3], dtype=">u2").reshape(96, 96, 3) / 65535.0


@pytest.mark.skipif(TACHYON is None, reason="tachyon-nox not installed")
@pytest.mark.parametrize("m,n,wx,wy,c", CASES[1:] + [(33, 17, 60.0, 45.0, (0.0, -5.0, 10.0))])
def test_stri_copy_renders_like_the_scape(tmp_path, m, n, wx, wy, c):
    a = render(tmp_path, f"SCAPE RES {m} {n} SCALE {wx} {wy} CENTER {c[0]} {c[1]} {c[2]} {TEX}", "scape")
    v, nrm, f = scape_mesh(Scape(res=(m, n), scale=(wx, wy), center=c, texture=0))
    lines = []
    for tri in f:
        vs = " ".join("V%d %.9g %.9g %.9g" % (k, *v[t]) for k, t in enumerate(tri))
        ns = " ".join("N%d %.9g %.9g %.9g" % (k, *nrm[t]) for k, t in enumerate(tri))
        lines.append(f"STRI {vs} {ns} {TEX}")
    b = render(tmp_path, "\n".join(lines), "stri")
    assert (np.abs(a - 0.1) > 0.01).mean() > 0.05       # the landscape is in view
    assert np.abs(a - b).max() <= 2 / 255
