"""Lexical rules, dialects, data files and error reporting of the parser."""
import os
from pathlib import Path

import numpy as np
import pytest

from tachyon2mi import model
from tachyon2mi.datafiles import rotation_matrix
from tachyon2mi.errors import SceneError, WarningSink
from tachyon2mi.parser import parse, parse_string

HEAD = "BEGIN_SCENE RESOLUTION 8 6\n"
TEX = "TEXTURE AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 COLOR 1 0 0 TEXFUNC 0"
EXAMPLES = Path("/usr/share/doc/tachyon/examples/scenes")



def _no_eol(scene):
    """The warnings other than the missing-final-newline one (these test strings end
    without a newline)."""
    return [w for w in scene.warnings if "does not end with a newline" not in w.message]

def P(body: str, **kw):
    return parse_string(HEAD + body, **kw)


def err(body: str, **kw) -> SceneError:
    with pytest.raises(SceneError) as e:
        P(body, **kw)
    return e.value


def col_of(body: str, needle: str, nth: int = 0) -> int:
    """1-based column of the nth occurrence of ``needle`` on its line of ``body``."""
    pos = -1
    for _ in range(nth + 1):
        pos = body.index(needle, pos + 1)
    return pos - (body.rfind("\n", 0, pos) + 1) + 1


# ----------------------------------------------------------------- casing, names

def test_keywords_case_insensitive_names_case_sensitive():
    s = parse_string("begin_scene Resolution 4 4\n"
                     "TexDef Red ambient 0 Diffuse 1 specular 0 OPACITY 1 color 1 0 0 texfunc 0\n"
                     "Sphere center 0 0 0 rad 1 Red\nsPhErE CeNtEr 0 0 0 RaD 1 red\nend_scene")
    tex = s.geometry.spheres.texture.tolist()
    assert s.textures[tex[0]].color == (1, 0, 0) and tex[1] == 0
    assert [w.message for w in _no_eol(s)] == ["undefined texture 'red', using the default texture"]
    assert s.warnings[0].loc.line == 4


def test_first_texdef_wins():
    s = P("TEXDEF t AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 1 0 0 TEXFUNC 0\n"
          "TEXDEF t AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 0 1 0 TEXFUNC 0\n"
          "SPHERE CENTER 0 0 0 RAD 1 t")
    assert s.textures[s.geometry.spheres.texture[0]].color == (1, 0, 0)
    (w,) = _no_eol(s)
    assert "redefinition ignored" in w.message and w.loc.line == 3


def test_repeated_texdef_bodies_keep_their_own_names_places_and_warnings():
    # the parser reads a body it has seen once (lattice.dat's style) from a memo: each
    # TEXDEF still gets its own texture, name and place, and a body that warns warns again
    body = "AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0.5 OPACITY 1 PHONG PLASTIC 0.3 PHONG_SIZE 20 COLOR 0.2 0.4 0.6 TEXFUNC 0"
    odd = "AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 1 0 0 TEXFUNC 42"
    s = P(f"TEXDEF a {body}\nTEXDEF b {body}\nTEXDEF a {body}\nTEXDEF c {odd}\nTEXDEF d {odd}\n"
          "SPHERE CENTER 0 0 0 RAD 1 a\nSPHERE CENTER 1 0 0 RAD 1 b\n")
    named = {t.name: t for t in s.textures if t.name}
    assert sorted(named) == ["a", "b", "c", "d"]
    a, b = named["a"], named["b"]
    assert (a.loc.line, b.loc.line) == (2, 3) and a is not b
    assert a.color == b.color and np.allclose(a.color, (0.2, 0.4, 0.6))
    assert a.phong == b.phong and np.isclose(a.phong, 0.3) and a.phong_size == b.phong_size == 20
    assert s.textures[s.geometry.spheres.texture[1]] is b
    msgs = [(w.loc.line, w.message.split(":")[0]) for w in _no_eol(s)]
    assert msgs == [(4, "TEXDEF 'a' redefinition ignored (Tachyon keeps the first definition)"),
                    (5, "TEXFUNC 42 is not a texture function"),
                    (6, "TEXFUNC 42 is not a texture function")]


