"""Headless Open3D renders (``OffscreenRenderer`` on the CPU through Mesa's Vulkan).

Known limits of open3d here, designed around: two renderers alive in one process abort it
(this module keeps one, :func:`renderer`); orthographic cameras drop line sets (the
bird's-eye view is a narrow perspective from high above); a renderer in a forked child hangs
(render in the main process, or a ``spawn`` child).
"""

from __future__ import annotations

import math
import os
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from ssda_core.data import Boxes, box_corners

_RENDERER = None
_SIZE = None

# Box edges between the corners of ssda_core.data.geometry.box_corners.
_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7), (0, 5), (3, 4)]


def renderer(width: int, height: int):
    """The process's one OffscreenRenderer (made on first use, re-made for another size)."""
    global _RENDERER, _SIZE
    import open3d as o3d

    if _RENDERER is None or _SIZE != (width, height):
        _RENDERER = None  # drop the old one before making a new one
        with _stdout_to_stderr():  # Filament prints its backend lines on stdout, into --json output
            _RENDERER = o3d.visualization.rendering.OffscreenRenderer(width, height)
            _RENDERER.render_to_image()  # the first image of a new renderer comes back blank
        _SIZE = (width, height)
    return _RENDERER


@contextmanager
def _stdout_to_stderr():
    """Send what native code writes to file descriptor 1 to 2 for a while (Python's own
    sys.stdout is flushed first and unchanged)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


@dataclass(frozen=True)
class View:
    """A camera. ``bev``: looking straight down from ``height`` m over ``centre`` with a narrow
    field of view, x forward = image up. ``chase``: behind and above the ego, looking ahead."""

    kind: str = "bev"
    width: int = 640
    height: int = 480
    fov_deg: float = 20.0
    centre: tuple[float, float] = (25.0, 0.0)
    altitude: float = 200.0

    def camera(self):
        cx, cy = self.centre
        if self.kind == "bev":
            return self.fov_deg, (cx, cy, 0.0), (cx, cy, self.altitude), (1.0, 0.0, 0.0)
        return 60.0, (20.0, 0.0, 0.0), (-12.0, 0.0, 9.0), (0.0, 0.0, 1.0)

    def project_bev(self, xy: np.ndarray) -> np.ndarray:
        """Pixel (column, row) of ground points (N, 2) in the bird's-eye view (z = 0)."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        f = (self.height / 2) / math.tan(math.radians(self.fov_deg) / 2)
        scale = f / self.altitude
        cx, cy = self.centre
        col = self.width / 2 - (xy[:, 1] - cy) * scale
        row = self.height / 2 - (xy[:, 0] - cx) * scale
        return np.stack([col, row], 1)


_RAMP = np.linspace(0.0, 1.0, 256)
HEIGHT_LUT = (np.stack([0.25 + 0.75 * _RAMP, 0.3 + 0.6 * _RAMP, 0.9 - 0.7 * _RAMP], 1) * 255).astype(np.uint8)


