"""Segments of bulk statements found by :mod:`tachyon2mi.bulkscan`, taken as arrays.

When the statement loop reaches a token that starts a scanned candidate, :meth:`read`
takes the whole segment at once: its values go to the context's bulk collections by
kind, in file order, with the statements' token indices; its texture names are resolved
against the names defined so far, and an undefined name warns once, at its first use, as
:meth:`~.textures.TextureReader.lookup_texture` does for a statement read alone.  The
result is the one the statement readers give for the same statements
(tests/test_bulk_scan.py).

Owns: the hand-over from the scan's arrays to the context.
May not touch: tokens (a segment's tokens are not strings), texture bodies, other
statements.
"""
from __future__ import annotations

import numpy as np

from ..bulkscan import BODY_KINDS, KINDS, BulkIndex
from .context import HandlerGroup


class BulkReader(HandlerGroup):
    """:meth:`read` takes the segment starting at a token, if there is one."""

    def __init__(self, cur, ctx, tex):
        super().__init__(cur, ctx)
        self.tex = tex

    def read(self, i: int) -> int:
        """Token index after the segment starting at token ``i`` (``i`` if none does)."""
        idx = self.cur.src.bulk
        if idx is None:
            return i
        p = idx.entry(i)
        if p < 0:
            return i
        q = idx.segment_end(p)
        tex = self._textures(idx, p, q)
        kinds = idx.kind[p:q]
        pos = idx.pos[p:q]
        rows = idx.row[p:q]
        src, clip = self.cur.src.index, self.ctx.clip
        one = bool(kinds[0] == kinds[-1]) and bool((kinds == kinds[0]).all())
        if one:
            r = rows
            vals = idx.values[int(kinds[0])][int(r[0]):int(r[-1]) + 1]
            self.ctx.bulk[KINDS[int(kinds[0]) % BODY_KINDS]].add_run(vals, tex, pos, src, clip)
        else:
            base = kinds % BODY_KINDS            # a name and a body variant: one collection
            for b in np.unique(base).tolist():
                sel = np.flatnonzero(base == b)
                self.ctx.bulk[KINDS[b]].add_run(self._values(idx, kinds[sel], rows[sel]),
                                                tex[sel], pos[sel], src, clip)
        last = q - 1
        return int(idx.pos[last] + idx.stride[idx.kind[last]])

    @staticmethod
    def _values(idx: BulkIndex, kinds: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Rows of one collection in file order, from the kinds' arrays (each kind's rows
        within a segment are consecutive)."""
        codes = np.unique(kinds).tolist()
        if len(codes) == 1:
            return idx.values[codes[0]][int(rows[0]):int(rows[-1]) + 1]
        out = np.empty((len(rows), idx.values[codes[0]].shape[1]))
        for code in codes:
            m = kinds == code
            r = rows[m]
            out[m] = idx.values[code][int(r[0]):int(r[-1]) + 1]
        return out

    def _textures(self, idx: BulkIndex, p: int, q: int) -> np.ndarray:
        """Texture index of candidates p..q-1 from their names or inline bodies."""
        body = idx.kind[p:q] >= BODY_KINDS
        if not body.any():
            return self._named(idx, p, q)
        if body.all():
            return self._bodies(idx, idx.name[p:q])
        tex = self._named(idx, p, q)
        tex[body] = self._bodies(idx, idx.name[p:q][body])
        return tex

    def _bodies(self, idx: BulkIndex, ids: np.ndarray) -> np.ndarray:
        """Texture index of inline bodies: the one the statement readers gave the first
        statement with that body (bulkscan leaves that statement to them), taken from
        their memo, so entries, order and features are theirs."""
        memo, head = self.tex.body_memo, (False, self.cur.base_dir())
        for b in np.unique(ids[idx.body_map[ids] < 0]).tolist():
            idx.body_map[b] = memo[head + idx.body_tokens[b]]
        return idx.body_map[ids]

    def _named(self, idx: BulkIndex, p: int, q: int) -> np.ndarray:
        """Texture index of candidates p..q-1 from their names; undefined names warn."""
        names = self.ctx.texnames
        if idx.texture_map_version != len(names):      # TEXDEF / TEXALIAS only add names
            idx.texture_map = np.array([names.get(n, -1) for n in idx.names], np.int64)
            idx.texture_map_version = len(names)
        codes = idx.name[p:q]
        named = idx.kind[p:q] < BODY_KINDS
        tex = np.zeros(q - p, np.int64)
        tex[named] = idx.texture_map[codes[named]]
        unknown = np.flatnonzero(tex < 0)
        if len(unknown):
            ucodes, first = np.unique(codes[unknown], return_index=True)
            for k in np.argsort(first, kind="stable").tolist():
                j = int(unknown[first[k]]) + p                 # candidate of the first use
                name_tok = int(idx.pos[j] + idx.stride[idx.kind[j]] - 1)
                self.tex.lookup_texture(idx.names[int(ucodes[k])], name_tok)
            tex = np.where(tex < 0, 0, tex)
        return tex