def test_unknown_texture_warns_once_and_uses_default():
    sink = WarningSink()
    s = P("SPHERE CENTER 0 0 0 RAD 1 nope\n" * 3, warn=sink)
    assert s.geometry.spheres.texture.tolist() == [0, 0, 0]
    assert len(s.warnings) == 1 and sink.items == list(s.warnings)
    assert s.textures[0] is model.DEFAULT_TEXTURE


# ----------------------------------------------------------------- comments

def test_comments_where_a_statement_may_start():
    s = parse_string("# header comment\n  #  another\nBEGIN_SCENE RESOLUTION 4 4\n"
                     "# Mol[0] Rep[0]\nSPHERE CENTER 0 0 0 RAD 1 t # trailing\n"
                     "SPHERE CENTER 1 0 0 RAD 1 t\n#\nEND_SCENE")
    assert len(s.geometry.spheres) == 2
    assert s.location(s.geometry.spheres.loc, 1).line == 6


def test_comment_inside_statement_is_an_error():
    body = "SPHERE CENTER 0 0 # here\n 0 RAD 1 t"
    e = err(body)
    assert "found '#'" in e.message and e.line == 2 and e.col == col_of(body, "#") 
    e = err("SPHERE CENTER 0 0 0 RAD 1 # t")
    assert "expected a texture" in e.message and "'#'" in e.message


def test_glued_hash_is_not_a_comment():
    e = err("#comment\n")
    assert "found '#comment'" in e.message and e.hint and "space" in e.hint


def test_comment_between_begin_and_resolution_is_an_error():
    with pytest.raises(SceneError, match="RESOLUTION"):
        parse_string("BEGIN_SCENE\n# no\nRESOLUTION 4 4")


# ----------------------------------------------------------------- numbers in context

@pytest.mark.parametrize("bad", ["nan", "inf", "-Infinity", "1e40", "-1e39", "0x1p200", "abc"])
def test_bad_numbers_report_location(bad):
    body = f"SPHERE CENTER 0 0 0 RAD 1 t\nSPHERE CENTER 0 {bad} 0 RAD 1 t"
    e = err(body)
    assert (e.line, e.col) == (3, col_of(body, bad)) and "after CENTER" in e.message
    assert bad in e.message


def test_bad_number_in_bulk_run_far_down():
    lines = ["SPHERE CENTER 0 0 0 RAD 1 t"] * 500
    lines[321] = "SPHERE CENTER 0 0 0 RAD 1e40 t"
    e = err("\n".join(lines))
    assert (e.line, e.col) == (323, len("SPHERE CENTER 0 0 0 RAD ") + 1)
    assert "after RAD" in e.message


def test_number_forms_in_scene():
    s = P("SPHERE CENTER -0 5. .5 RAD +1E-1 t\nSPHERE CENTER 0x1p-1 1e-16 1.0000000596046448 "
          "RAD 1 t")
    c = s.geometry.spheres.center
    assert np.signbit(c[0, 0]) and c[0, 1] == 5 and c[0, 2] == 0.5
    assert s.geometry.spheres.radius[0] == float(np.float32(0.1))
    assert c[1, 0] == 0.5 and c[1, 2] == float(np.nextafter(np.float32(1), np.float32(2)))


@pytest.mark.parametrize("field,body", [
    ("RESOLUTION", None),
    ("ANTIALIASING", "CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 8.0 RAYDEPTH 6 CENTER 0 0 0 "
                     "VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA"),
    ("TEXFUNC", "SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 "
                "COLOR 1 1 1 TEXFUNC 8.0"),
    ("RES", "SCAPE RES 8.0 4 SCALE 1 1 CENTER 0 0 0 t"),
    ("NUMVERTS", "VERTEXARRAY NUMVERTS 8.0"),
])
def test_integer_fields_refuse_floats(field, body):
    with pytest.raises(SceneError, match=rf"expected an integer after {field}, found '8.0'"):
        if body is None:
            parse_string("BEGIN_SCENE RESOLUTION 8.0 8")
        else:
            P(body)


def test_end_of_file_error_at_last_token():
    body = "SPHERE CENTER 0 0 0 RAD"
    e = err(body)
    assert e.message == "expected a number after RAD, found end of file"
    assert (e.line, e.col) == (2, col_of(body, "RAD"))


