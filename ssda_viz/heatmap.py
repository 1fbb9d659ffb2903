"""An association matrix drawn as a readable image: one cell per (track, detection) pair,
coloured by the Mahalanobis distance, each cell's value written in it, the matched pairs
outlined (white; an association error red, a missed match orange), rows labelled with track
ids, columns with detection indices and scores, and a colour scale with the gate marked. A
frame without tracks or detections is drawn as a sentence that says so, never as a cell.

Every frame of a class is drawn on one canvas size (``cells``: the most rows and columns the
sequence needs), so the viewer's panel keeps its scale and the image stream its size; the
cells sit at the top left.

Drawing only (numpy and Pillow); :func:`ssda_viz.recording.log_heatmap` logs the PNG.
"""

from __future__ import annotations

import io
from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

# Viridis at 5 stops (0, 0.25, 0.5, 0.75, 1), interpolated linearly: dark is close, yellow far.
_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], np.float64)
MATCH_OUTLINE = (255, 255, 255)
ERROR_OUTLINE = (235, 40, 40)  # the recording's error red
MISSED_OUTLINE = (255, 150, 30)
BACKGROUND = (24, 24, 28)
TEXT = (230, 230, 230)
CELL = 38  # pixels a cell is wide and tall
MAX_CELLS = 40  # rows or columns drawn at most; the rest are counted in a note
LABEL_CHARS = 16  # of a row label (e.g. "track 1000003")


