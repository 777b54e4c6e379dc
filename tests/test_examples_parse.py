"""Every real scene parses; the object count matches tachyon-nox's "Scene contains N objects"."""
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tachyon2mi.parser import parse

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = Path("/usr/share/doc/tachyon/examples/scenes")
CORPUS = REPO.parent / "shared" / "corpus"
TACHYON = shutil.which("tachyon-nox")

# Tachyon 0.99b6 cannot parse these (spec §0, §3.9; dialects §3): we only parse them.
NOT_RENDERED_BY_TACHYON = {"texture.dat", "space.dat", "tpolytest.dat",
                           "tbb_model2.dat", "tbb_trypsin4pti.dat"}


def _files():
    out = []
    if EXAMPLES.is_dir() and TACHYON:
        out += sorted(EXAMPLES.glob("*.dat"))
    else:
        print(f"skipping Tachyon's examples: {EXAMPLES} or tachyon-nox absent")
    if CORPUS.is_dir():
        out += sorted(CORPUS.glob("*.dat"))
    else:
        print(f"skipping the corpus: {CORPUS} absent")
    return out


FILES = _files()


def tachyon_count(path: Path, tmp_path: Path):
    out = subprocess.run([TACHYON, path.name, "-res", "4", "4", "-aasamples", "0",
                          "-format", "PPM", "-o", str(tmp_path / "x.ppm")],
                         cwd=path.parent, capture_output=True, text=True, timeout=120).stdout
    m = re.search(r"Scene contains (\d+) objects", out)
    return int(m.group(1)) if m else None


def test_examples_available():
    if not (EXAMPLES.is_dir() and TACHYON):
        pytest.skip(f"Tachyon's examples ({EXAMPLES}) or tachyon-nox absent")
    assert any(p.parent == EXAMPLES for p in FILES)


def test_corpus_available():
    if not CORPUS.is_dir():
        pytest.skip(f"corpus folder {CORPUS} absent")
    assert any(p.parent == CORPUS for p in FILES)


def test_sources_present():
    if not FILES:
        pytest.skip(f"neither {EXAMPLES} (with tachyon-nox) nor {CORPUS} is present")
    assert FILES


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_parses_and_counts_like_tachyon(path, tmp_path):
    cwd = os.getcwd()
    os.chdir(tmp_path)           # data files must resolve next to the scene, not in cwd
    try:
        scene = parse(path)
    finally:
        os.chdir(cwd)
    assert scene.resolution[0] > 0
    if path.name in NOT_RENDERED_BY_TACHYON or TACHYON is None:
        return
    n = tachyon_count(path, tmp_path)
    if n is None:
        # Tachyon prints no count for an empty scene (null.dat)
        assert scene.object_count() == 0
        return
    assert scene.object_count() == n


def _geometry_arrays(scene):
    g = scene.geometry
    out = {}
    for kind in ("spheres", "cylinders", "infinite_cylinders", "planes", "rings", "boxes",
                 "triangles"):
        obj = getattr(g, kind)
        for f in obj.__dataclass_fields__:
            v = getattr(obj, f)
            if f == "loc":
                out[f"{kind}.loc.token"] = v.token
                out[f"{kind}.loc.source"] = v.source
            else:
                out[f"{kind}.{f}"] = v
    return out


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_fast_path_equals_exact_path(path, monkeypatch):
    """The column-wise fast loops must give exactly what the statement-by-statement
    reader gives (textures, numbers, locations, order)."""
    from tachyon2mi import parser
    fast = parse(path)
    monkeypatch.setattr(parser._Parser, "HOT", {})
    slow = parse(path)
    assert [t for t in fast.textures] == [t for t in slow.textures]
    a, b = _geometry_arrays(fast), _geometry_arrays(slow)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        assert np.array_equal(a[k], b[k]), k
    assert [str(w) for w in fast.warnings] == [str(w) for w in slow.warnings]