def test_unknown_keyword_did_you_mean():
    e = err("SPHEER CENTER 0 0 0 RAD 1 t")
    assert "expected an object or other declaration, found 'SPHEER'" in e.message
    assert e.hint == "did you mean 'SPHERE'?" and (e.line, e.col) == (2, 1)
    assert "^" in str(e)


def test_wrong_field_order():
    e = err("SPHERE RAD 1 CENTER 0 0 0 t")
    assert e.message == "expected CENTER, found 'RAD'" and e.col == 8


def test_token_and_image_name_limits():
    with pytest.raises(SceneError, match="of at most 255 characters, found a token of 256"):
        P("SPHERE CENTER 0 0 0 RAD 1 " + "x" * 256)
    with pytest.raises(SceneError, match="at most 255 characters"):
        P("SPHERE CENTER 0 0 0 RAD 1." + "0" * 300 + " TEXTURE")
    with pytest.raises(SceneError, match="longer than 80"):
        P("SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 "
          "COLOR 1 1 1 TEXFUNC 7 " + "i" * 81 + " CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1")


def test_non_utf8_bytes_are_junk_tokens():
    with pytest.raises(SceneError, match="expected an object or other declaration"):
        parse_string(HEAD.encode() + b"\xff\xfe\x00junk SPHERE")
    s = parse_string(HEAD.encode() + b"SPHERE CENTER 0 0 0 RAD 1 caf\xe9")
    assert len(s.geometry.spheres) == 1        # unknown (replaced) name: default texture


def test_free_layout_and_c_whitespace():
    s = parse_string("BEGIN_SCENE\tRESOLUTION\r\n4\v4\fSPHERE\n\n\n  CENTER 0\n0\n0 RAD 1 t")
    assert len(s.geometry.spheres) == 1
    # \xa0 is whitespace for Python but not for C: it stays inside the token
    with pytest.raises(SceneError, match="found '4\xa04'"):
        parse_string("BEGIN_SCENE RESOLUTION 4\xa04 4")


# ----------------------------------------------------------------- dialects

def test_legacy_tbb_header():
    s = parse_string("BEGIN_SCENE OUTFILE /dev/null RESOLUTION 320 200 VERBOSE 0\n"
                     "CAMERA ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 4 CENTER 0 0 -5 "
                     "VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA\nEND_SCENE")
    assert s.resolution == (320, 200) and "legacy_header" in s.features
    assert any("legacy" in w.message for w in s.warnings)


def test_old_texfunc_syntax():
    s = P("SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0 DIFFUSE 0.9 SPECULAR 0 OPACITY 1 "
          "COLOR 0 0 0 TEXFUNC 7\n"
          "PLANE CENTER 0 -5 0 NORMAL 0 1 0 TEXTURE AMBIENT 0.1 DIFFUSE 0.9 SPECULAR 0 "
          "OPACITY 1 COLOR 1 1 1 TEXFUNC 1\nEND_SCENE")
    t7 = s.textures[s.geometry.spheres.texture[0]]
    t1 = s.textures[s.geometry.planes.texture[0]]
    assert t7.texfunc == 7 and t7.image is None and t7.scale == (1, 1, 1)
    assert t1.texfunc == 1 and t1.center == (0, 0, 0) and t1.rotate == (0, 0, 0)
    assert "old_texfunc" in s.features
    assert sum("old TEXFUNC" in w.message for w in s.warnings) == 2


def test_vmd_focaldist():
    s = P("CAMERA PROJECTION PERSPECTIVE_DOF FocalDist 2.5 Aperture 0.1 ZOOM 1 ASPECTRATIO 1 "
          "ANTIALIASING 0 RAYDEPTH 50 CENTER 0 0 -2 VIEWDIR 0 0 2 UPDIR 0 1 0 END_CAMERA")
    assert s.camera.projection == "perspective_dof" and s.camera.aperture == np.float32(0.1)
    assert "focaldist" in s.features and any("FocalDist" in w.message for w in s.warnings)


