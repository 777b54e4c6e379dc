"""Sampled grids: SCALARVOL (a volume of densities) and SCAPE (a height field) (spec §3.8).

Owns their field order and size limits; the data files themselves are read later
(:mod:`tachyon2mi.volumes`, :mod:`tachyon2mi.scape`), this module only resolves their paths.

May not touch: texture bodies (it asks :class:`~.textures.TextureReader` for a texture
slot), other primitives, lights, camera.
"""
from __future__ import annotations

from .. import datafiles, model
from .context import HandlerGroup

MAX_SCAPE_POINTS = 1 << 26          # beyond this Tachyon's allocation fails anyway


class VolumeReader(HandlerGroup):
    """Reads one SCALARVOL or SCAPE per call; ``i0`` is the keyword's token index."""

    def __init__(self, cur, ctx, tex):
        super().__init__(cur, ctx)
        self.tex = tex

    def st_scalarvol(self, i0: int) -> None:
        self.cur.i += 1
        lo = self.cur.kw_vec3("MIN")
        hi = self.cur.kw_vec3("MAX")
        self.cur.expect("DIM")
        dim = tuple(self.cur.positive("DIM") for _ in range(3))
        self.cur.expect("FILE")
        j = self.cur.i
        fname = self.cur.word("a volume file name after FILE")
        tex = self.tex.texture_ref()
        path = datafiles.resolve(fname, self.cur.base_dir())
        if path is None:
            self.cur.warn(f"volume file '{fname}' not found: the box shows the texture COLOR "
                          f"(as in Tachyon)", j)
        self.ctx.features.add("scalarvol")
        self.ctx.volumes.append(model.ScalarVol(lo, hi, dim, fname, path, tex, self.ctx.clip,
                                                self.cur.loc(i0)))

    def st_scape(self, i0: int) -> None:
        self.cur.i += 1
        self.cur.expect("RES")
        res = (self.cur.positive("RES"), self.cur.positive("RES"))
        if res[0] * res[1] > MAX_SCAPE_POINTS:
            self.cur.error(f"SCAPE of more than {MAX_SCAPE_POINTS} height points: "
                           f"RES {res[0]} {res[1]}", self.cur.i - 1)
        self.cur.expect("SCALE")
        scale = (self.cur.number("SCALE"), self.cur.number("SCALE"))
        center = self.cur.kw_vec3("CENTER")
        tex = self.tex.texture_ref()
        self.ctx.features.add("scape")
        self.ctx.scapes.append(model.Scape(res, scale, center, tex, self.ctx.clip,
                                           self.cur.loc(i0)))

