"""Fast whitespace-separated numeric text tables: parsing, formatting, atomic writes.

Public API
----------
:func:`parse_table` (path, maxcols) -> :class:`ParsedTable`
    Parse a numeric text file in blocks; memory is the table of data rows found plus one
    block buffer, whatever the file's size or number of blank lines.
:func:`format_table` (data, fmt) -> bytes
    ``printf``-identical text of the rows of ``data``; :func:`format_chunks` (columns, fmt)
    the same text as a stream of blocks.
:func:`write_columns`, :func:`write_table`, :func:`write_blocks`
    Format and write a table atomically (``CHUNK`` rows at a time).
:func:`atomic_write` (path)
    A binary file handle whose content replaces ``path`` only if the ``with`` block succeeds;
    :func:`atomic_write_text` (path, text) writes a string that way.
:func:`quote` (text)
    A bad field as error messages show it: ``repr`` of at most ``QUOTE_CHARS`` characters.
``CHUNK``
    Rows formatted per block by the writers.

Parsing
-------
The parser reads the file in blocks of whole lines (``BLOCK`` bytes) and returns the
numbers, the per-line field count and the 1-based line number of each data row, or the
first field that is not a number. Blank lines and lines starting with ``#`` or ``%``
are skipped (they still count as lines); a ``#`` after a field starts a trailing comment.
Fields are separated by spaces, tabs or commas; ``\\r\\n`` line ends are accepted. A line
longer than ``MAX_LINE`` bytes stops the parse (``ParsedTable.problem``): a file without
line ends (e.g. a sparse file of NUL bytes) fails after one block, not after reading it all.
A file that does not end in a line end and whose last field is shorter than the same field
on the row before is flagged (``ParsedTable.truncated_line``): a row cut inside its last
number. Numbers agree with ``float(text)`` within 1 ulp, and exactly (one correctly rounded
operation) when their digits form an integer below 2^53 and the decimal exponent is
within +-22, which covers ``%.6f``, ``%.12e`` and the like.

Formatting
----------
The formatter writes ``%.Nf`` (N <= 17), ``%.Ne`` (N <= 14) and ``%d`` fields like C's
``printf`` and Python's ``%`` operator: round-half-even on the exact binary value. The
scaling by a power of ten is exact (Dekker's error-free product, or an exact remainder
for a division); only ``%e`` of values beyond 1e-11 .. 1e35 scales by a double-double
power, off only for a value within ~1e-30 (relative) of a rounding tie.

Atomic writes
-------------
:func:`atomic_write` guarantees a writer never leaves a half-written file and never
destroys an existing good one: it writes a temporary file in the same folder, fsyncs
it and renames it over the target.
"""
from __future__ import annotations

import contextlib
import os
import re
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np
from fusion.jitcache import njit

from fusion.errors import InputError

__all__ = ["ParsedTable", "parse_table", "format_table", "format_chunks", "format_blocks", "write_columns", "write_table",
           "write_blocks", "atomic_write", "atomic_write_text", "quote", "CHUNK", "BLOCK", "MAX_LINE", "QUOTE_CHARS"]

# --- double-double powers of ten, 10^k = HI[k + _P0] + LO[k + _P0] ----------------------
_P0 = 350


def _pow10_table():
    hi = np.zeros(2 * _P0 + 1)
    lo = np.zeros(2 * _P0 + 1)
    for k in range(-_P0, _P0 + 1):
        exact = Fraction(10) ** k
        if k > 308:
            hi[k + _P0] = np.inf
            continue
        h = float(exact)
        hi[k + _P0] = h
        if h != 0.0:
            lo[k + _P0] = float(exact - Fraction(h))
    return hi, lo


POW10_HI, POW10_LO = _pow10_table()

# --- parsing --------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _is_sep(c):
    return c == 32 or c == 9 or c == 13 or c == 44  # space, tab, \r, comma


@njit(cache=True, inline="always")
def _split(a):
    c = 134217729.0 * a  # 2^27 + 1, Veltkamp splitting
    hi = c - (c - a)
    return hi, a - hi


