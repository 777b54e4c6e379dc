"""Seeded mutation fuzz: damaged real scenes either parse or fail with a located SceneError.

Each case mutates one place of a small scene (a token dropped, two tokens swapped, the file
cut short, a number replaced by nan / 1e40 / -1, junk characters inserted).  Everything
before the mutation is untouched, so a SceneError must point at or after it (for a cut
file: at or after the last remaining token, where "end of file" is reported).  Any other
exception, an "internal parser error", or a case running over 5 s fails the test.
"""
import os
import random
import re
import signal
from pathlib import Path

import pytest

from tachyon2mi.errors import SceneError
from tachyon2mi.lexer import Source
from tachyon2mi.parser import parse_string

EXAMPLES = Path("/usr/share/doc/tachyon/examples/scenes")
CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"
SMALL = ["2balls.dat", "attenuation.dat", "clipplanes.dat", "fisheye.dat", "fog.dat",
         "imagedef.dat", "lame.dat", "lavablobs.dat", "model2.dat", "msti.dat", "polycyl.dat",
         "room.dat", "sc98.dat", "spotlight.dat", "texfree.dat", "transtest.dat", "texture.dat",
         "engine.dat", "lscapes.dat"]
CORPUS_SMALL = ["sage_fisheye_cube.dat", "sage_g3d_spheres_tube.dat", "sage_misc_prims.dat",
                "sage_twisted_cubic.dat", "tbb_model2.dat", "vmd_gammps_DPP.dat"]

# A synthetic scene with the constructs no small real file has.
SYNTHETIC = """# synthetic fuzz seed
BEGIN_SCENE RESOLUTION 16 16
CAMERA PROJECTION PERSPECTIVE_DOF FOCALLENGTH 1 APERTURE 0.1 ZOOM 1 ASPECTRATIO 1
 ANTIALIASING 0 RAYDEPTH 4 CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0 FRUSTUM -1 1 -1 1
END_CAMERA
SHADER_MODE MEDIUM TRANS_VMD FOG_VMD AMBIENT_OCCLUSION AMBIENT_COLOR 1 1 1
 RESCALE_DIRECT 0.5 SAMPLES 4 END_SHADER_MODE
BACKGROUND_GRADIENT SKY_SPHERE UPDIR 0 1 0 TOPVAL 1 BOTTOMVAL 0 TOPCOLOR 1 1 1 BOTTOMCOLOR 0 0 0
FOG LINEAR START 0 END 10 DENSITY 1 COLOR 0 0 0
LIGHT CENTER 0 5 0 RAD 0.1 ATTENUATION CONSTANT 1 LINEAR 0 QUADRATIC 0 COLOR 1 1 1
SKY_LIGHT NUMSAMPLES 4 COLOR 0.5 0.5 0.5
TEXDEF a AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 0.5 TRANSMODE R3D OUTLINE 0.5
 OUTLINE_WIDTH 0.2 PHONG PLASTIC 0.5 PHONG_SIZE 20 COLOR 1 0 0 TEXFUNC 0
TEXALIAS b a
IMAGEDEF ::p FORMAT RGB24 RESOLUTION 2 2 1 ENCODING HEX fff 000 f00f00 0f0
START_CLIPGROUP NUMPLANES 1 0 0 1 2
SPHERE CENTER 0 0 0 RAD 1 a
SPHERE CENTER 1 0 0 RAD 1 b
SPHERE CENTER 2 0 0 RAD 1 b
END_CLIPGROUP
FCYLINDER BASE 0 0 0 APEX 0 1 0 RAD 0.1 a
VCSTRI V0 0 0 0 V1 1 0 0 V2 0 1 0 N0 0 0 1 N1 0 0 1 N2 0 0 1 C0 1 0 0 C1 0 1 0 C2 0 0 1
 AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 VCST
VERTEXARRAY NUMVERTS 4 COORDS 0 0 0 1 0 0 1 1 0 0 1 0 NORMALS 0 0 1 0 0 1 0 0 1 0 0 1
 COLORS 1 0 0 0 1 0 0 0 1 1 1 1
 TEXTURE AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 COLOR 1 1 1 TEXFUNC 10 ::p
  CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1 UAXIS 1 0 0 VAXIS 0 1 0 WAXIS 0 0 1
 TRIMESH 2 0 1 2 0 2 3 TRISTRIP 4 0 1 3 2 END_VERTEXARRAY
POLYCYLINDER POINTS 3 0 0 0 1 0 0 1 1 0 RAD 0.1 a
SCAPE RES 3 3 SCALE 1 1 CENTER 0 0 0 a
BOX MIN 0 0 0 MAX 1 1 1 a
RING CENTER 0 0 0 NORMAL 0 1 0 INNER 0 OUTER 1 a
CYLINDER CENTER 0 0 0 AXIS 0 1 0 RAD 0.1 a
PLANE CENTER 0 -1 0 NORMAL 0 1 0 a
TRI V0 0 0 0 V1 1 0 0 V2 0 1 0 a
STRI V0 0 0 0 V1 1 0 0 V2 0 1 0 N0 0 0 1 N1 0 0 1 N2 0 0 1 a
END_SCENE
"""