def test_sage_no_final_newline_and_reprs():
    s = parse_string("begin_scene\nresolution 10 10\n"
                     "texdef t0 ambient 0.333333333333 diffuse 0.666666666667 specular 0.0 "
                     "opacity 1.0 color 1.0 0.0 0.0 texfunc 0\n"
                     "sphere center 1.0000000596046448 0.0 0.0 rad 0.5 t0\nend_scene")
    assert s.geometry.spheres.center[0, 0] == float(np.nextafter(np.float32(1), np.float32(2)))
    assert "no_final_newline" in s.features
    (w,) = s.warnings
    assert "does not end with a newline" in w.message and (w.loc.line, w.loc.col) == (5, 1)


@pytest.mark.parametrize("ext", [".nff", ".ac", ".AC"])
def test_other_formats_refused(tmp_path, ext):
    p = tmp_path / f"x{ext}"
    p.write_text("whatever")
    with pytest.raises(SceneError, match="format not supported yet"):
        parse(p)


def test_missing_scene_file(tmp_path):
    with pytest.raises(SceneError, match="cannot open scene file"):
        parse(tmp_path / "nope.dat")


# ----------------------------------------------------------------- data files, include

def test_include_and_end_scene_inside(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "part.dat").write_text(
        "SPHERE CENTER 1 1 1 RAD 1 t\nEND_SCENE\nSPHERE CENTER 9 9 9 RAD 1 t\n")
    main = tmp_path / "main.dat"
    main.write_text(HEAD + "TEXDEF t AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 COLOR 1 1 1 "
                    "TEXFUNC 0\nINCLUDE sub/part.dat\nSPHERE CENTER 2 2 2 RAD 1 t\n")
    s = parse(main)
    g = s.geometry.spheres
    assert g.center.tolist() == [[1, 1, 1], [2, 2, 2]] and g.texture.tolist() == [1, 1]
    assert "include" in s.features and len(s.sources) == 2
    loc = s.location(g.loc, 0)
    assert loc.file.endswith("part.dat") and loc.line == 1


def test_include_missing_and_cycle(tmp_path):
    a = tmp_path / "a.dat"
    a.write_text(HEAD + "INCLUDE nothere.dat\n")
    with pytest.raises(SceneError, match="included file 'nothere.dat' not found"):
        parse(a)
    (tmp_path / "b.inc").write_text("INCLUDE c.inc\n")
    (tmp_path / "c.inc").write_text("INCLUDE b.inc\n")
    a.write_text(HEAD + "INCLUDE b.inc\n")
    with pytest.raises(SceneError, match="INCLUDE cycle") as e:
        parse(a)
    assert e.value.file.endswith("c.inc")
    a.write_text(HEAD + "INCLUDE a.dat\n")
    with pytest.raises(SceneError, match="INCLUDE cycle"):
        parse(a)


def test_image_and_volume_paths_relative_to_scene(tmp_path):
    (tmp_path / "img.ppm").write_bytes(b"P6 1 1 255 \x00\x00\x00")
    (tmp_path / "v.vol").write_bytes(bytes(8))
    (tmp_path / "s.dat").write_text(
        HEAD + "SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 "
        "COLOR 1 1 1 TEXFUNC 7 img.ppm CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1\n"
        "SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 "
        "COLOR 1 1 1 TEXFUNC 7 gone.ppm CENTER 0 0 0 ROTATE 0 0 0 SCALE 1 1 1\n"
        "SCALARVOL MIN 0 0 0 MAX 1 1 1 DIM 2 2 2 FILE v.vol t\n")
    cwd = os.getcwd()
    os.chdir("/")
    try:
        s = parse(tmp_path / "s.dat")
    finally:
        os.chdir(cwd)
    t0, t1 = (s.textures[i] for i in s.geometry.spheres.texture)
    assert t0.image_path == str(tmp_path / "img.ppm") and t1.image_path is None
    assert t1.image == "gone.ppm"
    assert s.geometry.volumes[0].path == str(tmp_path / "v.vol")
    assert any("'gone.ppm' not found" in w.message for w in s.warnings)