@njit(cache=True, inline="always")
def _two_prod(a, b):
    """p, e with p = fl(a*b) and p + e == a*b exactly (Dekker)."""
    p = a * b
    a1, a2 = _split(a)
    b1, b2 = _split(b)
    e = ((a1 * b1 - p) + a1 * b2 + a2 * b1) + a2 * b2
    return p, e


@njit(cache=True, inline="always")
def _lower(c):
    return c | 32 if 65 <= c <= 90 else c


@njit(cache=True)
def _match_word(buf, i, n, word):
    """Length of the case-insensitive match of ``word`` (uint8) at i, or 0."""
    m = len(word)
    if i + m > n:
        return 0
    for j in range(m):
        if _lower(buf[i + j]) != word[j]:
            return 0
    return m


_W_NAN = np.frombuffer(b"nan", np.uint8).copy()
_W_INF = np.frombuffer(b"inf", np.uint8).copy()
_W_INFINITY = np.frombuffer(b"infinity", np.uint8).copy()


@njit(cache=True)
def _parse_number(buf, i, n, p_hi, p_lo, w_nan, w_inf, w_infinity):
    """Parse one number starting at ``buf[i]``; returns (value, next index, ok).

    The careful path: any digit count, nan/inf, subnormal and huge values.
    """
    neg = False
    c = buf[i]
    if c == 45 or c == 43:  # - +
        neg = c == 45
        i += 1
        if i >= n:
            return 0.0, i, False
    mant = np.int64(0)
    nd = 0          # significant digits kept in mant
    dexp = 0        # value = mant * 10**dexp
    ndig = 0        # digits seen (any)
    while i < n and 48 <= buf[i] <= 57:
        d = buf[i] - 48
        if nd < 18:
            mant = mant * 10 + d
            if mant != 0:
                nd += 1
        else:
            dexp += 1
        ndig += 1
        i += 1
    if i < n and buf[i] == 46:  # '.'
        i += 1
        while i < n and 48 <= buf[i] <= 57:
            d = buf[i] - 48
            if nd < 18:
                mant = mant * 10 + d
                dexp -= 1
                if mant != 0:
                    nd += 1
            ndig += 1
            i += 1
    if ndig == 0:
        # nan / inf / infinity
        m = _match_word(buf, i, n, w_infinity)
        if m == 0:
            m = _match_word(buf, i, n, w_inf)
        if m > 0:
            v = np.inf
        else:
            m = _match_word(buf, i, n, w_nan)
            if m == 0:
                return 0.0, i, False
            v = np.nan
        i += m
        if i < n and not (_is_sep(buf[i]) or buf[i] == 10 or buf[i] == 35):
            return 0.0, i, False
        return -v if neg else v, i, True
    if i < n and (buf[i] == 101 or buf[i] == 69):  # e E
        i += 1
        eneg = False
        if i < n and (buf[i] == 45 or buf[i] == 43):
            eneg = buf[i] == 45
            i += 1
        ne = 0
        e = 0
        while i < n and 48 <= buf[i] <= 57:
            if e < 100000:
                e = e * 10 + (buf[i] - 48)
            ne += 1
            i += 1
        if ne == 0:
            return 0.0, i, False
        dexp += -e if eneg else e
    if i < n and not (_is_sep(buf[i]) or buf[i] == 10 or buf[i] == 35):
        return 0.0, i, False
    if mant == 0:
        v = 0.0
    elif mant < 9007199254740992 and -22 <= dexp <= 22:
        # exact operands: one correctly rounded operation
        if dexp >= 0:
            v = float(mant) * p_hi[dexp + 350]
        else:
            v = float(mant) / p_hi[-dexp + 350]
    elif dexp > 330:
        v = np.inf
    elif dexp < -345:
        v = 0.0
    else:
        mh = float(mant)
        ml = float(mant - np.int64(mh))
        while dexp < -300:           # stay clear of subnormal powers
            mh /= 1e22
            ml /= 1e22
            dexp += 22
        while dexp > 290:            # and of overflow in the splitting
            mh *= 1e22
            ml *= 1e22
            dexp -= 22
        ph = p_hi[dexp + 350]
        pl = p_lo[dexp + 350]
        p, e = _two_prod(mh, ph)
        v = p + (e + (mh * pl + ml * ph)) if np.isfinite(p) else p
    return -v if neg else v, i, True


