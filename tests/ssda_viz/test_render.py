"""Real headless Open3D renders: PNG size and box-coloured pixels where the boxes are."""

import numpy as np
import pytest
from PIL import Image

from ssda_core.data.boxes import Boxes
from ssda_viz.render import View, contact_sheet, render_frame, write_png


def test_bev_render_has_box_colour_where_the_box_is(tmp_path):
    view = View(kind="bev", width=640, height=480, centre=(25.0, 0.0))
    boxes = Boxes(np.array([[30.0, 5.0, -0.8, 0.3, 4.5, 2.0, 1.6], [15.0, -6.0, -0.8, 0.0, 4.0, 1.8, 1.5]]), ["Car", "Car"])
    colors = np.array([[255, 0, 0], [0, 255, 0]], np.uint8)
    rng = np.random.default_rng(0)
    ground = np.c_[rng.uniform(0, 50, (3000, 2)) - [0, 25], np.full(3000, -1.7), np.zeros(3000)]
    image = render_frame(ground, boxes, colors, view)
    path = tmp_path / "bev.png"
    write_png(path, image)
    png = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert png.shape == (480, 640, 3)
    red = (png[..., 0] > 100) & (png[..., 1] < 60) & (png[..., 2] < 60)
    green = (png[..., 1] > 100) & (png[..., 0] < 60) & (png[..., 2] < 60)
    assert red.sum() > 30 and green.sum() > 30
    for mask, centre in ((red, (30.0, 5.0)), (green, (15.0, -6.0))):
        col, row = view.project_bev(np.array([centre]))[0]
        rows, cols = np.nonzero(mask)
        # The box's pixels sit around its projected centre (a 4.5 m box is ~50 px long here).
        assert abs(rows.mean() - row) < 15 and abs(cols.mean() - col) < 15
        assert np.hypot(rows - row, cols - col).max() < 60
    # Nothing red far from the red box.
    col, row = view.project_bev(np.array([[30.0, 5.0]]))[0]
    assert not red[:, : int(col) - 80].any()


def test_chase_view_and_contact_sheet(tmp_path):
    boxes = Boxes(np.array([[12.0, 0.0, -0.8, 0.0, 4.0, 1.8, 1.5]]), ["Car"])
    image = render_frame(None, boxes, np.array([[0, 120, 255]], np.uint8), View(kind="chase", width=320, height=240))
    assert image.shape == (240, 320, 3)
    blue = (image[..., 2] > 100) & (image[..., 0] < 60)
    assert blue.sum() > 20
    sheet = contact_sheet([image, image, image], columns=2, thumb_width=160)
    assert sheet.shape == (240, 320, 3)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_packed_height_colours_equal_the_ramp(dtype):
    """The compiled packed-colour pass gives the (N, 3) ramp's colours, clipped at both ends;
    NaN heights take the lowest colour, as numpy's cast gives them."""
    from ssda_viz.render import (
        height_colors_rgba,
        height_colors_u8,
        pack_rgba,
        xyz_and_height_colors,
    )

    pts = np.random.default_rng(0).uniform(-4, 4, (50000, 4)).astype(dtype)
    pts[:3, 2] = [-2.0, 2.0, 1e9]
    np.testing.assert_array_equal(height_colors_rgba(pts), pack_rgba(height_colors_u8(pts)))
    xyz, colors = xyz_and_height_colors(pts[::2])  # a strided view, as a decimated sweep is
    assert xyz.dtype == np.float32 and xyz.flags["C_CONTIGUOUS"]
    np.testing.assert_array_equal(xyz, pts[::2, :3].astype(np.float32))
    np.testing.assert_array_equal(colors, height_colors_rgba(pts)[::2])
    with pytest.raises(ValueError, match="points must be"):
        xyz_and_height_colors(pts[:, :2])
    nan = np.array([[0, 0, np.nan]], dtype)
    assert height_colors_rgba(nan)[0] == pack_rgba(height_colors_u8(np.array([[0, 0, -5.0]])))[0]


def test_paint_by_label_equals_the_numpy_gather():
    from ssda_viz.render import paint_by_label

    rng = np.random.default_rng(1)
    colors = rng.integers(0, 2**32, 10000, dtype=np.uint32)
    labels = rng.integers(-1, 7, 10000)
    palette = rng.integers(0, 2**32, 7, dtype=np.uint32)
    expected = colors.copy()
    expected[labels >= 0] = palette[labels[labels >= 0]]
    out = paint_by_label(colors, labels, palette)
    assert out is colors
    np.testing.assert_array_equal(colors, expected)
    with pytest.raises(ValueError, match="no colour"):
        paint_by_label(colors, labels, palette[:3])
    with pytest.raises(ValueError, match="colors must be"):
        paint_by_label(colors.astype(np.int64), labels, palette)
