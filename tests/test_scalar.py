"""``--variant scalar_rgb``: the same integrator, one ray at a time (a smoke test).

Scalar renders run in a subprocess (a process holds one set of plugin classes per
variant at a time, and the rest of the suite runs under llvm_ad_rgb); the reference is
the llvm_ad_rgb render of the same scene in this process.  Scalar arithmetic on the
Python side is double where the JIT variants use float32, so pixels on an exact edge
(a texel boundary, a silhouette) may differ: measured on every example scene at 16×16,
all but imagedef (4 px at texel edges), sc98ao (8 px: AO streams below the first level
differ), model2 and umr (≤ 2 px, max 3/255) are identical.  Jittered samples use the same
PCG32 streams as the JIT variants, so antialiased images agree too.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import pytest

from tachyon2mi.bench import stability as st

EXAMPLES = "/usr/share/doc/tachyon/examples/scenes"
TREE = st.scene(st.TREE + "\nBOX MIN -3 -0.5 3 MAX 3 3 3.5 mirror\n"
                "TRI V0 -2 -1 1 V1 -1 -1 1 V2 -1.5 0.5 1 blue", res=(16, 16), raydepth=8)

_SCRIPT = r"""
import json, sys, numpy as np
from tachyon2mi.options import RenderOptions
from tachyon2mi.overrides import Overrides, apply
from tachyon2mi.parser import parse, parse_string
from tachyon2mi.render import render
jobs = json.loads(sys.argv[1])
out = {}
for key, job in jobs.items():
    sc = parse(job["path"]) if "path" in job else parse_string(job["text"], name="<t>")
    if job.get("res"):
        sc = apply(sc, Overrides(res=tuple(job["res"])))
    r = render(sc, RenderOptions(progress="off", variant="scalar_rgb", spp=job.get("spp", 1)))
    np.save(job["npy"], r.image)
    out[key] = r.stats["variant"]
print(json.dumps(out))
"""


def _scalar(jobs: dict) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        for i, j in enumerate(jobs.values()):
            j["npy"] = os.path.join(tmp, f"{i}.npy")
        p = subprocess.run([sys.executable, "-c", _SCRIPT, json.dumps(jobs)],
                           capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-3000:]
        variants = json.loads(p.stdout.strip().splitlines()[-1])
        return {k: (variants[k], np.load(j["npy"])) for k, j in jobs.items()}


def _llvm(job: dict) -> np.ndarray:
    from tachyon2mi.options import RenderOptions
    from tachyon2mi.overrides import Overrides, apply
    from tachyon2mi.parser import parse, parse_string
    from tachyon2mi.render import render
    sc = parse(job["path"]) if "path" in job else parse_string(job["text"], name="<t>")
    if job.get("res"):
        sc = apply(sc, Overrides(res=tuple(job["res"])))
    return render(sc, RenderOptions(progress="off", variant="llvm_ad_rgb", spp=job.get("spp", 1))).image


def _q8(img):
    return np.clip(np.trunc(np.clip(img, 0, 1) * 255), 0, 255).astype(np.int16)


def test_scalar_matches_llvm_on_a_reflective_transparent_ray_tree():
    job = {"text": TREE}
    (variant, a), = _scalar({"tree": dict(job)}).values()
    b = _llvm(job)
    assert variant == "scalar_rgb"
    assert np.isfinite(a).all()
    e = np.abs(_q8(a) - _q8(b)).max(axis=2)
    print(f"\nscalar vs llvm, RAYDEPTH 8 mirror/glass/box/tri tree 16x16: max {e.max()}/255")
    assert (_q8(b) != _q8(b)[0, 0]).any(axis=2).sum() > 100        # not a flat image
    assert e.max() <= 1


SCENES = ["2balls", "clipplanes", "fisheye", "fog", "lscapes", "polycyl", "texfree",
          "voltest", "teapot", "dnadof"]


@pytest.mark.skipif(not os.path.isdir(EXAMPLES), reason=f"Tachyon's example scenes are not installed ({EXAMPLES})")
def test_scalar_renders_example_scenes_as_llvm_does():
    jobs = {n: {"path": os.path.join(EXAMPLES, n + ".dat"), "res": [12, 12]} for n in SCENES}
    got = _scalar({k: dict(v) for k, v in jobs.items()})
    for n in SCENES:
        variant, a = got[n]
        b = _llvm(jobs[n])
        e = np.abs(_q8(a) - _q8(b)).max(axis=2)
        within = float((e <= 2).mean())
        print(f"{n}: within 2/255 {100 * within:.2f}%, max {e.max()}")
        assert variant == "scalar_rgb" and np.isfinite(a).all()
        assert within >= 0.99, n


@pytest.mark.skipif(not os.path.isdir(EXAMPLES), reason=f"Tachyon's example scenes are not installed ({EXAMPLES})")
def test_scalar_jitter_streams_are_the_jit_ones():
    job = {"path": os.path.join(EXAMPLES, "2balls.dat"), "res": [16, 16], "spp": 4}
    (variant, a), = _scalar({"aa": dict(job)}).values()
    b = _llvm(job)
    d = float(np.abs(a - b).max())
    print(f"\n2balls 16x16 at 4 spp, scalar vs llvm: max |diff| {d:.2e}")
    assert d < 1e-5


def test_cli_scalar_variant(tmp_path):
    scene = tmp_path / "tree.dat"
    scene.write_text(TREE)
    out = tmp_path / "tree.png"
    p = subprocess.run([sys.executable, "-m", "tachyon2mi", str(scene), "--variant", "scalar_rgb",
                        "--stats", "-o", str(out)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert out.exists() and out.stat().st_size > 0
    stats = [json.loads(l) for l in p.stderr.splitlines() if l.startswith("{")]
    assert stats and stats[-1]["variant"] == "scalar_rgb" and stats[-1]["kernel_cache"] == "none"
    assert "Traceback" not in p.stderr and "WARN" not in p.stderr


def test_the_differentiable_scene_refuses_scalar():
    import tachyon2mi
    from tachyon2mi.errors import SceneError
    with pytest.raises(SceneError, match="llvm_ad_rgb or cuda_ad_rgb"):
        tachyon2mi.load_string(TREE, variant="scalar_rgb")
