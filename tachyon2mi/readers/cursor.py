"""The token cursor: where the parser is in the current source, and reading one field.

Owns the position (``src``, ``toks``, ``i``) and the reading of single fields — keywords,
numbers, integers, counts, words, runs of numbers — with the errors they raise
(``file:line:col``, found-token quoting, the 255-character word limit of spec §2).

May not touch: the scene being built (:mod:`.context`), texture memos, the statement
table.  It knows no statement; handlers tell it what they expect.
"""
from __future__ import annotations

import os
from typing import List, Optional

import numpy as np

from ..errors import Loc, SceneError, WarningSink
from ..lexer import COMMENT, MAX_TOKEN, Source
from ..numbers import (bulk_floats, bulk_ints, is_nonfinite_word, is_number_syntax,
                       parse_float, parse_int)


class Cursor:
    """A position in one :class:`~tachyon2mi.lexer.Source`; INCLUDE swaps the source
    (:meth:`enter`) and puts the old one back (:meth:`leave`)."""

    def __init__(self, sink: WarningSink, string_base: str = "."):
        self.sink = sink
        self.string_base = string_base      # where a parsed string's data files resolve
        self.src: Optional[Source] = None
        self.toks: List[str] = []
        self.i = 0

    # ---------------------------------------------------------------- sources
    def enter(self, src: Source) -> tuple:
        """Read ``src`` from its first token; returns what :meth:`leave` restores."""
        saved = (self.src, self.toks, self.i)
        self.src, self.toks, self.i = src, src.tokens, 0
        return saved

    def leave(self, saved: tuple) -> None:
        self.src, self.toks, self.i = saved

    def base_dir(self) -> str:
        """The folder data files named in the current source resolve in."""
        return os.path.dirname(self.src.path) if self.src.path else self.string_base

    # ---------------------------------------------------------------- locations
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

    # ---------------------------------------------------------------- words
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

    word = next

    def expect(self, keyword: str, context: str = "") -> int:
        j = self.i
        if j >= len(self.toks) or self.toks[j].upper() != keyword:
            ctx = f" {context}" if context else ""
            self.error(f"expected {keyword}{ctx}, found {self.found(j)}", j)
        self.i += 1
        return j

    def peek_upper(self) -> str:
        return self.toks[self.i].upper() if self.i < len(self.toks) else ""

    # ---------------------------------------------------------------- numbers
    def number(self, after: str) -> float:
        j = self.i
        if j >= len(self.toks):
            self.error(f"expected a number after {after}, found end of file", j)
        t = self.toks[j]
        v = parse_float(t)
        if v is None:
            self.bad_number(t, after, j)
        self.i += 1
        return v

    def bad_number(self, t: str, after: str, j: int):
        """Raise the error for token ``t`` at ``j`` that is not a float32 number."""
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

    def strings(self, k: int) -> List[str]:
        """The next ``k`` tokens (fewer at the end of the file), cut before a scanned
        segment's inside (:mod:`tachyon2mi.bulkscan`): a run of data that reaches one has
        a bad token in that segment's first statement already, which the caller reports."""
        run = self.toks[self.i:self.i + k]
        if self.src.bulk is not None and None in run:
            run = run[:run.index(None)]
        return run

    def cut_short(self, what: str, after: str):
        """The error for a run that :meth:`strings` cut without a bad token (never seen:
        it would mean a statement's data ran through a whole bulk statement)."""
        self.error(f"expected {what} after {after}, found {self.found(self.i)}")

    def floats_run(self, k: int, after: str) -> np.ndarray:
        """``k`` float tokens from the cursor, converted in bulk."""
        return self._run(k, after, "numbers", bulk_floats, self.bad_number)

    def ints_run(self, k: int, after: str) -> np.ndarray:
        """``k`` integer tokens from the cursor, converted in bulk."""
        return self._run(k, after, "integers", bulk_ints, self._bad_int)

    def _bad_int(self, t: str, after: str, j: int):
        self.error(f"expected an integer after {after}, found {self.found(j)}", j)

    def _run(self, k: int, after: str, noun: str, convert, bad_token) -> np.ndarray:
        """``k`` tokens through ``convert`` (tokens -> values, index of the first bad one or
        -1); the first bad token's error, else the cut-short one, else the values."""
        if self.i + k > len(self.toks):
            self.i = len(self.toks)
            self.error(f"expected {k} {noun} after {after}, found end of file")
        run = self.strings(k)
        vals, bad = convert(run)
        if bad >= 0:
            bad_token(run[bad], after, self.i + bad)
        if len(run) < k:
            self.cut_short(noun, after)
        self.i += k
        return vals
