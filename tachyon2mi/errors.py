"""One error type for every bad input, plus warnings, all carrying a source location.

A location is resolved lazily: the tokenizer records only the token index of each
entity, and line/column are computed from the source text the first time somebody asks
(an error or a warning).  That keeps a million-sphere parse free of bookkeeping.
"""
from __future__ import annotations

import difflib
import sys
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional


@dataclass(frozen=True)
class SourceLoc:
    """A resolved position: 1-based line and column in ``file``."""
    file: str
    line: int
    col: int
    text: str = ""          # the whole source line, for the caret display

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.col}"


class Loc:
    """A position known by (source, token index); resolves to a :class:`SourceLoc` on demand.

    ``resolver(token_index) -> SourceLoc`` is supplied by the tokenizer that owns the source.
    """
    __slots__ = ("_resolver", "token", "_resolved")

    def __init__(self, resolver: Callable[[int], SourceLoc], token: int):
        self._resolver = resolver
        self.token = token
        self._resolved: Optional[SourceLoc] = None

    def resolve(self) -> SourceLoc:
        if self._resolved is None:
            self._resolved = self._resolver(self.token)
        return self._resolved

    @property
    def file(self) -> str:
        return self.resolve().file

    @property
    def line(self) -> int:
        return self.resolve().line

    @property
    def col(self) -> int:
        return self.resolve().col

    def __str__(self) -> str:
        return str(self.resolve())

    def __repr__(self) -> str:
        return f"Loc({self})"

    def __eq__(self, other) -> bool:
        if isinstance(other, (Loc, SourceLoc)):
            a, b = self.resolve(), other.resolve() if isinstance(other, Loc) else other
            return (a.file, a.line, a.col) == (b.file, b.line, b.col)
        return NotImplemented

    def __hash__(self) -> int:
        r = self.resolve()
        return hash((r.file, r.line, r.col))


def _as_srcloc(loc) -> Optional[SourceLoc]:
    if loc is None:
        return None
    return loc.resolve() if isinstance(loc, Loc) else loc


def did_you_mean(word: str, candidates: Iterable[str]) -> Optional[str]:
    """The closest candidate to ``word`` (case-insensitive), or None."""
    cands = list(candidates)
    upper = {c.upper(): c for c in cands}
    hit = difflib.get_close_matches(word.upper(), list(upper), n=1, cutoff=0.75)
    return upper[hit[0]] if hit else None


class SceneError(Exception):
    """A bad scene: ``file:line:col: message`` plus the source line with a caret.

    Fields: ``file``, ``line``, ``col`` (None where unknown), ``message`` (what was
    expected and what was found), ``hint`` (e.g. "did you mean ...?"), ``source_line``.
    """

    def __init__(self, message: str, loc=None, hint: Optional[str] = None, file: Optional[str] = None):
        self.message = message
        self.hint = hint
        r = _as_srcloc(loc)
        self.file = r.file if r else file
        self.line = r.line if r else None
        self.col = r.col if r else None
        self.source_line = r.text if r else ""
        super().__init__(self.format())

    @property
    def where(self) -> str:
        if self.file is None:
            return ""
        if self.line is None:
            return f"{self.file}"
        return f"{self.file}:{self.line}:{self.col}"

    def format(self) -> str:
        head = f"{self.where}: error: {self.message}" if self.where else f"error: {self.message}"
        if self.hint:
            head += f" ({self.hint})"
        if self.source_line and self.col:
            line = self.source_line.rstrip("\n").expandtabs(1)
            head += "\n    " + line + "\n    " + " " * (self.col - 1) + "^"
        return head


@dataclass(frozen=True)
class SceneWarning:
    """A non-fatal remark, printed as ``file:line:col: warning: message``."""
    message: str
    loc: object = None

    def __str__(self) -> str:
        r = _as_srcloc(self.loc)
        return f"{r}: warning: {self.message}" if r else f"warning: {self.message}"


@dataclass
class WarningSink:
    """Collects warnings; optionally echoes them to a stream as they arrive."""
    echo: Optional[object] = None
    items: list = field(default_factory=list)
    limit_echo: int = 50

    def warn(self, message: str, loc=None) -> None:
        w = SceneWarning(message, loc)
        self.items.append(w)
        if self.echo is not None:
            n = len(self.items)
            if n <= self.limit_echo:
                print(str(w), file=self.echo)
            elif n == self.limit_echo + 1:
                print("warning: further warnings suppressed (see --check)", file=self.echo)


# Notes that never change a render: --check lists them and +V prints them, a plain
# render does not (Sage writes every scene without a final newline).
QUIET_NOTES = ("does not end with a newline",)


@dataclass
class RenderSink(WarningSink):
    """The render path's warnings: echoed as they come, except QUIET_NOTES unless loud."""
    loud: bool = False

    def warn(self, message: str, loc=None) -> None:
        if self.loud or not any(q in message for q in QUIET_NOTES):
            super().warn(message, loc)
        else:
            self.items.append(SceneWarning(message, loc))


def stderr_sink() -> WarningSink:
    return WarningSink(echo=sys.stderr)


def from_ctrl_c(e: BaseException) -> bool:
    """Whether ``e`` wraps a Ctrl-C: one that lands while Dr.Jit traces a loop comes back as
    its RuntimeError, one during an extension's initialisation as an ImportError."""
    seen = set()
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False
