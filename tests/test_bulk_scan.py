"""The byte-level bulk scan (tachyon2mi/bulkscan.py) against the statement readers.

Every scene here is parsed twice — with the scan (also for small texts) and with the
plain token split — and the two models must be the same to the bit: values, texture
indices, token locations, warnings and their order, features; and a scene with an
error must fail with the same message at the same file:line:col either way.
"""
import random
import struct

import numpy as np
import pytest

from tachyon2mi import bulkscan, parser
from tachyon2mi.errors import SceneError
from tachyon2mi.numbers import parse_float, short_decimals
from test_examples_parse import _geometry_arrays

HEAD = """BEGIN_SCENE RESOLUTION 64 64
CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 4
  CENTER 0 0 -5 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA
LIGHT CENTER 1 2 -3 RAD 0.1 COLOR 1 1 1
TEXDEF red AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 0 0 TEXFUNC 0
TEXDEF b2 AMBIENT 0.2 DIFFUSE 0.7 SPECULAR 0 OPACITY 1 COLOR 0 0 1 TEXFUNC 0
TEXALIAS alias red
"""

# numbers that are hard for a fast path: float32 midpoints, ties, long forms, signs,
# exponents, hex, subnormals
HARD = ["1.0000000596046448", "16777217", "16777219", "33554433", "8388609.5", "0.50000006",
        "-0", "-0.", "+.5", "5.", ".5", "0.000001", "1e-45", "1.4e-45", "3.4028235e38",
        "-2.64114e-06", "0x1p-3", "0X1.8P1", "00000001", "7.0064923e-46", "0.1", "-0.3",
        "9999999.", "1.17549435e-38", "0.40249999999999997", "123456789", "+1", "-.25"]

SPACES = [" ", "  ", "\t", "\n", " \n  ", "\r\n", "\v", "\f", " \t "]


def _num(rng):
    r = rng.random()
    if r < 0.15:
        return rng.choice(HARD)
    if r < 0.6:
        return f"{rng.uniform(-9, 9):.{rng.randint(0, 6)}f}"
    if r < 0.8:
        return f"{rng.uniform(-1, 1):.{rng.randint(1, 5)}f}"
    if r < 0.9:
        return f"{rng.uniform(-100, 100):g}"
    return str(rng.randint(-999, 999))


FIELDS = {
    "SPHERE": [("CENTER", 3), ("RAD", 1)],
    "FCYLINDER": [("BASE", 3), ("APEX", 3), ("RAD", 1)],
    "CYLINDER": [("CENTER", 3), ("AXIS", 3), ("RAD", 1)],
    "PLANE": [("CENTER", 3), ("NORMAL", 3)],
    "RING": [("CENTER", 3), ("NORMAL", 3), ("INNER", 1), ("OUTER", 1)],
    "BOX": [("MIN", 3), ("MAX", 3)],
    "TRI": [("V0", 3), ("V1", 3), ("V2", 3)],
    "STRI": [("V0", 3), ("V1", 3), ("V2", 3), ("N0", 3), ("N1", 3), ("N2", 3)],
}
BODY = "TEXTURE AMBIENT 0.1 DIFFUSE 0.6 SPECULAR 0 OPACITY 1 COLOR 0.5 0.5 0.5 TEXFUNC 0"


def _case(rng, w):
    r = rng.random()
    return w if r < 0.6 else (w.lower() if r < 0.8 else w.capitalize())


NAMES = ["red", "b2", "alias", "undefined1", "undef2", "SPHERE"]


def _statement(rng, kind, bad=None, names=NAMES):
    """Tokens of one statement; ``bad``: index of a token to spoil, or None."""
    toks = [_case(rng, kind)]
    for kw, n in FIELDS[kind]:
        toks.append(_case(rng, kw))
        for _ in range(n):
            v = _num(rng)
            if kw == "AXIS" and rng.random() < 0.5:
                v = "1"
            toks.append(v)
    r = rng.random()
    toks.append(rng.choice(names) if r < 0.9 else BODY)
    if bad is not None:
        k = bad % len(toks)
        toks[k] = rng.choice(["1.2.3", "nan", "1e40", "CENTRE", "#", "x" * 300, "-", "e5",
                              "0x", "1,5", "tex#"])
    return toks


