"""Tachyon 0.99b6 scene files (.dat) -> :class:`tachyon2mi.model.Scene`.

The entry points (:func:`parse`, :func:`parse_string`) and the file structure: the
scene header, the statement loop, INCLUDE and END_SCENE.  Each statement keyword is
dispatched through :data:`tachyon2mi.grammar.STATEMENTS` to one handler group of
:mod:`tachyon2mi.readers` (camera and settings, lights, textures, objects, volumes);
all of them read with one shared :class:`~tachyon2mi.readers.cursor.Cursor` and add to
one shared :class:`~tachyon2mi.readers.context.SceneContext`, which builds the model.

Speed: the statements that occur by the million (SPHERE, FCYLINDER, TRI, STRI, PLANE,
RING, BOX, CYLINDER) are first offered to :mod:`tachyon2mi.readers.bulk` (segments that
:mod:`tachyon2mi.bulkscan` read from the bytes, for statements with a texture name), then
to :mod:`tachyon2mi.readers.runs`, which reads runs of them column-wise; what fits
neither is read by the exact handler.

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

May not touch: anything of the renderer; the handlers' own state (it only calls them).
"""
from __future__ import annotations

import gc
import os
from typing import List, Optional

import numpy as np

from . import datafiles, grammar, model
from .errors import SceneError, WarningSink, did_you_mean
from .lexer import COMMENT, Source, decode
from .readers.bulk import BulkReader
from .readers.context import SceneContext
from .readers.cursor import Cursor
from .readers.lights import LightReader
from .readers.objects import ObjectReader
from .readers.runs import RunReader
from .readers.settings import SettingsReader
from .readers.textures import TextureReader
from .readers.volumes import VolumeReader

MAX_INCLUDE_DEPTH = 64