def viridis(x: np.ndarray) -> np.ndarray:
    """(…) values in [0, 1] -> (…, 3) uint8 colours."""
    t = np.clip(np.asarray(x, np.float64), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    lo = np.minimum(np.floor(t).astype(int), len(_VIRIDIS) - 2)
    f = (t - lo)[..., None]
    return np.round(_VIRIDIS[lo] * (1 - f) + _VIRIDIS[lo + 1] * f).astype(np.uint8)


@lru_cache(maxsize=1)
def _font():
    return ImageFont.load_default()


@lru_cache(maxsize=8192)
def _text_mask(text: str) -> Image.Image:
    """``text`` drawn once in the default font as an alpha mask (the cells' values and the axis
    labels repeat from frame to frame: drawing each string once made recording KITTI's matrices
    about 4x faster than drawing every label every frame)."""
    _, _, right, bottom = _font().getbbox(text)
    mask = Image.new("L", (max(right, 1), max(bottom, 1)), 0)
    ImageDraw.Draw(mask).text((0, 0), text, fill=255, font=_font())
    return mask


def _text(img: Image.Image, xy: tuple[int, int], text: str, fill) -> None:
    """Draw ``text`` at ``xy`` as ``ImageDraw.text`` does, from the cached mask."""
    mask = _text_mask(text)
    img.paste(fill, (int(xy[0]), int(xy[1]), int(xy[0]) + mask.width, int(xy[1]) + mask.height), mask)


def left_margin(rows: list[str]) -> int:
    """Pixels left of the first column: room for the longest row label (6 px a character)."""
    return max(70, 10 + 6 * max((min(len(r), LABEL_CHARS) for r in rows), default=0))


def canvas_size(cells: tuple[int, int], rows: list[str]) -> tuple[int, int]:
    """(width, height) in pixels of a matrix image of ``cells`` (rows, columns) at most, its
    left margin fitted to ``rows``' labels (or :data:`LABEL_CHARS` when ``rows`` is empty)."""
    t, d = (min(max(int(n), 1), MAX_CELLS) for n in cells)
    left = left_margin(rows) if rows else left_margin(["x" * LABEL_CHARS])
    return max(left + d * CELL + 10, 520), 44 + t * CELL + 46


def draw_heatmap(title: str, mahalanobis: np.ndarray, matched: np.ndarray, gate: float,
                 rows: list[str], cols: list[str], wrong: np.ndarray | None = None, missed: np.ndarray | None = None,
                 cells: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W, 3) uint8 image of a class's matrix.

    Args:
        title: the class.
        mahalanobis: (T, D) distances (inf / NaN where not computed).
        matched: (T, D) bool, the matches (outlined white).
        gate: the colour scale runs from 0 to 2 x ``gate``.
        rows: (T,) row labels ("track 12"); cols: (D,) column labels ("d3 .87").
        wrong: (T, D) bool, the matches that are association errors (outlined red).
        missed: (T, D) bool, missed matches: a track left unmatched beside its object's
            detection (outlined orange).
        cells: the canvas in cells (rows, columns), at least (T, D) up to :data:`MAX_CELLS`;
            (T, D) when None. The left margin is fixed (:data:`LABEL_CHARS`) when it is given.

    Returns:
        The image; a matrix with no cell is a sentence on the canvas.
    """
    return np.asarray(heatmap_image(title, mahalanobis, matched, gate, rows, cols, wrong, missed, cells))


def heatmap_image(title: str, mahalanobis: np.ndarray, matched: np.ndarray, gate: float,
                  rows: list[str], cols: list[str], wrong: np.ndarray | None = None, missed: np.ndarray | None = None,
                  cells: tuple[int, int] | None = None) -> Image.Image:
    """:func:`draw_heatmap` as a Pillow image (what :func:`png_bytes` encodes without a copy)."""
    m = np.asarray(mahalanobis, np.float64).reshape(len(rows), len(cols))
    fixed = cells is not None
    t, d = min(len(rows), MAX_CELLS), min(len(cols), MAX_CELLS)
    cells = (max(t, cells[0]), max(d, cells[1])) if fixed else (t, d)
    width, height = canvas_size(cells, [] if fixed else rows)
    if m.size == 0:
        text = f"{title}: {len(rows)} tracks x {len(cols)} detections - nothing to associate this frame"
        img = Image.new("RGB", (width, height) if fixed else (max(360, 7 * len(text)), 40), BACKGROUND)
        _text(img, (10, 14), text, TEXT)
        return img
    high = 2.0 * gate
    left, top = (left_margin(["x" * LABEL_CHARS]) if fixed else left_margin(rows)), 44
    img = Image.new("RGB", (width, height), BACKGROUND)
    draw = ImageDraw.Draw(img)
    shown = m[:t, :d]
    colours = viridis(np.where(np.isfinite(shown), shown, high) / high)
    outlines = ((matched, MATCH_OUTLINE), (missed, MISSED_OUTLINE), (wrong, ERROR_OUTLINE))  # errors drawn last
    for i in range(t):
        for j in range(d):
            x0, y0 = left + j * CELL, top + i * CELL
            c = tuple(int(v) for v in colours[i, j])
            draw.rectangle([x0, y0, x0 + CELL - 2, y0 + CELL - 2], fill=c)
            v = shown[i, j]
            label = "-" if not np.isfinite(v) else (f"{v:.1f}" if v < 100 else ">99")
            ink = (0, 0, 0) if sum(c) > 380 else (255, 255, 255)
            _text(img, (x0 + 6, y0 + 12), label, ink)
            for mask, colour in outlines:
                if mask is not None and mask[i, j]:
                    draw.rectangle([x0, y0, x0 + CELL - 2, y0 + CELL - 2], outline=colour, width=3)
    for i in range(t):
        _text(img, (4, top + i * CELL + 12), rows[i][:LABEL_CHARS], TEXT)
    for j in range(d):
        first, _, rest = cols[j].partition(" ")
        _text(img, (left + j * CELL + 3, top - 26), first[:6], TEXT)
        _text(img, (left + j * CELL + 3, top - 14), rest[:6], TEXT)
    more = [f"{len(rows) - t} more tracks" if len(rows) > t else "", f"{len(cols) - d} more detections" if len(cols) > d else ""]
    _text(img, (4, 4), f"{title}: Mahalanobis, tracks x detections; white = matched, red = association error, "
              "orange = missed" + "".join(f"; {x}" for x in more if x), TEXT)
    # The colour scale: 0 .. 2 x gate, the gate marked, under the cells.
    y = top + t * CELL + 10
    scale_w = max(left + d * CELL + 10, 330) - left - 10
    # Pasted, not written into the canvas as an array: a canvas of 40 x 40 cells is 8 MB, and
    # its round trip through numpy was a quarter of drawing it.
    img.paste(Image.fromarray(np.repeat(viridis(np.linspace(0, 1, scale_w))[None], 10, 0)), (left, y))
    _text(img, (left, y + 13), "0", TEXT)
    gx = left + scale_w // 2
    draw.line([gx, y - 2, gx, y + 12], fill=TEXT, width=2)
    _text(img, (gx - 30, y + 13), f"gate {gate:g}", TEXT)
    _text(img, (left + scale_w - 40, y + 13), f">= {high:g}", TEXT)
    _text(img, (4, y), "scale", TEXT)
    return img


def png_bytes(image: np.ndarray | Image.Image) -> bytes:
    """``image`` (an (H, W, 3) uint8 array or a Pillow image) as PNG, at zlib level 1: the
    matrices are flat colour and text, and higher levels took twice as long for a third less."""
    buf = io.BytesIO()
    (image if isinstance(image, Image.Image) else Image.fromarray(image)).save(buf, format="PNG", optimize=False,
                                                                               compress_level=1)
    return buf.getvalue()