def _scene(rng, n, bad_at=None, kinds=None, extras=True, names=NAMES):
    out = [HEAD]
    kinds = kinds or list(FIELDS)
    for k in range(n):
        if extras and rng.random() < 0.02:
            out.append(rng.choice([
                "# a comment line, with SPHERE CENTER 0 0 0 RAD 1 red inside\n",
                "POLYCYLINDER POINTS 2 0 0 0 1 1 1 RAD 0.1 red\n",
                "VCSTRI V0 0 0 0 V1 1 0 0 V2 0 1 0 N0 0 0 1 N1 0 0 1 N2 0 0 1 "
                "C0 1 0 0 C1 0 1 0 C2 0 0 1 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 "
                "OPACITY 1 VCST\n",
                "START_CLIPGROUP NUMPLANES 1 0 0 1 0.5\n", "END_CLIPGROUP\n",
                "TEXDEF late AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 "
                "COLOR 0 1 0 TEXFUNC 0\n",
            ]))
        toks = _statement(rng, rng.choice(kinds), rng.randint(0, 40) if k == bad_at else None,
                          names)
        if toks[-1] == "red" and rng.random() < 0.05:
            toks[-1] = "late"
        out.append("".join(t + rng.choice(SPACES) for t in toks))
        out.append("\n" if rng.random() < 0.7 else rng.choice(SPACES))
    out.append("END_SCENE\n")
    return "".join(out)


def _parse(text, scan, monkeypatch, min_segment=1):
    with monkeypatch.context() as m:
        m.setattr(parser._Parser, "BULK_SCAN", scan)
        m.setattr(bulkscan, "MIN_BYTES", 0)
        m.setattr(bulkscan, "MIN_SEGMENT", min_segment)
        try:
            return parser.parse_string(text, name="bulk.dat")
        except SceneError as e:
            return e


_model = _geometry_arrays     # every geometry array and location, as the example scenes compare


def _same(fast, slow):
    if isinstance(slow, SceneError):
        assert isinstance(fast, SceneError), f"slow path failed, bulk did not: {slow}"
        assert fast.format() == slow.format()
        return
    assert not isinstance(fast, SceneError), f"bulk path failed, slow did not: {fast}"
    a, b = _model(fast), _model(slow)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        assert a[k].shape == b[k].shape, k
        assert a[k].tobytes() == b[k].tobytes(), k     # bit for bit, -0.0 included
    assert fast.textures == slow.textures
    assert [str(w) for w in fast.warnings] == [str(w) for w in slow.warnings]
    assert fast.features == slow.features
    assert fast.object_count() == slow.object_count()


def _scanned(text, min_segment=1):
    from tachyon2mi.lexer import _comment_spans
    old = bulkscan.MIN_SEGMENT
    bulkscan.MIN_SEGMENT = min_segment
    try:
        r = bulkscan.scan(text, _comment_spans(text))
    finally:
        bulkscan.MIN_SEGMENT = old
    return 0 if r is None else len(r[1].pos)


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("min_segment", [1, 4])
def test_bulk_equals_statement_readers(seed, min_segment, monkeypatch):
    rng = random.Random(seed)
    text = _scene(rng, 400)
    assert _scanned(text, min_segment) > 100          # the scan did read much of it
    _same(_parse(text, True, monkeypatch, min_segment), _parse(text, False, monkeypatch))


