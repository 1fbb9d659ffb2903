"""The one check every sweep reader makes before it trusts a file: a regular file (a FIFO,
folder or device is refused unread), a size that holds whole points, and a header that agrees
with the data it announces. A sweep cut short, padded or lying about its length is an error
naming the file, never points read from a guess.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ssda_core.errors import DataFormatError
from ssda_core.io import check_input_file

__all__ = ["check_float_sweep", "check_sweep_file", "pcd_header", "read_float_sweep"]


def check_sweep_file(path: str | Path) -> Path:
    """``path`` if it is a regular file (:func:`ssda_core.io.check_input_file`), else a one-line error."""
    return check_input_file(path, "sweep file")


def check_float_sweep(path: str | Path, columns: int, layout: str) -> Path:
    """``path`` if it is a regular file of a whole number of points of ``columns`` float32 (what
    :func:`read_float_sweep` reads, checked without reading: the nuScenes devkit reads the file
    itself, and drops what is not whole)."""
    path = check_sweep_file(path)
    size = path.stat().st_size
    if size % (4 * columns):
        raise DataFormatError(path, f"{size} bytes is not a whole number of points of {columns} float32 ({layout}): "
                              "cut short, or bytes after the last point")
    return path


def read_float_sweep(path: str | Path, columns: int, layout: str, finite_columns: int = 4) -> np.ndarray:
    """A sweep of float32 rows of ``columns`` values (KITTI's ``.bin``: 4, nuScenes' ``.pcd.bin``: 5).

    Args:
        path: the file.
        columns: floats a point.
        layout: the columns' names, for the message ("x, y, z, reflectance").
        finite_columns: the leading columns that must be finite (coordinates and intensity).

    Returns:
        (N, columns) float32.

    Raises:
        DataFormatError: not a regular file, a size that is not a whole number of points (a
            sweep cut short or with bytes after it), or NaN / infinite values.

    Example:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "a.bin"
        >>> _ = path.write_bytes(np.ones((3, 4), np.float32).tobytes() + b"x")
        >>> read_float_sweep(path, 4, "x, y, z, reflectance")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ssda_core.errors.DataFormatError: ...a.bin: 49 bytes is not a whole number of points of 4 float32 (x, y, z, reflectance): cut short, or bytes after the last point
    """
    path = check_float_sweep(path, columns, layout)
    size = path.stat().st_size
    pts = np.fromfile(path, dtype=np.float32)
    if pts.size * 4 != size:  # the file changed while it was read
        raise DataFormatError(path, f"read {pts.size * 4} bytes of the {size} the file had")
    pts = pts.reshape(-1, columns)
    if not np.all(np.isfinite(pts[:, :finite_columns])):
        raise DataFormatError(path, "point cloud has NaN or infinite values")
    return pts


_PCD_TYPES = {"F": (4, 8), "I": (1, 2, 4, 8), "U": (1, 2, 4, 8)}


def pcd_header(path: str | Path) -> dict:
    """A ``.pcd`` file's header, checked against the data after it.

    Returns ``points`` (what the header announces), ``data`` (ascii, binary or
    binary_compressed) and ``fields``.

    Raises:
        DataFormatError: not a PCD header; fields, sizes, types and counts that disagree;
            ``POINTS`` other than ``WIDTH`` x ``HEIGHT``; or data holding more or fewer points than
            ``POINTS`` (a file cut short, or a header that says 10 points of 28,570).

    Example:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "a.pcd"
        >>> head = "VERSION .7\\nFIELDS x y z\\nSIZE 4 4 4\\nTYPE F F F\\nCOUNT 1 1 1\\nWIDTH 3\\nHEIGHT 1\\nPOINTS 3\\nDATA ascii\\n"
        >>> _ = path.write_text(head + "0 0 0\\n1 1 1\\n2 2 2\\n")
        >>> pcd_header(path)["points"]
        3
        >>> _ = path.write_text(head + "0 0 0\\n")
        >>> pcd_header(path)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ssda_core.errors.DataFormatError: ...a.pcd: the header says POINTS 3 and the data holds 1 (ascii rows)
    """
    path = check_sweep_file(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(min(size, 1 << 16))
        fields: dict[str, list[str]] = {}
        offset = 0
        for line in head.split(b"\n"):
            offset += len(line) + 1
            text = line.decode("ascii", errors="replace").strip()
            if not text or text.startswith("#"):
                continue
            key, *values = text.split()
            fields[key.upper()] = values
            if key.upper() == "DATA":
                break
        else:
            raise DataFormatError(path, "not a PCD file: no DATA line in its header")
        kind = (fields["DATA"] or ["?"])[0].lower()
        try:
            names = fields["FIELDS"]
            sizes = [int(v) for v in fields["SIZE"]]
            types = [t.upper() for t in fields["TYPE"]]
            counts = [int(v) for v in fields.get("COUNT", ["1"] * len(names))]
            points = int(fields["POINTS"][0]) if "POINTS" in fields else int(fields["WIDTH"][0]) * int(fields["HEIGHT"][0])
            width, height = int(fields["WIDTH"][0]), int(fields.get("HEIGHT", ["1"])[0])
        except (KeyError, IndexError, ValueError):
            raise DataFormatError(path, "PCD header without whole FIELDS, SIZE, TYPE, WIDTH and POINTS lines") from None
        if not (len(names) == len(sizes) == len(types) == len(counts)) or any(c < 1 for c in counts):
            raise DataFormatError(path, "PCD header's FIELDS, SIZE, TYPE and COUNT disagree in length")
        if any(t not in _PCD_TYPES or s not in _PCD_TYPES[t] for t, s in zip(types, sizes)):
            raise DataFormatError(path, f"PCD header has an unknown TYPE / SIZE pair ({list(zip(types, sizes))})")
        if points < 0 or points != width * height:
            raise DataFormatError(path, f"the header says POINTS {points} and WIDTH x HEIGHT {width} x {height}")
        if not {"x", "y", "z"} <= set(names):
            raise DataFormatError(path, f"PCD fields {' '.join(names)} have no x, y and z")
        point_bytes = sum(s * c for s, c in zip(sizes, counts))
        rest = size - offset
        if kind == "binary":
            held, unit = rest / point_bytes, f"binary points of {point_bytes} bytes"
        elif kind == "binary_compressed":
            f.seek(offset)
            lengths = np.frombuffer(f.read(8), dtype="<u4")
            if len(lengths) < 2 or int(lengths[0]) + 8 > rest:
                raise DataFormatError(path, "compressed PCD data cut short")
            held, unit = int(lengths[1]) / point_bytes, f"compressed points of {point_bytes} bytes"
        elif kind == "ascii":
            f.seek(offset)
            held, unit = sum(1 for row in f if row.strip()), "ascii rows"
        else:
            raise DataFormatError(path, f"unknown PCD DATA kind {kind!r} (ascii, binary or binary_compressed)")
    if held != points:
        shown = int(held) if float(held).is_integer() else f"{held:.2f}"
        raise DataFormatError(path, f"the header says POINTS {points} and the data holds {shown} ({unit})")
    return {"points": points, "data": kind, "fields": names}
