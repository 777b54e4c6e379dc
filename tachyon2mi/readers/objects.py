"""Object statements read one at a time: SPHERE, TRI, ... (the exact path of the bulk
kinds), POLYCYLINDER, VERTEXARRAY, TPOLYFILE, START_CLIPGROUP / END_CLIPGROUP (spec §3.7-3.9).

Owns the field order of these objects, VERTEXARRAY's TRIMESH/TRISTRIP index rules and
the clip-group state objects are tagged with.

May not touch: texture bodies (it asks :class:`~.textures.TextureReader` for a texture
slot), lights, camera, settings.  Runs of bulk statements are read by :mod:`.runs`; this
module reads the single statements the runs leave to it, with exact errors.
"""
from __future__ import annotations

import numpy as np

from .. import datafiles, model
from .context import HandlerGroup


class ObjectReader(HandlerGroup):
    """Reads one object statement per call; ``i0`` is the keyword's token index."""

    def __init__(self, cur, ctx, tex):
        super().__init__(cur, ctx)
        self.tex = tex

    def st_bulk(self, i0: int) -> None:
        """Exact reading of a SPHERE/TRI/... statement (the fast path gave up on it)."""
        kw = self.cur.toks[i0].upper()
        b = self.ctx.bulk[kw]
        self.cur.i += 1
        vals = []
        for fkw, cnt in b.layout.fields:
            self.cur.expect(fkw)
            for _ in range(cnt):
                vals.append(self.cur.number(fkw))
        if kw == "VCSTRI":
            tex = self.tex.inline_texture(self.cur.i, vcst=True)
        else:
            tex = self.tex.texture_ref()
        b.add_one(vals, tex, i0, self.cur.src.index, self.ctx.clip)

    def st_polycylinder(self, i0: int) -> None:
        self.cur.i += 1
        self.cur.expect("POINTS")
        npts = self.cur.count("POINTS", 3)
        pts = self.cur.floats_run(3 * npts, "POINTS").reshape(npts, 3)
        rad = self.cur.kw_number("RAD")
        tex = self.tex.texture_ref()
        self.ctx.features.add("polycylinder")
        meta = dict(tex=np.full(npts, tex, np.int32),
                    clip=np.full(npts, self.ctx.clip, np.int32),
                    src=np.full(npts, self.cur.src.index, np.int32),
                    tok=np.full(npts, i0, np.int64))
        self.ctx.sphere_chunks.add(center=pts, radius=np.full(npts, rad), **meta)
        m = max(npts - 1, 0)
        self.ctx.cyl_chunks.add(base=pts[:m], apex=pts[1:m + 1], radius=np.full(m, rad),
                                **{k: v[:m] for k, v in meta.items()})

    def st_tpolyfile(self, i0: int) -> None:
        self.cur.i += 1
        scale = self.cur.kw_vec3("SCALE")
        rot = self.cur.kw_vec3("ROT")
        center = self.cur.kw_vec3("CENTER")
        self.cur.expect("FILE")
        j = self.cur.i
        fname = self.cur.word("a tpoly file name after FILE")
        tex = self.tex.texture_ref()
        path = datafiles.resolve(fname, self.cur.base_dir())
        if path is None:
            self.cur.error(f"tpoly file '{fname}' not found (Tachyon aborts here too)", j)
        try:
            v = datafiles.read_tpoly(path, scale, rot, center)
        except (OSError, datafiles.TPolyError) as e:
            self.cur.error(f"cannot read tpoly file '{fname}': {e}", j)
        self.ctx.features.add("tpoly")
        self.ctx.add_triangles(v, None, None, model.TRI, tex, i0, self.cur.src.index)
        self.cur.warn("TPOLYFILE is broken in Tachyon 0.99b6 (spec §3.9); read with the intended "
                      "format", i0)

    def st_vertexarray(self, i0: int) -> None:
        self.cur.i += 1
        self.cur.expect("NUMVERTS")
        nv = self.cur.count("NUMVERTS", 6)
        self.cur.expect("COORDS", "after NUMVERTS")
        coords = self.cur.floats_run(3 * nv, "COORDS").reshape(nv, 3)
        self.cur.expect("NORMALS", "after COORDS")
        normals = self.cur.floats_run(3 * nv, "NORMALS").reshape(nv, 3)
        colors = None
        tex = 0
        self.ctx.features.add("vertexarray")
        while True:
            j = self.cur.i
            w = self.cur.word("END_VERTEXARRAY").upper()
            if w == "END_VERTEXARRAY":
                return
            if w == "COLORS":
                colors = self.cur.floats_run(3 * nv, "COLORS").reshape(nv, 3)
            elif w == "TEXTURE":
                tex = self.tex.inline_texture(self.cur.i)
            elif w in ("TRIMESH", "TRISTRIP"):
                per = 3 if w == "TRIMESH" else 1
                k = self.cur.count(w, per)
                first = self.cur.i
                idx = self.cur.ints_run(per * k, w)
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
                    self.cur.error(f"vertex index {int(faces[p[0], p[1]])} out of range "
                                   f"0..{nv - 1} in {w}", int(where[p[0], p[1]]))
                self.ctx.features.add("vcstri" if colors is not None else "stri")
                self.ctx.add_triangles(coords[faces], normals[faces],
                                    None if colors is None else colors[faces],
                                    model.VCSTRI if colors is not None else model.STRI,
                                    tex, i0, self.cur.src.index)
            else:
                hint = None
                if w in ("TEXCOORDS2", "TEXCOORDS3"):
                    hint = "texture coordinates are compiled out of Tachyon 0.99b6"
                self.cur.error(f"expected COLORS, TEXTURE, TRIMESH, TRISTRIP or END_VERTEXARRAY, "
                               f"found {self.cur.found(j)}", j, hint)

    def st_clipgroup(self, i0: int) -> None:
        self.cur.i += 1
        self.cur.expect("NUMPLANES", "after START_CLIPGROUP")
        k = self.cur.count("NUMPLANES", 4)
        planes = self.cur.floats_run(4 * k, "NUMPLANES").reshape(k, 4)
        self.ctx.clip_groups.append(model.ClipGroup(planes, self.cur.loc(i0)))
        self.ctx.clip = len(self.ctx.clip_groups) - 1
        self.ctx.features.add("clip")

    def st_end_clipgroup(self, i0: int) -> None:
        self.cur.i += 1
        self.ctx.clip = -1