def test_long_segments_with_the_default_minimum(monkeypatch):
    rng = random.Random(99)
    text = _scene(rng, 3000, extras=False, names=["red", "b2", "alias", "undef2"])
    text = text.replace(BODY, "red")          # names of at most 8 characters only
    assert _scanned(text, bulkscan.MIN_SEGMENT) > 2500
    _same(_parse(text, True, monkeypatch, bulkscan.MIN_SEGMENT),
          _parse(text, False, monkeypatch))


@pytest.mark.parametrize("seed", range(40))
def test_errors_mid_bulk_are_reported_where_the_readers_report_them(seed, monkeypatch):
    rng = random.Random(1000 + seed)
    n = 300
    text = _scene(rng, n, bad_at=rng.randint(50, n - 1), extras=seed % 2 == 0)
    slow = _parse(text, False, monkeypatch)
    fast = _parse(text, True, monkeypatch)
    _same(fast, slow)


@pytest.mark.parametrize("kind", list(FIELDS))
def test_one_kind_runs_with_every_number_hard(kind, monkeypatch):
    rng = random.Random(kind)
    lines = [HEAD]
    for k in range(300):
        toks = _statement(rng, kind)
        toks[-1] = "red"
        lines.append(" ".join(rng.choice(HARD) if t[0] in "0123456789+-." else t
                              for t in toks) + "\n")
    text = "".join(lines) + "END_SCENE\n"
    assert _scanned(text) == 300
    _same(_parse(text, True, monkeypatch), _parse(text, False, monkeypatch))


@pytest.mark.parametrize("tail", [
    "VERTEXARRAY NUMVERTS 30 COORDS " + "0 " * 20,          # its data runs into spheres
    "IMAGEDEF im FORMAT RGB24 RESOLUTION 30 1 1 ENCODING HEX " + "FFFFFF " * 10,
    "INCLUDE",                                                  # file name: the keyword
    "FCYLINDER BASE 0 0 0 APEX 1 1 1 RAD 1",                    # texture name: the keyword
    "TEXDEF",                                                   # TEXDEF SPHERE CENTER ...
    "POLYCYLINDER POINTS 40 " + "1 2 3 " * 5,
])
def test_statements_that_run_into_a_bulk_segment(tail, monkeypatch):
    spheres = "".join(f"SPHERE CENTER {k} 0 0 RAD 0.5 red\n" for k in range(60))
    text = HEAD + tail + "\n" + spheres + "END_SCENE\n"
    assert _scanned(text) >= 59
    _same(_parse(text, True, monkeypatch), _parse(text, False, monkeypatch))


def test_texture_names_spelt_like_keywords(monkeypatch):
    body = "AMBIENT 0.1 DIFFUSE 0.8 SPECULAR 0 OPACITY 1 COLOR 1 1 0 TEXFUNC 0\n"
    text = (HEAD + f"TEXDEF SPHERE {body}TEXDEF CENTER {body}"
            + "".join(f"SPHERE CENTER {k} 0 0 RAD 0.5 {'SPHERE' if k % 3 else 'CENTER'}\n"
                      for k in range(90)) + "END_SCENE\n")
    fast = _parse(text, True, monkeypatch)
    _same(fast, _parse(text, False, monkeypatch))
    assert len(fast.geometry.spheres) == 90


def test_undefined_names_warn_once_at_their_first_use(monkeypatch):
    text = HEAD + "".join(f"SPHERE CENTER {k} 0 0 RAD 0.5 {('nope', 'red', 'gone')[k % 3]}\n"
                          for k in range(99)) + "END_SCENE\n"
    fast = _parse(text, True, monkeypatch)
    _same(fast, _parse(text, False, monkeypatch))
    ws = [str(w) for w in fast.warnings]
    assert len(ws) == 2 and "bulk.dat:8:29:" in ws[0] and "'nope'" in ws[0]
    assert "bulk.dat:10:29:" in ws[1] and "'gone'" in ws[1]


