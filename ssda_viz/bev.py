"""A tracking frame from above, drawn as the nuScenes devkit's ``TrackingRenderer`` draws one:
a light background with a metric grid and scale, the LiDAR points as grey dots, detections as
thin blue outlines, each track as an outline in its own colour (a palette without red) with a
heading line and a short label ("Car 53"), association errors thick red, the truth thin black
and on top, the ego vehicle marked at the origin.

Drawn in 2D with Pillow, not by Open3D: Filament ignores line widths and draws lines in the
order it likes, so neither "thin truth on top" nor "errors thick" can be had from it (the chase
view stays an Open3D render: :mod:`ssda_viz.render`). Labels are placed where they collide
with no other label (one of eight spots around the box, or further out with a leader line,
else left out and counted in the legend).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ssda_core.data import Boxes, box_corners

from .recording import INCORRECT_RGB, short_track

BACKGROUND = (255, 255, 255)
GRID = (225, 225, 225)
GRID_TEXT = (140, 140, 140)
POINTS = (150, 150, 150)
TRUTH = (0, 0, 0)
DETECTION = (90, 160, 230)
ERROR = INCORRECT_RGB  # the judgement's red, as on every surface
EGO = (110, 110, 110)
EGO_FILL = (205, 205, 205)
TEXT = (20, 20, 20)
# Line widths in pixels: truth thin (drawn last), tracks medium, errors thick.
TRUTH_WIDTH, DETECTION_WIDTH, TRACK_WIDTH, ERROR_WIDTH = 1, 1, 2, 5


@dataclass(frozen=True)
class BevView:
    """The metric window drawn: ``x_range`` (forward, image up) and ``y_range`` (left, image
    left) in metres of the LiDAR frame, into ``width`` x ``height`` pixels (one scale on both
    axes: the window is widened to the image's aspect)."""

    width: int = 1024
    height: int = 768
    x_range: tuple[float, float] = (-10.0, 60.0)
    y_range: tuple[float, float] = (-30.0, 30.0)

    @property
    def scale(self) -> float:
        """Pixels per metre."""
        return min(self.height / (self.x_range[1] - self.x_range[0]), self.width / (self.y_range[1] - self.y_range[0]))

    def pixels(self, xy: np.ndarray) -> np.ndarray:
        """(N, 2) metres -> (N, 2) pixel (column, row), the window's centre at the image's.

        Example:
            >>> BevView(width=200, height=200, x_range=(0, 20), y_range=(-10, 10)).pixels(np.array([[10.0, 0.0], [20.0, 10.0]]))
            array([[100., 100.],
                   [  0.,   0.]])
        """
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        cx, cy = np.mean(self.x_range), np.mean(self.y_range)
        s = self.scale
        return np.stack([self.width / 2 - (xy[:, 1] - cy) * s, self.height / 2 - (xy[:, 0] - cx) * s], 1)


@dataclass(frozen=True)
class BevFrame:
    """What one frame's drawing shows: the points (N, 3+), the truth, the detections, the
    tracks (with ids and classes) and their colours (T, 3) uint8, the association errors' boxes."""

    points: np.ndarray | None
    truth: Boxes | None
    detections: Boxes
    tracks: Boxes
    track_rgb: np.ndarray
    errors: Boxes


@lru_cache(maxsize=1)
def _font():
    return ImageFont.load_default()


def _outline(draw: ImageDraw.ImageDraw, view: BevView, boxes: Boxes, colours, width: int, heading: bool = False) -> None:
    if not len(boxes):
        return
    corners = box_corners(boxes.params)[:, :4, :2]  # the bottom face, counter-clockwise
    colours = np.broadcast_to(np.asarray(colours, np.uint8).reshape(-1, 3), (len(boxes), 3))
    for k in range(len(boxes)):
        px = view.pixels(corners[k])
        rgb = tuple(int(v) for v in colours[k])
        draw.line([tuple(p) for p in px] + [tuple(px[0])], fill=rgb, width=width, joint="curve")
        if heading:  # centre to the front edge's middle, as the devkit marks a box's heading
            front = view.pixels(corners[k][[0, 3]].mean(0, keepdims=True))[0]
            centre = view.pixels(boxes.params[k:k + 1, :2])[0]
            draw.line([tuple(centre), tuple(front)], fill=rgb, width=width)


def _grid(draw: ImageDraw.ImageDraw, view: BevView, step: float = 10.0) -> None:
    font = _font()
    x0, x1 = view.x_range
    y0, y1 = view.y_range
    for x in np.arange(math.ceil(x0 / step) * step, x1 + 1e-9, step):
        (c0, r), (c1, _) = view.pixels(np.array([[x, y1], [x, y0]]))
        draw.line([(0, r), (view.width, r)], fill=GRID, width=1)
        draw.text((4, r + 2), f"x {x:g} m", fill=GRID_TEXT, font=font)
    for y in np.arange(math.ceil(y0 / step) * step, y1 + 1e-9, step):
        c, _ = view.pixels(np.array([[x0, y]]))[0]
        draw.line([(c, 0), (c, view.height)], fill=GRID, width=1)
        draw.text((c + 2, view.height - 14), f"y {y:g}", fill=GRID_TEXT, font=font)


def _scale_bar(draw: ImageDraw.ImageDraw, view: BevView, metres: float = 10.0) -> None:
    length = metres * view.scale
    x, y = view.width - length - 16, view.height - 28
    draw.line([(x, y), (x + length, y)], fill=TEXT, width=3)
    for end in (x, x + length):
        draw.line([(end, y - 5), (end, y + 5)], fill=TEXT, width=2)
    draw.text((x + length / 2 - 12, y - 16), f"{metres:g} m", fill=TEXT, font=_font())


def _ego(draw: ImageDraw.ImageDraw, view: BevView) -> None:
    """The ego vehicle at the LiDAR origin: a filled grey car-sized box, "ego" beside it."""
    corners = view.pixels(box_corners(np.array([[0.0, 0.0, 0.0, 0.0, 4.5, 1.9, 1.6]]))[0, :4, :2])
    draw.polygon([tuple(p) for p in corners], fill=EGO_FILL, outline=EGO)
    (c, r) = view.pixels(np.zeros((1, 2)))[0]
    draw.text((c + 1.2 * view.scale, r - 6), "ego", fill=EGO, font=_font())


def _place_labels(draw: ImageDraw.ImageDraw, view: BevView, boxes: Boxes, labels: list[str], colours) -> int:
    """Each box's label beside it, without overlaps (:func:`place_labels`)."""
    centres = view.pixels(boxes.params[:, :2]) if len(boxes) else np.zeros((0, 2))
    reach = np.hypot(boxes.params[:, 4], boxes.params[:, 5]) / 2 * view.scale + 3 if len(boxes) else np.zeros(0)
    return place_labels(draw, centres, reach, labels, colours, (view.width, view.height), BACKGROUND)


def place_labels(draw: ImageDraw.ImageDraw, centres: np.ndarray, reach: np.ndarray, labels: list[str], colours,
                 size: tuple[int, int], background=BACKGROUND) -> int:
    """Each label beside its box where it overlaps no label placed before: eight spots around
    the box (``reach`` pixels from its centre), then two rings further out (joined to the box by
    a thin leader line); returns how many found no free spot and were left out.

    Args:
        draw: the image's drawing context.
        centres: (N, 2) the boxes' centres in pixels (column, row).
        reach: (N,) pixels from a centre to clear of its box.
        labels: (N,) the texts.
        colours: (N, 3) uint8, each label's colour.
        size: (width, height) of the image.
        background: the colour behind a label.

    Returns:
        The number of labels left out.
    """
    font = _font()
    taken: list[tuple[float, float, float, float]] = []
    left_out = 0
    for k in np.argsort(np.asarray(centres).reshape(-1, 2)[:, 1], kind="stable"):  # top to bottom: stable frame to frame
        text, rgb = labels[k], tuple(int(v) for v in colours[k])
        _, _, w, h = font.getbbox(text)
        (c, r) = centres[k]
        for ring in range(3):
            d = reach[k] + ring * (h + 4)
            spots = [(c + d, r - h / 2), (c - d - w, r - h / 2), (c - w / 2, r - d - h), (c - w / 2, r + d),
                     (c + d, r - d - h), (c - d - w, r - d - h), (c + d, r + d), (c - d - w, r + d)]
            spot = next((xy for xy in spots if _free((xy[0] - 1, xy[1] - 1, xy[0] + w + 1, xy[1] + h + 1), taken, size)), None)
            if spot is not None:
                x, y = spot
                taken.append((x - 1, y - 1, x + w + 1, y + h + 1))
                if ring:
                    draw.line([(c, r), (x + w / 2, y + h / 2)], fill=rgb, width=1)
                draw.rectangle(taken[-1], fill=background)
                draw.text((x, y), text, fill=rgb, font=font)
                break
        else:
            left_out += 1
    return left_out


def _free(rect, taken, size: tuple[int, int]) -> bool:
    inside = rect[0] >= 0 and rect[1] >= 0 and rect[2] < size[0] and rect[3] < size[1]
    return inside and not any(rect[0] < t[2] and t[0] < rect[2] and rect[1] < t[3] and t[1] < rect[3] for t in taken)


def draw_bev(frame: BevFrame, view: BevView = BevView(), title: str = "") -> np.ndarray:
    """The frame from above, in the devkit's style (the module doc).

    Args:
        frame: what to draw.
        view: the metric window and the image size.
        title: written top right (e.g. the sequence and frame).

    Returns:
        (H, W, 3) uint8.

    Example:
        >>> truth = Boxes(np.array([[20.0, 0.0, 0.0, 0.0, 4.0, 2.0, 1.5]]), np.array(["Car"]), track_ids=np.array([3]))
        >>> tracks = Boxes(truth.params + [0.5, 0, 0, 0, 0, 0, 0], np.array(["Car"]), track_ids=np.array([1000007]))
        >>> frame = BevFrame(None, truth, truth, tracks, np.uint8([[40, 120, 200]]), tracks.select([]))
        >>> image = draw_bev(frame, BevView(width=320, height=240))
        >>> image.shape, bool((image == 0).all(axis=2).any())  # the truth's black outline is in it
        ((240, 320, 3), True)
    """
    img = Image.new("RGB", (view.width, view.height), BACKGROUND)
    draw = ImageDraw.Draw(img)
    _grid(draw, view)
    if frame.points is not None and len(frame.points):
        px = np.round(view.pixels(frame.points[:, :2])).astype(np.int64)
        ok = (px[:, 0] >= 0) & (px[:, 0] < view.width) & (px[:, 1] >= 0) & (px[:, 1] < view.height)
        canvas = np.asarray(img).copy()
        canvas[px[ok, 1], px[ok, 0]] = POINTS
        img = Image.fromarray(canvas)
        draw = ImageDraw.Draw(img)
    _ego(draw, view)
    _outline(draw, view, frame.detections, [DETECTION], DETECTION_WIDTH)
    _outline(draw, view, frame.tracks, frame.track_rgb, TRACK_WIDTH, heading=True)
    _outline(draw, view, frame.errors, [ERROR], ERROR_WIDTH)
    if frame.truth is not None:
        _outline(draw, view, frame.truth, [TRUTH], TRUTH_WIDTH)  # thin, on top of everything
    labels = [short_track(c, t) for c, t in zip(frame.tracks.class_names, frame.tracks.track_ids)]
    left_out = _place_labels(draw, view, frame.tracks, labels, frame.track_rgb)
    _scale_bar(draw, view)
    _legend(draw, frame, left_out)
    if title:
        font = _font()
        w = int(draw.textlength(title, font=font))
        draw.rectangle([view.width - w - 12, 0, view.width, 18], fill=(235, 235, 235))
        draw.text((view.width - w - 6, 4), title, fill=TEXT, font=font)
    return np.asarray(img)


def _legend(draw: ImageDraw.ImageDraw, frame: BevFrame, labels_left_out: int) -> None:
    font = _font()
    rows = []
    if frame.truth is not None:
        rows.append((TRUTH, TRUTH_WIDTH, f"truth ({len(frame.truth)}), thin, on top"))
    rows += [(DETECTION, DETECTION_WIDTH, f"detections ({len(frame.detections)})"),
             (tuple(int(v) for v in frame.track_rgb[0]) if len(frame.tracks) else (120, 120, 120), TRACK_WIDTH,
              f"tracks ({len(frame.tracks)}): one colour each, 'Car 53' = class, id within it")]
    if frame.truth is not None:
        rows.append((ERROR, ERROR_WIDTH, f"association errors ({len(frame.errors)})"))
    if labels_left_out:
        rows.append((BACKGROUND, 0, f"{labels_left_out} track labels left out (no free spot)"))
    width = 14 + max(int(draw.textlength(t, font=font)) for _, _, t in rows) + 30
    draw.rectangle([0, 0, width, 8 + 14 * len(rows)], fill=(245, 245, 245), outline=(200, 200, 200))
    for k, (rgb, w, text) in enumerate(rows):
        y = 9 + 14 * k
        if w:
            draw.line([(6, y), (26, y)], fill=rgb, width=max(w, 1))
        draw.text((32, y - 6), text, fill=TEXT, font=font)