@njit(cache=True, inline="always")
def _is_end(c):
    return c == 32 or c == 10 or c == 9 or c == 13 or c == 44 or c == 35


@njit(cache=True, inline="always")
def _fast_number(buf, i, n, p_hi, p_lo):
    """The common case: at most 18 digits whose integer is below 2^53; one correctly
    rounded operation when the decimal exponent is within +-22. Returns (value, next
    index, ok); not ok means "use :func:`_parse_number`"."""
    neg = False
    c = buf[i]
    if c == 45:
        neg = True
        i += 1
    elif c == 43:
        i += 1
    m = np.int64(0)
    nd = 0
    dexp = 0
    while i < n:
        d = np.int64(buf[i]) - 48
        if d < 0 or d > 9:
            break
        m = m * 10 + d
        nd += 1
        i += 1
    if i < n and buf[i] == 46:
        i += 1
        while i < n:
            d = np.int64(buf[i]) - 48
            if d < 0 or d > 9:
                break
            m = m * 10 + d
            nd += 1
            dexp -= 1
            i += 1
    if nd == 0 or nd > 18:
        return 0.0, i, False
    if i < n and (buf[i] == 101 or buf[i] == 69):
        i += 1
        eneg = False
        if i < n and buf[i] == 45:
            eneg = True
            i += 1
        elif i < n and buf[i] == 43:
            i += 1
        e = 0
        ne = 0
        while i < n:
            d = np.int64(buf[i]) - 48
            if d < 0 or d > 9:
                break
            e = e * 10 + d
            ne += 1
            i += 1
        if ne == 0 or ne > 3:
            return 0.0, i, False
        dexp += -e if eneg else e
    if i < n and not _is_end(buf[i]):
        return 0.0, i, False
    if m >= 9007199254740992 or dexp < -300 or dexp > 290:
        return 0.0, i, False
    if 0 <= dexp <= 22:
        v = float(m) * p_hi[dexp + 350]
    elif -22 <= dexp < 0:
        v = float(m) / p_hi[350 - dexp]
    else:  # m exact, 10^dexp as a double-double: error well below 1 ulp
        mf = float(m)
        p, e = _two_prod(mf, p_hi[dexp + 350])
        v = p + (e + mf * p_lo[dexp + 350])
    return -v if neg else v, i, True


@njit(cache=True)
def _parse_into(buf, i, out, ncol, lineno, row, line, p_hi, p_lo, w_nan, w_inf, w_infinity):
    """Parse the lines of ``buf`` from index i into rows ``row``... of out/ncol/lineno,
    ``line`` lines being before ``buf``. Returns (rows, lines, bad line, bad field, bad
    index); bad line 0 if every field was a number, -1 if ``out`` is full before the data
    line starting at the returned index (grow the table and call again from there).

    With ``w_nan`` None (the first call of :func:`parse_table`) a field that
    :func:`_fast_number` does not take stops the parse with bad field -1: numba prunes the
    careful path :func:`_parse_number` from that specialisation, so it compiles only for a
    file that needs it (nan / inf words, more than 18 digits, extreme exponents, or a field
    that is not a number), which ``parse_table`` then parses again with the word arrays."""
    n = len(buf)
    maxcols = out.shape[1]
    cap = out.shape[0]
    while i < n:
        line += 1
        while i < n and _is_sep(buf[i]):
            i += 1
        if i >= n:
            break
        c = buf[i]
        if c == 10:
            i += 1
            continue
        if c == 35 or c == 37:  # '#' or '%': comment / header line
            while i < n and buf[i] != 10:
                i += 1
            i += 1
            continue
        if row >= cap:
            return row, line - 1, -1, 0, i
        k = 0
        while True:
            v, j, ok = _fast_number(buf, i, n, p_hi, p_lo)
            if not ok:
                if w_nan is None:   # pruned when compiled: this specialisation has no careful path
                    return row, line, line, -1, i
                v, j, ok = _parse_number(buf, i, n, p_hi, p_lo, w_nan, w_inf, w_infinity)
                if not ok:
                    return row, line, line, k + 1, i
            if k < maxcols:
                out[row, k] = v
            k += 1
            i = j
            while i < n and _is_sep(buf[i]):
                i += 1
            if i >= n or buf[i] == 10:
                break
            if buf[i] == 35:  # trailing comment
                while i < n and buf[i] != 10:
                    i += 1
                break
        for kk in range(k, maxcols):
            out[row, kk] = np.nan
        ncol[row] = k
        lineno[row] = line
        row += 1
        i += 1
    return row, line, 0, 0, 0