def test_short_decimals_match_strtof():
    rng = random.Random(3)
    toks = []
    for _ in range(200_000):
        r = rng.random()
        if r < 0.4:
            t = f"{rng.uniform(-1, 1):.{rng.randint(0, 6)}f}"
        elif r < 0.7:
            t = "".join(rng.choice("0123456789.+-eE") for _ in range(rng.randint(1, 9)))
        elif r < 0.9:
            t = (rng.choice(["", "-", "+"]) + str(rng.randint(0, 10 ** rng.randint(0, 8)))
                 + rng.choice(["", "."]) + str(rng.randint(0, 999))[: rng.randint(0, 3)])
        else:
            t = rng.choice(HARD)
        toks.append(t)
    lengths = np.array([len(t) for t in toks], np.int64)
    words = np.frombuffer(b"".join(t.encode().ljust(8, b"\0")[:8] for t in toks), "<u8")
    vals, ok = short_decimals(words, lengths)
    assert ok.sum() > 60_000
    for k in np.flatnonzero(ok).tolist():
        ref = parse_float(toks[k])
        assert ref is not None, toks[k]
        assert struct.pack("<d", ref) == struct.pack("<d", vals[k]), toks[k]
    # a midpoint is never decided by the fast path (16777217 = 2**24 + 1)
    v, o = short_decimals(np.frombuffer(b"16777217", "<u8"), np.array([8]))
    assert not o[0]


@pytest.mark.parametrize("chunk", [512, 2048, 1 << 14])
def test_chunk_boundaries_and_comments_across_them(chunk, monkeypatch):
    """Small chunks put statement, comment and overlap boundaries everywhere."""
    rng = random.Random(chunk)
    lines = [HEAD]
    for k in range(1500):
        if rng.random() < 0.05:
            lines.append("# " + "SPHERE CENTER 1 2 3 RAD 4 red " * rng.randint(0, 30) + "\n")
        toks = _statement(rng, rng.choice(["SPHERE", "FCYLINDER", "TRI"]),
                          names=["red", "b2", "undef2"])
        toks[-1] = toks[-1] if toks[-1] != BODY else "b2"
        lines.append("".join(t + rng.choice(SPACES) for t in toks))
    text = "".join(lines) + "END_SCENE\n"
    monkeypatch.setattr(bulkscan, "CHUNK", chunk)
    monkeypatch.setattr(bulkscan, "GIVE_UP", 1 << 30)   # the header fills a small chunk
    assert _scanned(text) > 1000
    _same(_parse(text, True, monkeypatch), _parse(text, False, monkeypatch))


def test_control_bytes_leave_the_file_to_the_plain_split(monkeypatch):
    """A control byte is part of a token for C (not whitespace): the scan, which splits
    on bytes <= 32, refuses such a file, and both ways agree."""
    spheres = "".join(f"SPHERE CENTER {k} 0 0 RAD 0.5 red\n" for k in range(100))
    for ctrl in ("\x01", "\x1c", "\x1f"):
        text = HEAD + spheres + f"SPHERE CENTER 1 2 3 RAD 1 re{ctrl}d\n" + spheres + "END_SCENE\n"
        assert _scanned(text) == 0
        _same(_parse(text, True, monkeypatch), _parse(text, False, monkeypatch))


