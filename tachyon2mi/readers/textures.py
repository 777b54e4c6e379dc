"""Textures and images: TEXDEF, TEXALIAS, IMAGEDEF, inline TEXTURE bodies (spec §3.6).

Owns texture bodies (field order, TEXFUNC parameter lists, the old TEXFUNC syntax),
texture references by name, image names and their files, and the memos that make the
thousands of identical bodies VMD writes one texture each, read once
(:meth:`TextureReader.inline_texture`, :meth:`TextureReader._texdef_body`).

May not touch: primitives, lights, camera; it appends to the context's textures, texture
names and images only.
"""
from __future__ import annotations

from typing import Dict, List, Optional

from .. import datafiles, grammar, model
from ..lexer import COMMENT
from .context import HandlerGroup

MAX_IMAGE_NAME = 80          # longer names crash Tachyon (spec §2)
MAX_IMAGEDEF_PIXELS = 1 << 26


class TextureReader(HandlerGroup):
    """Texture statements, and the texture slot of objects (:meth:`texture_ref`)."""

    def __init__(self, cur, ctx):
        super().__init__(cur, ctx)
        self.unknown_names = set()
        self.body_memo: Dict[tuple, int] = {}
        self.body_lens: Dict[bool, List[int]] = {}
        self.texdef_memo: Dict[tuple, model.Texture] = {}     # TEXDEF bodies (_texdef_body)
        self.texdef_lens: List[int] = []
        self.body_lookahead = False

    def st_texdef(self, i0: int) -> None:
        self.cur.i += 1
        j = self.cur.i
        name = self.cur.word("a texture name after TEXDEF")
        tex = self._texdef_body(name, keep=name not in self.ctx.texnames)
        if name in self.ctx.texnames:
            self.cur.warn(f"TEXDEF '{name}' redefinition ignored (Tachyon keeps the first "
                          f"definition)", j)
            return
        if name.upper() == "TEXTURE":
            self.cur.warn(f"TEXDEF name '{name}' can never be referenced (it reads as the "
                          f"TEXTURE keyword)", j)
            return
        self.ctx.textures.append(tex)
        self.ctx.texnames[name] = len(self.ctx.textures) - 1

    def _texdef_body(self, name: str, keep: bool = True) -> model.Texture:
        """A TEXDEF's body. A body whose tokens were read before is that texture again under
        this name and place: lattice.dat writes a TEXDEF before each of its 2,673 objects with
        five distinct bodies (parse 0.055 → 0.035 s). Only bodies decided by their own tokens
        are remembered: none that warned, peeked past their end (old TEXFUNC syntax) or name
        an image (an IMAGEDEF later in the file changes what the name means). ``keep``:
        False for a redefinition, which is read past and dropped (1,674 of lattice's)."""
        start, toks, memo = self.cur.i, self.cur.toks, self.texdef_memo
        head = (self.cur.base_dir(),)
        for L in self.texdef_lens:
            known = memo.get(head + tuple(toks[start:start + L]))
            if known is not None:
                self.cur.i = start + L
                if not keep:
                    return known
                return model.Texture(**{**known.__dict__, "name": name, "loc": self.cur.loc(start)})
        warned = len(self.ctx.sink.items)
        self.body_lookahead = False
        tex = self.texture_body(name=name)
        if not self.body_lookahead and tex.image is None and len(self.ctx.sink.items) == warned:
            memo[head + tuple(toks[start:self.cur.i])] = tex
            if self.cur.i - start not in self.texdef_lens:
                self.texdef_lens.append(self.cur.i - start)
        return tex

    def st_texalias(self, i0: int) -> None:
        self.cur.i += 1
        j = self.cur.i
        new = self.cur.word("a new texture name after TEXALIAS")
        k = self.cur.i
        old = self.cur.word("an existing texture name after TEXALIAS")
        idx = self.lookup_texture(old, k)
        if new in self.ctx.texnames:
            self.cur.warn(f"TEXALIAS '{new}' redefines an existing name: ignored", j)
            return
        self.ctx.texnames[new] = idx
        self.ctx.features.add("texalias")

    def lookup_texture(self, name: str, j: int) -> int:
        idx = self.ctx.texnames.get(name)
        if idx is None:
            if name not in self.unknown_names:
                self.unknown_names.add(name)
                self.cur.warn(f"undefined texture '{name}', using the default texture", j)
            return 0
        return idx

    def texture_ref(self) -> int:
        """An object's texture slot: ``TEXTURE body`` or a texture name (spec §3.6)."""
        j = self.cur.i
        t = self.cur.next("a texture (TEXTURE or a name)")
        if t.upper() == "TEXTURE":
            return self.inline_texture(j + 1)
        if t == COMMENT:
            self.cur.error("expected a texture (TEXTURE or a name), found '#'", j)
        return self.lookup_texture(t, j)

    def inline_texture(self, start: int, vcst: bool = False) -> int:
        """A texture body at ``start``; identical bodies share one texture entry.

        Bodies are remembered by their tokens (and the folder images resolve in): a body
        parse is decided by its own tokens, so the same token sequence is the same body,
        except for the old TEXFUNC syntax, which peeks past the body and is not remembered.
        VMD writes one inline body per object, so this is also a large speed-up.
        """
        bd = self.cur.base_dir()
        L = self.memo_length(start, vcst, bd)
        if L is not None:
            self.cur.i = start + L
            return self.body_memo[(vcst, bd) + tuple(self.cur.toks[start:start + L])]
        self.body_lookahead = False
        tex = self.texture_body(vcst=vcst)
        self.ctx.textures.append(tex)
        idx = len(self.ctx.textures) - 1
        if not self.body_lookahead:
            L = self.cur.i - start
            self.body_memo[(vcst, bd) + tuple(self.cur.toks[start:self.cur.i])] = idx
            lens = self.body_lens.setdefault(vcst, [])
            if L not in lens:
                lens.append(L)
        return idx

    def memo_length(self, start: int, vcst: bool, bd: str) -> Optional[int]:
        """Length of a remembered body that the tokens at ``start`` repeat, or None."""
        toks, memo = self.cur.toks, self.body_memo
        for L in self.body_lens.get(vcst, ()):
            if (vcst, bd) + tuple(toks[start:start + L]) in memo:
                return L
        return None

    def texture_body(self, name: Optional[str] = None, vcst: bool = False) -> model.Texture:
        i0 = self.cur.i
        amb = self.cur.kw_number("AMBIENT")
        dif = self.cur.kw_number("DIFFUSE")
        spe = self.cur.kw_number("SPECULAR")
        opa = self.cur.kw_number("OPACITY")
        kw = dict(ambient=amb, diffuse=dif, specular=spe, opacity=opa, name=name,
                  loc=self.cur.loc(i0))
        if opa < 1.0:
            self.ctx.features.add("transparency")
        if self.cur.peek_upper() == "TRANSMODE":
            self.cur.i += 1
            w = self.cur.word("a word after TRANSMODE").upper()
            kw["transmode_r3d"] = w == "R3D"
            if w == "R3D":
                self.ctx.features.add("transmode_r3d")
        if self.cur.peek_upper() == "OUTLINE":
            self.cur.i += 1
            kw["outline"] = self.cur.number("OUTLINE")
            kw["outline_width"] = self.cur.kw_number("OUTLINE_WIDTH")
            if kw["outline"] > 0:
                self.ctx.features.add("outline")
        if self.cur.peek_upper() == "PHONG":
            self.cur.i += 1
            j = self.cur.i
            w = self.cur.word("PLASTIC or METAL after PHONG").upper()
            if w not in ("PLASTIC", "METAL"):
                self.cur.warn(f"unknown PHONG type {self.cur.found(j)}: PLASTIC used "
                              f"(as in Tachyon)", j)
            kw["phong_type"] = "metal" if w == "METAL" else "plastic"
            kw["phong"] = self.cur.number("PHONG")
            kw["phong_size"] = self.cur.kw_number("PHONG_SIZE")
            if kw["phong_type"] == "metal":
                self.ctx.features.add("phong_metal")
        if vcst:
            self.cur.expect("VCST", "at the end of a VCSTRI texture")
            return model.Texture(**kw)
        kw["color"] = self.cur.kw_vec3("COLOR")
        self.cur.expect("TEXFUNC")
        j = self.cur.i
        fn = self.cur.integer("TEXFUNC")
        params = grammar.TEXFUNC_PARAMS.get(fn)
        if params is None and fn != 0:
            self.cur.warn(f"TEXFUNC {fn} is not a texture function: constant colour "
                          f"used (as in Tachyon)", j)
            fn = 0
        kw["texfunc"] = fn
        self.ctx.features.add(f"texfunc{fn}")
        if params is None:
            return model.Texture(**kw)
        takes_image, fields = params
        if takes_image:
            at_end = self.cur.i >= len(self.cur.toks)
            if self.cur.peek_upper() in grammar.TEXTURE_FOLLOWERS or at_end:
                self._old_texfunc(fn, j, "no image file name")
                return model.Texture(**kw)
            k = self.cur.i
            image = self.cur.word("an image name")
            self._set_image(kw, image, k)
        nxt = self.cur.peek_upper()
        at_end = self.cur.i >= len(self.cur.toks)
        if nxt != "CENTER" and (nxt in grammar.TEXTURE_FOLLOWERS or at_end):
            self._old_texfunc(fn, j, "no CENTER/ROTATE/SCALE")
            return model.Texture(**kw)
        names = {"CENTER": "center", "ROTATE": "rotate", "SCALE": "scale",
                 "UAXIS": "uaxis", "VAXIS": "vaxis", "WAXIS": "waxis"}
        for f in fields:
            kw[names[f]] = self.cur.kw_vec3(f)
        return model.Texture(**kw)

    def _old_texfunc(self, fn: int, j: int, what: str) -> None:
        self.body_lookahead = True          # decided by the token after the body
        self.ctx.features.add("old_texfunc")
        self.cur.warn(f"old TEXFUNC {fn} syntax ({what}) accepted with defaults: centre 0, "
                      f"rotate 0, scale 1", j)

    def _set_image(self, kw: dict, image: str, j: int) -> None:
        if len(image) > MAX_IMAGE_NAME:
            self.cur.error(f"image name of {len(image)} characters is longer than {MAX_IMAGE_NAME} "
                           f"(Tachyon crashes on it), found {self.cur.found(j)}", j)
        kw["image"] = image
        if image in self.ctx.image_names:
            return
        path = datafiles.resolve(image, self.cur.base_dir())
        if path is None:
            self.cur.warn(f"image file '{image}' not found: Tachyon's 4x4 white stand-in "
                          f"is used", j)
            self.ctx.features.add("missing_image")
        kw["image_path"] = path

    def st_imagedef(self, i0: int) -> None:
        self.cur.i += 1
        j = self.cur.i
        name = self.cur.word("an image name after IMAGEDEF")
        self.cur.expect("FORMAT")
        self.cur.expect("RGB24", "after FORMAT")
        self.cur.expect("RESOLUTION")
        res = []
        for _ in range(3):
            res.append(self.cur.integer("RESOLUTION"))
            if res[-1] <= 0:
                self.cur.error(f"expected a positive IMAGEDEF resolution, found '{res[-1]}'",
                               self.cur.i - 1)
        res = tuple(res)
        if res[0] * res[1] * res[2] > MAX_IMAGEDEF_PIXELS:
            self.cur.error(f"IMAGEDEF of more than {MAX_IMAGEDEF_PIXELS} pixels: "
                           f"{res[0]} {res[1]} {res[2]}", self.cur.i - 1)
        self.cur.expect("ENCODING")
        self.cur.expect("HEX", "after ENCODING")
        n = res[0] * res[1] * res[2]
        if self.cur.i + n > len(self.cur.toks):
            self.cur.error(f"IMAGEDEF '{name}' needs {n} hex colours, found end of file after "
                           f"{len(self.cur.toks) - self.cur.i}", len(self.cur.toks) - 1)
        run = self.cur.strings(n)
        rgb, bad = datafiles.decode_hex_colors(run)
        if bad >= 0:
            self.cur.error(f"expected a hex colour of 3, 6, 9 or 12 digits, found "
                           f"{self.cur.found(self.cur.i + bad)}", self.cur.i + bad)
        if len(run) < n:
            self.cur.cut_short("hex colours", "ENCODING HEX")
        self.cur.i += n
        self.ctx.features.add("imagedef")
        if name in self.ctx.image_names:
            self.cur.warn(f"IMAGEDEF '{name}' redefinition ignored", j)
            return
        data = rgb.reshape(res[2], res[1], res[0], 3)
        self.ctx.image_names[name] = len(self.ctx.images)
        self.ctx.images.append(model.ImageDef(name, res, data, self.cur.loc(i0)))

