"""The token list of a scanned file: the lexer's tokens, with ``None`` inside each bulk
segment after its first statement (:mod:`tachyon2mi.bulkscan`).

When the segments hold nearly all of a file's tokens, the list is kept as its pieces
between the segments (:class:`Gapped`).  A 10⁶-sphere file has 9·10⁶ tokens, fewer
than 200 of them outside its one segment: a Python list of 9·10⁶ slots takes 72 MB,
which the kernel maps 4 KiB at a time (17,600 page faults, ~2 µs each) and which is
filled with ``None`` and freed again for nothing.  Reading a token of a :class:`Gapped`
list costs ~0.4 µs more than a list's, so it is used only where the pieces hold at most
:data:`GAPPED_SHARE` of the tokens; elsewhere the list is a plain one.

Owns: the token strings of a scanned file outside its segments.
May not touch: the scan's arrays, parse state.
"""
from __future__ import annotations

import bisect
import operator
from collections.abc import Sequence
from typing import List, Optional

import numpy as np

GAPPED_SHARE = 0.01          # pieces hold at most this share of the tokens: Gapped


class Gapped(Sequence):
    """A read-only list of ``n`` tokens: ``pieces[j]`` (a list of strings) from token
    ``starts[j]`` on (``starts[0] == 0``), ``None`` from the end of each piece to the
    start of the next.  Indexing and slicing behave as a list's; a slice within one
    piece is that piece's own C-level slice."""

    __slots__ = ("_pieces", "_starts", "_n")

    def __init__(self, pieces: List[List[str]], starts: List[int], n: int):
        self._pieces, self._starts, self._n = pieces, starts, n

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k):
        if isinstance(k, slice):
            return self._slice(k)
        k = operator.index(k)
        if k < 0:
            k += self._n
        if not 0 <= k < self._n:
            raise IndexError("token index out of range")
        j = bisect.bisect_right(self._starts, k) - 1
        off = k - self._starts[j]
        piece = self._pieces[j]
        return piece[off] if off < len(piece) else None

    def _slice(self, s: slice) -> list:
        start, stop, step = s.indices(self._n)
        if step > 0 and start < stop:
            j = bisect.bisect_right(self._starts, start) - 1
            base = self._starts[j]
            if stop - base <= len(self._pieces[j]):
                return self._pieces[j][start - base:stop - base:step]
        return [self[k] for k in range(start, stop, step)]


def token_list(text, comments, ntok, pos, stride, spans, linked) -> Optional[Sequence]:
    """All tokens as strings, except the inside of each segment after its first statement
    (``None``); ``pos``/``stride``/``spans``/``linked``: the candidates' token index,
    token count, byte span and link to the next (bulkscan.BulkIndex).  None when the
    pieces do not have the token counts the scan found (never seen; the caller then
    splits the whole text)."""
    first = np.ones(len(pos), bool)
    first[1:] = ~linked[:-1]                 # a segment's first candidate
    lastc = ~linked                          # a segment's last candidate
    seg_first = np.flatnonzero(first)
    seg_last = np.flatnonzero(lastc)
    multi = seg_last > seg_first             # one-statement segments stay tokens
    a_tok = (pos[seg_first] + stride[seg_first])[multi]      # hole: tokens [a_tok, b_tok)
    b_tok = (pos[seg_last] + stride[seg_last])[multi]
    a_byte = spans[(seg_first + 1)[multi], 0]
    b_byte = spans[seg_last[multi], 1]
    gapped = ntok - int((b_tok - a_tok).sum()) <= GAPPED_SHARE * ntok
    toks: List = [] if gapped else [None] * ntok
    pieces, starts = [], []
    prev_tok, prev_byte = 0, 0
    cs = [s for s, _ in comments]
    for ta, tb, ba, bb in zip(a_tok.tolist() + [ntok], b_tok.tolist() + [ntok],
                              a_byte.tolist() + [len(text)], b_byte.tolist() + [0]):
        piece = split(text, prev_byte, ba, comments, cs)
        if len(piece) != ta - prev_tok:
            return None                      # defensive: the scan and the lexer disagree
        if gapped:
            pieces.append(piece)
            starts.append(prev_tok)
        else:
            toks[prev_tok:ta] = piece
        prev_tok, prev_byte = tb, bb
    return Gapped(pieces, starts, ntok) if gapped else toks


def split(text: str, lo: int, hi: int, comments: List[tuple], cs: List[int]) -> List[str]:
    """The lexer's tokens of text[lo:hi]: a whitespace split, each comment one '#'."""
    k = bisect.bisect_left(cs, lo)
    out: List[str] = []
    while k < len(comments) and comments[k][0] < hi:
        s, e = comments[k]
        out.extend(text[lo:s].split())
        out.append("#")
        lo = e
        k += 1
    out.extend(text[lo:hi].split())
    return out
