"""How the engine reads its tables on an 8-wide AVX2 CPU (plugins/backend.gather_pair, the
packed ``sphere_cr`` column, llvm.set_fast_gather): each read returns exactly what the
plain per-entry gathers return, inside symbolic loops and on masked lanes too, and a scene
renders bit for bit the same with LLVM's hardware gathers as with its per-lane branches."""
from __future__ import annotations

import ctypes

import numpy as np
import pytest

from tachyon2mi.api import load_string


def _mi():
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    import drjit as dr
    import mitsuba as mi
    return dr, mi


def test_a_pair_read_is_the_two_gathers_it_replaces_in_and_out_of_loops():
    dr, mi = _mi()
    from tachyon2mi.plugins.backend import gather, gather_pair
    rng = np.random.default_rng(7)
    table = mi.UInt32(rng.integers(0, 2**32 - 1, 2 * 997, dtype=np.uint64).astype(np.uint32))
    idx = mi.UInt32(rng.integers(0, 997, 5000).astype(np.uint32))
    live = mi.Bool(rng.random(5000) < 0.6)
    a, b = gather_pair(mi.UInt32, table, idx, live)
    x, y = gather(mi.UInt32, table, 2 * idx, live), gather(mi.UInt32, table, 2 * idx + 1, live)
    assert np.array_equal(np.array(a), np.array(x)) and np.array_equal(np.array(b), np.array(y))
    assert np.count_nonzero(np.array(x)) > 2000 and not np.any(np.array(x)[~np.array(live)])
    # in a symbolic loop of 0–6 trips a lane (where Dr.Jit masks each read by the loop)
    trips = mi.UInt32(rng.integers(0, 7, 5000).astype(np.uint32))

    def run(read):
        def body(i, acc):
            k = (idx + 13 * i) % 997
            u, v = read(k, i < trips)
            return i + 1, acc ^ (u * 3 + v)
        return dr.while_loop((mi.UInt32(0), mi.UInt32(0)), lambda i, acc: i < trips, body)[1]
    paired = run(lambda k, m: gather_pair(mi.UInt32, table, k, m))
    plain = run(lambda k, m: (gather(mi.UInt32, table, 2 * k, m), gather(mi.UInt32, table, 2 * k + 1, m)))
    assert np.array_equal(np.array(paired), np.array(plain))


TEXT = """BEGIN_SCENE
RESOLUTION 96 72
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 6
 CENTER 0 0 -4 VIEWDIR 0 0 1 UPDIR 0 1 0
END_CAMERA
LIGHT CENTER 2 3 -4 RAD 0.1 COLOR 1 1 1
LIGHT CENTER -3 1 -2 RAD 0.1 COLOR 0.5 0.5 0.6
TEXDEF m AMBIENT 0.1 DIFFUSE 0.7 SPECULAR 0.3 OPACITY 1 PHONG PLASTIC 0.4 PHONG_SIZE 20
 COLOR 0.8 0.5 0.3 TEXFUNC 0
PLANE CENTER 0 -1.2 0 NORMAL 0 1 0 m
{spheres}
END_SCENE
"""


def _scene(n=400, seed=11):
    rng = np.random.default_rng(seed)
    c = rng.uniform(-1, 1, (n, 3))
    r = rng.uniform(0.02, 0.12, n)
    return TEXT.format(spheres="\n".join(f"SPHERE CENTER {x:.5f} {y:.5f} {z:.5f} RAD {s:.4f} m"
                                         for (x, y, z), s in zip(c, r))), c, r


def test_the_packed_centre_and_radius_are_the_scenes_float32_values():
    dr, mi = _mi()
    from tachyon2mi.plugins.engine.common import sphere_cr
    text, c, r = _scene()
    ts = load_string(text, spheres="grid")
    T = ts.compiled.integrator.t
    # the float32 rounding of the double-precision local frame (compile/geometry.py)
    want_c = np.array(T["sphere_center64"]).reshape(-1, 3).astype(np.float32)
    want_r = np.array(T["sphere_radius64"]).astype(np.float32)
    assert len(want_r) == len(r)
    k = mi.UInt32(np.arange(len(r), dtype=np.uint32))
    centre, radius = sphere_cr(T, k, k < 300)
    got = np.stack([np.array(v) for v in centre], 1)
    assert np.array_equal(got[:300], want_c[:300]) and not np.any(got[300:])
    assert np.array_equal(np.array(radius)[:300], want_r[:300]) and not np.any(np.array(radius)[300:])
    assert np.allclose(want_c + ts.compiled.origin, c, atol=1e-5)


def _features(dr):
    from tachyon2mi import llvm
    lib = llvm._core_lib()
    get = lib._Z24jit_llvm_target_featuresv
    get.restype = ctypes.c_char_p
    cpu = lib._Z19jit_llvm_target_cpuv
    cpu.restype = ctypes.c_char_p
    width = lib._Z21jit_llvm_vector_widthv
    width.restype = ctypes.c_uint32
    put = lib._Z19jit_llvm_set_targetPKcS0_j
    put.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    return lambda: get().decode(), lambda f: put(cpu(), f.encode(), width()), cpu().decode()


def test_renders_are_the_same_with_hardware_gathers_and_with_branches():
    dr, mi = _mi()
    from tachyon2mi import llvm
    get, put, cpu = _features(dr)
    if "+avx2" not in get().split(","):
        pytest.skip(f"LLVM target {cpu} has no AVX2: fast-gather is an x86 tuning")
    # the package turns it on where the CPU is listed, and leaves the others as LLVM tunes them
    assert ("+fast-gather" in get().split(",")) == (cpu in llvm.FAST_GATHER_CPUS)
    before = get()
    text, _, _ = _scene()
    images = {}
    try:
        for mode in ("+fast-gather", "-fast-gather"):
            put(",".join([f for f in before.split(",") if f not in ("+fast-gather", "-fast-gather")] + [mode]))
            ts = load_string(text, spheres="grid")
            images[mode] = ts.numpy(ts.render())
    finally:
        put(before)
    assert get() == before
    assert np.ptp(images["+fast-gather"]) > 0.3
    np.testing.assert_array_equal(images["+fast-gather"], images["-fast-gather"])
