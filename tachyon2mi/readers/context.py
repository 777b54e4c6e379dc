"""The scene being built: everything a parse collects, and its assembly into a model.

Owns the shared state of one parse — the warning sink, the sources read, the feature
words, textures and images by index and name, lights, camera, settings, fog, clip groups,
and the primitives collected per kind (:class:`BulkKind` for the fixed-layout statements,
:class:`Chunks` for those that arrive as arrays) — and :meth:`SceneContext.scene`, which
turns them into a frozen :class:`~tachyon2mi.model.Scene`.

May not touch: tokens or the cursor (it receives values and token indices), the grammar,
anything of the renderer.  Handlers (``readers/*.py``) add to it; nothing else writes it.
"""
from __future__ import annotations

from typing import Dict, List

import numpy as np

from .. import grammar, model
from ..errors import SceneError, WarningSink
from ..lexer import Source


class BulkKind:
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


class Chunks:
    """Primitives that arrive as arrays (POLYCYLINDER, VERTEXARRAY, TPOLYFILE)."""

    def __init__(self):
        self.parts: List[dict] = []

    def add(self, **arrays) -> None:
        self.parts.append(arrays)


class SceneContext:
    """Shared state of one parse; handlers append to it, :meth:`scene` freezes it."""

    def __init__(self, sink: WarningSink):
        self.sink = sink
        self.sources: List[Source] = []
        self.features = set()
        self.textures: List[model.Texture] = [model.DEFAULT_TEXTURE]
        self.texnames: Dict[str, int] = {}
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
        self.bulk = {kw: BulkKind(lay) for kw, lay in grammar.BULK.items()}
        self.sphere_chunks = Chunks()
        self.cyl_chunks = Chunks()
        self.tri_chunks = Chunks()
        self.scapes: List[model.Scape] = []
        self.volumes: List[model.ScalarVol] = []

    def open_source(self, text: str, name: str, path, scan: bool = False,
                    held=None) -> Source:
        """A new source; ``scan``: let :mod:`tachyon2mi.bulkscan` read its bulk statements
        (``held``: ``[the text's bytes]`` when the caller has them; emptied)."""
        src = Source(text, name, path, index=len(self.sources), scan=scan, held=held)
        self.sources.append(src)
        return src

    def add_triangles(self, v, nrm, col, kind, tex, i0, src_index: int) -> None:
        """Triangles that arrive as arrays (VERTEXARRAY, TPOLYFILE); ``i0`` is the
        statement's token index, or one per triangle."""
        m = len(v)
        z = np.zeros((m, 3, 3))
        self.tri_chunks.add(
            vertices=v, normals=z if nrm is None else nrm, colors=z if col is None else col,
            kind=np.full(m, kind, np.uint8), tex=np.full(m, tex, np.int32),
            clip=np.full(m, self.clip, np.int32), src=np.full(m, src_index, np.int32),
            tok=np.full(m, i0, np.int64) if np.ndim(i0) == 0 else i0)

    # ---------------------------------------------------------------- assembly
    def bulk_values(self, kw: str):
        return self.bulk[kw].arrays()

    def geometry(self) -> model.Geometry:
        def la(src, tok):
            return model.LocArray(np.asarray(src, np.int32), np.asarray(tok, np.int64))

        def merge(chunks: Chunks, first: dict, keys: dict):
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
            tok = min(int(icyl.loc.token[k]) + 8, src.token_count - 1)
            raise SceneError("CYLINDER AXIS is zero: the cylinder has no direction",
                             src.locate(tok))
        flat = np.flatnonzero((cylinders.base == cylinders.apex).all(axis=1))
        if flat.size:          # Tachyon draws nothing for these; say so once
            k = int(flat[0])
            more = f" (and {flat.size - 1} more)" if flat.size > 1 else ""
            where = self.sources[int(cylinders.loc.source[k])].locate(int(cylinders.loc.token[k]))
            self.sink.warn(f"FCYLINDER (or POLYCYLINDER segment) with BASE = APEX has no axis "
                           f"and is not drawn{more}", where)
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
        allc = Chunks()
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


class HandlerGroup:
    """Base of the statement handler groups: each reads with the shared cursor and adds
    to the shared context; a group keeps its own memos private."""

    def __init__(self, cur, ctx: SceneContext):
        self.cur = cur
        self.ctx = ctx