class _Parser:
    """One parse: the cursor, the context, the handler groups and the statement loop."""

    HOT = dict.fromkeys(grammar.RUNS)      # kinds offered to the bulk and run readers first
    # read bulk statements from the bytes (tachyon2mi/bulkscan.py); only with HOT, since
    # a scanned source can only be read through the bulk reader
    BULK_SCAN = True

    def __init__(self, sink: WarningSink, string_base: str = "."):
        self.cur = cur = Cursor(sink, string_base)
        self.ctx = ctx = SceneContext(sink)
        self.features = ctx.features
        tex = TextureReader(cur, ctx)
        self.runs = RunReader(cur, ctx, tex)
        self.bulk = BulkReader(cur, ctx, tex)
        self.scan = self.BULK_SCAN and bool(self.HOT)
        groups = dict(file=self, settings=SettingsReader(cur, ctx), lights=LightReader(cur, ctx),
                      textures=tex, objects=ObjectReader(cur, ctx, tex),
                      volumes=VolumeReader(cur, ctx, tex))
        self.handlers = {kw: getattr(groups[g], name)
                         for kw, (g, name) in grammar.STATEMENTS.items()}
        self.include_stack: List[str] = []

    # the file structure reads with the shared cursor (these keep its lines short)
    @property
    def src(self) -> Source:
        return self.cur.src

    @src.setter
    def src(self, src: Source) -> None:
        self.cur.src = src

    def warn(self, message: str, i: Optional[int] = None) -> None:
        self.cur.warn(message, i)

    # ================================================================ file structure
    def parse_main(self, src: Source) -> None:
        cur = self.cur
        cur.enter(src)
        no_eol = bool(src.text) and not src.text.endswith("\n") and bool(src.tokens)
        last = len(src.tokens) - 1 if src.tokens else 0
        toks = cur.toks
        while cur.i < len(toks) and toks[cur.i] == COMMENT:
            cur.i += 1
        cur.expect("BEGIN_SCENE", "at the start of the scene")
        self._scene_header()
        self.statements(top=True)
        if no_eol:
            # Sage writes no final newline; fscanf does not care, and neither do we
            self.features.add("no_final_newline")
            self.src = src
            self.warn("the file does not end with a newline (Sage writes them so); accepted", last)

    def _scene_header(self) -> None:
        cur, ctx = self.cur, self.ctx
        if cur.peek_upper() == "OUTFILE":
            j = cur.i
            cur.i += 1
            cur.word("an output file name after OUTFILE")
            ctx.features.add("legacy_header")
            cur.warn("legacy scene header (OUTFILE/VERBOSE, Tachyon before 0.99) accepted; "
                     "OUTFILE is ignored", j)
        if cur.i < len(cur.toks) and cur.toks[cur.i] == COMMENT:
            cur.error("expected RESOLUTION after BEGIN_SCENE, found '#' "
                      "(Tachyon allows no comment here)")
        j = cur.expect("RESOLUTION", "after BEGIN_SCENE")
        ctx.res_loc = cur.loc(j)
        x = cur.integer("RESOLUTION")
        if x <= 0:
            cur.error(f"expected a positive resolution, found '{x}'", cur.i - 1)
        y = cur.integer("RESOLUTION")
        if y <= 0:
            cur.error(f"expected a positive resolution, found '{y}'", cur.i - 1)
        ctx.resolution = (x, y)
        if cur.peek_upper() == "VERBOSE":
            j = cur.i
            cur.i += 1
            cur.integer("VERBOSE")
            if "legacy_header" not in ctx.features:
                ctx.features.add("legacy_header")
                cur.warn("legacy scene header keyword VERBOSE accepted and ignored", j)

    def statements(self, top: bool) -> None:
        """Declarations until END_SCENE or the end of the current source."""
        cur = self.cur
        toks = cur.toks
        handlers = self.handlers
        hot = self.HOT
        run = self.runs.run
        bulk = self.bulk.read if cur.src.bulk is not None else None
        while cur.i < len(toks):
            t = toks[cur.i]
            if t == COMMENT:
                cur.i += 1
                continue
            kw = t.upper()
            if kw in hot:
                start = cur.i
                if bulk is not None:
                    cur.i = bulk(start)
                if cur.i == start:
                    cur.i = run(kw, start)
                if cur.i != start:
                    continue
            h = handlers.get(kw)
            if h is None:
                if kw == "END_SCENE":
                    return
                self._unknown_statement(t)
            h(cur.i)

    def _unknown_statement(self, t: str):
        cands = [d for d in grammar.DECLARATIONS if d != "#"]
        best = did_you_mean(t, cands)
        hint = f"did you mean '{best}'?" if best else None
        if t.startswith("#"):
            hint = "a comment needs a space after '#'"
        cur = self.cur
        cur.error(f"expected an object or other declaration, found {cur.found(cur.i)}",
                  cur.i, hint)

    def st_include(self, i0: int) -> None:
        cur = self.cur
        cur.i += 1
        j = cur.i
        fname = cur.word("a file name after INCLUDE")
        path = datafiles.resolve(fname, cur.base_dir())
        if path is None:
            cur.error(f"included file '{fname}' not found", j)
        real = os.path.realpath(path)
        if real in self.include_stack:
            cur.error(f"INCLUDE cycle: '{fname}' is already being read", j)
        if len(self.include_stack) >= MAX_INCLUDE_DEPTH:
            cur.error(f"INCLUDE nested deeper than {MAX_INCLUDE_DEPTH}", j)
        try:
            with open(path, "rb", buffering=0) as fh:
                data = _read_all(fh)
        except OSError as e:
            cur.error(f"cannot read included file '{fname}': {e.strerror}", j)
        text = decode(data)
        held = [data]                   # for the bulk scan, as in parse()
        del data
        self.ctx.features.add("include")
        src = self.ctx.open_source(text, path, path, self.scan, held)
        self.include_stack.append(real)
        saved = cur.enter(src)
        self.statements(top=False)      # END_SCENE inside only ends the include (spec §2)
        self.include_stack.pop()
        cur.leave(saved)

    def st_mgffile(self, i0: int) -> None:
        self.cur.error("MGFFILE is not supported (Tachyon 0.99b6 builds without libmgf "
                       "reject it as well)", i0)