# VMD's inline body (spec §3.6), with the spellings, values and forms the scan must keep
# apart: the parser's body memo compares tokens, so "1" and "1.0" are two textures
VMD_BODIES = [
    "Texture\n  Ambient 0.85 Diffuse 1 Specular 0 Opacity 1\n"
    "  Phong Plastic 0 Phong_size 38.9045 Color 0.25 0.75 0.75 TexFunc 0",
    "Texture Ambient 0.85 Diffuse 1 Specular 0 Opacity 1 Phong Plastic 0 "
    "Phong_size 38.9045 Color 1 1 1 TexFunc 0",
    "TEXTURE AMBIENT 0.85 DIFFUSE 1.0 SPECULAR 0 OPACITY 1 PHONG PLASTIC 0 "
    "PHONG_SIZE 38.9045 COLOR 1 1 1 TEXFUNC 0",
    "texture ambient 0.1 diffuse 0.7 specular 0.2 opacity 0.5 phong metal 0.3 "
    "phong_size 12 color 0.1 0.2 0.3 texfunc 0",
    "Texture Ambient 0.85 Diffuse 1 Specular 0 Opacity 1 Phong Plastic 0 "
    "Phong_size 38.904500000001 Color 1 1 1 TexFunc 0",
    "Texture Ambient 0.85 Diffuse 1 Specular 0 Opacity 1 Phong Wood 0 "     # warns once
    "Phong_size 38.9045 Color 1 1 1 TexFunc 0",
    "Texture Ambient 0.85 Diffuse 1 Specular 0 Opacity 1 Color 1 1 1 TexFunc 0",  # no PHONG
    "Texture Ambient 0.85 Diffuse 1 Specular 0 Opacity 1 Phong Plastic 0 "
    "Phong_size 38.9045 Color 1 1 1 TexFunc 7",                             # warns
]
VMD_SPOIL = ["1.2.3", "nan", "1e40", "Colour", "#", "TexFunc", "Phong_siz", "x" * 300, "-"]


