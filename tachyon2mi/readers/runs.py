"""Runs of bulk statements (SPHERE, FCYLINDER, TRI, STRI, PLANE, RING, BOX, CYLINDER),
read column-wise over the token list.

In a run of same-shaped statements each field is one strided slice of the token list, the
keywords are checked per column, and the numbers of the whole run are converted in one
:func:`~tachyon2mi.numbers.bulk_floats` call.  A statement that does not fit a run (a new
inline texture, an unknown name, a misspelt keyword, the end of the file) is left to the
exact handler (:meth:`~.objects.ObjectReader.st_bulk`), which reports errors with their
location; both ways give identical results
(tests/test_examples_parse.py::test_fast_path_equals_exact_path).

Owns only the speed of these statements: it reports a number error itself (at the same
token the exact path would), and otherwise never raises or warns.
May not touch: texture memos (it reads them through :class:`~.textures.TextureReader`),
anything but the context's bulk collections.
"""
from __future__ import annotations

import itertools
from typing import Dict, List

import numpy as np

from ..numbers import bulk_floats
from .context import HandlerGroup


class RunReader(HandlerGroup):
    """:meth:`run` reads as many statements of one bulk kind as fit a run."""

    def __init__(self, cur, ctx, tex):
        super().__init__(cur, ctx)
        self.tex = tex
        self.hot_window: Dict[str, int] = {}

    def run(self, kw: str, i: int) -> int:
        """A run of well-formed statements of one bulk kind, read column-wise.

        With stride S (tokens per statement), the k-th statement's field at offset o is
        ``toks[i + o + S*k]``: each field is one C-level slice.  The texture slot is a
        known name, or ``TEXTURE`` plus a body already seen (then S includes the body's
        length).  The run ends at the first statement whose keywords or texture do not
        fit; that one is left to :meth:`~.objects.ObjectReader.st_bulk`.  Numbers are
        converted (and checked) in one bulk call.
        """
        toks = self.cur.toks
        b = self.ctx.bulk[kw]
        lay = b.layout
        T = lay.texture_offset
        L = None                         # inline TEXTURE body length, None: texture names
        if i + T < len(toks) and toks[i + T].upper() == "TEXTURE":
            bd = self.cur.base_dir()
            L = self.tex.memo_length(i + T + 1, False, bd)
            if L is None:
                return i                 # a new body: the exact path reads and remembers it
        S = T + 1 if L is None else T + 1 + L
        # the window grows while runs fill it, so alternating kinds stay cheap
        window = self.hot_window.get(kw, 16)
        want = r = min((len(toks) - i) // S, window)
        if self.cur.src.bulk is not None:       # stop before a scanned segment
            want = r = min(r, (self.cur.src.bulk.next_start(i + 1) - i) // S)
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
            tex = list(map(self.ctx.texnames.get, toks[i + T:i + S * r:S]))
        else:
            r = _run_length(toks[i + T:i + S * r:S], "TEXTURE", r)
            memo, head = self.tex.body_memo, (False, bd)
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
            self.cur.bad_number(toks[j], lay.after[c], j)
        vals = vals.reshape(lay.width, r).T
        self.hot_window[kw] = min(window * 4, 1 << 16) if r == want else 16
        b.add_run(vals, tex, np.arange(i, end, S, dtype=np.int64), self.cur.src.index,
                  self.ctx.clip)
        return end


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
