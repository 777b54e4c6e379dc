"""Tokens of one scene file: a whitespace split, with ``#`` comments cut out.

Tachyon reads words with ``fscanf("%s")`` (spec §2), so a token is a maximal run of C
whitespace-free characters.  A *standalone* ``#`` token starts a comment that runs to the
end of the line; the lexer replaces each such comment by a single ``'#'`` token and the
parser decides whether a comment may stand there (only where a statement may start).

Token positions are not stored: a million-sphere file has ten million tokens.  When a
location is needed, :meth:`Source.locate` re-scans the text once, with the same rules, and
caches the offsets of every token.

Large ASCII files are first offered to :func:`tachyon2mi.bulkscan.scan`, which reads their
bulk statements from the bytes; the token list then holds ``None`` inside each run of
such statements after its first (``Source.bulk`` says where), see that module.
"""
from __future__ import annotations

import re
from typing import List, Optional

import numpy as np

from . import bulkscan
from .errors import SourceLoc

COMMENT = "#"
MAX_TOKEN = 255          # Tachyon's word buffers (spec §2); the parser checks words it reads

# Characters Python's str.split() treats as whitespace but C's isspace() does not; if a
# file contains one, the slow splitter below keeps them inside tokens as Tachyon does.
_PY_ONLY_SPACE = "\x1c\x1d\x1e\x1f\x85\xa0\u1680\u2000\u2001\u2002\u2003\u2004\u2005" \
                 "\u2006\u2007\u2008\u2009\u200a\u2028\u2029\u202f\u205f\u3000"
_C_SPACE = " \t\n\r\v\f"
_C_SPLIT = re.compile(r"[ \t\n\r\v\f]+")


def decode(data) -> str:
    """Text of a scene file (bytes or any buffer): UTF-8, with undecodable bytes replaced
    (they become junk tokens)."""
    return str(data, "utf-8", "replace")


def _needs_c_split(text: str) -> bool:
    if text.isascii():
        return any(c in text for c in "\x1c\x1d\x1e\x1f")
    return any(c in text for c in _PY_ONLY_SPACE)


def _comment_spans(text: str) -> List[tuple]:
    """(start, end) of each comment: a standalone '#' up to (not including) the newline."""
    spans = []
    pos = text.find("#")
    n = len(text)
    while pos >= 0:
        before_ok = pos == 0 or text[pos - 1] in _C_SPACE
        after_ok = pos + 1 == n or text[pos + 1] in _C_SPACE
        if before_ok and after_ok:
            end = text.find("\n", pos)
            if end < 0:
                end = n
            spans.append((pos, end))
            pos = text.find("#", end)
        else:
            pos = text.find("#", pos + 1)
    return spans


class Source:
    """One file (or string) that was read: its text, tokens and lazy token locations.

    ``tokens`` is dropped (set to None) once the parse is finished, see
    :meth:`release_tokens`; :meth:`locate` works from the text alone.
    """

    def __init__(self, text: str, name: str, path: Optional[str] = None, index: int = 0,
                 scan: bool = False, held: Optional[list] = None):
        self.text = text
        self.name = name
        self.path = path
        self.index = index
        self._comments = _comment_spans(text)
        self.bulk: Optional[bulkscan.BulkIndex] = None
        found = None
        if scan and len(text) >= bulkscan.MIN_BYTES and text.isascii():
            # the scan refuses control bytes outside comments, \x1c-\x1f included
            found = bulkscan.scan(text, self._comments, held)
        if held:
            held.clear()               # the bytes are not kept
        if found is not None:
            self._c_split = False
            self.tokens, self.bulk = found
        else:
            self._c_split = _needs_c_split(text)
            self.tokens = self._split()
        self.token_count = len(self.tokens)        # kept when the tokens are released
        self._offsets = None

    # ------------------------------------------------------------------ splitting
    def _split_piece(self, piece: str) -> List[str]:
        if self._c_split:
            return [t for t in _C_SPLIT.split(piece) if t]
        return piece.split()

    def _split(self) -> List[str]:
        if not self._comments:
            toks = self._split_piece(self.text)
        else:
            toks = []
            last = 0
            for a, b in self._comments:
                toks.extend(self._split_piece(self.text[last:a]))
                toks.append(COMMENT)
                last = b
            toks.extend(self._split_piece(self.text[last:]))
        return toks

    # ------------------------------------------------------------------ locations
    def _token_starts(self) -> np.ndarray:
        """Start offsets of all tokens, by the same rules as the split, vectorised.

        A token starts at a non-space character preceded by C whitespace (or the start);
        comment bodies count as whitespace, so each comment is one token: its '#'.
        """
        text = self.text
        if text.isascii():
            codes = np.frombuffer(text.encode("ascii"), dtype=np.uint8)
        else:
            codes = np.frombuffer(text.encode("utf-32-le"), dtype=np.uint32)
        space = np.zeros(len(codes), dtype=bool)
        for c in _C_SPACE:
            space |= codes == ord(c)
        del codes
        for a, b in self._comments:
            space[a + 1:b] = True
        starts = ~space
        starts[1:] &= space[:-1]
        return np.flatnonzero(starts)

    def offset(self, token_index: int) -> int:
        """Character offset of a token (the table is built on the first request)."""
        if self._offsets is None:
            self._offsets = self._token_starts()
        offs = self._offsets
        if len(offs) == 0:
            return 0
        return int(offs[min(max(token_index, 0), len(offs) - 1)])   # past the end: last token

    def locate(self, token_index: int) -> SourceLoc:
        """1-based line and column of token ``token_index`` (past the end: the last token)."""
        off = self.offset(token_index)
        text = self.text
        start = text.rfind("\n", 0, off) + 1
        end = text.find("\n", off)
        if end < 0:
            end = len(text)
        line = text.count("\n", 0, start) + 1
        return SourceLoc(self.name, line, off - start + 1, text[start:end])

    def release_tokens(self) -> None:
        """Drop the token list once parsing is done (it is most of a big parse's memory);
        :meth:`locate` keeps working from the text."""
        self.tokens = None
        self.bulk = None