QUOTE_CHARS = 60           #: longest quotation of a file's text in an error message
BLOCK = 1 << 23            #: bytes read and parsed at a time
MAX_LINE = BLOCK           #: longest accepted line [bytes]: one block


def quote(text: str, limit: int = QUOTE_CHARS, more: bool = False) -> str:
    """``repr(text)`` in at most ``limit`` characters (cut and followed by ``...`` when
    longer, or when ``more``), so an error message stays one short line whatever the file
    holds (1 MB of NUL bytes, a binary file)."""
    r = repr(text)
    if len(r) <= limit and not more:
        return r
    n = min(len(text), limit)
    while n > 0 and len(repr(text[:n])) > limit - 3:
        n -= 1
    return repr(text[:n]) + "..."


class ParsedTable:
    """Result of :func:`parse_table`.

    Attributes
    ----------
    values : (R, maxcols) numbers of the R data rows; missing fields are NaN.
    ncols : (R,) number of fields found on each row (may exceed ``maxcols``).
    lines : (R,) 1-based line number of each row.
    bad_line, bad_field, bad_text : first field that is not a number (``bad_line`` 0 if none,
        ``bad_field`` 0 for a problem of the whole line, e.g. one longer than ``MAX_LINE``);
        rows from that line on are not parsed.
    problem : the message for ``bad_line`` ("" if none), quoting at most ``QUOTE_CHARS``
        characters of the file.
    truncated_line : line number of a last row that seems cut inside its last number (no
        line end at the end of the file and a shorter last field than the row before), or 0.
    """

    def __init__(self, values, ncols, lines, bad_line, bad_field, bad_text, problem="", truncated_line=0):
        self.values, self.ncols, self.lines = values, ncols, lines
        self.bad_line, self.bad_field, self.bad_text = bad_line, bad_field, bad_text
        self.problem = problem or (f"field {bad_field} is not a number: {quote(bad_text)}" if bad_line else "")
        self.truncated_line = truncated_line

    def __len__(self):
        return len(self.lines)


def _fill(f, buf, start):
    """Read into buf[start:] until it is full or the file ends; returns the end index."""
    view = memoryview(buf)
    end = start
    while end < len(buf):
        got = f.readinto(view[end:])
        if not got:
            break
        end += got
    return end


class _Rows:
    """The growing output table (capacity doubles: memory ~ the data rows present)."""

    def __init__(self, maxcols):
        self.out = np.empty((1024, maxcols))
        self.ncol = np.empty(1024, np.int32)
        self.lineno = np.empty(1024, np.int64)

    def grow(self):
        """Double the capacity, keeping the rows."""
        cap = 2 * len(self.lineno)
        for name in ("out", "ncol", "lineno"):
            a = getattr(self, name)
            b = np.empty((cap,) + a.shape[1:], a.dtype)
            b[:len(a)] = a
            setattr(self, name, b)


