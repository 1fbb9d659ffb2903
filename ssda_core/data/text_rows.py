"""Text tables read and written by compiled code (issue 32: a dense run's results files took
longer to format than to track, and its detection files a third of the time to read).

:func:`format_rows` writes rows of space-separated integers (``%d``), fixed-point floats
(``%.6f``) and strings, byte for byte what Python's ``%`` formatting writes (measured on the
2-core Xeon: about 80 ns a field against about 2 us for f-strings). :func:`parse_table` reads a
table of plain decimals to the same doubles as ``float()``.

Python's ``%.6f`` rounds a double's exact value to six decimals. Here ``x * 1e6`` is rounded
to an integer in float64; for ``|x| < 1e6`` its error is below 1e-4, so it rounds the same way
unless the exact value lies within 1e-3 of a half: those values (and non-finite or large ones)
are formatted by Python instead, and the compiled loop copies their text.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_FAST_LIMIT = 1e6  # |x| below it: x * 1e6 < 2^40, its float error under 1e-4
_HALF_BAND = 1e-3  # fractions this close to 0.5 go to Python
_INT64_MIN = np.iinfo(np.int64).min


@njit(cache=True, inline="always")
def _put_int(out, pos, v, tmp):
    if v < 0:
        out[pos] = 45  # "-"
        pos += 1
        v = -v
    n = 0
    while True:
        tmp[n] = 48 + v % 10
        v //= 10
        n += 1
        if v == 0:
            break
    for k in range(n):
        out[pos + k] = tmp[n - 1 - k]
    return pos + n


@njit(cache=True, inline="always")
def _put_text(out, pos, table, offsets, code):
    for k in range(offsets[code], offsets[code + 1]):
        out[pos] = table[k]
        pos += 1
    return pos


_PAIRS = np.frombuffer("".join(f"{i:02d}" for i in range(100)).encode(), np.uint8).copy()  # "00" .. "99"


@njit(cache=True)
def _slow_floats(floats):
    """Which floats Python formats: non-finite, |x| >= 1e6, or a fraction of x * 1e6 within
    the band around one half (the module doc)."""
    out = np.zeros(floats.shape, np.bool_)
    for i in range(floats.shape[0]):
        for k in range(floats.shape[1]):
            a = abs(floats[i, k])
            if not a < _FAST_LIMIT:
                out[i, k] = True
            else:
                scaled = a * 1e6
                out[i, k] = abs(scaled - math.floor(scaled) - 0.5) < _HALF_BAND
    return out


@njit(cache=True)
def _write_rows(fields, ints, floats, float_text, texts, table, offsets, row_width, pairs):
    n_rows = ints.shape[0]
    out = np.empty(n_rows * row_width, np.uint8)
    tmp = np.empty(24, np.uint8)
    pos = 0
    for i in range(n_rows):
        for k in range(fields.shape[0]):
            if k:
                out[pos] = 32  # " "
                pos += 1
            kind, c = fields[k, 0], fields[k, 1]
            if kind == 0:
                pos = _put_int(out, pos, ints[i, c], tmp)
            elif kind == 2:
                pos = _put_text(out, pos, table, offsets, texts[i, c])
            elif float_text[i, c] >= 0:
                pos = _put_text(out, pos, table, offsets, float_text[i, c])
            else:
                x = floats[i, c]
                if np.signbit(x):
                    out[pos] = 45
                    pos += 1
                r = np.uint64(np.rint(abs(x) * 1e6))
                whole = r // np.uint64(1000000)
                pos = _put_int(out, pos, np.int64(whole), tmp)
                out[pos] = 46  # "."
                frac = r - whole * np.uint64(1000000)
                for d in range(3):  # six digits, two at a time from the right
                    two = frac % np.uint64(100)
                    frac //= np.uint64(100)
                    out[pos + 5 - 2 * d] = pairs[2 * two]
                    out[pos + 6 - 2 * d] = pairs[2 * two + 1]
                pos += 7
        out[pos] = 10  # "\n"
        pos += 1
    return out[:pos]


def format_rows(fields) -> str:
    """Rows of text, one per element of the columns, fields separated by one space.

    Args:
        fields: (format, column) pairs, each column (N,): ``"%d"`` integers and ``"%.6f"``
            floats are written by the compiled loop; any other ``%`` format, or a callable
            value -> text, is applied by Python to each distinct value of its column (few, as
            in a class or a track's score column).

    Returns:
        N lines, each ending in a newline ("" for N = 0).

    Example:
        >>> format_rows([("%d", np.array([3, -1])), ("%s", np.array(["Car", "Van"])), ("%g", np.array([0.0, 0.5])),
        ...              ("%.6f", np.array([0.0078125, -0.0]))])
        '3 Car 0 0.007812\\n-1 Van 0.5 -0.000000\\n'
    """
    n = len(fields[0][1]) if fields else 0
    if n == 0:
        return ""

    def stack(columns, dtype):
        return np.ascontiguousarray(np.stack(columns, 1) if columns else np.zeros((n, 1), dtype), dtype=dtype)

    strings: dict[str, int] = {}

    def code(text: str) -> int:
        return strings.setdefault(text, len(strings))

    kinds = np.zeros((len(fields), 2), np.int64)
    ints, floats, texts = [], [], []
    for k, (kind, column) in enumerate(fields):
        if len(column) != n:
            raise ValueError(f"field {k} has {len(column)} rows, the first has {n}")
        if kind == "%d" and not np.any(np.asarray(column) == _INT64_MIN):  # -INT64_MIN overflows: Python writes it
            kinds[k] = 0, len(ints)
            ints.append(np.asarray(column).astype(np.int64))
        elif kind == "%.6f":
            kinds[k] = 1, len(floats)
            floats.append(np.asarray(column, dtype=np.float64))
        else:
            text_of = kind if callable(kind) else kind.__mod__
            column = np.asarray(column)
            if np.all(column == column[0]):  # one value (a class's own results file): no sort
                values, inverse = column[:1], np.zeros(n, np.int64)
            else:
                values, inverse = np.unique(column, return_inverse=True)
            kinds[k] = 2, len(texts)
            texts.append(np.array([code(text_of(v)) for v in values.tolist()], np.int64)[inverse.reshape(-1)])
    floats = stack(floats, np.float64)
    float_text = np.full(floats.shape, -1, np.int64)
    slow = _slow_floats(floats)
    float_text[slow] = [code("%.6f" % v) for v in floats[slow].tolist()]
    encoded = [s.encode() for s in strings]
    offsets = np.r_[0, np.cumsum([len(b) for b in encoded])].astype(np.int64)
    table = np.frombuffer(b"".join(encoded), np.uint8) if encoded and offsets[-1] else np.zeros(1, np.uint8)
    longest = max((len(b) for b in encoded), default=0)
    row_width = len(fields) * max(22, longest + 1) + 1  # an int64 or a fast float is at most 21 characters

    out = _write_rows(kinds, stack(ints, np.int64), floats, float_text, stack(texts, np.int64), table, offsets, row_width, _PAIRS)
    return out.tobytes().decode()


_POW10 = np.array([10.0 ** k for k in range(23)])  # each exactly a double


@njit(cache=True)
def _parse_table(buf, delimiter, columns, pow10):
    """(ok, rows (R, columns)) of a text table of decimal numbers; ok False at anything else."""
    n = len(buf)
    lines = 1
    for b in buf:
        lines += b == 10
    out = np.empty((lines, columns))
    fail = (False, out[:0])
    row, i = 0, 0
    while i < n:
        if buf[i] == 10:  # an empty line
            i += 1
            continue
        if buf[i] == 13 and i + 1 < n and buf[i + 1] == 10:
            i += 2
            continue
        col = 0
        while True:
            while i < n and (buf[i] == 32 or buf[i] == 9):
                i += 1
            negative = False
            if i < n and (buf[i] == 45 or buf[i] == 43):
                negative = buf[i] == 45
                i += 1
            mantissa, significant, exponent, seen = 0, 0, 0, False
            for part in range(2):  # the digits before the point, then after it
                if part == 1:
                    if i < n and buf[i] == 46:
                        i += 1
                    else:
                        break
                while i < n and 48 <= buf[i] <= 57:
                    if mantissa or buf[i] != 48:
                        significant += 1
                        if significant > 18:
                            return fail
                        mantissa = mantissa * 10 + (buf[i] - 48)
                    exponent -= part
                    seen = True
                    i += 1
            if not seen:
                return fail
            if i < n and (buf[i] == 101 or buf[i] == 69):  # e / E
                i += 1
                sign = 1
                if i < n and (buf[i] == 45 or buf[i] == 43):
                    sign = -1 if buf[i] == 45 else 1
                    i += 1
                e, digits = 0, 0
                while i < n and 48 <= buf[i] <= 57 and digits < 5:
                    e = e * 10 + (buf[i] - 48)
                    digits += 1
                    i += 1
                if digits == 0 or (i < n and 48 <= buf[i] <= 57):
                    return fail
                exponent += sign * e
            # Exact operands, one rounding (Clinger's fast path): the correctly rounded value.
            if mantissa > 2 ** 53 or (mantissa and not -22 <= exponent <= 22):
                return fail
            if mantissa == 0:
                value = 0.0
            elif exponent < 0:
                value = float(mantissa) / pow10[-exponent]
            else:
                value = float(mantissa) * pow10[exponent]
            if col == columns:
                return fail
            out[row, col] = -value if negative else value
            col += 1
            while i < n and (buf[i] == 32 or buf[i] == 9):
                i += 1
            if i < n and buf[i] == 13 and i + 1 < n and buf[i + 1] == 10:
                i += 1
            if i >= n or buf[i] == 10:
                i += 1
                break
            if buf[i] != delimiter:
                return fail
            i += 1
        if col != columns:
            return fail
        row += 1
    return True, out[:row]


def parse_table(data: bytes, delimiter: str, columns: int) -> np.ndarray | None:
    """A text table of plain decimal numbers (``-12.5``, ``3e-2``) read by compiled code, each
    value the correctly rounded double (as ``float()`` and ``np.loadtxt`` give it): mantissas
    of at most 18 digits and 2^53, powers of ten to 1e22, one exact division or product.

    Args:
        data: the file's bytes.
        delimiter: the one-character field separator (spaces around fields are allowed).
        columns: the number of fields every line must have.

    Returns:
        (R, columns) float64, or None for anything else (another number form, a comment, a
        wrong field count): the caller then parses it the general way and names the line.

    Example:
        >>> parse_table(b"1,-2.5,3e2\\n\\n0.1, 7 ,8\\n", ",", 3).tolist()
        [[1.0, -2.5, 300.0], [0.1, 7.0, 8.0]]
        >>> parse_table(b"1,2\\n", ",", 3) is None
        True
    """
    ok, rows = _parse_table(np.frombuffer(data, np.uint8), ord(delimiter), columns, _POW10)
    return rows if ok else None
