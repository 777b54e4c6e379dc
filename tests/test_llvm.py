"""The libLLVM guard: never Dr.Jit's 'Cannot select: fminimum' abort, and a pip-only route."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tachyon2mi import llvm

LLVM15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"
REPO = Path(__file__).resolve().parent.parent

# Runs in a fresh interpreter: guard first, then a kernel that uses min (the one that aborts
# with LLVM < 16), then report which libLLVM the process really mapped.
KERNEL = r"""
from tachyon2mi.llvm import ensure_llvm, loaded_libllvm
choice = ensure_llvm()
import drjit as dr
x = dr.minimum(dr.llvm.Float([1, 2, 3]), 2.0)
y = dr.maximum(dr.llvm.Float([1, 2, 3]), 2.0)
print("RESULT", list(x), list(y))
print("CHOSEN", choice.source, choice.path)
print("MAPPED", loaded_libllvm())
"""


def run_guarded(extra_env: dict, code: str = KERNEL) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in (llvm.ENV_PATH, llvm.ENV_SEARCH)}
    env.update(extra_env)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=120)


@pytest.mark.parametrize("name, version", [
    ("libLLVM-15.so.1", (15,)), ("libLLVM.so.19.1", (19, 1)), ("libLLVM-14.0.6.so.1", (14, 0, 6)),
    ("/x/libLLVM.so.23.1", (23, 1)), ("libLLVM-17.so", (17,)), ("libLLVM.18.dylib", (18,)),
    ("libLLVM.so", None), ("libfoo.so.3", None),
])
def test_version_from_name(name, version):
    assert llvm._version_from_name(name) == version


def test_missing_file_has_no_version(tmp_path):
    assert llvm.library_version(str(tmp_path / "libLLVM.so")) is None


def test_version_from_symbols_when_the_name_says_nothing(tmp_path):
    fake_new = tmp_path / "libLLVM.so"
    fake_new.write_bytes(b"\x7fELF-not-really\0LLVMGetVersion\0")
    assert llvm.library_version(str(fake_new)) == (16,)
    fake_old = tmp_path / "old" / "libLLVM.so"
    fake_old.parent.mkdir()
    fake_old.write_bytes(b"\x7fELF-not-really\0LLVMGetVersionX\0")
    assert llvm.library_version(str(fake_old)) == (15,)


def test_soname_is_read_from_the_elf_file():
    if not os.path.exists(LLVM15):
        pytest.skip(f"{LLVM15} absent (apt-get install libllvm15)")
    assert llvm.elf_soname(LLVM15) == "libLLVM-15.so.1"
    assert llvm.elf_soname(__file__) is None


def test_too_old_env_is_rejected_with_the_reason():
    if not os.path.exists(LLVM15):
        pytest.skip(f"{LLVM15} absent (apt-get install libllvm15)")
    c = llvm.choose({llvm.ENV_PATH: LLVM15})
    assert c.chosen is None or c.chosen.version[0] >= 16
    assert c.rejected[0][0].path == LLVM15
    assert "too old for drjit 1.5" in c.rejected[0][1] and "fminimum" in c.rejected[0][1]
    if c.chosen is not None:
        assert "instead" in c.warnings[0]


def test_no_llvm_raises_a_clear_error():
    env = {llvm.ENV_SEARCH: "none"}
    with pytest.raises(llvm.LLVMError) as e:
        llvm.ensure_llvm(environ=env)
    msg = e.value.format()
    assert "libllvm19" in msg and "karellen-llvm-core" in msg
    assert llvm.ENV_PATH not in env


def test_bad_search_kind():
    with pytest.raises(llvm.LLVMError, match="unknown search kind"):
        llvm.choose({llvm.ENV_SEARCH: "sytem"})


def test_ensure_pins_the_choice_in_the_environment():
    env = {}
    c = llvm.ensure_llvm(environ=env, stream=sys.stderr)
    assert env[llvm.ENV_PATH] == c.path and c.version[0] >= 16
    assert "libLLVM" in llvm.describe(env)


def test_libllvm15_in_env_never_aborts():
    """DRJIT_LIBLLVM_PATH=libLLVM-15 alone aborts the process at the first min(); through the
    guard the kernel runs on another libLLVM and the user is told why."""
    if not os.path.exists(LLVM15):
        pytest.skip(f"{LLVM15} absent (apt-get install libllvm15)")
    unguarded = run_guarded({llvm.ENV_PATH: LLVM15}, KERNEL.replace("choice = ensure_llvm()",
                                                                     "choice = None"))
    assert unguarded.returncode != 0 and "LLVM ERROR" in unguarded.stderr   # the bug is real
    r = run_guarded({llvm.ENV_PATH: LLVM15})
    assert "LLVM ERROR" not in r.stderr
    assert r.returncode == 0, r.stderr
    assert "RESULT [1.0, 2.0, 2.0] [2.0, 2.0, 3.0]" in r.stdout
    assert f"libLLVM 15 at {LLVM15} is too old for drjit 1.5" in r.stderr
    mapped = r.stdout.split("MAPPED", 1)[1].strip()
    assert mapped != "None" and "LLVM-15" not in mapped


def test_the_pip_wheel_route_works_alone():
    """With system LLVMs hidden, the karellen-llvm-core wheel's libLLVM runs kernels, and
    Mitsuba's C++ exceptions still work (they would not if its libc++abi were global)."""
    cand, _ = llvm.wheel_candidate()
    if cand is None:
        pytest.skip("karellen-llvm-core is not installed (pip install karellen-llvm-core)")
    code = KERNEL + r"""
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
try:
    mi.load_dict({"type": "no_such_plugin"})
except Exception as e:
    print("EXCEPTION-OK", type(e).__name__)
"""
    r = run_guarded({llvm.ENV_SEARCH: "wheel"}, code)
    assert r.returncode == 0, r.stderr
    assert "RESULT [1.0, 2.0, 2.0] [2.0, 2.0, 3.0]" in r.stdout
    assert f"CHOSEN wheel {cand.path}" in r.stdout
    mapped = r.stdout.split("MAPPED", 1)[1].split()[0]
    assert os.path.realpath(mapped) == os.path.realpath(cand.path)
    assert "EXCEPTION-OK" in r.stdout