def height_colors_u8(points: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours ramping with height from -2 m (blue) to +2 m (yellow)."""
    k = np.clip((points[:, 2] + 2.0) * (255 / 4.0), 0, 255).astype(np.uint8)
    return HEIGHT_LUT[k]


def pack_rgba(colors: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 -> (N,) uint32 0xRRGGBBAA, opaque (Rerun's packed colour)."""
    c = np.asarray(colors, dtype=np.uint32).reshape(-1, 3)
    return (c[:, 0] << 24) | (c[:, 1] << 16) | (c[:, 2] << 8) | np.uint32(0xFF)


HEIGHT_LUT_RGBA = pack_rgba(HEIGHT_LUT)


def height_colors_rgba(points: np.ndarray) -> np.ndarray:
    """(N,) uint32 packed 0xRRGGBBAA colours, the ramp of :func:`height_colors_u8`: Rerun
    takes these as they are. See :func:`xyz_and_height_colors` for the xyz in the same pass."""
    return xyz_and_height_colors(points)[1]


def xyz_and_height_colors(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """points (N, 3+) -> (N, 3) contiguous float32 xyz (what Rerun logs) and (N,) packed height
    colours, in one compiled pass that releases the GIL: the strided copy, cast, clip and
    gather in numpy took several passes over a sweep, on the thread that competes with the
    simulator for cores."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, 3+), got shape {points.shape}")
    if points.dtype not in (np.float32, np.float64):
        points = points.astype(np.float64)
    return _xyz_and_height(points, HEIGHT_LUT_RGBA)


@njit(cache=True, nogil=True)
def _xyz_and_height(points, lut):
    n = points.shape[0]
    xyz = np.empty((n, 3), np.float32)
    colors = np.empty(n, np.uint32)
    for i in range(n):
        for k in range(3):
            xyz[i, k] = points[i, k]
        h = (float(points[i, 2]) + 2.0) * (255 / 4.0)
        colors[i] = lut[int(h) if 0.0 < h < 255.0 else (255 if h >= 255.0 else 0)]  # NaN -> 0, as numpy's cast
    return xyz, colors


def paint_by_label(colors: np.ndarray, labels: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """In place: ``colors[i] = palette[labels[i]]`` where ``labels[i] >= 0`` (the points inside
    a box take its colour). colors (N,) uint32, labels (N,) int, palette (M,) uint32. Compiled
    and without the GIL, like the passes before it; numpy's mask and gather held it."""
    colors = np.asarray(colors)
    labels = np.ascontiguousarray(labels, dtype=np.int64)
    palette = np.ascontiguousarray(palette, dtype=np.uint32)
    if colors.dtype != np.uint32 or colors.shape != labels.shape:
        raise ValueError(f"colors must be (N,) uint32 like labels {labels.shape}, got {colors.dtype} {colors.shape}")
    if len(labels) and labels.max() >= len(palette):
        raise ValueError(f"label {labels.max()} has no colour in a palette of {len(palette)}")
    _paint_by_label(colors, labels, palette)
    return colors


@njit(cache=True, nogil=True)
def _paint_by_label(colors, labels, palette):
    for i in range(labels.shape[0]):
        if labels[i] >= 0:
            colors[i] = palette[labels[i]]


def height_colors(points: np.ndarray) -> np.ndarray:
    """(N, 3) float colours in [0, 1], the same ramp as :func:`height_colors_u8`."""
    return height_colors_u8(points) / 255.0


@dataclass(frozen=True)
class BoxLayer:
    """One kind of box in a render: its legend name, boxes, colours (N, 3) uint8 and, drawn
    beside each box in the bird's-eye view, optional labels (e.g. track ids)."""

    name: str
    boxes: Boxes
    colors: np.ndarray
    labels: list[str] | None = None
    legend_rgb: tuple[int, int, int] | None = None  # the legend's swatch (default: the first box's colour)


TRUTH_RGB = (235, 235, 235)
DETECTION_RGB = (0, 190, 255)


def render_frame(
    points: np.ndarray | None,
    boxes: Boxes,
    box_colors: np.ndarray,
    view: View = View(),
    point_colors: np.ndarray | None = None,
    background=(0.05, 0.05, 0.08),
) -> np.ndarray:
    """Render points and boxes (colours (N, 3) uint8) to an (H, W, 3) uint8 image."""
    return render_layers(points, [BoxLayer("boxes", boxes, box_colors)], view, point_colors, background)


def render_layers(points: np.ndarray | None, layers: list[BoxLayer], view: View = View(),
                  point_colors: np.ndarray | None = None, background=(0.05, 0.05, 0.08), _retry: bool = True) -> np.ndarray:
    """Render points and layers of boxes (later layers drawn over earlier ones) to an (H, W, 3)
    uint8 image, without annotations (:func:`annotate` adds them)."""
    r = renderer(view.width, view.height)
    fill_scene(r.scene, points, layers, point_colors, background)
    fov, centre, eye, up = view.camera()
    r.setup_camera(fov, list(centre), list(eye), list(up))
    image = np.asarray(r.render_to_image()).copy()
    drew = (points is not None and len(points)) or any(len(layer.boxes) for layer in layers)
    if drew and _retry and int(image.max()) <= int(255 * max(background)) + 2:
        # Filament hands back a blank first image of lines alone: a boxes-only first render of a
        # process is empty, the whole scene set up again is not (measured; rendering the same
        # scene twice is not enough).
        return render_layers(points, layers, view, point_colors, background, _retry=False)
    return image


def fill_scene(scene, points: np.ndarray | None, layers: list[BoxLayer], point_colors: np.ndarray | None = None,
               background=(0.05, 0.05, 0.08)) -> None:
    """Put points and layers of boxes into an Open3D ``rendering.Open3DScene`` (an offscreen
    renderer's or a window's), replacing what it held."""
    import open3d as o3d

    scene.clear_geometry()
    scene.set_background([*background, 1.0])
    if points is not None and len(points):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[:, :3].astype(np.float64)))
        colors = point_colors if point_colors is not None else height_colors(points)
        pc.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64))
        mat = o3d.visualization.rendering.MaterialRecord()
        mat.shader = "defaultUnlit"
        mat.point_size = 2.0
        scene.add_geometry("points", pc, mat)
    for k, layer in enumerate(layers):
        if not len(layer.boxes):
            continue
        # Each layer lifted a few centimetres over the last, so that the bird's-eye view shows
        # the later (tracks over detections over truth) where boxes coincide.
        corners = box_corners(layer.boxes.params).reshape(-1, 3) + [0.0, 0.0, 0.05 * k]
        lines = np.concatenate([np.array(_EDGES) + 8 * i for i in range(len(layer.boxes))])
        colors = np.repeat(np.asarray(layer.colors, dtype=np.float64).reshape(-1, 3) / 255.0, len(_EDGES), axis=0)
        ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(corners), o3d.utility.Vector2iVector(lines))
        ls.colors = o3d.utility.Vector3dVector(colors)
        mat = o3d.visualization.rendering.MaterialRecord()
        mat.shader = "unlitLine"
        mat.line_width = 3.0
        scene.add_geometry(f"boxes-{k}", ls, mat)