CASES = 2400
JUNK = "\x00\xff#x\n \t{}%@\ufffd\u00e9\xa0.e+-"


class Watchdog(BaseException):
    """Raised by the alarm; a BaseException so that no handler in the parser can eat it."""


def _seeds():
    seeds = [("synthetic", SYNTHETIC, ".")]
    for name in SMALL:
        p = EXAMPLES / name
        if p.is_file():
            seeds.append((name, p.read_text(errors="replace"), str(EXAMPLES)))
    for name in CORPUS_SMALL:
        p = CORPUS / name
        if p.is_file():
            seeds.append((name, p.read_text(errors="replace"), str(CORPUS)))
    return seeds


def _line_col(text: str, pos: int):
    line = text.count("\n", 0, pos) + 1
    return line, pos - (text.rfind("\n", 0, pos) + 1) + 1


def _mutate(rng: random.Random, text: str):
    """(mutated text, position in it before which nothing changed)."""
    spans = [m.span() for m in re.finditer(r"\S+", text)]
    if not spans:
        return text + "SPHERE", len(text)
    k = rng.randrange(len(spans))
    a, b = spans[k]
    op = rng.choice(["drop", "swap", "truncate", "nan", "1e40", "-1", "junk", "dup"])
    if op == "drop":
        return text[:a] + text[b:], a
    if op == "dup":
        return text[:b] + " " + text[a:b] + text[b:], b
    if op == "swap":
        k2 = min(k + rng.randint(1, 3), len(spans) - 1)
        a2, b2 = spans[k2]
        if k2 == k:
            return text, len(text)
        return text[:a] + text[a2:b2] + text[b:a2] + text[a:b] + text[b2:], a
    if op == "truncate":
        prev = spans[k - 1][0] if k else 0
        return text[:a], prev
    if op in ("nan", "1e40", "-1"):
        nums = [s for s in spans[k:] if re.fullmatch(r"[-+.\d][\d.eE+-]*", text[s[0]:s[1]])]
        if not nums:
            return text, len(text)
        a, b = nums[0]
        return text[:a] + op + text[b:], a
    junk = "".join(rng.choice(JUNK) for _ in range(rng.randint(1, 6)))
    at = rng.choice([a, b])
    return text[:at] + junk + text[at:], at


def _baseline(original: str, mutated: str) -> int:
    """Start of the token of ``mutated`` that holds its first changed character (or of the
    last token before it, where "end of file" would be reported)."""
    p = len(os.path.commonprefix([original, mutated]))
    start = 0
    for m in re.finditer(r"\S+", mutated):
        if m.start() > p:
            break
        start = m.start()
    return start


def _alarm(signum, frame):
    raise Watchdog()


@pytest.mark.skipif(not hasattr(signal, "SIGALRM"), reason="needs SIGALRM for the watchdog")
def test_mutation_fuzz():
    rng = random.Random(20261213)
    seeds = _seeds()
    old = signal.signal(signal.SIGALRM, _alarm)
    outcomes = {"ok": 0, "error": 0}
    try:
        for case in range(CASES):
            name, text, base = seeds[case % len(seeds)]
            mutated, pos = _mutate(rng, text)
            if rng.random() < 0.1:          # a second, later mutation now and then
                more, _ = _mutate(rng, mutated[pos:])
                mutated = mutated[:pos] + more
            where = _line_col(mutated, _baseline(text, mutated))
            signal.alarm(5)
            try:
                parse_string(mutated, base_dir=base, name=name)
                outcomes["ok"] += 1
            except SceneError as e:
                outcomes["error"] += 1
                assert not e.message.startswith("internal parser error"), (case, name, str(e))
                assert e.line is not None, (case, name, str(e))
                if "found end of file" in e.message:
                    # reported at the last token (a comment counts as one token)
                    src = Source(mutated, name)
                    last = src.locate(len(src.tokens) - 1)
                    assert (e.line, e.col) == (last.line, last.col), (case, name, str(e))
                else:
                    assert (e.line, e.col) >= where, (case, name, where, str(e))
            except Watchdog:
                pytest.fail(f"case {case} ({name}) ran over 5 s")
            finally:
                signal.alarm(0)
    finally:
        signal.signal(signal.SIGALRM, old)
    # the fuzz must actually exercise both outcomes
    assert outcomes["ok"] > 100 and outcomes["error"] > 500, outcomes
