"""Bulk statements found in a file's bytes, before any token string exists.

Files written by VMD, Sage and the like are mostly SPHERE / FCYLINDER / TRI / STRI /
CYLINDER / PLANE / RING / BOX statements whose texture is a name.  Splitting such a file
into Python strings costs more than everything else in a parse (8·10⁶ strings for 10⁶
spheres), so :func:`scan` looks at the bytes with numpy instead: token boundaries, the
statement and field keywords (case-insensitively, as the parser compares them), the
numbers (:func:`tachyon2mi.numbers.short_decimals`; the tokens it leaves go through
:func:`~tachyon2mi.numbers.bulk_floats`, the statement readers' own bulk conversion), and
the texture name of each statement.

A *candidate* is a complete, well-formed statement of that shape: every keyword right,
every number a finite float32, and a name of at most 8 characters that is not
``TEXTURE`` or an inline body of the one form VMD writes (:data:`BODY`).  Inline bodies
are kept as their exact tokens (the parser's body memo compares tokens); the first
statement with each body is left to the statement readers, which give it its texture
entry, and the others take that entry from their memo.
Candidates that follow each other without a gap form a *segment*.  The token list the
parser reads keeps every token as a string except the inside of each segment after its
first statement (those slots hold ``None``): the parser reaches a segment only at a
statement start and then takes the whole segment from the arrays here
(:mod:`tachyon2mi.readers.bulk`).  No other statement can read into a segment — none
has a production with a free word followed by a bulk statement's field keywords — and
the first statement of each segment is real tokens, so a misplaced read ends in an
ordinary syntax error there.  Anything that is not a candidate (a bad number, a
misspelt keyword, an inline TEXTURE of another form, a long name) stays ordinary tokens, and the
statement readers report it at its file:line:col exactly as without this module.

Only ASCII files without control characters other than C whitespace are scanned (the
lexer's other rules then coincide with a byte test ``<= 32``).

Owns: the byte-level tokenisation of bulk statements and their values.
May not touch: parse state (texture names are kept as names; the parser resolves them),
the model.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Dict, List, Optional, Tuple

import numpy as np

from . import grammar
from .bulktokens import token_list
from .numbers import floats_at, short_decimals

MIN_BYTES = 1 << 20          # smaller files: the plain split and the runs are as fast
MIN_SEGMENT = 16             # shorter segments stay tokens (the runs read them as fast)
GIVE_UP = 1                  # chunks without a candidate at the start: not a bulk file
CHUNK = 1 << 19              # bytes per pass: the temporary arrays stay in the CPU's cache
THREADS: Optional[int] = None   # chunk threads; None: the idle CPUs (see _workers)
MAX_THREADS = 4              # past this the threads mostly wait for the GIL
THREAD_BYTES = 8 << 20       # smaller files on one thread: starting threads costs more
_MARGIN = 1 << 12            # bytes read past a chunk's end for the statements it starts
_FOLD = np.uint64(0xDFDFDFDFDFDFDFDF)   # ASCII letters to upper case (digits: see _key)
_BYTES = np.array([(1 << (8 * k)) - 1 for k in range(9)], dtype=np.uint64)
KINDS = grammar.RUNS         # the bulk kinds a name-textured statement can be


def _key(word: str) -> Tuple[int, int]:
    """(folded first 8 bytes, 9th byte or 0) of a keyword, as tokens are folded below.
    Folding maps '0'-'9' to 0x10-0x19: only control bytes share those, and files with
    control bytes are not scanned."""
    b = word.encode("ascii")
    lo = int.from_bytes(b[:8].ljust(8, b"\0"), "little") & 0xDFDFDFDFDFDFDFDF
    return lo, (b[8] & 0xDF) if len(b) > 8 else 0


# An inline body as VMD writes it after each object's numbers (spec §3.6): fixed field
# keywords, one PHONG word (PLASTIC or METAL), TEXFUNC 0.  (offset in the body, keyword);
# every other body token but the last is a number.
BODY = (("AMBIENT", 0), ("DIFFUSE", 2), ("SPECULAR", 4), ("OPACITY", 6), ("PHONG", 8),
        ("PHONG_SIZE", 11), ("COLOR", 13), ("TEXFUNC", 17))
BODY_LEN = 19                # AMBIENT ... TEXFUNC 0
BODY_WORD = 9                # PLASTIC or METAL
BODY_MAX_TOKEN = 16          # longer body tokens: not a candidate (the key reads 16 bytes)


class _Kind:
    """A bulk kind's keyword keys and layout, for the scan.  ``body``: the variant whose
    texture is the inline body :data:`BODY` instead of a name."""

    def __init__(self, code: int, kw: str, body: bool = False):
        lay = grammar.BULK[kw]
        self.code, self.kw, self.layout, self.body = code, kw, lay, body
        self.base = code % len(KINDS)                 # code of the name-textured kind
        to = lay.texture_offset
        fields = list(zip(lay.keyword_offsets, (f for f, _ in lay.fields)))
        numbers = list(lay.offsets)
        if body:
            fields.append((to, "TEXTURE"))
            fields += [(to + 1 + o, f) for f, o in BODY]
            # the body's numbers are not converted: the statement readers read the first
            # statement with each body, the rest are that token sequence again
            self.body_start = to + 1
            self.stride = to + 1 + BODY_LEN
        else:
            self.stride = to + 1                      # keyword ... numbers, name
        # (offset, length, folded first 8 bytes, folded last 8 bytes if longer than 8)
        self.fields = [(o, len(f), _key(f)[0], _key(f[-8:])[0] if len(f) > 8 else None)
                       for o, f in fields]
        self.numbers = np.asarray(numbers, np.int64)
        self.width = lay.width                        # geometry columns kept
        self.first = ord(kw[0])
        self.length = len(kw)
        self.key = _key(kw)


_KIND_LIST = [_Kind(c, kw) for c, kw in enumerate(KINDS)]
_KIND_LIST += [_Kind(c + len(KINDS), kw, True) for c, kw in enumerate(KINDS)]
BODY_KINDS = len(KINDS)      # codes from here on: the inline-body variants
# (length, folded first byte) -> the name-textured kind that starts so (at most one)
_BY_SHAPE: Dict[Tuple[int, int], _Kind] = {}
for _k in _KIND_LIST[:len(KINDS)]:
    assert (_k.length, _k.first) not in _BY_SHAPE
    _BY_SHAPE[(_k.length, _k.first)] = _k
_SHAPE_LUT = np.zeros(16 * 256, np.int16) - 1
for (_n, _b), _k in _BY_SHAPE.items():
    _SHAPE_LUT[_n * 256 + _b] = _k.code
    _SHAPE_LUT[_n * 256 + (_b | 0x20)] = _k.code
_OVERLAP = max(k.stride for k in _KIND_LIST) + 1   # tokens carried to the next chunk
_PLASTIC, _METAL = _key("PLASTIC")[0], _key("METAL")[0]
_TEXTURE = _key("TEXTURE")[0]


class BulkIndex:
    """The candidates of one file, in file order.

    ``pos`` token index of each candidate's keyword, ``kind`` its code in :data:`KINDS`,
    ``row`` its row in ``values[kind]`` ((rows, width) float64 of float32 values),
    ``name`` its texture name's index in ``names`` (for codes >= :data:`BODY_KINDS`, its
    inline body's index in ``body_tokens``, the body's tokens); ``linked[k]`` says candidate k+1
    starts where k ends (same segment).
    """

    def __init__(self, pos, kind, row, name, names, values, linked, body_tokens=()):
        self.pos, self.kind, self.row, self.name = pos, kind, row, name
        self.names: List[str] = names
        self.body_tokens: List[tuple] = list(body_tokens)   # inline bodies, by id
        self.body_map = np.full(len(self.body_tokens), -1, np.int64)  # id -> texture
        self.values: List[np.ndarray] = values
        self.stride = np.array([k.stride for k in _KIND_LIST], np.int64)
        self.breaks = np.flatnonzero(~linked)          # last candidate of each segment
        self.texture_map: Optional[np.ndarray] = None  # names -> texture index (parser's)
        self.texture_map_version = -1

    def entry(self, i: int) -> int:
        """Candidate index whose keyword is token ``i``, or -1."""
        p = int(np.searchsorted(self.pos, i))
        return p if p < len(self.pos) and int(self.pos[p]) == i else -1

    def segment_end(self, p: int) -> int:
        """One past the last candidate of the segment holding candidate ``p``."""
        b = int(np.searchsorted(self.breaks, p))
        return int(self.breaks[b]) + 1 if b < len(self.breaks) else len(self.pos)

    def next_start(self, i: int) -> int:
        """Token index of the first candidate at or after token ``i`` (or a huge number)."""
        p = int(np.searchsorted(self.pos, i))
        return int(self.pos[p]) if p < len(self.pos) else 1 << 62


_CONTROL = np.zeros(256, bool)          # bytes below 32 that are not C whitespace
_CONTROL[list(range(9)) + list(range(14, 32))] = True


def _control(c: np.ndarray) -> bool:
    """Does c hold a control byte that is not C whitespace?  Usually settled by counting:
    the bytes below 32 are all newlines."""
    if np.count_nonzero(c < 32) == np.count_nonzero(c == 10):
        return False
    return bool(_CONTROL[c].any())


def _tokens(a: np.ndarray, lo: int, hi: int) -> Tuple[np.ndarray, np.ndarray]:
    """Byte starts and ends of the tokens in a[lo:hi] (a[lo-1], a[hi] are space or edges)."""
    sp = a[lo:hi] <= 32
    d = np.flatnonzero(sp[1:] != sp[:-1])
    d += 1 + lo
    if len(sp) and not sp[0]:
        starts = np.concatenate((np.array([lo], np.int64), d[1::2]))
        ends = d[0::2]
    else:
        starts, ends = d[0::2], d[1::2]
    if len(ends) < len(starts):
        ends = np.concatenate((ends, np.array([hi], np.int64)))
    return starts, ends


class _Part:
    """The candidates of one kind in one chunk, in file order.  ``pos``: token indices
    within the chunk (the chunk's first token is added when the chunks are joined);
    named kinds: ``name`` indexes ``uniq`` (the chunk's distinct name keys, sorted);
    body kinds: ``name`` is each body's key hash and ``check`` what :meth:`settle`
    needs to compare the bodies with those of earlier chunks."""

    __slots__ = ("code", "pos", "vals", "name", "uniq", "bspan", "check")

    def __init__(self, code, pos, vals, name, uniq, bspan, check=None):
        self.code, self.pos, self.vals, self.name = code, pos, vals, name
        self.uniq, self.bspan, self.check = uniq, bspan, check

    def settle(self, text: str, bodies: "_Bodies") -> None:
        """Drop the body statements whose key hash an earlier body with other tokens
        has (file order decides which body a hash stands for, as in a one-pass scan)."""
        if self.check is None:
            return
        keep, uh, inv, reps, spans = self.check
        self.check = None
        for j, hv in enumerate(uh):
            known = bodies.known.get(hv)
            if known is None:
                lo, hi = spans[j]
                bodies.known[hv] = (reps[j], tuple(text[lo:hi].split()))
            elif known[0] != reps[j]:
                keep &= inv != j
        if not keep.all():
            self.pos, self.vals = self.pos[keep], self.vals[keep]
            self.name, self.bspan = self.name[keep], self.bspan[keep]


class _Window:
    """The 8 bytes from each token start as one little-endian uint64, without copying the
    file: a uint64 view of the bytes with a stride of one byte (unaligned words: one
    gather of 8-byte items, 3x faster than taking rows of an (n, 8) byte view), and the
    last few starts (fewer than 8 bytes left) padded with zeros one by one."""

    def __init__(self, a: np.ndarray):
        self.a, self.n = a, len(a)
        self.words = np.ndarray(shape=(self.n - 7,), dtype="<u8", buffer=a, strides=(1,))

    def __call__(self, starts: np.ndarray) -> np.ndarray:
        """Words at ``starts`` (increasing, as token indices give them)."""
        lim = self.n - 8
        if not len(starts) or starts[-1] <= lim:
            return self.words[starts]
        w = self.words[np.minimum(starts, lim)]
        for k in np.flatnonzero(starts > lim).tolist():
            w[k] = int.from_bytes(self.a[int(starts[k]):].tobytes(), "little")
        return w


def _other_numbers(f: "_File", starts, ends, where, vals, good) -> None:
    """The tokens :func:`short_decimals` left (longer numbers, exponents, midpoints, bad
    ones), through :func:`~tachyon2mi.numbers.floats_at`; ``vals``/``good`` at ``where``
    are updated."""
    v, ok = floats_at(f.text, f.a, starts, ends)
    vals[where] = v
    good[where] = ok


_HASH = np.random.default_rng(19).integers(1, 1 << 63, 3 * BODY_LEN, np.uint64) | np.uint64(1)


class _Bodies:
    """The distinct inline bodies seen so far: key hash -> (exact key bytes, the body's
    tokens).  A hash met again with other key bytes is a collision: those statements are
    not candidates (they stay tokens), so the hash never has to be trusted."""

    def __init__(self):
        self.known: Dict[int, Tuple[bytes, tuple]] = {}


class _File:
    """What every chunk reads (nothing here changes while the chunks are scanned, so
    chunks can be scanned on several threads): the text, its bytes, the comment spans."""

    def __init__(self, text: str, a: np.ndarray, comments: List[tuple]):
        self.text, self.a, self.n = text, a, len(a)
        self.win = _Window(a)
        # comment bodies are not tokens: their words are dropped after the boundary search
        self.c_lo = np.array([s for s, _ in comments], np.int64)
        self.c_hi = np.array([e for _, e in comments], np.int64)

    def space_from(self, i: int) -> int:
        """The first byte at or after ``i`` that is C whitespace (or the end)."""
        a, n = self.a, self.n
        while i < n and a[i] > 32:
            step = a[i:i + 4096] <= 32
            i = i + int(np.argmax(step)) if step.any() else i + len(step)
        return min(i, n)

    def bounds(self) -> List[int]:
        """Chunk edges: 0, then a space about every CHUNK bytes, then the end.  No token
        straddles an edge."""
        out, i = [0], CHUNK
        while i < self.n:
            i = self.space_from(i)
            if i >= self.n:
                break
            out.append(i)
            i += CHUNK
        out.append(self.n)
        return out

    def tokens(self, lo: int, hi: int) -> Tuple[np.ndarray, np.ndarray]:
        """Token starts and ends in a[lo:hi] (a[lo] and a[hi] spaces or edges), comment
        bodies left out."""
        st, en = _tokens(self.a, lo, hi)
        c_lo, c_hi = self.c_lo, self.c_hi
        if len(c_lo):
            k = np.searchsorted(c_lo, st, "right") - 1
            inside = (k >= 0) & (st > c_lo[np.maximum(k, 0)]) & (st < c_hi[np.maximum(k, 0)])
            if inside.any():
                st, en = st[~inside], en[~inside]
        return st, en

    def chunk(self, lo: int, hi: int) -> Optional[Tuple[int, List[_Part]]]:
        """(tokens starting in a[lo:hi], the candidates whose keyword is one of them), or
        None when the bytes hold a control byte.  The tokens are read on past ``hi``
        until every statement starting before it is complete (_OVERLAP tokens)."""
        if _control(self.a[lo:hi]):
            return None
        margin = _MARGIN
        while True:
            top = self.space_from(min(hi + margin, self.n))
            st, en = self.tokens(lo, top)
            own = int(np.searchsorted(st, hi)) if top > hi else len(st)
            if top >= self.n or len(st) - own >= _OVERLAP:
                break
            margin *= 4
        parts: List[_Part] = []
        _scan_chunk(self, st, en, own, parts)
        return own, parts


def _body_keys(f: _File, st, en, L, c, kind) -> Tuple[np.ndarray, tuple]:
    """(key hash of each body candidate of c, what :meth:`_Part.settle` checks): the key
    is the body's tokens exactly (case and spelling included), as the parser's body memo
    compares them."""
    t = c[:, None] + (kind.body_start + np.arange(BODY_LEN))[None, :]
    Lt = L[t]
    short = np.minimum(Lt, 8)
    mask = _BYTES[short]
    w1 = f.win(st[t].ravel()).reshape(t.shape) & mask
    w2 = f.win((st[t] + (Lt - short)).ravel()).reshape(t.shape) & mask
    # the same columns in every chunk, so that one body has one key in the whole file
    K = np.concatenate((w1, np.where(Lt > 8, w2, 0), Lt.astype(np.uint64)), axis=1)
    m = K * _HASH[:K.shape[1]]                          # mixed per column, summed
    m ^= m >> np.uint64(31)
    h = m.sum(axis=1, dtype=np.uint64)
    uh, first, inv = np.unique(h, return_index=True, return_inverse=True)
    inv = inv.ravel()
    keep = (K == K[first][inv]).all(axis=1)
    reps = [K[r].tobytes() for r in first.tolist()]
    spans = [(int(st[t[r, 0]]), int(en[t[r, -1]])) for r in first.tolist()]
    return h, (keep, uh.tolist(), inv, reps, spans)


class _Rows:
    """Token indices of candidate statements: an index array, or a *regular* run
    ``p0 + step*k`` (k < m), the usual case of a chunk of one kind's statements back to
    back.  :meth:`col` gives a field of every row: for a regular run a strided view of
    the token arrays, not a gather."""

    __slots__ = ("idx", "p0", "step", "m")

    def __init__(self, idx: Optional[np.ndarray], p0: int = 0, step: int = 0, m: int = 0):
        self.idx, self.p0, self.step, self.m = idx, p0, step, m

    @classmethod
    def of(cls, c: np.ndarray, step: int) -> "_Rows":
        """``c`` (increasing), as a regular run when its rows are ``step`` apart."""
        m = len(c)
        if m > 1 and int(c[-1]) - int(c[0]) == step * (m - 1) and \
                (c[1:] - c[:-1] == step).all():
            return cls(None, int(c[0]), step, m)
        return cls(c)

    def __len__(self) -> int:
        return self.m if self.idx is None else len(self.idx)

    def index(self) -> np.ndarray:
        if self.idx is None:
            return np.arange(self.p0, self.p0 + self.step * self.m, self.step, dtype=np.int64)
        return self.idx

    def col(self, arr: np.ndarray, off: int) -> np.ndarray:
        """``arr`` at token ``row + off`` of every row."""
        if self.idx is None:
            a = self.p0 + off
            return arr[a:a + self.step * self.m:self.step]
        return arr[self.idx + off]

    def cols(self, arr: np.ndarray, offs: np.ndarray) -> np.ndarray:
        """(rows, len(offs)) of ``arr`` at ``row + offs``."""
        if self.idx is None:
            blk = arr[self.p0:self.p0 + self.step * self.m].reshape(self.m, self.step)
            return np.take(blk, offs, axis=1)
        return arr[self.idx[:, None] + offs[None, :]]

    def keep(self, ok: np.ndarray) -> "_Rows":
        """The rows where ``ok``."""
        return self if ok.all() else _Rows(self.index()[ok])

    def within(self, n: int, stride: int) -> "_Rows":
        """The rows whose ``stride`` tokens end at or before token ``n``."""
        if self.idx is None:
            if not self.m or self.p0 + self.step * (self.m - 1) + stride <= n:
                return self
            return self.keep(self.index() + stride <= n)
        return _Rows(self.idx[self.idx + stride <= n])


def _scan_chunk(f: _File, st, en, limit, parts: List[_Part]) -> None:
    """Candidates among tokens st/en whose keyword is before index ``limit``."""
    a, win = f.a, f.win
    L = en - st
    n = len(st)
    shape = np.minimum(L[:limit], 15)
    shape <<= 8
    shape += np.take(a, st[:limit])          # take: a table lookup, faster than a[...]
    codes = np.take(_SHAPE_LUT, shape)
    cand = np.flatnonzero(codes >= 0)
    if not len(cand):
        return
    ccodes = codes[cand]
    kinds = np.unique(ccodes) if ccodes[0] != ccodes[-1] or not (ccodes == ccodes[0]).all() \
        else ccodes[:1]
    for code in kinds.tolist():
        c0 = cand if len(kinds) == 1 else cand[ccodes == code]
        kind = _KIND_LIST[code]
        s0 = st[c0]
        ok = (win(s0) & _BYTES[min(kind.length, 8)] & _FOLD) == np.uint64(kind.key[0])
        if kind.length > 8:
            ok &= (a[s0 + 8] & 0xDF) == kind.key[1]
        if not ok.all():
            c0 = c0[ok]
        rows = _Rows.of(c0, kind.stride).within(n, kind.stride)
        rows = _fields(win, st, L, rows, kind.fields)
        nf = len(kind.fields)                 # the body variant's fields start the same
        for k in (kind, _KIND_LIST[code + BODY_KINDS]):
            r = rows.within(n, k.stride)
            if len(r):
                part = _scan_kind(f, st, en, L, r, k, nf)
                if part is not None:
                    parts.append(part)


def _fields(win, st, L, rows: _Rows, fields) -> _Rows:
    """The rows whose field keywords are right."""
    for off, flen, fk, fk2 in fields:
        if not len(rows):
            break
        s = rows.col(st, off)
        ok = rows.col(L, off) == flen
        ok &= (win(s) & _BYTES[min(flen, 8)] & _FOLD) == np.uint64(fk)
        if fk2 is not None:
            ok &= (win(s + (flen - 8)) & _FOLD) == np.uint64(fk2)
        rows = rows.keep(ok)
    return rows


def _scan_kind(f: _File, st, en, L, rows: _Rows, kind, checked) -> Optional[_Part]:
    """Candidates of one kind among statements ``rows`` whose keyword and first
    ``checked`` fields are right."""
    a, win = f.a, f.win
    rows = _fields(win, st, L, rows, kind.fields[checked:])
    if not len(rows):
        return None
    if kind.body:
        c = rows.index()
        t = c + kind.body_start
        wt = win(st[t + BODY_WORD]) & _FOLD
        lw = L[t + BODY_WORD]
        ok = ((lw == 7) & ((wt & _BYTES[7]) == np.uint64(_PLASTIC))) | \
             ((lw == 5) & ((wt & _BYTES[5]) == np.uint64(_METAL)))
        last = t + BODY_LEN - 1
        ok &= (L[last] == 1) & (a[st[last]] == ord("0"))
        ok &= (L[t[:, None] + np.arange(BODY_LEN)] <= BODY_MAX_TOKEN).all(axis=1)
        rows = _Rows(c[ok])
    else:
        T = kind.layout.texture_offset                           # the name
        lt = rows.col(L, T)
        ok = lt <= 8
        ok &= ~((lt == 7) & ((win(rows.col(st, T)) & _BYTES[7] & _FOLD) == np.uint64(_TEXTURE)))
        rows = rows.keep(ok)
    if not len(rows):
        return None
    vals, good = short_decimals(win(rows.cols(st, kind.numbers).ravel()),
                                rows.cols(L, kind.numbers).ravel())
    bad = np.flatnonzero(~good)
    if len(bad):
        nt = (rows.index()[:, None] + kind.numbers[None, :]).ravel()
        _other_numbers(f, st[nt[bad]], en[nt[bad]], bad, vals, good)
        rows_ok = good.reshape(len(rows), -1).all(axis=1)
        vals = vals.reshape(len(rows), -1)[rows_ok]
        rows = rows.keep(rows_ok)
    else:
        vals = vals.reshape(len(rows), -1)
    if not len(rows):
        return None
    c = rows.index()
    if kind.body:
        keys, check = _body_keys(f, st, en, L, c, kind)
        bspan = np.stack([st[c], en[c + kind.stride - 1]], axis=1)
        return _Part(kind.code, c, np.ascontiguousarray(vals[:, :kind.width]), keys, None,
                     bspan, check)
    T = kind.layout.texture_offset
    uniq, inv = _unique(win(rows.col(st, T)) & _BYTES[rows.col(L, T)])
    return _Part(kind.code, c, np.ascontiguousarray(vals), inv, uniq,
                 np.stack([rows.col(st, 0), rows.col(en, T)], axis=1))


def _workers(nbytes: int) -> int:
    """Threads for the chunks of a file of ``nbytes``: THREADS if set; otherwise the CPUs
    this process may run on that the load average leaves idle, counting this one (at
    most MAX_THREADS).  One below THREAD_BYTES.  On a busy machine a second thread only
    waits for the GIL and the CPU: on 2 busy CPUs it cost 12 % more CPU time and no
    wall time (docs/parsing.md)."""
    if nbytes < THREAD_BYTES:
        return 1
    if THREADS is not None:
        return max(int(THREADS), 1)
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    try:
        idle = cpus + 1 - os.getloadavg()[0]      # this process is part of the load
    except (AttributeError, OSError):
        idle = cpus
    return max(min(int(idle), cpus, MAX_THREADS), 1)


def scan(text: str, comments: List[tuple], held: Optional[list] = None
         ) -> Optional[Tuple[List, BulkIndex]]:
    """``(tokens, index)`` for an ASCII text, or None when it has no candidates or
    cannot be scanned.  ``tokens`` is the lexer's token list with ``None`` inside
    segments; ``comments`` the lexer's comment spans; ``held``: ``[the text's bytes]``
    (any buffer) if the caller has them, emptied here so that they are freed after the
    scan."""
    data = held.pop() if held else None
    if data is None or len(data) != len(text):
        data = text.encode("ascii")
    a = np.frombuffer(data, np.uint8)
    if len(a) < 8:
        return None
    f = _File(text, a, comments)
    edges = f.bounds()
    ranges = list(zip(edges[:-1], edges[1:]))
    got = _Collected(text, len(ranges))
    # the first chunks on this thread, until one has a candidate: a file without any
    # in its first GIVE_UP chunks is not a bulk file, and costs no more than that
    done = 0
    while done < len(ranges):
        if done == GIVE_UP:
            return None
        r = f.chunk(*ranges[done])
        if r is None:
            return None
        got.add(r, done)
        done += 1
        if r[1]:
            break
    rest = ranges[done:]
    los, his = [lo for lo, _ in rest], [hi for _, hi in rest]
    workers = min(_workers(len(a)), len(rest))
    pool = None
    if workers <= 1:
        results = map(f.chunk, los, his)
    else:
        # numpy releases the GIL inside its array operations: the chunks' own work runs
        # in parallel; the results are taken in file order, so nothing else changes
        pool = ThreadPoolExecutor(workers, thread_name_prefix="tachyon2mi-scan")
        results = pool.map(f.chunk, los, his)
    try:
        for k, r in enumerate(results, done):
            if r is None:
                return None
            got.add(r, k)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    del f, a, data, results          # the bytes are not needed for assembling
    return _assemble(text, comments, got)


class _Store:
    """One kind's candidates over all chunks: (pos, vals, name, bspan) copied in as the
    chunks come, into arrays of the estimated final size (grown by half when short).
    Each chunk's own arrays are then freed at once, and their memory serves the next
    chunk: numpy maps arrays of 4 MiB or more in 2 MiB pages, while 108 chunks' arrays
    kept until the end took 16,000 faults of 4 KiB (~2 µs each) and a second copy."""

    def __init__(self):
        self.n = 0
        self.cols: List[np.ndarray] = []

    def add(self, part: "_Part", base: int, name: np.ndarray, expect: int) -> None:
        new = (part.pos, part.vals, name, part.bspan)
        m = len(part.pos)
        if not self.cols or self.n + m > len(self.cols[0]):
            cap = max(expect, self.n + m, int(1.5 * len(self.cols[0])) if self.cols else 0)
            grown = [np.empty((cap,) + c.shape[1:], c.dtype) for c in new]
            for g, c in zip(grown, self.cols):
                g[:self.n] = c[:self.n]
            self.cols = grown
        pos, vals, nm, bspan = self.cols
        a, b = self.n, self.n + m
        np.add(part.pos, base, out=pos[a:b])
        vals[a:b] = part.vals
        nm[a:b] = name
        bspan[a:b] = part.bspan
        self.n = b

    def arrays(self) -> Tuple[np.ndarray, ...]:
        return tuple(c[:self.n] for c in self.cols)


class _Collected:
    """The chunks' candidates, taken in file order: each chunk's parts settled (inline
    bodies), their token indices made the file's, their names numbered as first met in
    the file (renumbered in sorted order at the end), and copied into one store per
    kind."""

    def __init__(self, text: str, chunks: int):
        self.text, self.chunks = text, chunks
        self.bodies = _Bodies()
        self.stores: List[Optional[_Store]] = [None] * len(_KIND_LIST)
        self.names: Dict[int, int] = {}              # name key -> number, first met first
        self.ntok = 0

    def add(self, r: Tuple[int, List["_Part"]], k: int) -> None:
        """The result of chunk ``k`` (of ``chunks``)."""
        own, parts = r
        for p in parts:
            p.settle(self.text, self.bodies)
            if p.code < BODY_KINDS:
                ids = np.array([self.names.setdefault(u, len(self.names))
                                for u in p.uniq.tolist()], np.int64)
                name = ids[p.name]
            else:
                name = p.name
            store = self.stores[p.code]
            if store is None:
                store = self.stores[p.code] = _Store()
            # the final size if the other chunks hold as many
            store.add(p, self.ntok, name, len(p.pos) * (self.chunks - k) * 9 // 8 + 16)
        self.ntok += own

    def sorted_names(self) -> np.ndarray:
        """The name keys in sorted order; the named kinds' name numbers are renumbered
        to index them (np.unique's order, as a one-pass scan numbers them)."""
        keys = np.array(list(self.names), np.uint64)
        order = np.argsort(keys, kind="stable")
        if (order != np.arange(len(order))).any():
            rank = np.empty(len(order), np.int64)
            rank[order] = np.arange(len(order))
            for code in range(BODY_KINDS):
                st = self.stores[code]
                if st is not None:
                    st.cols[2][:st.n] = rank[st.cols[2][:st.n]]
        return keys[order]


def _assemble(text, comments, got: _Collected) -> Optional[Tuple[List, BulkIndex]]:
    ntok, bodies = got.ntok, got.bodies
    uniq_names = got.sorted_names()
    pos, kind, row, keys, spans, values = [], [], [], [], [], []
    for store, k in zip(got.stores, _KIND_LIST):
        if store is None:
            values.append(np.zeros((0, k.width)))
            continue
        p, v, nm, sp = store.arrays()
        pos.append(p)
        kind.append(np.full(len(p), k.code, np.uint8))
        row.append(np.arange(len(p), dtype=np.int64))
        keys.append(nm.astype(np.uint64, copy=False))
        spans.append(sp)
        values.append(v)
    del got
    if not pos:
        return None
    if len(pos) == 1:                 # one kind: already in file order
        pos, kind, row, keys, spans = pos[0], kind[0], row[0], keys[0], spans[0]
    else:
        pos, kind, row = np.concatenate(pos), np.concatenate(kind), np.concatenate(row)
        keys, spans = np.concatenate(keys), np.concatenate(spans)
        order = np.argsort(pos, kind="stable")
        pos, kind, row, keys, spans = (pos[order], kind[order], row[order], keys[order],
                                       spans[order])
    is_body = kind >= BODY_KINDS
    names: List[str] = []
    body_tokens: List[tuple] = []
    if is_body.any():
        name = np.zeros(len(pos), np.int64)
        sel = np.flatnonzero(~is_body)
        name[sel] = keys[sel]
        sel = np.flatnonzero(is_body)
        uniq, ids = _unique(keys[sel])
        name[sel] = ids
        body_tokens = [bodies.known[int(u)][1] for u in uniq.tolist()]
    else:
        name = keys.view(np.int64)
    if (~is_body).any():
        names = [int(u).to_bytes(8, "little").rstrip(b"\0").decode("ascii")
                 for u in uniq_names.tolist()]
    keep = np.ones(len(pos), bool)
    refused = [j for j, s in enumerate(names) if s.upper() == "TEXTURE" or s == "#"]
    if refused:                       # an inline texture or a comment: not a candidate
        keep &= is_body | ~np.isin(name, refused)
    if is_body.any():
        # the first statement with each body is read by the statement readers, which
        # remember the body (TextureReader.inline_texture); the others take that texture
        sel = np.flatnonzero(is_body)
        _, first = np.unique(name[sel], return_index=True)
        keep[sel[first]] = False
    if not keep.all():
        pos, kind, row, name, spans, is_body = (x[keep] for x in
                                                (pos, kind, row, name, spans, is_body))
        if not len(pos):
            return None
    stride = np.array([k.stride for k in _KIND_LIST], np.int64)[kind]
    linked = np.zeros(len(pos), bool)
    linked[:-1] = pos[:-1] + stride[:-1] == pos[1:]
    ends = np.flatnonzero(~linked)                     # last candidate of each segment
    size = np.diff(ends, prepend=-1)
    if (size < MIN_SEGMENT).any():                     # whole segments go: links stay right
        keep = np.repeat(size >= MIN_SEGMENT, size)
        pos, kind, row, name, spans, stride, linked = (
            x[keep] for x in (pos, kind, row, name, spans, stride, linked))
        if not len(pos):
            return None
    index = BulkIndex(pos, kind, row, name.astype(np.int32), names, values, linked,
                      body_tokens)
    tokens = token_list(text, comments, ntok, pos, stride, spans, linked)
    if tokens is None:
        return None
    return tokens, index


_MIX = [np.uint64(m) for m in (0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9)]


def _unique(keys: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """np.unique(keys, return_inverse=True), fast when a sample holds every distinct key
    (a file uses a few texture names many times): the sample's keys are told apart by 7
    bits of a multiplicative hash, looked up in a table of 128, and every key is checked
    against the one it found (a key the sample missed fails that check)."""
    uniq = np.unique(keys[:: max(len(keys) // 64, 1)])
    if len(uniq) <= 32:
        for mix in _MIX:
            bucket = (uniq * mix) >> np.uint64(57)
            if len(np.unique(bucket)) < len(uniq):
                continue                      # two sample keys share a slot: next mix
            table = np.zeros(128, np.intp)
            table[bucket] = np.arange(len(uniq))
            inv = table[(keys * mix) >> np.uint64(57)]
            if (uniq[inv] == keys).all():
                return uniq, inv
            break
    inv = np.searchsorted(uniq, keys)
    inv[inv == len(uniq)] = 0
    if (uniq[inv] == keys).all():
        return uniq, inv
    uniq, inv = np.unique(keys, return_inverse=True)
    return uniq, inv.ravel()
