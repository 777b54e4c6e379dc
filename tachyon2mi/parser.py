"""Tachyon 0.99b6 scene files (.dat) -> :class:`tachyon2mi.model.Scene`.

A recursive-descent reader over the token list of :mod:`tachyon2mi.lexer`, one handler
per declaration (the table ``_Parser.HANDLERS``), with the field order of spec §3.

Speed: the statements that occur by the million (SPHERE, FCYLINDER, TRI, STRI, PLANE,
RING, BOX, CYLINDER) are read in runs, column-wise: in a run of same-shaped statements
each field is one strided slice of the token list, the keywords are checked per column,
and the numbers of the whole run are converted in one :func:`numbers.bulk_floats` call
(see :meth:`_Parser._hot_run`).  Any statement that does not fit a run (a new inline
texture, an unknown name, a misspelt keyword, the end of the file) is read by the exact
handler, which reports errors with their location; both ways give identical results
(tests/test_examples_parse.py::test_fast_path_equals_exact_path).

Texture bodies are remembered by their tokens, so the thousands of identical inline
bodies VMD writes become one texture each and are read once (:meth:`_Parser.inline_texture`).

``Scene.features`` words: the primitive kinds present (sphere, fcylinder, cylinder,
plane, ring, box, tri, stri, vcstri, polycylinder, vertexarray, scape, scalarvol, tpoly),
projection_<name> of the camera in force, frustum, spotlight, attenuation,
directional_light, ao, light_scale, fog, gradient, clip, transparency, transmode_r3d,
outline, phong_metal, texfunc<N>, imagedef, texalias, missing_image, include, and the
dialect words legacy_header, old_texfunc, focaldist, no_final_newline.

Errors are :class:`~tachyon2mi.errors.SceneError` with file:line:col.  Where Tachyon is
lenient in ways that silently corrupt a scene (a missing number makes later tokens slide)
we are strict; where it is lenient harmlessly (unknown FOG word, unknown texture name,
missing image) we warn and go on, as Tachyon does (spec §11).
"""
from __future__ import annotations

import itertools
import os
from typing import Dict, List, Optional

import numpy as np

from . import datafiles, grammar, model
from .errors import Loc, SceneError, WarningSink, did_you_mean
from .lexer import COMMENT, MAX_TOKEN, Source, decode
from .numbers import (bulk_floats, bulk_ints, is_nonfinite_word, is_number_syntax,
                      parse_float, parse_int)

MAX_IMAGE_NAME = 80          # longer names crash Tachyon (spec §2)
MAX_INCLUDE_DEPTH = 64
MAX_IMAGEDEF_PIXELS = 1 << 26
MAX_SCAPE_POINTS = 1 << 26          # beyond this Tachyon's allocation fails anyway


class _Bulk:
    """The primitives of one bulk kind, in file order, as array parts.

    Fast runs arrive as whole arrays; single statements read by the exact path are
    buffered in lists and flushed into a part before the next run (or at the end).
    """

    def __init__(self, layout: grammar.Layout):
        self.layout = layout
        self.parts: List[tuple] = []        # (vals (R,width), tex, tok, src, clip)
        self.buf_vals: List[float] = []
        self.buf_tex: List[int] = []
        self.buf_tok: List[int] = []
        self.buf_meta: List[tuple] = []     # (src, clip) per buffered primitive

    def add_one(self, vals, tex: int, tok: int, src: int, clip: int) -> None:
        self.buf_vals.extend(vals)
        self.buf_tex.append(tex)
        self.buf_tok.append(tok)
        self.buf_meta.append((src, clip))

    def add_run(self, vals: np.ndarray, tex, tok: np.ndarray, src: int, clip: int) -> None:
        self.flush()
        r = len(tok)
        self.parts.append((vals, np.asarray(tex, np.int32), tok, np.full(r, src, np.int32),
                           np.full(r, clip, np.int32)))

    def flush(self) -> None:
        if not self.buf_tex:
            return
        meta = np.asarray(self.buf_meta, np.int32).reshape(-1, 2)
        self.parts.append((np.asarray(self.buf_vals, np.float64).reshape(-1, self.layout.width),
                           np.asarray(self.buf_tex, np.int32), np.asarray(self.buf_tok, np.int64),
                           meta[:, 0].copy(), meta[:, 1].copy()))
        self.buf_vals, self.buf_tex, self.buf_tok, self.buf_meta = [], [], [], []

    def arrays(self):
        """(vals (N,width), tex, clip, dict(src=..., tok=...)) of everything so far."""
        self.flush()
        w = self.layout.width
        if not self.parts:
            z = np.zeros(0, np.int32)
            return np.zeros((0, w)), z, z.copy(), dict(src=z.copy(), tok=np.zeros(0, np.int64))
        cols = list(zip(*self.parts))
        cat = [np.concatenate(c) if len(c) > 1 else c[0] for c in cols]
        return cat[0].reshape(-1, w), cat[1], cat[4], dict(src=cat[3], tok=cat[2])


class _Chunks:
    """Primitives that arrive as arrays (POLYCYLINDER, VERTEXARRAY, TPOLYFILE)."""

    def __init__(self):
        self.parts: List[dict] = []

    def add(self, **arrays) -> None:
        self.parts.append(arrays)