def test_tpolyfile(tmp_path):
    (tmp_path / "m.tpoly").write_text("3\n1 0 0\n0 1 0\n0 0 1\n3 2 0 0 0 2 0 0 0 2\n0\n")
    s = parse_string(HEAD + "TPOLYFILE SCALE 2 2 2 ROT 90 0 0 CENTER 10 0 0 FILE m.tpoly " + TEX,
                     base_dir=str(tmp_path))
    t = s.geometry.triangles
    assert len(t) == 2 and t.kind.tolist() == [model.TRI, model.TRI]
    R = rotation_matrix((90, 0, 0))
    v0, v1, v2 = (np.array(p) * 2 @ R.T + [10, 0, 0] for p in ([1, 0, 0], [0, 1, 0], [0, 0, 1]))
    np.testing.assert_allclose(t.vertices[0], [v1, v0, v2])     # emitted as (v1, v0, v2)
    # ROT 90 about x: y -> z (rows of InitRot3d), to the precision of Tachyon's pi
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=1e-7)
    assert "tpoly" in s.features
    with pytest.raises(SceneError, match="tpoly file 'x.tpoly' not found"):
        parse_string(HEAD + "TPOLYFILE SCALE 1 1 1 ROT 0 0 0 CENTER 0 0 0 FILE x.tpoly t",
                     base_dir=str(tmp_path))


def test_rotation_matrix_convention():
    # first two rows are Rz(c) Ry(b) Rx(a); the third row keeps InitRot3d's +sin(b)
    R = rotation_matrix((0, 0, 90))
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-7)
    R = rotation_matrix((0, 30, 0))
    b = 30 * 3.1415926 / 180
    assert R[2, 0] == pytest.approx(np.sin(b)) and R[0, 2] == pytest.approx(np.sin(b))


@pytest.mark.skipif(not (EXAMPLES / "imagedef.dat").exists(), reason="tachyon-doc examples absent")
def test_imagedef_example_names_resolve_to_table():
    s = parse(EXAMPLES / "imagedef.dat")
    names = {im.name for im in s.images}
    used = [t for t in s.textures if t.texfunc == 10]
    assert names == {"::testpic"} and len(used) == 3     # two bodies are identical: shared
    assert all(t.image_path is None for t in used)
    assert sum(t.image == "::testpic" for t in used) == 2
    # the scene deliberately names a missing picture: a warning, not an error
    assert any("::nosuchpicturecrashtest" in w.message for w in s.warnings)


# ----------------------------------------------------------------- leniency as in Tachyon

def test_unknown_projection_keeps_previous_and_warns():
    s = P("CAMERA PROJECTION ORTHOGRAPHIC ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 6 "
          "CENTER 0 0 0 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA\n"
          "CAMERA PROJECTION CYLINDRICAL ZOOM 1 ASPECTRATIO 1 ANTIALIASING 0 RAYDEPTH 6 "
          "CENTER 0 0 0 VIEWDIR 0 0 1 UPDIR 0 1 0 END_CAMERA\n")
    assert s.camera.projection == "orthographic"
    assert any("unknown projection 'CYLINDRICAL'" in w.message for w in s.warnings)


def test_directional_light_without_color_is_skipped():
    s = P("DIRECTIONAL_LIGHT DIRECTION 0 0 1 BOGUS\nSPHERE CENTER 0 0 0 RAD 1 t")
    assert s.lights == () and len(s.geometry.spheres) == 1
    assert any("without COLOR" in w.message for w in s.warnings)


def test_vertexarray_texcoords_rejected_with_hint():
    e = err("VERTEXARRAY NUMVERTS 1 COORDS 0 0 0 NORMALS 0 0 1 TEXCOORDS2 0 0 END_VERTEXARRAY")
    assert "TEXCOORDS2" in e.message and "compiled out" in e.hint


def test_counts_must_fit_the_file():
    e = err("POLYCYLINDER POINTS 1000000 0 0 0")
    assert "found end of file" in e.message
    e = err("POLYCYLINDER POINTS -2 RAD 1 t")
    assert "non-negative" in e.message


# ----------------------------------------------------------------- the benchmark scene