def _vmd_scene(rng, n, bad_at=None):
    out = [HEAD]
    for k in range(n):
        toks = _statement(rng, rng.choice(list(FIELDS)))
        body = rng.choice(VMD_BODIES) if rng.random() < 0.9 else None
        if body is None:
            text = " ".join(toks)
        else:
            text = " ".join(toks[:-1]) + "\n" + body
        if k == bad_at:
            words = text.split()
            j = rng.randint(len(words) // 2, len(words) - 1)
            words[j] = rng.choice(VMD_SPOIL)
            text = " ".join(words)
        out.append(text + rng.choice(["\n\n", "\n", " "]))
    out.append("END_SCENE\n")
    return "".join(out)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("min_segment", [1, 4])
def test_inline_bodies_equal_statement_readers(seed, min_segment, monkeypatch):
    rng = random.Random(500 + seed)
    text = _vmd_scene(rng, 400)
    assert _scanned(text, min_segment) > 80           # the scan did read bodies
    fast = _parse(text, True, monkeypatch, min_segment)
    _same(fast, _parse(text, False, monkeypatch))
    assert len(fast.textures) >= 6


@pytest.mark.parametrize("seed", range(30))
def test_errors_in_inline_bodies_mid_bulk(seed, monkeypatch):
    rng = random.Random(2000 + seed)
    n = 200
    text = _vmd_scene(rng, n, bad_at=rng.randint(40, n - 1))
    _same(_parse(text, True, monkeypatch), _parse(text, False, monkeypatch))


def test_vmd_corpus_statements_are_scanned(shared, monkeypatch):
    """vmd_cubevis's own spheres and cylinders, repeated into a large file."""
    import re
    path = shared / "corpus" / "vmd_cubevis_vmdscene.dat"
    if not path.exists():
        pytest.skip(f"{path} not found")
    src = path.read_text()
    stmts = re.findall(r"(?:Sphere|FCylinder)\s.*?TexFunc 0\n", src, re.S)
    text = src[:src.index("Sphere")] + "\n".join(stmts * 20) + "\nEnd_Scene\n"
    assert _scanned(text, bulkscan.MIN_SEGMENT) > 0.95 * 20 * len(stmts)
    _same(_parse(text, True, monkeypatch, bulkscan.MIN_SEGMENT),
          _parse(text, False, monkeypatch))


def test_bodies_that_share_a_hash_stay_tokens(monkeypatch):
    """With every body hashing alike, only statements with the first body seen are bulk;
    the model stays that of the statement readers."""
    rng = random.Random(77)
    text = _vmd_scene(rng, 300)
    with_hash = _scanned(text, 1)
    monkeypatch.setattr(bulkscan, "_HASH", np.zeros_like(bulkscan._HASH))
    assert 0 < _scanned(text, 1) < with_hash
    _same(_parse(text, True, monkeypatch), _parse(text, False, monkeypatch))


def _scan_state(text):
    """Everything the scan hands to the parser, comparable with ==."""
    from tachyon2mi.lexer import _comment_spans
    r = bulkscan.scan(text, _comment_spans(text))
    if r is None:
        return None
    toks, idx = r
    arrays = [idx.pos, idx.kind, idx.row, idx.name, idx.breaks] + list(idx.values)
    return (list(toks), idx.names, idx.body_tokens,
            [(a.dtype.str, a.shape, a.tobytes()) for a in arrays])


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("chunk", [700, 1 << 13])
def test_chunks_on_threads_give_the_one_thread_scan(seed, chunk, monkeypatch):
    """The chunks scanned on several threads (small chunks: many of them, statements and
    comments across every edge) give the scan of one thread, and the model of the
    statement readers; with every body hashing alike as well (which body a hash stands
    for is decided in file order)."""
    rng = random.Random(3000 + seed)
    text = _vmd_scene(rng, 400) if seed % 2 else _scene(rng, 400)
    monkeypatch.setattr(bulkscan, "CHUNK", chunk)
    monkeypatch.setattr(bulkscan, "GIVE_UP", 1 << 30)
    monkeypatch.setattr(bulkscan, "MIN_SEGMENT", 1)
    if seed >= 4:
        monkeypatch.setattr(bulkscan, "_HASH", np.zeros_like(bulkscan._HASH))
    monkeypatch.setattr(bulkscan, "THREADS", 1)
    one = _scan_state(text)
    assert one is not None and len(one[3][0][2]) >= 8 * 30      # 30 candidates or more
    monkeypatch.setattr(bulkscan, "THREADS", 3)
    monkeypatch.setattr(bulkscan, "THREAD_BYTES", 0)
    assert _scan_state(text) == one
    _same(_parse(text, True, monkeypatch), _parse(text, False, monkeypatch))


def test_a_control_byte_in_a_later_chunk_stops_the_threads(monkeypatch):
    spheres = "".join(f"SPHERE CENTER {k} 0 0 RAD 0.5 red\n" for k in range(400))
    text = HEAD + spheres + "SPHERE CENTER 1 2 3 RAD 1 re\x01d\n" + spheres + "END_SCENE\n"
    monkeypatch.setattr(bulkscan, "CHUNK", 1024)
    monkeypatch.setattr(bulkscan, "THREADS", 2)
    monkeypatch.setattr(bulkscan, "THREAD_BYTES", 0)
    assert _scanned(text) == 0
    _same(_parse(text, True, monkeypatch), _parse(text, False, monkeypatch))


@pytest.mark.parametrize("distinct", [1, 3, 8, 32, 33, 500])
def test_unique_name_keys_equal_numpy(distinct):
    """bulkscan._unique is np.unique with the inverse, whether the sample holds every key
    or not, for few keys (the hash table) and many (the fallbacks)."""
    rng = np.random.default_rng(distinct)
    pool = rng.integers(0, 1 << 63, distinct, dtype=np.uint64)
    for n in (1, 50, 9000):
        keys = pool[rng.integers(0, distinct, n)]
        keys[rng.integers(0, n)] = rng.integers(0, 1 << 63, dtype=np.uint64)  # one rare key
        u, inv = bulkscan._unique(keys)
        ru, rinv = np.unique(keys, return_inverse=True)
        assert u.tobytes() == ru.tobytes() and np.array_equal(inv, rinv.ravel())


def test_gapped_token_list_reads_as_the_list():
    """bulktokens.Gapped (pieces between segments, None in the gaps) indexes and slices
    exactly as the plain list with None in the gaps."""
    from tachyon2mi.bulktokens import Gapped
    rng = random.Random(5)
    for _ in range(30):
        pieces, starts, full, k = [], [], [], 0
        for j in range(rng.randint(1, 6)):
            piece = [f"t{k + i}" for i in range(rng.randint(0 if j else 1, 7))]
            pieces.append(piece)
            starts.append(k)
            full += piece
            gap = rng.randint(1, 9) if j < 5 else 0
            full += [None] * gap
            k += len(piece) + gap
        g = Gapped(pieces, starts, len(full))
        assert len(g) == len(full) and list(g) == full
        for i in range(-len(full) - 2, len(full) + 2):
            if -len(full) <= i < len(full):
                assert g[i] == full[i]
            else:
                with pytest.raises(IndexError):
                    g[i]
        for _ in range(200):
            a, b = rng.randint(-3, len(full) + 3), rng.randint(-3, len(full) + 3)
            step = rng.choice([None, 1, 2, 3, -1, -2])
            assert g[a:b:step] == full[a:b:step]
            assert g[a:] == full[a:] and g[:b] == full[:b]


@pytest.mark.parametrize("seed", range(6))
def test_gapped_token_lists_parse_as_plain_ones(seed, monkeypatch):
    """Every scanned scene read through a Gapped token list (and errors mid-bulk) gives
    the model, warnings and errors of the statement readers."""
    from tachyon2mi import bulktokens
    monkeypatch.setattr(bulktokens, "GAPPED_SHARE", 1.0)
    rng = random.Random(4000 + seed)
    n = 300
    bad = rng.randint(50, n - 1) if seed % 2 else None
    text = _scene(rng, n, bad_at=bad) if seed < 4 else _vmd_scene(rng, n, bad_at=bad)
    from tachyon2mi.lexer import _comment_spans
    monkeypatch.setattr(bulkscan, "MIN_SEGMENT", 1)
    assert isinstance(bulkscan.scan(text, _comment_spans(text))[0], bulktokens.Gapped)
    _same(_parse(text, True, monkeypatch), _parse(text, False, monkeypatch))


def test_thread_count_follows_the_idle_cpus(monkeypatch):
    import os
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    big = bulkscan.THREAD_BYTES
    for load, want in ((0.0, 2), (0.9, 2), (1.5, 1), (7.0, 1)):
        monkeypatch.setattr(os, "getloadavg", lambda load=load: (load, load, load))
        assert bulkscan._workers(big) == want
        assert bulkscan._workers(big - 1) == 1          # small files: one thread
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(64)), raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    assert bulkscan._workers(big) == bulkscan.MAX_THREADS
    monkeypatch.setattr(bulkscan, "THREADS", 3)
    assert bulkscan._workers(big) == 3


@pytest.mark.parametrize("n", [3, 40])
def test_floats_at_the_file_bytes_equal_parse_float(n):
    """numbers.floats_at (the bytes joined by one gather, strings only where needed)
    gives parse_float's value of every token, and ok False where it gives None."""
    from tachyon2mi.numbers import floats_at
    rng = random.Random(n)
    for bad in (False, True):
        toks = [rng.choice(HARD) if rng.random() < 0.5 else _num(rng) for _ in range(n)]
        if bad:
            toks[rng.randrange(n)] = rng.choice(["1e", "x", "1.2.3", "inf", "--1"])
        text = "  ".join(toks) + "\n"
        a = np.frombuffer(text.encode(), np.uint8)
        starts, pos = [], 0
        for t in toks:
            pos = text.index(t, pos)
            starts.append(pos)
            pos += len(t)
        starts = np.array(starts)
        ends = starts + np.array([len(t) for t in toks])
        vals, ok = floats_at(text, a, starts, ends)
        want = [parse_float(t) for t in toks]
        assert ok.tolist() == [w is not None for w in want]
        assert [struct.pack("<d", v) for v, w in zip(vals, want) if w is not None] == \
            [struct.pack("<d", w) for w in want if w is not None]
