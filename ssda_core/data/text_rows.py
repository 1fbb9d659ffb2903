"""Text tables written by compiled code: rows of space-separated integers (``%d``), fixed-point
floats (``%.6f``) and strings, byte for byte what Python's ``%`` formatting writes, at a few
tens of nanoseconds a field instead of about a microsecond (issue 32: a dense run's results
files took longer to format than to track).

Python's ``%.6f`` rounds a double's exact value to six decimals. Here ``x * 1e6`` is rounded
to an integer in float64; for ``|x| < 1e6`` its error is below 1e-4, so it rounds the same way
unless the exact value lies within 1e-3 of a half: those values (and non-finite or large ones)
are formatted by Python instead, and the compiled loop copies their text.
"""

from __future__ import annotations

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


@njit(cache=True)
def _write_rows(fields, ints, floats, float_text, texts, table, offsets, row_width):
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
                r = np.int64(np.rint(abs(x) * 1e6))
                pos = _put_int(out, pos, r // 1000000, tmp)
                out[pos] = 46  # "."
                frac = r % 1000000
                for d in range(6, 0, -1):
                    out[pos + d] = 48 + frac % 10
                    frac //= 10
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
    strings: dict[str, int] = {}

    def code(text: str) -> int:
        return strings.setdefault(text, len(strings))

    kinds = np.zeros((len(fields), 2), np.int64)
    ints, floats, texts, float_texts = [], [], [], []
    for k, (kind, column) in enumerate(fields):
        if len(column) != n:
            raise ValueError(f"field {k} has {len(column)} rows, the first has {n}")
        if kind == "%d" and not np.any(np.asarray(column) == _INT64_MIN):  # -INT64_MIN overflows: Python writes it
            kinds[k] = 0, len(ints)
            ints.append(np.asarray(column).astype(np.int64))
        elif kind == "%.6f":
            x = np.asarray(column, dtype=np.float64)
            kinds[k] = 1, len(floats)
            with np.errstate(invalid="ignore"):
                scaled = np.abs(x) * 1e6
                slow = ~(np.abs(x) < _FAST_LIMIT) | (np.abs(scaled - np.floor(scaled) - 0.5) < _HALF_BAND)
            by_python = np.full(n, -1, np.int64)
            by_python[slow] = [code("%.6f" % v) for v in x[slow].tolist()]
            floats.append(x)
            float_texts.append(by_python)
        else:
            text_of = kind if callable(kind) else kind.__mod__
            values, inverse = np.unique(np.asarray(column), return_inverse=True)
            kinds[k] = 2, len(texts)
            texts.append(np.array([code(text_of(v)) for v in values.tolist()], np.int64)[inverse.reshape(-1)])
    encoded = [s.encode() for s in strings]
    offsets = np.r_[0, np.cumsum([len(b) for b in encoded])].astype(np.int64)
    table = np.frombuffer(b"".join(encoded), np.uint8) if encoded and offsets[-1] else np.zeros(1, np.uint8)
    longest = max((len(b) for b in encoded), default=0)
    row_width = len(fields) * max(22, longest + 1) + 1  # an int64 or a fast float is at most 21 characters

    def stack(columns, dtype):
        return np.ascontiguousarray(np.stack(columns, 1) if columns else np.zeros((n, 1), dtype), dtype=dtype)

    out = _write_rows(kinds, stack(ints, np.int64), stack(floats, np.float64), stack(float_texts, np.int64),
                      stack(texts, np.int64), table, offsets, row_width)
    return out.tobytes().decode()