def test_gen_spheres_deterministic_and_parses(tmp_path):
    import importlib.util
    gen = Path(__file__).resolve().parents[1] / "scenes" / "gen_spheres.py"
    spec = importlib.util.spec_from_file_location("gen_spheres", gen)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    a, b, c = (tmp_path / n for n in ("a.dat", "b.dat", "c.dat"))
    assert mod.main(["--n", "3000", "--seed", "5", "-o", str(a)]) == 0
    mod.main(["--n", "3000", "--seed", "5", "-o", str(b)])
    mod.main(["--n", "3000", "--seed", "6", "-o", str(c)])
    assert a.read_bytes() == b.read_bytes() != c.read_bytes()
    s = parse(a)
    g = s.geometry.spheres
    assert len(g) == 3000 and s.object_count() == 3002 and s.warnings == ()
    assert set(g.texture.tolist()) == set(range(1, 9))
    assert np.all(np.abs(g.center) <= 1) and np.all(g.radius > 0)
    # bulk values are float32-rounded like every other number
    assert np.all(g.center.astype(np.float32).astype(np.float64) == g.center)
    assert s.location(g.loc, 2999).line == len(a.read_text().splitlines()) - 1


def test_inline_texture_runs_fast_equals_exact(monkeypatch):
    """VMD style: an inline body per object, a few distinct bodies, other kinds between."""
    from tachyon2mi import parser
    rng = np.random.default_rng(3)
    body = ("Texture Ambient 0 Diffuse 0.65 Specular 0 Opacity {o} Phong Plastic 0.5 "
            "Phong_size 40 Color {c} 0.5 0.5 TexFunc 0")
    lines = []
    for k in range(400):
        b = body.format(o=rng.choice(["1", "0.5"]), c=rng.choice(["0.1", "0.5", "1"]))
        x, y, z = rng.random(3)
        lines.append(f"Sphere Center {x:.4f} {y:.4f} {z:.4f} Rad 0.01 {b}")
        if k % 37 == 0:
            lines.append(f"FCylinder Base 0 0 0 Apex {x:.3f} 1 0 Rad 0.1 {b}")
        if k % 91 == 0:
            lines.append("# Mol[0] Rep[1]")
    text = "\n".join(lines)
    fast = P(text)
    monkeypatch.setattr(parser._Parser, "HOT", {})
    slow = P(text)
    assert len(fast.geometry.spheres) == 400 and len(fast.textures) == 1 + 6
    for a, b in ((fast.geometry.spheres, slow.geometry.spheres),
                 (fast.geometry.cylinders, slow.geometry.cylinders)):
        assert np.array_equal(a.texture, b.texture) and np.array_equal(a.loc.token, b.loc.token)
        assert np.array_equal(a.radius, b.radius)
    assert np.array_equal(fast.geometry.spheres.center, slow.geometry.spheres.center)
    assert fast.textures == slow.textures


def test_texfunc_parameters_misspelt_is_an_error():
    e = err("SPHERE CENTER 0 0 0 RAD 1 TEXTURE AMBIENT 0 DIFFUSE 1 SPECULAR 0 OPACITY 1 "
            "COLOR 1 1 1 TEXFUNC 3 CENTRE 0 0 0 ROTATE 0 0 0 SCALE 1 1 1")
    assert e.message == "expected CENTER, found 'CENTRE'"


def test_parser_imports_no_renderer():
    import subprocess
    import sys
    code = ("import sys, tachyon2mi.parser as p; p.parse_string('BEGIN_SCENE RESOLUTION 2 2');"
            "bad = [m for m in ('mitsuba', 'drjit') if m in sys.modules];"
            "sys.exit(1 if bad else 0)")
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("body,msg", [
    ("SCAPE RES 0 4 SCALE 1 1 CENTER 0 0 0 t", "positive integer after RES, found '0'"),
    ("SCAPE RES 100000 100000 SCALE 1 1 CENTER 0 0 0 t", "SCAPE of more than"),
    ("SCALARVOL MIN 0 0 0 MAX 1 1 1 DIM 2 -1 2 FILE v t", "positive integer after DIM, found '-1'"),
    ("IMAGEDEF a FORMAT RGB24 RESOLUTION 2 0 1 ENCODING HEX", "positive IMAGEDEF resolution"),
    ("VERTEXARRAY NUMVERTS 2147483647 COORDS", "found end of file"),
])
def test_absurd_sizes_are_errors(body, msg):
    assert msg in err(body).message