def _last_field_cut(chunk) -> bool:
    """True if the last line of ``chunk`` (which has no line end) has the field count of the
    data line before it and a shorter last field: a row cut inside its last number."""
    text = bytes(chunk).decode("utf-8", "replace").replace(",", " ")
    rows = [ln.split("#", 1)[0].split() for ln in text.splitlines()[-50:]]
    rows = [r for r in rows if r and r[0][0] not in "%"]
    if len(rows) < 2:
        return False
    last, prev = rows[-1], rows[-2]
    return len(last) == len(prev) and len(last[-1]) < len(prev[-1])


def parse_table(path, maxcols: int, header: bool = False) -> ParsedTable:
    """Parse a whitespace-separated numeric text file (see the module docstring).

    ``path`` is a file name or a binary file object with ``readinto`` (e.g.
    ``io.BytesIO(data)`` for a zip member already in memory). ``header``: a first line
    starting with a letter is a line of column names, skipped.

    The file is read once, ``BLOCK`` bytes at a time; whole lines of each block are parsed
    into a table that grows with the data rows found (blank and comment lines cost nothing),
    so memory is the table plus one block buffer. The parse stops at the first field that is
    not a number and at a line longer than ``MAX_LINE``.
    """
    buf = np.empty(BLOCK, np.uint8)
    rows = _Rows(maxcols)
    row = line = bad_line = bad_field = 0
    text = problem = ""
    truncated = 0
    src = contextlib.nullcontext(path) if hasattr(path, "readinto") else open(path, "rb", buffering=0)
    with src as f:
        keep, first = 0, True
        while True:
            end = _fill(f, buf, keep)
            eof = end < len(buf)
            cut = end
            overlong = False
            if not eof:   # parse whole lines only; carry the partial last one
                tail = 1 << 16
                while True:
                    nl = np.flatnonzero(buf[max(keep, end - tail):end] == 10)
                    if len(nl) or end - tail <= keep:
                        break
                    tail *= 8
                if len(nl):
                    cut = max(keep, end - tail) + int(nl[-1]) + 1
                else:              # a line longer than a block (MAX_LINE): parse it as it is, then stop
                    overlong = True
            i0 = 0
            if first and cut >= 3 and buf[0] == 0xEF and buf[1] == 0xBB and buf[2] == 0xBF:  # UTF-8 BOM
                i0 = 3
            if first and header and cut > i0 and chr(buf[i0]).isalpha():    # a line of column names
                i0 = int(np.flatnonzero(buf[i0:cut] == 10)[0]) + i0 + 1 if np.any(buf[i0:cut] == 10) else cut
                line = 1
            first = False
            chunk = buf[:cut]
            row0, line0 = row, line
            pos, words = i0, (None, None, None)
            while True:   # the kernel stops when the table is full: grow it, go on from there
                row, line, bad_line, bad_field, pos = _parse_into(chunk, pos, rows.out, rows.ncol, rows.lineno, row,
                                                                  line, POW10_HI, POW10_LO, *words)
                if bad_line == -1:
                    rows.grow()
                elif bad_field == -1 and words[0] is None:   # a field the fast path does not take:
                    row, line, pos = row0, line0, i0          # the block again, careful path on
                    words = (_W_NAN, _W_INF, _W_INFINITY)
                else:
                    break
            if bad_line:
                stop = pos
                while stop < cut and stop - pos <= QUOTE_CHARS and chunk[stop] not in b" \t\r\n,":
                    stop += 1
                text = bytes(chunk[pos:stop]).decode("utf-8", "replace")
                more = stop < cut and chunk[stop] not in b" \t\r\n,"
                problem = f"field {bad_field} is not a number: {quote(text, more=more)}"
                break
            if overlong:
                bad_line, bad_field = line, 0
                problem = f"no line end in {MAX_LINE >> 20} MiB: not a text table of numbers"
                break
            if eof:
                if cut and chunk[cut - 1] != 10 and row >= 2 and _last_field_cut(chunk[max(0, cut - 8192):cut]):
                    truncated = int(rows.lineno[row - 1])
                break
            keep = end - cut
            buf[:keep] = buf[cut:end]
    return ParsedTable(rows.out[:row], rows.ncol[:row], rows.lineno[:row], int(bad_line), int(bad_field), text,
                       problem, truncated)