class _Parser:
    def __init__(self, sink: WarningSink):
        self.sink = sink
        self.sources: List[Source] = []
        self.features = set()
        self.textures: List[model.Texture] = [model.DEFAULT_TEXTURE]
        self.texnames: Dict[str, int] = {}
        self.unknown_names = set()
        self.body_memo: Dict[tuple, int] = {}
        self.body_lens: Dict[bool, List[int]] = {}
        self.texdef_memo: Dict[tuple, model.Texture] = {}     # TEXDEF bodies (_texdef_body)
        self.texdef_lens: List[int] = []
        self.body_lookahead = False
        self.images: List[model.ImageDef] = []
        self.image_names: Dict[str, int] = {}
        self.clip_groups: List[model.ClipGroup] = []
        self.clip = -1
        self.lights: List[object] = []
        self.camera = model.Camera()
        self.settings: dict = {}
        self.fog = model.Fog()
        self.resolution = (512, 512)
        self.res_loc = None
        self.bulk = {kw: _Bulk(lay) for kw, lay in grammar.BULK.items()}
        self.sphere_chunks = _Chunks()
        self.cyl_chunks = _Chunks()
        self.tri_chunks = _Chunks()
        self.scapes: List[model.Scape] = []
        self.volumes: List[model.ScalarVol] = []
        self.include_stack: List[str] = []
        self.hot_window: Dict[str, int] = {}
        # cursor over the current source
        self.src: Optional[Source] = None
        self.toks: List[str] = []
        self.i = 0

    # ================================================================ cursor helpers
    def loc(self, i: Optional[int] = None) -> Loc:
        return Loc(self.src.locate, self.i if i is None else i)

    def error(self, message: str, i: Optional[int] = None, hint: Optional[str] = None):
        j = self.i if i is None else i
        if j >= len(self.toks):
            j = len(self.toks) - 1
        raise SceneError(message, self.src.locate(max(j, 0)), hint)

    def warn(self, message: str, i: Optional[int] = None) -> None:
        self.sink.warn(message, self.loc(i))

    def found(self, j: int) -> str:
        if j >= len(self.toks):
            return "end of file"
        t = self.toks[j]
        return f"'{t if len(t) <= 60 else t[:57] + '...'}'"

    def next(self, what: str) -> str:
        """The next token; ``what`` says what was expected, for the end-of-file message."""
        if self.i >= len(self.toks):
            self.error(f"expected {what}, found end of file")
        t = self.toks[self.i]
        if t == COMMENT:
            # a '#' is a comment only where a statement may start (spec §2)
            self.error(f"expected {what}, found '#'")
        if len(t) > MAX_TOKEN:
            # Tachyon reads words into 255-character buffers: longer ones overflow (§2)
            self.error(f"expected {what} of at most {MAX_TOKEN} characters, found a token "
                       f"of {len(t)} characters")
        self.i += 1
        return t

    def expect(self, keyword: str, context: str = "") -> int:
        j = self.i
        if j >= len(self.toks) or self.toks[j].upper() != keyword:
            ctx = f" {context}" if context else ""
            self.error(f"expected {keyword}{ctx}, found {self.found(j)}", j)
        self.i += 1
        return j

    def peek_upper(self) -> str:
        return self.toks[self.i].upper() if self.i < len(self.toks) else ""

    def number(self, after: str) -> float:
        j = self.i
        if j >= len(self.toks):
            self.error(f"expected a number after {after}, found end of file", j)
        t = self.toks[j]
        v = parse_float(t)
        if v is None:
            self._bad_number(t, after, j)
        self.i += 1
        return v

    def _bad_number(self, t: str, after: str, j: int):
        if len(t) > MAX_TOKEN:
            self.error(f"expected a number after {after} of at most {MAX_TOKEN} characters, "
                       f"found a token of {len(t)} characters", j)
        if is_nonfinite_word(t):
            self.error(f"expected a finite number after {after}, found '{t}'", j)
        if is_number_syntax(t):
            self.error(f"expected a number after {after}, found '{t}' "
                       f"(outside the float32 range)", j)
        self.error(f"expected a number after {after}, found {self.found(j)}", j)

    def vec3(self, after: str) -> tuple:
        return (self.number(after), self.number(after), self.number(after))

    def kw_vec3(self, keyword: str) -> tuple:
        self.expect(keyword)
        return self.vec3(keyword)

    def kw_number(self, keyword: str) -> float:
        self.expect(keyword)
        return self.number(keyword)

    def integer(self, after: str) -> int:
        j = self.i
        if j >= len(self.toks):
            self.error(f"expected an integer after {after}, found end of file", j)
        v = parse_int(self.toks[j])
        if v is None:
            self.error(f"expected an integer after {after}, found {self.found(j)}", j)
        self.i += 1
        return v

    def positive(self, after: str) -> int:
        v = self.integer(after)
        if v <= 0:
            self.error(f"expected a positive integer after {after}, found '{v}'", self.i - 1)
        return v

    def count(self, after: str, per_item: int) -> int:
        """A non-negative count whose items (``per_item`` tokens each) must fit in the file."""
        j = self.i
        n = self.integer(after)
        if n < 0:
            self.error(f"expected a non-negative count after {after}, found '{n}'", j)
        if n * per_item > len(self.toks) - self.i:
            # reported where the file ends: that is where the data runs out
            self.error(f"{after} {n} needs {n * per_item} more tokens, found end of file "
                       f"after {len(self.toks) - self.i}", len(self.toks) - 1)
        return n

    def floats_run(self, k: int, after: str) -> np.ndarray:
        """``k`` float tokens from the cursor, converted in bulk."""
        if self.i + k > len(self.toks):
            self.i = len(self.toks)
            self.error(f"expected {k} numbers after {after}, found end of file")
        run = self.toks[self.i:self.i + k]
        vals, bad = bulk_floats(run)
        if bad >= 0:
            self._bad_number(run[bad], after, self.i + bad)
        self.i += k
        return vals

    def ints_run(self, k: int, after: str) -> np.ndarray:
        run = self.toks[self.i:self.i + k]
        if len(run) < k:
            self.i = len(self.toks)
            self.error(f"expected {k} integers after {after}, found end of file")
        vals, bad = bulk_ints(run)
        if bad >= 0:
            self.error(f"expected an integer after {after}, found {self.found(self.i + bad)}",
                       self.i + bad)
        self.i += k
        return vals

    def word(self, what: str) -> str:
        return self.next(what)

    # ================================================================ sources
    def open_source(self, text: str, name: str, path: Optional[str]) -> Source:
        src = Source(text, name, path, index=len(self.sources))
        self.sources.append(src)
        return src

    def base_dir(self) -> str:
        return os.path.dirname(self.src.path) if self.src.path else self._string_base

    # ================================================================ file structure
    def parse_main(self, src: Source) -> None:
        self.src, self.toks, self.i = src, src.tokens, 0
        no_eol = bool(src.text) and not src.text.endswith("\n") and bool(src.tokens)
        last = len(src.tokens) - 1 if src.tokens else 0
        toks = self.toks
        while self.i < len(toks) and toks[self.i] == COMMENT:
            self.i += 1
        self.expect("BEGIN_SCENE", "at the start of the scene")
        self._scene_header()
        self.statements(top=True)
        if no_eol:
            # Sage writes no final newline; fscanf does not care, and neither do we
            self.features.add("no_final_newline")
            self.src = src
            self.warn("the file does not end with a newline (Sage writes them so); accepted", last)

    def _scene_header(self) -> None:
        if self.peek_upper() == "OUTFILE":
            j = self.i
            self.i += 1
            self.word("an output file name after OUTFILE")
            self.features.add("legacy_header")
            self.warn("legacy scene header (OUTFILE/VERBOSE, Tachyon before 0.99) accepted; "
                      "OUTFILE is ignored", j)
        if self.i < len(self.toks) and self.toks[self.i] == COMMENT:
            self.error("expected RESOLUTION after BEGIN_SCENE, found '#' "
                       "(Tachyon allows no comment here)")
        j = self.expect("RESOLUTION", "after BEGIN_SCENE")
        self.res_loc = self.loc(j)
        x = self.integer("RESOLUTION")
        if x <= 0:
            self.error(f"expected a positive resolution, found '{x}'", self.i - 1)
        y = self.integer("RESOLUTION")
        if y <= 0:
            self.error(f"expected a positive resolution, found '{y}'", self.i - 1)
        self.resolution = (x, y)
        if self.peek_upper() == "VERBOSE":
            j = self.i
            self.i += 1
            self.integer("VERBOSE")
            if "legacy_header" not in self.features:
                self.features.add("legacy_header")
                self.warn("legacy scene header keyword VERBOSE accepted and ignored", j)

    def statements(self, top: bool) -> None:
        """Declarations until END_SCENE or the end of the current source."""
        toks = self.toks
        handlers = self.HANDLERS
        hot = self.HOT
        while self.i < len(toks):
            t = toks[self.i]
            if t == COMMENT:
                self.i += 1
                continue
            kw = t.upper()
            if kw in hot:
                start = self.i
                self.i = hot[kw](self, kw, self.i)
                if self.i != start:
                    continue
            h = handlers.get(kw)
            if h is None:
                if kw == "END_SCENE":
                    return
                self._unknown_statement(t)
            h(self, self.i)

    def _unknown_statement(self, t: str):
        cands = [d for d in grammar.DECLARATIONS if d != "#"]
        best = did_you_mean(t, cands)
        hint = f"did you mean '{best}'?" if best else None
        if t.startswith("#"):
            hint = "a comment needs a space after '#'"
        self.error(f"expected an object or other declaration, found {self.found(self.i)}",
                   self.i, hint)

    # ================================================================ camera
    def st_camera(self, i0: int) -> None:
        self.i += 1
        prev = self.camera
        proj, aperture, focal = prev.projection, prev.aperture, 1.0
        if self.peek_upper() == "PROJECTION":
            self.i += 1
            j = self.i
            word = self.word("a projection after PROJECTION").upper()
            if word in grammar.PROJECTIONS:
                proj = grammar.PROJECTIONS[word]
            else:
                self.warn(f"unknown projection '{self.toks[j]}' ignored (Tachyon keeps "
                          f"the previous one, {proj})", j)
            if word == "PERSPECTIVE_DOF":
                j = self.i
                w = self.peek_upper()
                if w == "FOCALDIST":
                    self.i += 1
                    self.features.add("focaldist")
                    self.warn("FocalDist (VMD) accepted in place of FOCALLENGTH", j)
                else:
                    self.expect("FOCALLENGTH", "after PERSPECTIVE_DOF")
                focal = self.number("FOCALLENGTH")
                aperture = self.kw_number("APERTURE")
        self.expect("ZOOM")
        j = self.i
        zoom = self.number("ZOOM")
        if zoom == 0:          # the image plane would be infinitely wide (division by zero)
            self.error("ZOOM must not be 0", j)
        self.expect("ASPECTRATIO")
        j = self.i
        aspect = self.number("ASPECTRATIO")
        if aspect == 0:
            self.error("ASPECTRATIO must not be 0", j)
        self.expect("ANTIALIASING")
        aa = self.integer("ANTIALIASING")
        self.expect("RAYDEPTH")
        depth = self.integer("RAYDEPTH")
        center = self.kw_vec3("CENTER")
        self.expect("VIEWDIR")
        jv = self.i
        viewdir = self.vec3("VIEWDIR")
        if not any(viewdir):   # reported at its last number: the vector is zero from there
            self.error("VIEWDIR is zero: the camera has no direction", jv + 2)
        self.expect("UPDIR")
        ju = self.i
        updir = self.vec3("UPDIR")
        v = np.asarray(viewdir, np.float64) / np.linalg.norm(viewdir)
        u = np.asarray(updir, np.float64)
        if np.linalg.norm(np.cross(u, v)) < 1e-12 * max(np.linalg.norm(u), 1e-300):
            self.warn("UPDIR is zero or parallel to VIEWDIR: a perpendicular up direction is used "
                      "instead (Tachyon's image would be undefined)", ju)
        frustum = None
        if self.peek_upper() == "FRUSTUM":
            self.i += 1
            frustum = self.vec3("FRUSTUM") + (self.number("FRUSTUM"),)
            self.features.add("frustum")
        self.expect("END_CAMERA", "(or FRUSTUM) after UPDIR")
        self.camera = model.Camera(proj, zoom, aspect, aa, depth, center, viewdir, updir,
                                   frustum, focal, aperture, self.loc(i0))

    # ================================================================ shader mode
    def st_shader_mode(self, i0: int) -> None:
        self.i += 1
        j = self.i
        w = self.word("a shader mode after SHADER_MODE").upper()
        if w not in grammar.SHADER_MODES:
            self.error(f"expected FULL, MEDIUM, LOW, LOWEST or AUTO after SHADER_MODE, "
                       f"found {self.found(j)}", j)
        s = self.settings
        s["shader_mode"] = grammar.SHADER_MODES[w]
        while True:
            j = self.i
            w = self.word("END_SHADER_MODE").upper()
            if w == "END_SHADER_MODE":
                return
            opt = self.SHADER_OPTIONS.get(w)
            if opt is None:
                best = did_you_mean(self.toks[j], list(self.SHADER_OPTIONS) + ["END_SHADER_MODE"])
                self.error(f"expected a shader option or END_SHADER_MODE, found {self.found(j)}",
                           j, f"did you mean '{best}'?" if best else None)
            opt(self, s)

    def _ao(self, s: dict) -> None:
        color = self.kw_vec3("AMBIENT_COLOR")
        rescale = self.kw_number("RESCALE_DIRECT")
        self.expect("SAMPLES")
        n = self.integer("SAMPLES")
        s["ao"] = model.AmbientOcclusion(color, n, rescale)
        s["light_scale"] = rescale
        self.features.add("ao")

    def _trans_max(self, s: dict) -> None:
        s["trans_max_surfaces"] = self.integer("TRANS_MAX_SURFACES")

    def _flag(name, value):
        def apply(self, s):
            s[name] = value
            if name.startswith("trans_") and value:
                self.features.add("transparency_mode")
        return apply

    def _trans_orig(self, s: dict) -> None:
        s["trans_vmd"] = False
        s["trans_raster3d"] = False

    SHADER_OPTIONS = {
        "SHADOW_FILTER_ON": _flag("shadow_filter", True),
        "SHADOW_FILTER_OFF": _flag("shadow_filter", False),
        "TRANS_MAX_SURFACES": _trans_max,
        "TRANS_ORIG": _trans_orig,
        "TRANS_RASTER3D": _flag("trans_raster3d", True),
        "TRANS_VMD": _flag("trans_vmd", True),
        "FOG_VMD": _flag("fog_vmd", True),
        "AMBIENT_OCCLUSION": _ao,
    }
    del _flag

    # ================================================================ lights
    def _light_color(self, what: str):
        """``COLOR c3`` or ``ATTENUATION CONSTANT f LINEAR f QUADRATIC f COLOR c3``."""
        j = self.i
        w = self.word("COLOR or ATTENUATION").upper()
        att = None
        if w == "ATTENUATION":
            att = model.Attenuation(self.kw_number("CONSTANT"), self.kw_number("LINEAR"),
                                    self.kw_number("QUADRATIC"))
            self.features.add("attenuation")
            self.expect("COLOR")
        elif w != "COLOR":
            self.error(f"expected COLOR or ATTENUATION in {what}, found {self.found(j)} "
                       f"(Tachyon aborts the render here)", j)
        return self.vec3("COLOR"), att

    def st_light(self, i0: int) -> None:
        self.i += 1
        center = self.kw_vec3("CENTER")
        rad = self.kw_number("RAD")
        color, att = self._light_color("LIGHT")
        self.lights.append(model.PointLight(center, rad, color, att, loc=self.loc(i0)))

    def st_spotlight(self, i0: int) -> None:
        self.i += 1
        center = self.kw_vec3("CENTER")
        rad = self.kw_number("RAD")
        direction = self.kw_vec3("DIRECTION")
        start = self.kw_number("FALLOFF_START")
        end = self.kw_number("FALLOFF_END")
        color, att = self._light_color("SPOTLIGHT")
        self.features.add("spotlight")
        self.lights.append(model.PointLight(center, rad, color, att, direction, start, end,
                                            loc=self.loc(i0)))

    def st_directional_light(self, i0: int) -> None:
        self.i += 1
        direction = self.kw_vec3("DIRECTION")
        j = self.i
        w = self.word("COLOR after DIRECTION").upper()
        if w != "COLOR":
            # Tachyon swallows the token and creates no light (spec §3.4)
            self.warn(f"DIRECTIONAL_LIGHT without COLOR (found {self.found(j)}): no light "
                      f"created and the token skipped, as Tachyon does", j)
            return
        color = self.vec3("COLOR")
        self.features.add("directional_light")
        self.lights.append(model.DirectionalLight(direction, color, self.loc(i0)))

    def st_sky_light(self, i0: int) -> None:
        self.i += 1
        self.expect("NUMSAMPLES")
        n = self.integer("NUMSAMPLES")
        color = self.kw_vec3("COLOR")
        self.settings["ao"] = model.AmbientOcclusion(color, n, None)
        self.features.add("ao")

    # ================================================================ background, fog
    def st_background(self, i0: int) -> None:
        self.i += 1
        self.settings["background"] = self.vec3("BACKGROUND")

    def st_background_gradient(self, i0: int) -> None:
        self.i += 1
        j = self.i
        w = self.word("SKY_SPHERE or SKY_ORTHO_PLANE").upper()
        if w not in grammar.GRADIENTS:
            self.error(f"expected SKY_SPHERE or SKY_ORTHO_PLANE after BACKGROUND_GRADIENT, "
                       f"found {self.found(j)}", j)
        g = model.BackgroundGradient(grammar.GRADIENTS[w], self.kw_vec3("UPDIR"),
                                     self.kw_number("TOPVAL"), self.kw_number("BOTTOMVAL"),
                                     self.kw_vec3("TOPCOLOR"), self.kw_vec3("BOTTOMCOLOR"),
                                     self.loc(i0))
        self.settings["gradient"] = g
        self.features.add("gradient")

    def st_fog(self, i0: int) -> None:
        self.i += 1
        j = self.i
        w = self.word("a fog type after FOG").upper()
        mode = grammar.FOG_MODES.get(w)
        if mode is None:
            mode = self.fog.mode
            self.warn(f"unknown fog type {self.found(j)}: the fog mode stays '{mode}' "
                      f"(as in Tachyon)", j)
        start = self.kw_number("START")
        end = self.kw_number("END")
        density = self.kw_number("DENSITY")
        color = self.kw_vec3("COLOR")
        self.fog = model.Fog(mode, start, end, density, color, self.loc(i0))

    # ================================================================ textures
    def st_texdef(self, i0: int) -> None:
        self.i += 1
        j = self.i
        name = self.word("a texture name after TEXDEF")
        tex = self._texdef_body(name, keep=name not in self.texnames)
        if name in self.texnames:
            self.warn(f"TEXDEF '{name}' redefinition ignored (Tachyon keeps the first "
                      f"definition)", j)
            return
        if name.upper() == "TEXTURE":
            self.warn(f"TEXDEF name '{name}' can never be referenced (it reads as the "
                      f"TEXTURE keyword)", j)
            return
        self.textures.append(tex)
        self.texnames[name] = len(self.textures) - 1

    def _texdef_body(self, name: str, keep: bool = True) -> model.Texture:
        """A TEXDEF's body. A body whose tokens were read before is that texture again under
        this name and place: lattice.dat writes a TEXDEF before each of its 2,673 objects with
        five distinct bodies (parse 0.055 → 0.035 s). Only bodies decided by their own tokens
        are remembered: none that warned, peeked past their end (old TEXFUNC syntax) or name
        an image (an IMAGEDEF later in the file changes what the name means). ``keep``:
        False for a redefinition, which is read past and dropped (1,674 of lattice's)."""
        start, toks, memo = self.i, self.toks, self.texdef_memo
        head = (self.base_dir(),)
        for L in self.texdef_lens:
            known = memo.get(head + tuple(toks[start:start + L]))
            if known is not None:
                self.i = start + L
                if not keep:
                    return known
                return model.Texture(**{**known.__dict__, "name": name, "loc": self.loc(start)})
        warned = len(self.sink.items)
        self.body_lookahead = False
        tex = self.texture_body(name=name)
        if not self.body_lookahead and tex.image is None and len(self.sink.items) == warned:
            memo[head + tuple(toks[start:self.i])] = tex
            if self.i - start not in self.texdef_lens:
                self.texdef_lens.append(self.i - start)
        return tex

    def st_texalias(self, i0: int) -> None:
        self.i += 1
        j = self.i
        new = self.word("a new texture name after TEXALIAS")
        k = self.i
        old = self.word("an existing texture name after TEXALIAS")
        idx = self.lookup_texture(old, k)
        if new in self.texnames:
            self.warn(f"TEXALIAS '{new}' redefines an existing name: ignored", j)
            return
        self.texnames[new] = idx
        self.features.add("texalias")

    def lookup_texture(self, name: str, j: int) -> int:
        idx = self.texnames.get(name)
        if idx is None:
            if name not in self.unknown_names:
                self.unknown_names.add(name)
                self.warn(f"undefined texture '{name}', using the default texture", j)
            return 0
        return idx

    def texture_ref(self) -> int:
        """An object's texture slot: ``TEXTURE body`` or a texture name (spec §3.6)."""
        j = self.i
        t = self.next("a texture (TEXTURE or a name)")
        if t.upper() == "TEXTURE":
            return self.inline_texture(j + 1)
        if t == COMMENT:
            self.error("expected a texture (TEXTURE or a name), found '#'", j)
        return self.lookup_texture(t, j)

    def inline_texture(self, start: int, vcst: bool = False) -> int:
        """A texture body at ``start``; identical bodies share one texture entry.

        Bodies are remembered by their tokens (and the folder images resolve in): a body
        parse is decided by its own tokens, so the same token sequence is the same body,
        except for the old TEXFUNC syntax, which peeks past the body and is not remembered.
        VMD writes one inline body per object, so this is also a large speed-up.
        """
        bd = self.base_dir()
        L = self._memo_length(start, vcst, bd)
        if L is not None:
            self.i = start + L
            return self.body_memo[(vcst, bd) + tuple(self.toks[start:start + L])]
        self.body_lookahead = False
        tex = self.texture_body(vcst=vcst)
        self.textures.append(tex)
        idx = len(self.textures) - 1
        if not self.body_lookahead:
            L = self.i - start
            self.body_memo[(vcst, bd) + tuple(self.toks[start:self.i])] = idx
            lens = self.body_lens.setdefault(vcst, [])
            if L not in lens:
                lens.append(L)
        return idx

    def _memo_length(self, start: int, vcst: bool, bd: str) -> Optional[int]:
        """Length of a remembered body that the tokens at ``start`` repeat, or None."""
        toks, memo = self.toks, self.body_memo
        for L in self.body_lens.get(vcst, ()):
            if (vcst, bd) + tuple(toks[start:start + L]) in memo:
                return L
        return None

    def texture_body(self, name: Optional[str] = None, vcst: bool = False) -> model.Texture:
        i0 = self.i
        amb = self.kw_number("AMBIENT")
        dif = self.kw_number("DIFFUSE")
        spe = self.kw_number("SPECULAR")
        opa = self.kw_number("OPACITY")
        kw = dict(ambient=amb, diffuse=dif, specular=spe, opacity=opa, name=name,
                  loc=self.loc(i0))
        if opa < 1.0:
            self.features.add("transparency")
        if self.peek_upper() == "TRANSMODE":
            self.i += 1
            w = self.word("a word after TRANSMODE").upper()
            kw["transmode_r3d"] = w == "R3D"
            if w == "R3D":
                self.features.add("transmode_r3d")
        if self.peek_upper() == "OUTLINE":
            self.i += 1
            kw["outline"] = self.number("OUTLINE")
            kw["outline_width"] = self.kw_number("OUTLINE_WIDTH")
            if kw["outline"] > 0:
                self.features.add("outline")
        if self.peek_upper() == "PHONG":
            self.i += 1
            j = self.i
            w = self.word("PLASTIC or METAL after PHONG").upper()
            if w not in ("PLASTIC", "METAL"):
                self.warn(f"unknown PHONG type {self.found(j)}: PLASTIC used (as in Tachyon)", j)
            kw["phong_type"] = "metal" if w == "METAL" else "plastic"
            kw["phong"] = self.number("PHONG")
            kw["phong_size"] = self.kw_number("PHONG_SIZE")
            if kw["phong_type"] == "metal":
                self.features.add("phong_metal")
        if vcst:
            self.expect("VCST", "at the end of a VCSTRI texture")
            return model.Texture(**kw)
        kw["color"] = self.kw_vec3("COLOR")
        self.expect("TEXFUNC")
        j = self.i
        fn = self.integer("TEXFUNC")
        params = grammar.TEXFUNC_PARAMS.get(fn)
        if params is None and fn != 0:
            self.warn(f"TEXFUNC {fn} is not a texture function: constant colour "
                      f"used (as in Tachyon)", j)
            fn = 0
        kw["texfunc"] = fn
        self.features.add(f"texfunc{fn}")
        if params is None:
            return model.Texture(**kw)
        takes_image, fields = params
        if takes_image:
            if self.peek_upper() in grammar.TEXTURE_FOLLOWERS or self.i >= len(self.toks):
                self._old_texfunc(fn, j, "no image file name")
                return model.Texture(**kw)
            k = self.i
            image = self.word("an image name")
            self._set_image(kw, image, k)
        nxt = self.peek_upper()
        if nxt != "CENTER" and (nxt in grammar.TEXTURE_FOLLOWERS or self.i >= len(self.toks)):
            self._old_texfunc(fn, j, "no CENTER/ROTATE/SCALE")
            return model.Texture(**kw)
        names = {"CENTER": "center", "ROTATE": "rotate", "SCALE": "scale",
                 "UAXIS": "uaxis", "VAXIS": "vaxis", "WAXIS": "waxis"}
        for f in fields:
            kw[names[f]] = self.kw_vec3(f)
        return model.Texture(**kw)

    def _old_texfunc(self, fn: int, j: int, what: str) -> None:
        self.body_lookahead = True          # decided by the token after the body
        self.features.add("old_texfunc")
        self.warn(f"old TEXFUNC {fn} syntax ({what}) accepted with defaults: centre 0, "
                  f"rotate 0, scale 1", j)

    def _set_image(self, kw: dict, image: str, j: int) -> None:
        if len(image) > MAX_IMAGE_NAME:
            self.error(f"image name of {len(image)} characters is longer than {MAX_IMAGE_NAME} "
                       f"(Tachyon crashes on it), found {self.found(j)}", j)
        kw["image"] = image
        if image in self.image_names:
            return
        path = datafiles.resolve(image, self.base_dir())
        if path is None:
            self.warn(f"image file '{image}' not found: Tachyon's 4x4 white stand-in is used", j)
            self.features.add("missing_image")
        kw["image_path"] = path

    def st_imagedef(self, i0: int) -> None:
        self.i += 1
        j = self.i
        name = self.word("an image name after IMAGEDEF")
        self.expect("FORMAT")
        self.expect("RGB24", "after FORMAT")
        k = self.expect("RESOLUTION")
        res = []
        for _ in range(3):
            res.append(self.integer("RESOLUTION"))
            if res[-1] <= 0:
                self.error(f"expected a positive IMAGEDEF resolution, found '{res[-1]}'",
                           self.i - 1)
        res = tuple(res)
        if res[0] * res[1] * res[2] > MAX_IMAGEDEF_PIXELS:
            self.error(f"IMAGEDEF of more than {MAX_IMAGEDEF_PIXELS} pixels: "
                       f"{res[0]} {res[1]} {res[2]}", self.i - 1)
        self.expect("ENCODING")
        self.expect("HEX", "after ENCODING")
        n = res[0] * res[1] * res[2]
        if self.i + n > len(self.toks):
            self.error(f"IMAGEDEF '{name}' needs {n} hex colours, found end of file after "
                       f"{len(self.toks) - self.i}", len(self.toks) - 1)
        rgb, bad = datafiles.decode_hex_colors(self.toks[self.i:self.i + n])
        if bad >= 0:
            self.error(f"expected a hex colour of 3, 6, 9 or 12 digits, found "
                       f"{self.found(self.i + bad)}", self.i + bad)
        self.i += n
        self.features.add("imagedef")
        if name in self.image_names:
            self.warn(f"IMAGEDEF '{name}' redefinition ignored", j)
            return
        data = rgb.reshape(res[2], res[1], res[0], 3)
        self.image_names[name] = len(self.images)
        self.images.append(model.ImageDef(name, res, data, self.loc(i0)))

    # ================================================================ bulk primitives
    def st_bulk(self, i0: int) -> None:
        """Exact reading of a SPHERE/TRI/... statement (the fast path gave up on it)."""
        kw = self.toks[i0].upper()
        b = self.bulk[kw]
        self.i += 1
        vals = []
        for fkw, cnt in b.layout.fields:
            self.expect(fkw)
            for _ in range(cnt):
                vals.append(self.number(fkw))
        if kw == "VCSTRI":
            tex = self.inline_texture(self.i, vcst=True)
        else:
            tex = self.texture_ref()
        b.add_one(vals, tex, i0, self.src.index, self.clip)

    def _hot_run(self, kw: str, i: int) -> int:
        """A run of well-formed statements of one bulk kind, read column-wise.

        With stride S (tokens per statement), the k-th statement's field at offset o is
        ``toks[i + o + S*k]``: each field is one C-level slice.  The texture slot is a
        known name, or ``TEXTURE`` plus a body already seen (then S includes the body's
        length).  The run ends at the first statement whose keywords or texture do not
        fit; that one is left to :meth:`st_bulk`.  Numbers are converted (and checked) in
        one bulk call.
        """
        toks = self.toks
        b = self.bulk[kw]
        lay = b.layout
        T = lay.texture_offset
        L = None                         # inline TEXTURE body length, None: texture names
        if i + T < len(toks) and toks[i + T].upper() == "TEXTURE":
            bd = self.base_dir()
            L = self._memo_length(i + T + 1, False, bd)
            if L is None:
                return i                 # a new body: the exact path reads and remembers it
        S = T + 1 if L is None else T + 1 + L
        # the window grows while runs fill it, so alternating kinds stay cheap
        window = self.hot_window.get(kw, 16)
        want = r = min((len(toks) - i) // S, window)
        if r == 0:
            return i
        end = i + S * r
        r = _run_length(toks[i:end:S], kw, r)
        for o, (fkw, _) in zip(lay.keyword_offsets, lay.fields):
            if r < 2:
                return i
            r = _run_length(toks[i + o:i + S * r:S], fkw, r)
        if r < 2:
            # a lone statement (lattice.dat puts a TEXDEF before every object): the exact
            # path reads it for less than one bulk conversion costs (0.10 → 0.09 s there)
            return i
        if L is None:
            tex = list(map(self.texnames.get, toks[i + T:i + S * r:S]))
        else:
            r = _run_length(toks[i + T:i + S * r:S], "TEXTURE", r)
            memo, head = self.body_memo, (False, bd)
            tex = [memo.get(head + tuple(toks[p:p + L]))
                   for p in range(i + T + 1, i + T + 1 + S * r, S)]
        if None in tex:
            r = tex.index(None)
            if r == 0:
                return i
            del tex[r:]
        end = i + S * r
        cols = [toks[i + o:end:S] for o in lay.offsets]
        flat = list(itertools.chain.from_iterable(cols))
        vals, bad = bulk_floats(flat)
        if bad >= 0:
            c, k = divmod(bad, r)
            j = i + S * k + lay.offsets[c]
            self._bad_number(toks[j], lay.after[c], j)
        vals = vals.reshape(lay.width, r).T
        self.hot_window[kw] = min(window * 4, 1 << 16) if r == want else 16
        b.add_run(vals, tex, np.arange(i, end, S, dtype=np.int64), self.src.index, self.clip)
        return end

    # ================================================================ other objects
    def st_polycylinder(self, i0: int) -> None:
        self.i += 1
        self.expect("POINTS")
        npts = self.count("POINTS", 3)
        pts = self.floats_run(3 * npts, "POINTS").reshape(npts, 3)
        rad = self.kw_number("RAD")
        tex = self.texture_ref()
        self.features.add("polycylinder")
        meta = dict(tex=np.full(npts, tex, np.int32), clip=np.full(npts, self.clip, np.int32),
                    src=np.full(npts, self.src.index, np.int32), tok=np.full(npts, i0, np.int64))
        self.sphere_chunks.add(center=pts, radius=np.full(npts, rad), **meta)
        m = max(npts - 1, 0)
        self.cyl_chunks.add(base=pts[:m], apex=pts[1:m + 1], radius=np.full(m, rad),
                            **{k: v[:m] for k, v in meta.items()})

    def st_scalarvol(self, i0: int) -> None:
        self.i += 1
        lo = self.kw_vec3("MIN")
        hi = self.kw_vec3("MAX")
        self.expect("DIM")
        dim = tuple(self.positive("DIM") for _ in range(3))
        self.expect("FILE")
        j = self.i
        fname = self.word("a volume file name after FILE")
        tex = self.texture_ref()
        path = datafiles.resolve(fname, self.base_dir())
        if path is None:
            self.warn(f"volume file '{fname}' not found: the box shows the texture COLOR "
                      f"(as in Tachyon)", j)
        self.features.add("scalarvol")
        self.volumes.append(model.ScalarVol(lo, hi, dim, fname, path, tex, self.clip, self.loc(i0)))

    def st_scape(self, i0: int) -> None:
        self.i += 1
        self.expect("RES")
        res = (self.positive("RES"), self.positive("RES"))
        if res[0] * res[1] > MAX_SCAPE_POINTS:
            self.error(f"SCAPE of more than {MAX_SCAPE_POINTS} height points: "
                       f"RES {res[0]} {res[1]}", self.i - 1)
        self.expect("SCALE")
        scale = (self.number("SCALE"), self.number("SCALE"))
        center = self.kw_vec3("CENTER")
        tex = self.texture_ref()
        self.features.add("scape")
        self.scapes.append(model.Scape(res, scale, center, tex, self.clip, self.loc(i0)))

    def st_tpolyfile(self, i0: int) -> None:
        self.i += 1
        scale = self.kw_vec3("SCALE")
        rot = self.kw_vec3("ROT")
        center = self.kw_vec3("CENTER")
        self.expect("FILE")
        j = self.i
        fname = self.word("a tpoly file name after FILE")
        tex = self.texture_ref()
        path = datafiles.resolve(fname, self.base_dir())
        if path is None:
            self.error(f"tpoly file '{fname}' not found (Tachyon aborts here too)", j)
        try:
            v = datafiles.read_tpoly(path, scale, rot, center)
        except (OSError, datafiles.TPolyError) as e:
            self.error(f"cannot read tpoly file '{fname}': {e}", j)
        self.features.add("tpoly")
        self._add_triangles(v, None, None, model.TRI, tex, i0)
        self.warn("TPOLYFILE is broken in Tachyon 0.99b6 (spec §3.9); read with the intended "
                  "format", i0)

    def _add_triangles(self, v, nrm, col, kind, tex, i0, tex_per_tri=None) -> None:
        m = len(v)
        z = np.zeros((m, 3, 3))
        self.tri_chunks.add(
            vertices=v, normals=z if nrm is None else nrm, colors=z if col is None else col,
            kind=np.full(m, kind, np.uint8),
            tex=np.full(m, tex, np.int32) if tex_per_tri is None else tex_per_tri,
            clip=np.full(m, self.clip, np.int32), src=np.full(m, self.src.index, np.int32),
            tok=np.full(m, i0, np.int64) if np.ndim(i0) == 0 else i0)

    def st_vertexarray(self, i0: int) -> None:
        self.i += 1
        self.expect("NUMVERTS")
        nv = self.count("NUMVERTS", 6)
        self.expect("COORDS", "after NUMVERTS")
        coords = self.floats_run(3 * nv, "COORDS").reshape(nv, 3)
        self.expect("NORMALS", "after COORDS")
        normals = self.floats_run(3 * nv, "NORMALS").reshape(nv, 3)
        colors = None
        tex = 0
        self.features.add("vertexarray")
        while True:
            j = self.i
            w = self.word("END_VERTEXARRAY").upper()
            if w == "END_VERTEXARRAY":
                return
            if w == "COLORS":
                colors = self.floats_run(3 * nv, "COLORS").reshape(nv, 3)
            elif w == "TEXTURE":
                tex = self.inline_texture(self.i)
            elif w in ("TRIMESH", "TRISTRIP"):
                per = 3 if w == "TRIMESH" else 1
                k = self.count(w, per)
                first = self.i
                idx = self.ints_run(per * k, w)
                if w == "TRIMESH":
                    faces = idx.reshape(k, 3)
                    where = first + np.arange(3 * k).reshape(k, 3)
                else:
                    t = np.arange(max(k - 2, 0))
                    odd = (t & 1).astype(bool)
                    a = np.where(odd, t + 1, t)
                    b = np.where(odd, t, t + 1)
                    order = np.stack([a, b, t + 2], axis=1)      # spec §3.7 odd/even rule
                    faces = idx[order] if len(t) else np.zeros((0, 3), np.int64)
                    where = first + order
                bad = (faces < 0) | (faces >= nv)
                if bad.any():
                    p = np.argwhere(bad)[0]
                    self.error(f"vertex index {int(faces[p[0], p[1]])} out of range "
                               f"0..{nv - 1} in {w}", int(where[p[0], p[1]]))
                self.features.add("vcstri" if colors is not None else "stri")
                self._add_triangles(coords[faces], normals[faces],
                                    None if colors is None else colors[faces],
                                    model.VCSTRI if colors is not None else model.STRI,
                                    tex, i0)
            else:
                hint = None
                if w in ("TEXCOORDS2", "TEXCOORDS3"):
                    hint = "texture coordinates are compiled out of Tachyon 0.99b6"
                self.error(f"expected COLORS, TEXTURE, TRIMESH, TRISTRIP or END_VERTEXARRAY, "
                           f"found {self.found(j)}", j, hint)

    def st_clipgroup(self, i0: int) -> None:
        self.i += 1
        self.expect("NUMPLANES", "after START_CLIPGROUP")
        k = self.count("NUMPLANES", 4)
        planes = self.floats_run(4 * k, "NUMPLANES").reshape(k, 4)
        self.clip_groups.append(model.ClipGroup(planes, self.loc(i0)))
        self.clip = len(self.clip_groups) - 1
        self.features.add("clip")

    def st_end_clipgroup(self, i0: int) -> None:
        self.i += 1
        self.clip = -1

    def st_include(self, i0: int) -> None:
        self.i += 1
        j = self.i
        fname = self.word("a file name after INCLUDE")
        path = datafiles.resolve(fname, self.base_dir())
        if path is None:
            self.error(f"included file '{fname}' not found", j)
        real = os.path.realpath(path)
        if real in self.include_stack:
            self.error(f"INCLUDE cycle: '{fname}' is already being read", j)
        if len(self.include_stack) >= MAX_INCLUDE_DEPTH:
            self.error(f"INCLUDE nested deeper than {MAX_INCLUDE_DEPTH}", j)
        try:
            with open(path, "rb") as fh:
                text = decode(fh.read())
        except OSError as e:
            self.error(f"cannot read included file '{fname}': {e.strerror}", j)
        self.features.add("include")
        saved = (self.src, self.toks, self.i)
        src = self.open_source(text, path, path)
        self.include_stack.append(real)
        self.src, self.toks, self.i = src, src.tokens, 0
        self.statements(top=False)      # END_SCENE inside only ends the include (spec §2)
        self.include_stack.pop()
        self.src, self.toks, self.i = saved

    def st_mgffile(self, i0: int) -> None:
        self.error("MGFFILE is not supported (Tachyon 0.99b6 builds without libmgf reject "
                   "it as well)", i0)

    HANDLERS = {
        "CAMERA": st_camera, "SHADER_MODE": st_shader_mode,
        "LIGHT": st_light, "SPOTLIGHT": st_spotlight,
        "DIRECTIONAL_LIGHT": st_directional_light, "SKY_LIGHT": st_sky_light,
        "BACKGROUND": st_background, "BACKGROUND_GRADIENT": st_background_gradient,
        "FOG": st_fog, "TEXDEF": st_texdef, "TEXALIAS": st_texalias, "IMAGEDEF": st_imagedef,
        "POLYCYLINDER": st_polycylinder, "SCALARVOL": st_scalarvol, "SCAPE": st_scape,
        "TPOLYFILE": st_tpolyfile, "VERTEXARRAY": st_vertexarray,
        "START_CLIPGROUP": st_clipgroup, "END_CLIPGROUP": st_end_clipgroup,
        "INCLUDE": st_include, "MGFFILE": st_mgffile,
        **dict.fromkeys(grammar.BULK, st_bulk),
    }
    HOT = dict.fromkeys([k for k in grammar.BULK if k != "VCSTRI"], _hot_run)

    # ================================================================ assembly
    def bulk_values(self, kw: str):
        return self.bulk[kw].arrays()

    def geometry(self) -> model.Geometry:
        def la(src, tok):
            return model.LocArray(np.asarray(src, np.int32), np.asarray(tok, np.int64))

        def merge(chunks: _Chunks, first: dict, keys: dict):
            out = {}
            for k, shape in keys.items():
                dt = np.float64
                if k in ("tex", "clip", "src"):
                    dt = np.int32
                elif k == "tok":
                    dt = np.int64
                elif k == "kind":
                    dt = np.uint8
                parts = [first[k]] if first is not None and k in first else []
                parts += [p[k] for p in chunks.parts]
                out[k] = (np.concatenate([np.asarray(p, dt).reshape((-1,) + shape) for p in parts])
                          if parts else np.zeros((0,) + shape, dt))
            return out

        meta_keys = {"tex": (), "clip": (), "src": (), "tok": ()}
        v, tex, clip, locs = self.bulk_values("SPHERE")
        sph = merge(self.sphere_chunks,
                    dict(center=v[:, 0:3], radius=v[:, 3], tex=tex, clip=clip, **locs),
                    {"center": (3,), "radius": (), **meta_keys})
        v, tex, clip, locs = self.bulk_values("FCYLINDER")
        cyl = merge(self.cyl_chunks,
                    dict(base=v[:, 0:3], apex=v[:, 3:6], radius=v[:, 6], tex=tex, clip=clip,
                         **locs),
                    {"base": (3,), "apex": (3,), "radius": (), **meta_keys})
        spheres = model.Spheres(sph["center"], sph["radius"], sph["tex"], sph["clip"],
                                la(sph["src"], sph["tok"]))
        cylinders = model.Cylinders(cyl["base"], cyl["apex"], cyl["radius"], cyl["tex"],
                                    cyl["clip"], la(cyl["src"], cyl["tok"]))
        c = np.ascontiguousarray          # column views of (N, width) -> own arrays
        v, tex, clip, locs = self.bulk_values("CYLINDER")
        icyl = model.InfiniteCylinders(c(v[:, 0:3]), c(v[:, 3:6]), c(v[:, 6]), tex, clip,
                                       la(locs["src"], locs["tok"]))
        zero = np.flatnonzero(~(icyl.axis != 0).any(axis=1))
        if zero.size:          # no direction can be derived from a zero AXIS
            k = int(zero[0])
            src = self.sources[int(icyl.loc.source[k])]
            # at the last AXIS number (CYLINDER CENTER x y z AXIS a b c: token 8)
            tok = min(int(icyl.loc.token[k]) + 8, len(src.tokens) - 1)
            raise SceneError("CYLINDER AXIS is zero: the cylinder has no direction", src.locate(tok))
        flat = np.flatnonzero((cylinders.base == cylinders.apex).all(axis=1))
        if flat.size:          # Tachyon draws nothing for these; say so once
            k = int(flat[0])
            more = f" (and {flat.size - 1} more)" if flat.size > 1 else ""
            self.sink.warn(f"FCYLINDER (or POLYCYLINDER segment) with BASE = APEX has no axis and is not drawn{more}",
                           self.sources[int(cylinders.loc.source[k])].locate(int(cylinders.loc.token[k])))
        v, tex, clip, locs = self.bulk_values("PLANE")
        planes = model.Planes(c(v[:, 0:3]), c(v[:, 3:6]), tex, clip, la(locs["src"], locs["tok"]))
        v, tex, clip, locs = self.bulk_values("RING")
        rings = model.Rings(c(v[:, 0:3]), c(v[:, 3:6]), c(v[:, 6]), c(v[:, 7]), tex, clip,
                            la(locs["src"], locs["tok"]))
        v, tex, clip, locs = self.bulk_values("BOX")
        boxes = model.Boxes(c(v[:, 0:3]), c(v[:, 3:6]), tex, clip, la(locs["src"], locs["tok"]))

        tri_parts = []
        for kw, kind in (("TRI", model.TRI), ("STRI", model.STRI), ("VCSTRI", model.VCSTRI)):
            v, tex, clip, locs = self.bulk_values(kw)
            m = len(v)
            if not m:
                continue
            verts = v[:, 0:9].reshape(m, 3, 3)
            nrm = v[:, 9:18].reshape(m, 3, 3) if kind != model.TRI else np.zeros((m, 3, 3))
            col = v[:, 18:27].reshape(m, 3, 3) if kind == model.VCSTRI else np.zeros((m, 3, 3))
            tri_parts.append(dict(vertices=verts, normals=nrm, colors=col,
                                  kind=np.full(m, kind, np.uint8), tex=tex, clip=clip, **locs))
        tri_parts += self.tri_chunks.parts
        tk = {"vertices": (3, 3), "normals": (3, 3), "colors": (3, 3), "kind": (), **meta_keys}
        allc = _Chunks()
        allc.parts = tri_parts
        tr = merge(allc, None, tk)
        triangles = model.Triangles(tr["vertices"], tr["normals"], tr["colors"], tr["kind"],
                                    tr["tex"], tr["clip"], la(tr["src"], tr["tok"]))
        for name, n in (("sphere", len(spheres)), ("fcylinder", len(cylinders)),
                        ("cylinder", len(icyl)), ("plane", len(planes)), ("ring", len(rings)),
                        ("box", len(boxes))):
            if n:
                self.features.add(name)
        for k, name in model.TRIANGLE_KIND_NAMES.items():
            if np.any(triangles.kind == k):
                self.features.add(name)
        return model.Geometry(spheres, cylinders, icyl, planes, rings, boxes, triangles,
                              tuple(self.scapes), tuple(self.volumes))

    def scene(self, path: str, warnings) -> model.Scene:
        geom = self.geometry()
        s = dict(self.settings)
        s["fog"] = self.fog
        self.features.add(f"projection_{self.camera.projection}")   # the camera in force
        if self.camera.frustum is None:
            self.features.discard("frustum")
        if self.fog.mode != "off":
            self.features.add("fog")
        if s.get("light_scale", 1.0) != 1.0:
            self.features.add("light_scale")
        settings = model.Settings(**s)
        return model.Scene(
            path=path, resolution=self.resolution, camera=self.camera,
            lights=tuple(self.lights), textures=tuple(self.textures), settings=settings,
            geometry=geom, images=tuple(self.images), clip_groups=tuple(self.clip_groups),
            warnings=tuple(warnings()), sources=tuple(self.sources),
            features=frozenset(self.features), loc=self.res_loc)


def _run_length(words: List[str], keyword: str, limit: int) -> int:
    """How many leading ``words`` spell ``keyword`` (case-insensitively), at most ``limit``."""
    words = words[:limit]
    if not words:
        return 0
    w0 = words[0]
    if w0.upper() == keyword and words.count(w0) == len(words):
        return len(words)          # the usual case: one spelling throughout, C speed
    ok = set()
    for k, w in enumerate(words):
        if w not in ok:
            if w.upper() != keyword:
                return k
            ok.add(w)
    return len(words)


# ==================================================================== public API

def _run(text: str, name: str, path: Optional[str], base_dir: str,
         warn: Optional[WarningSink]) -> model.Scene:
    sink = warn if warn is not None else WarningSink()
    first = len(sink.items)
    p = _Parser(sink)
    p._string_base = base_dir
    try:
        src = p.open_source(text, name, path)
        if path:
            p.include_stack.append(os.path.realpath(path))
        p.parse_main(src)
        scene = p.scene(path or name, lambda: sink.items[first:])
        for s in p.sources:
            s.release_tokens()
        return scene
    except SceneError:
        raise
    except RecursionError:
        raise SceneError("scene nested too deeply", file=name) from None
    except MemoryError:
        raise SceneError("scene too large for the available memory", file=name) from None
    except Exception as e:         # a bug in this parser; never leak a traceback type
        where = None
        try:
            where = p.src.locate(min(p.i, max(len(p.toks) - 1, 0))) if p.src else None
        except Exception:
            pass
        raise SceneError(f"internal parser error ({type(e).__name__}: {e}); please report",
                         where, file=name) from e


def parse_string(text, base_dir: str = ".", name: str = "<string>",
                 warn: Optional[WarningSink] = None) -> model.Scene:
    """Parse scene text (``str`` or ``bytes``); data files resolve against ``base_dir``."""
    if isinstance(text, (bytes, bytearray)):
        text = decode(bytes(text))
    return _run(text, name, None, base_dir, warn)


def parse(path, *, warn: Optional[WarningSink] = None) -> model.Scene:
    """Parse a Tachyon ``.dat`` file into a :class:`~tachyon2mi.model.Scene`."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext in grammar.UNSUPPORTED_SUFFIXES:
        raise SceneError(f"{grammar.UNSUPPORTED_SUFFIXES[ext]} ({ext}) scene files: format "
                         f"not supported yet", file=path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as e:
        raise SceneError(f"cannot open scene file: {e.strerror}", file=path) from None
    text = decode(data)
    del data                      # the bytes are not needed any more: lower peak memory
    return _run(text, path, path, os.path.dirname(path) or ".", warn)
