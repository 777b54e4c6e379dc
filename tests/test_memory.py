"""Memory estimates, refusals with locations, and sample passes."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from tachyon2mi import memory
from tachyon2mi.errors import SceneError, SourceLoc
from tachyon2mi.model import (Camera, Geometry, ImageDef, ScalarVol, Scape, Scene, Settings, Spheres)
from tachyon2mi.options import RenderOptions

LOC = SourceLoc("big.dat", 7, 3, "SCALARVOL MIN 0 0 0 MAX 1 1 1 DIM 4000 4000 4000 FILE v tex")
GIB = 1 << 30


def scene(res=(64, 64), volumes=(), scapes=(), images=(), nspheres=0) -> Scene:
    sph = Spheres(center=np.zeros((nspheres, 3)), radius=np.ones(nspheres),
                  texture=np.zeros(nspheres, np.int32), clip=np.full(nspheres, -1, np.int32))
    return Scene(path="big.dat", resolution=res, camera=Camera(), lights=(), textures=(),
                 settings=Settings(), geometry=Geometry(spheres=sph, volumes=volumes, scapes=scapes),
                 images=images, loc=SourceLoc("big.dat", 2, 1, "RESOLUTION 64 64"))


@pytest.mark.parametrize("text, n", [("4G", 4 * GIB), ("512M", 512 << 20), ("1.5g", 3 * GIB // 2),
                                     ("4GiB", 4 * GIB), ("1000", 1000), ("2k", 2048)])
def test_parse_size(text, n):
    assert memory.parse_size(text) == n


@pytest.mark.parametrize("bad", ["", "G", "-1G", "4X", "0"])
def test_parse_size_refuses(bad):
    with pytest.raises(ValueError):
        memory.parse_size(bad)


def test_available_memory_is_plausible():
    avail = memory.available_memory()
    assert avail is None or avail > 1 << 20


def test_check_allocation_refuses_with_location():
    memory.check_allocation(1000, "NUMVERTS 10", LOC, max_memory=GIB)        # fits: no error
    with pytest.raises(SceneError) as e:
        memory.check_allocation(10 * GIB, "NUMVERTS 2000000000", LOC, max_memory=GIB)
    err = e.value
    assert (err.file, err.line, err.col) == ("big.dat", 7, 3)
    assert "NUMVERTS 2000000000" in err.message and "10.0 GiB" in err.message
    assert "--max-memory" in err.format()


def test_cap_context_sets_the_budget_for_the_parser():
    with memory.cap(GIB):
        assert memory.budget() == GIB
        with pytest.raises(SceneError):
            memory.check_allocation(2 * GIB, "DIM 2048 1024 1024")
    assert memory.budget() != GIB or memory.available_memory() is None


def test_env_budget(monkeypatch):
    monkeypatch.setenv(memory.ENV_MAX, "2M")
    assert memory.budget() == 2 << 20
    assert memory.budget(5) == 5          # the explicit value wins


def test_estimate_counts_each_request():
    vol = ScalarVol((0, 0, 0), (1, 1, 1), (100, 200, 300), "v.raw", None, 0, loc=LOC)
    sc = Scape((1000, 1000), (10.0, 10.0), (0, 0, 0), 0)
    im = ImageDef("::t", (16, 16, 16), np.zeros((16, 16, 16, 3), np.uint8))
    items = {i.what: i for i in memory.estimate(scene(volumes=(vol,), scapes=(sc,), images=(im,),
                                                      nspheres=10))}
    assert items["SCALARVOL DIM 100 200 300"].nbytes == 100 * 200 * 300 * memory.BYTES["voxel"]
    assert items["SCALARVOL DIM 100 200 300"].loc is LOC
    assert items["SCAPE RES 1000 1000"].nbytes == 10 ** 6 * memory.BYTES["scape_point"]
    assert items["IMAGEDEF ::t RESOLUTION 16 16 16"].nbytes == 4096 * memory.BYTES["image_texel"]
    assert items["10 spheres"].nbytes == 10 * memory.BYTES["sphere"]
    assert items["RESOLUTION 64 64"].nbytes == 64 * 64 * memory.BYTES["pixel"]


def test_check_scene_refuses_a_huge_volume_at_its_statement():
    vol = ScalarVol((0, 0, 0), (1, 1, 1), (4000, 4000, 4000), "v.raw", None, 0, loc=LOC)
    with pytest.raises(SceneError) as e:
        memory.check_scene(scene(volumes=(vol,)), RenderOptions(max_memory=4 * GIB))
    assert e.value.line == 7 and "SCALARVOL DIM 4000 4000 4000" in e.value.message


def test_check_scene_refuses_a_huge_resolution():
    with pytest.raises(SceneError) as e:
        memory.check_scene(scene(res=(100000, 100000)), RenderOptions(max_memory=4 * GIB))
    assert e.value.line == 2


def test_check_scene_refuses_the_total():
    # Each part fits alone, the sum does not.
    vol = ScalarVol((0, 0, 0), (1, 1, 1), (100, 100, 100), "v.raw", None, 0, loc=LOC)
    sc = Scape((300, 300), (1.0, 1.0), (0, 0, 0), 0)
    budget = int(max(100 ** 3 * memory.BYTES["voxel"], 9e4 * memory.BYTES["scape_point"]) * 1.2)
    with pytest.raises(SceneError, match="in all"):
        memory.check_scene(scene(res=(8, 8), volumes=(vol,), scapes=(sc,)),
                           RenderOptions(max_memory=budget))


def test_check_scene_accepts_a_small_scene():
    items = memory.check_scene(scene(), RenderOptions(max_memory=GIB))
    assert items and items == sorted(items, key=lambda i: -i.nbytes)


@pytest.mark.parametrize("spp", [1, 7, 64, 1000, 4097])
def test_passes_sum_and_fit(spp):
    w, h = 512, 512
    budget = 200 * w * h * memory.BYTES["sample"] // 10     # room for 20 spp per pass
    p = memory.passes(w, h, spp, budget)
    assert sum(p) == spp
    assert max(p) <= 20 and max(p) - min(p) <= 1
    assert len(p) == -(-spp // 20)


def test_passes_without_budget_and_refusal():
    assert memory.passes(10, 10, 33, None) == [33]
    with pytest.raises(SceneError, match="one sample per pixel"):
        memory.passes(100000, 100000, 4, 1 << 30)
    with pytest.raises(ValueError):
        memory.passes(10, 10, 0, 1 << 30)


_FREE_PROBE = """
import sys
import numpy as np
from tachyon2mi import memory
if sys.argv[1] == "1":
    assert memory.return_freed_memory_promptly()
a = np.ones(4_000_000)                       # 32 MB, mapped; freeing it raises glibc's threshold
del a
blocks = [np.ones(1_000_000) for _ in range(20)]     # 8 MB each
keep = blocks[-1]                            # a live block above the freed ones: no trim
del blocks
print(int(open("/proc/self/statm").read().split()[1]) * 4096)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_the_command_line_returns_freed_blocks_to_the_system():
    """After one large free glibc keeps later 8 MB blocks in its heap, and a heap with a live
    block on top cannot shrink: 150 MB stay resident. With the command line's allocator
    setting each such block is its own mapping, gone when freed."""
    import subprocess
    rss = [int(subprocess.run([sys.executable, "-c", _FREE_PROBE, flag], capture_output=True,
                              text=True, check=True).stdout) for flag in ("0", "1")]
    print(f"\nresident after freeing 152 MB: default {rss[0] / 1e6:.0f} MB, promptly {rss[1] / 1e6:.0f} MB")
    assert rss[0] - rss[1] > 100e6