# --- formatting -----------------------------------------------------------------------
_F, _E, _D = 0, 1, 2
_CHUNK = 1 << 16
CHUNK = _CHUNK   #: rows formatted per block by the writers
_SPEC = re.compile(r"%(?:\.(\d+))?([fe])|%d")


@njit(cache=True, inline="always")
def _round_scaled(x, ph, pl):
    """round-half-even(x * (ph + pl)) for x >= 0 and a product below 2^52, as uint64."""
    p, e = _two_prod(x, ph)
    e += x * pl
    r = np.floor(p)
    d = ((p - r) - 0.5) + e    # exact fraction minus one half, sign exact
    u = np.uint64(r)
    if d > 0.0 or (d == 0.0 and (u & np.uint64(1)) == 1):
        u += np.uint64(1)
    return u


@njit(cache=True, inline="always")
def _round_div(x, D):
    """round-half-even(x / D) for x >= 0, D an exact power of ten, quotient below 2^52."""
    r = np.floor(x / D)
    P, E = _two_prod(r, D)
    rem = (x - P) - E          # x - r*D, exact: P is within a factor 2 of x
    if rem < 0.0:
        r -= 1.0
        rem += D
    elif rem >= D:
        r += 1.0
        rem -= D
    u = np.uint64(r)
    half = 0.5 * D
    if rem > half or (rem == half and (u & np.uint64(1)) == 1):
        u += np.uint64(1)
    return u


@njit(cache=True, inline="always")
def _put_uint(out, pos, v, width):
    """Write v (uint64) zero-padded to ``width`` digits (at least its own length)."""
    nd = 1
    t = v
    ten = np.uint64(10)
    while t >= ten:
        t //= ten
        nd += 1
    if nd < width:
        nd = width
    for j in range(nd - 1, -1, -1):
        out[pos + j] = np.uint8(48 + v % ten)
        v //= ten
    return pos + nd


@njit(cache=True)
def _put_word(out, pos, neg, word):
    if neg:
        out[pos] = 45
        pos += 1
    for c in word:
        out[pos] = c
        pos += 1
    return pos