# ==================================================================== public API

def _run(text: str, name: str, path: Optional[str], base_dir: str,
         warn: Optional[WarningSink], held: Optional[list] = None) -> model.Scene:
    """``held``: ``[bytes of text]`` when the caller read a file; handed to the scan and
    dropped as soon as the source is built (the bytes are most of a big file's memory)."""
    sink = warn if warn is not None else WarningSink()
    first = len(sink.items)
    p = _Parser(sink, base_dir)
    # the cyclic collector off while parsing: a parse builds millions of acyclic objects
    # (tokens, tuples, arrays), and each full collection walks all of them for nothing
    # (~3 % of a 10⁶-sphere parse)
    collecting = gc.isenabled()
    gc.disable()
    try:
        src = p.ctx.open_source(text, name, path, p.scan, held)
        if path:
            p.include_stack.append(os.path.realpath(path))
        p.parse_main(src)
        for s in p.ctx.sources:         # before assembling: the tokens are the most memory
            s.release_tokens()
        p.cur.toks = []                 # the cursor's reference too (the parser is a cycle)
        return p.ctx.scene(path or name, lambda: sink.items[first:])
    except SceneError:
        raise
    except RecursionError:
        raise SceneError("scene nested too deeply", file=name) from None
    except MemoryError:
        raise SceneError("scene too large for the available memory", file=name) from None
    except Exception as e:         # a bug in this parser; never leak a traceback type
        where = None
        try:
            c = p.cur
            where = c.src.locate(min(c.i, max(len(c.toks) - 1, 0))) if c.src else None
        except Exception:
            pass
        raise SceneError(f"internal parser error ({type(e).__name__}: {e}); please report",
                         where, file=name) from e
    finally:
        if collecting:
            gc.enable()


def parse_string(text, base_dir: str = ".", name: str = "<string>",
                 warn: Optional[WarningSink] = None) -> model.Scene:
    """Parse scene text (``str`` or ``bytes``); data files resolve against ``base_dir``."""
    if isinstance(text, (bytes, bytearray)):
        text = decode(bytes(text))
    return _run(text, name, None, base_dir, warn)


BIG_READ = 1 << 20        # files this large are read into one numpy buffer


def _read_all(fh):
    """The bytes of an unbuffered file (any buffer).  A big regular file is read straight
    into one numpy array: one copy from the page cache, into memory numpy asks the kernel
    to map in 2 MiB pages (4 KiB faults cost about 2 µs each, and a bytes object of a
    56 MB file takes 13,800 of them).  The file is only read."""
    try:
        size = os.fstat(fh.fileno()).st_size
    except OSError:
        size = 0
    if size < BIG_READ:
        return fh.read()
    buf = np.empty(size + 1, np.uint8)         # one byte more: sees a file that grew
    view, got = memoryview(buf), 0
    while got < len(buf):
        k = fh.readinto(view[got:])
        if not k:
            break
        got += k
    del view
    if got == len(buf):                        # still growing: take the rest as well
        return buf.tobytes() + fh.read()
    return buf[:got]


def parse(path, *, warn: Optional[WarningSink] = None) -> model.Scene:
    """Parse a Tachyon ``.dat`` file into a :class:`~tachyon2mi.model.Scene`."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext in grammar.UNSUPPORTED_SUFFIXES:
        raise SceneError(f"{grammar.UNSUPPORTED_SUFFIXES[ext]} ({ext}) scene files: format "
                         f"not supported yet", file=path)
    try:
        with open(path, "rb", buffering=0) as fh:
            data = _read_all(fh)
    except OSError as e:
        raise SceneError(f"cannot open scene file: {e.strerror}", file=path) from None
    text = decode(data)
    held = [data]                 # for the bulk scan; dropped once the source is built
    del data
    return _run(text, path, path, os.path.dirname(path) or ".", warn, held)