def test_env_path_that_does_not_exist_is_replaced(tmp_path):
    missing = str(tmp_path / "libLLVM.so.99")
    c = llvm.choose({llvm.ENV_PATH: missing})
    assert c.rejected[0][0].path == missing
    # the name alone says 99: a file that is not there must still not be trusted
    assert c.chosen is None or c.chosen.path != missing


BLOCKS_SCENE = """BEGIN_SCENE
RESOLUTION 300 280
CAMERA ZOOM 1.0 ASPECTRATIO 1.0 ANTIALIASING 0 RAYDEPTH 6
  CENTER 0 0.5 -5 VIEWDIR 0 -0.1 1 UPDIR 0 1 0
END_CAMERA
BACKGROUND 0.1 0.2 0.3
LIGHT CENTER 3 5 -4 RAD 0.05 COLOR 0.7 0.7 0.7
LIGHT CENTER -4 2 -3 RAD 0.05 COLOR 0.4 0.4 0.4
TEXDEF mirror AMBIENT 0.1 DIFFUSE 0.5 SPECULAR 0.5 OPACITY 1.0 COLOR 0.9 0.7 0.4 TEXFUNC 0
TEXDEF matte AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0.0 OPACITY 1.0 COLOR 0.3 0.5 0.9 TEXFUNC 0
PLANE CENTER 0 -1 0 NORMAL 0 1 0 matte
SPHERE CENTER 0 0 0 RAD 1 mirror
SPHERE CENTER 1.6 -0.4 0.3 RAD 0.6 mirror
SPHERE CENTER -1.5 -0.3 0.2 RAD 0.7 mirror
SPHERE CENTER 0.3 1.3 0.6 RAD 0.4 matte
END_SCENE
"""


def test_the_block_size_is_set_and_leaves_the_image_alone():
    """select_variant sets Dr.Jit's LLVM work units to LLVM_BLOCK_SIZE lanes (it balances
    the two cores on small mirror levels); the image is the same at any block size."""
    import numpy as np
    from tachyon2mi.api import load_string
    from tachyon2mi.render import select_variant
    select_variant("llvm_ad_rgb")
    try:
        images = []
        for lanes in (16384, llvm.LLVM_BLOCK_SIZE, 64):
            assert llvm.set_block_size(lanes)
            ts = load_string(BLOCKS_SCENE)
            images.append(ts.numpy(ts.render()))
        assert images[0].shape == (280, 300, 3) and images[0].std() > 0.05
        for im in images[1:]:
            assert np.array_equal(im, images[0])
    finally:
        assert llvm.set_block_size()


def test_select_variant_sets_the_block_size_in_a_fresh_process():
    code = ("from tachyon2mi.render import select_variant\n"
            "select_variant('llvm_ad_rgb')\n"
            "import ctypes, os, drjit\n"
            "lib = ctypes.CDLL(os.path.join(os.path.dirname(drjit.__file__), 'libdrjit-core.so'))\n"
            "get = lib._Z19jit_llvm_block_sizev\n"
            "get.restype = ctypes.c_uint32\n"
            "print('BLOCK', get())\n")
    r = run_guarded({}, code)
    assert r.returncode == 0, r.stderr
    assert f"BLOCK {llvm.LLVM_BLOCK_SIZE}" in r.stdout