@njit(cache=True, nogil=True)
def _format_rows(cols, r0, r1, kinds, precs, p_hi, p_lo, w_nan, w_inf, out):
    """Format rows r0:r1 of the columns ``cols`` (C, N) into ``out``.

    Returns (bytes written, rows done): it stops before a row holding a value the fast
    path does not handle (beyond +-4e15 scaled for %f, outside 1e-280..1e280 for %e).
    """
    pos = 0
    ncol = cols.shape[0]
    scales = np.empty(ncol, np.uint64)
    for c in range(ncol):
        scales[c] = np.uint64(10) ** np.uint64(precs[c])
    for r in range(r0, r1):
        row_start = pos
        for c in range(ncol):
            if c > 0:
                out[pos] = 32
                pos += 1
            x = cols[c, r]
            kind = kinds[c]
            prec = precs[c]
            scale = scales[c]
            neg = np.signbit(x)
            ax = abs(x)
            if kind == 2:  # %d truncates like Python's '%d' % float
                if not ax < 9.2e18:
                    return row_start, r
                iv = np.uint64(ax)
                if neg and iv != 0:
                    out[pos] = 45
                    pos += 1
                pos = _put_uint(out, pos, iv, 1)
                continue
            if np.isnan(x):
                pos = _put_word(out, pos, False, w_nan)
                continue
            if np.isinf(x):
                pos = _put_word(out, pos, neg, w_inf)
                continue
            if neg:
                out[pos] = 45
                pos += 1
            if kind == 0:  # %.Nf
                if ax * p_hi[prec + 350] >= 4.0e15:
                    return row_start, r
                rv = _round_scaled(ax, p_hi[prec + 350], p_lo[prec + 350])
                pos = _put_uint(out, pos, rv // scale, 1)
                if prec > 0:
                    out[pos] = 46
                    pos += 1
                    pos = _put_uint(out, pos, rv % scale, prec)
                continue
            # %.Ne
            k = 0
            rv = np.uint64(0)
            if ax != 0.0:
                if not (1e-280 < ax < 1e280):
                    return row_start, r
                k = int(np.floor(np.log10(ax)))
                for _ in range(3):
                    sc = prec - k
                    if -22 <= sc < 0:
                        rv = _round_div(ax, p_hi[350 - sc])
                    else:
                        rv = _round_scaled(ax, p_hi[sc + 350], p_lo[sc + 350])
                    if rv >= np.uint64(10) * scale:
                        k += 1
                    elif rv < scale:
                        k -= 1
                    else:
                        break
            pos = _put_uint(out, pos, rv // scale, 1)
            if prec > 0:
                out[pos] = 46
                pos += 1
                pos = _put_uint(out, pos, rv % scale, prec)
            out[pos] = 101
            pos += 1
            out[pos] = 45 if k < 0 else 43
            pos += 1
            pos = _put_uint(out, pos, np.uint64(abs(k)), 2)
        out[pos] = 10
        pos += 1
    return pos, r1


def _parse_fmt(fmt: str, ncols: int):
    specs = fmt.split()
    if len(specs) != ncols:
        raise ValueError(f"format {fmt!r} has {len(specs)} fields for {ncols} columns")
    kinds, precs = [], []
    for s in specs:
        m = _SPEC.fullmatch(s)
        if not m:
            raise ValueError(f"unsupported format field {s!r} (use %d, %.Nf or %.Ne)")
        kind = {"f": _F, "e": _E, None: _D}[m.group(2)]
        prec = int(m.group(1)) if m.group(1) is not None else 6
        if prec > (14 if kind == _E else 17):
            raise ValueError(f"precision {prec} too large in {s!r} (at most %.17f, %.14e)")
        kinds.append(kind)
        precs.append(prec)
    return np.array(kinds, np.int64), np.array(precs, np.int64), " ".join(specs)


def format_table(data, fmt: str) -> bytes:
    """Rows of ``data`` (N, C) as text, fields per ``fmt`` like ``"%d %.6f %.12e"``.

    Identical to ``"".join(fmt % tuple(row) + "\\n" for row in data)``.
    """
    return b"".join(bytes(c) for c in format_chunks(np.asarray(data, float).T, fmt))


def _column_blocks(columns):
    """(number of columns, iterator of (C, m) float64 blocks of at most ``_CHUNK`` rows).

    A sequence of equally long 1-D arrays is converted block by block, so no (C, N) copy
    of the whole table is ever made.
    """
    if not isinstance(columns, np.ndarray) and len(columns):
        cols = [np.asarray(c) for c in columns]
        n = len(cols[0]) if cols[0].ndim == 1 else -1
        if all(c.ndim == 1 and len(c) == n for c in cols):
            def gen():
                for a in range(0, n, _CHUNK):
                    blk = np.empty((len(cols), min(_CHUNK, n - a)))
                    for k, c in enumerate(cols):
                        blk[k] = c[a:a + _CHUNK]
                    yield blk
            return len(cols), gen()
    arr = np.asarray(columns, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError("columns must form a 2-D array (C, N)")
    return arr.shape[0], (arr[:, a:a + _CHUNK] for a in range(0, arr.shape[1], _CHUNK))


def format_chunks(columns, fmt):
    """Yield the text (bytes-like, valid until the next item) of the rows of ``columns``
    (C, N, or a sequence of C 1-D arrays), ``CHUNK`` rows at a time: the streaming form of
    :func:`format_table` for writers that add their own lines (``navfile``, ``export``)."""
    ncols, blocks = _column_blocks(columns)
    yield from format_blocks(blocks, fmt, ncols)


def format_blocks(blocks, fmt, ncols):
    """Yield the text of the rows of each (C, m) block (bytes-like, valid until the next item).

    Two blocks are formatted at a time on two threads (the kernel releases the GIL)."""
    kinds, precs, pyfmt = _parse_fmt(fmt, ncols)
    width = len(kinds) + int(sum(24 + p if k == _F else (12 + p if k == _E else 21) for k, p in zip(kinds, precs)))

    def fmt_block(cols, a, buf):
        n = cols.shape[1]
        if len(buf) < (n - a) * (width + 1):
            buf = np.empty((n - a) * (width + 1), np.uint8)
        m, done = _format_rows(cols, a, n, kinds, precs, POW10_HI, POW10_LO, _W_NAN, _W_INF, buf)
        return buf, m, done

    def check(blk):
        cols = np.ascontiguousarray(blk, dtype=np.float64)
        if cols.ndim != 2 or cols.shape[0] != ncols:
            raise ValueError("columns must form a 2-D array (C, N)")
        return cols

    bufs = [np.empty(0, np.uint8), np.empty(0, np.uint8)]
    it = iter(blocks)
    pending = None          # (future, cols) of the block being formatted on the other thread
    from concurrent.futures import ThreadPoolExecutor
    with ThreadPoolExecutor(2) as pool:
        k = 0
        while True:
            blk = next(it, None)
            cur = None
            if blk is not None:
                cols = check(blk)
                cur = (pool.submit(fmt_block, cols, 0, bufs[k % 2]), cols)
                k += 1
            if pending is not None:
                fut, cols = pending
                buf, m, done = fut.result()
                bufs[(k - (2 if cur else 1)) % 2] = buf
                n = cols.shape[1]
                while True:
                    yield memoryview(buf[:m])
                    if done >= n:
                        break
                    yield (pyfmt % tuple(cols[:, done].tolist()) + "\n").encode()   # a huge or tiny value
                    if done + 1 >= n:
                        break
                    buf, m, done = fmt_block(cols, done + 1, np.empty(0, np.uint8))
            if cur is None:
                break
            pending = cur


def write_columns(path, columns, fmt: str, header: str | None = None) -> None:
    """Write the columns (C, N array or C 1-D arrays) as text rows, atomically.

    ``fmt`` has one ``%d``, ``%.Nf`` or ``%.Ne`` per column; ``header`` lines get a
    ``# `` prefix. Rows are formatted and written ``_CHUNK`` at a time.
    """
    _write_chunks(path, format_chunks(columns, fmt), header)


def write_blocks(path, blocks, fmt: str, ncols: int, header: str | None = None) -> None:
    """Like :func:`write_columns` for an iterable of (C, m) row blocks (e.g. computed
    block by block by a writer, so no full-length temporaries exist)."""
    _write_chunks(path, format_blocks(blocks, fmt, ncols), header)


_format_chunks = format_chunks   # old private name


def _write_chunks(path, chunks, header):
    with atomic_write(path) as f:
        if header:
            f.write("".join(f"# {h}\n" for h in header.splitlines()).encode())
        for c in chunks:
            f.write(c)


def write_table(path, data, fmt: str, header: str | None = None) -> None:
    """Write the rows of ``data`` (N, C) like :func:`write_columns`."""
    write_columns(path, np.asarray(data, float).T, fmt, header)


# --- atomic writes --------------------------------------------------------------------
def _umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


@contextlib.contextmanager
def atomic_write(path):
    """Binary file handle whose content replaces ``path`` only if the block succeeds.

    The data go to a temporary file in the same folder, which is fsynced and renamed
    over ``path`` (``os.replace``, atomic on POSIX and Windows). On any error the
    temporary file is removed and an existing ``path`` is left untouched. A missing
    output folder is created; one that cannot be is an :class:`InputError`.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot create the output folder: {e.strerror}", folder) from None
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        try:
            mode = os.stat(path).st_mode & 0o7777
        except FileNotFoundError:
            mode = 0o666 & ~_umask()
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # make the rename itself durable
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` through :func:`atomic_write`."""
    with atomic_write(path) as fh:
        fh.write(text.encode("utf-8"))