def annotate(image: np.ndarray, view: View, layers: list[BoxLayer], title: str) -> np.ndarray:
    """The render with a title (e.g. the sequence and frame) top right, a legend (a swatch and
    the name of each layer, with its box count) top left and, in the bird's-eye view, each
    labelled box's label beside it."""
    from PIL import Image, ImageDraw, ImageFont

    img = Image.fromarray(np.ascontiguousarray(image))
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    draw.rectangle([0, 0, 150, 8 + 14 * len(layers)], fill=(0, 0, 0))
    for k, layer in enumerate(layers):
        y = 5 + 14 * k
        rgb = layer.legend_rgb or tuple(int(v) for v in (np.asarray(layer.colors).reshape(-1, 3)[0] if len(layer.boxes) else (128, 128, 128)))
        if layer.labels is not None and len(layer.boxes) > 1:  # per-box colours: a striped swatch
            for i, c in enumerate(np.asarray(layer.colors).reshape(-1, 3)[:4]):
                draw.rectangle([6 + 4 * i, y, 9 + 4 * i, y + 9], fill=tuple(int(v) for v in c))
        else:
            draw.rectangle([6, y, 21, y + 9], fill=rgb)
        draw.text((28, y - 1), f"{layer.name} ({len(layer.boxes)})", fill=(235, 235, 235), font=font)
    width = int(draw.textlength(title, font=font))
    draw.rectangle([image.shape[1] - width - 12, 0, image.shape[1], 18], fill=(0, 0, 0))
    draw.text((image.shape[1] - width - 6, 4), title, fill=(235, 235, 235), font=font)
    if view.kind == "bev":
        from .bev import place_labels

        scale = view.project_bev(np.array([[0.0, 0.0], [1.0, 0.0]]))
        per_metre = float(np.hypot(*(scale[0] - scale[1])))
        for layer in layers:
            if layer.labels is None or not len(layer.boxes):
                continue
            # Beside each box, clear of its edges and of the other labels (as the devkit-style renders).
            reach = np.hypot(layer.boxes.params[:, 4], layer.boxes.params[:, 5]) / 2 * per_metre + 3
            place_labels(draw, view.project_bev(layer.boxes.params[:, :2]), reach, list(layer.labels),
                         np.asarray(layer.colors).reshape(-1, 3), (image.shape[1], image.shape[0]), (0, 0, 0))
    return np.asarray(img)


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image atomically."""
    from PIL import Image

    from ssda_core.io import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        Image.fromarray(image).save(tmp, format="PNG")


def contact_sheet(images: list[np.ndarray], columns: int = 4, thumb_width: int = 320) -> np.ndarray:
    """Tile images (resized to ``thumb_width``) into one sheet."""
    from PIL import Image

    if not images:
        raise ValueError("no images for a contact sheet")
    thumbs = []
    for im in images:
        h, w = im.shape[:2]
        thumbs.append(np.asarray(Image.fromarray(im).resize((thumb_width, int(h * thumb_width / w)))))
    th, tw = thumbs[0].shape[:2]
    rows = math.ceil(len(thumbs) / columns)
    sheet = np.zeros((rows * th, min(columns, len(thumbs)) * tw, 3), np.uint8)
    for k, t in enumerate(thumbs):
        r, c = divmod(k, columns)
        sheet[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = t[:th, :tw]
    return sheet
