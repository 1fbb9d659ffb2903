"""Real headless Open3D renders: PNG size and box-coloured pixels where the boxes are."""

import itertools
from pathlib import Path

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


def test_layers_legend_title_and_ids():
    """Truth, detections and tracks drawn in their colours, a legend swatch per layer, the
    frame in the title, track ids beside the tracks in the bird's-eye view."""
    from ssda_viz.render import DETECTION_RGB, TRUTH_RGB, BoxLayer, annotate, render_layers

    view = View(kind="bev", width=640, height=480, centre=(25.0, 0.0))
    truth = Boxes(np.array([[30.0, 5.0, -0.8, 0.0, 4.5, 2.0, 1.6]]), ["Car"])
    dets = Boxes(np.array([[15.0, -6.0, -0.8, 0.0, 4.0, 1.8, 1.5]]), ["Car"])
    tracks = Boxes(np.array([[40.0, -8.0, -0.8, 0.0, 4.0, 1.8, 1.5]]), ["Car"], track_ids=np.array([7]))
    layers = [BoxLayer("truth", truth, np.uint8([TRUTH_RGB])), BoxLayer("detections", dets, np.uint8([DETECTION_RGB])),
              BoxLayer("tracks (id)", tracks, np.uint8([[255, 0, 255]]), ["7"])]
    raw = render_layers(None, layers, view)
    img = annotate(raw, view, layers, "0000 frame 12").astype(int)
    # Each layer's colour where its box is. The renderer desaturates line colours (cyan comes
    # out about (133, 218, 220)), so compare hues: the lit pixels' mean deviation from grey
    # points the way of the layer's colour, and the truth's white stays grey.
    def hue(c):
        c = np.asarray(c, float)
        d = c - c.mean()
        return d / (np.linalg.norm(d) + 1e-9), c.max() - c.min()

    for layer in layers:
        col, row = view.project_bev(layer.boxes.params[:, :2])[0]
        patch = raw[int(row) - 30:int(row) + 30, int(col) - 30:int(col) + 30].reshape(-1, 3)
        lit = patch[patch.astype(int).sum(1) > 150]
        assert len(lit) > 10, layer.name
        (got, spread), (want, want_spread) = hue(lit.mean(0)), hue(layer.colors[0])
        if want_spread == 0:
            assert spread < 25, (layer.name, lit.mean(0))
        else:
            assert spread > 40 and got @ want > 0.9, (layer.name, lit.mean(0))
    # The legend: the swatch of each layer at its row, top left.
    for k, layer in enumerate(layers):
        assert tuple(img[5 + 14 * k + 4, 10]) == tuple(int(v) for v in layer.colors[0]), layer.name
    # The title, top right: light text on black; the id "7" in the track's colour beside it.
    assert (img[2:16, -100:] > 200).all(axis=2).sum() > 20
    col, row = view.project_bev(tracks.params[:, :2])[0]
    near = img[int(row) - 8:int(row) + 10, int(col) + 6:int(col) + 20].reshape(-1, 3)
    assert ((near[:, 0] > 200) & (near[:, 1] < 60) & (near[:, 2] > 200)).sum() > 3


def test_sequence_writes_the_renders_as_a_video(tmp_path):
    """`sequence --render DIR --video FILE.mp4`: an H.264 file with one frame per render, each
    frame the render it came from (up to the codec's loss); no partial file left."""
    import json

    import imageio.v2 as imageio
    from conftest import cli

    r = cli("sequence", "--sim-frames", "9", "--point-stride", "8", "--render", tmp_path / "renders", "--render-every", "3",
                "--video", tmp_path / "v.mp4", "--out", tmp_path / "s.rrd", "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    # The video holds every 3rd frame's render; a frame with an association error gets a PNG too.
    regular = [p for p in got["renders"] if int(Path(p).name.split("_")[1]) % 3 == 0]
    assert got["video"] == str(tmp_path / "v.mp4") and len(regular) == 3
    from rerun.chunk import RrdReader

    from ssda_viz.recording import PATH_ERROR_LOG

    errors = {f for c in RrdReader(tmp_path / "s.rrd").store().stream().filter(content=f"/{PATH_ERROR_LOG}", components="TextLog:text")
              for f, texts in zip(c.to_record_batch().column("frame").to_pylist(), c.to_record_batch().column("TextLog:text").to_pylist())
              if any(t.startswith("frame ") for t in texts)}
    assert {int(Path(p).name.split("_")[1]) for p in got["renders"]} == {0, 3, 6} | errors
    frames = [np.asarray(f) for f in imageio.get_reader(tmp_path / "v.mp4", format="FFMPEG")]
    assert len(frames) == 3
    from ssda_viz.recording import INCORRECT_RGB

    for frame, png in zip(frames, regular):
        image = np.asarray(Image.open(png).convert("RGB")).astype(int)
        assert frame.shape == image.shape and np.abs(frame.astype(int) - image).mean() < 6
        # The legend's fourth row: the association errors, in the judgement's red.
        assert tuple(image[5 + 14 * 3 + 4, 10]) == INCORRECT_RGB
    assert not list(tmp_path.glob(".*partial*"))
    r = cli("sequence", "--sim-frames", "3", "--video", tmp_path / "w.mp4", "--out", tmp_path / "t.rrd")
    assert r.returncode == 2 and "--video needs --render" in r.stderr


def test_the_renders_folder_follows_the_output_policy(tmp_path):
    """--render DIR: a folder sequence did not make refused, --overwrite or not; one it made refused
    unless --overwrite (then replaced whole); a video inside it is built with it; nothing partial
    is left."""
    from conftest import cli

    renders = tmp_path / "renders"
    renders.mkdir()
    (renders / "mine.png").write_bytes(b"x")
    args = ("sequence", "--sim-frames", "4", "--point-stride", "16", "--render", renders, "--render-every", "2",
            "--out", tmp_path / "s.rrd")
    for flags in ((), ("--overwrite",)):
        r = cli(*args, *flags)
        assert r.returncode == 2 and "was not made by ssda" in r.stderr and (renders / "mine.png").is_file()
    (renders / "mine.png").unlink()
    assert cli(*args).returncode == 0
    (renders / "old.png").write_bytes(b"x")
    r = cli(*args)
    assert r.returncode == 2 and "exists and is not empty (use --overwrite" in r.stderr and (renders / "old.png").is_file()
    r = cli(*args, "--overwrite", "--video", renders / "v.mp4")
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in renders.iterdir())
    assert "old.png" not in names and "v.mp4" in names and "0000_contact_sheet.png" in names and ".ssda-output.json" in names
    # Frames 0 and 2 (every 2nd), and any frame with an association error.
    pngs = [n for n in names if n.endswith("_bev.png")]
    assert {"0000_000000_bev.png", "0000_000002_bev.png"} <= set(pngs) and len(names) == 3 + len(pngs)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["renders", "s.rrd"]


def test_every_error_frame_is_rendered_whatever_render_every_says(tmp_path, kitti_dataset):
    """Issue 30: with --render-every 50 on KITTI seq 19 frames 0:200 the renders are frames 0,
    50, 100, 150 and every frame the judgement finds an association error in (none of the 25
    error frames was rendered with --render-every 10), and the errors panel lists exactly the
    judgement's 18 association errors (issue 30's must-show)."""
    from ssda_core.evaluation import FrameJudge
    from ssda_core.tracking import track_frames
    from ssda_viz.debugger import RenderOptions, record_sequence

    seq = kitti_dataset.sequence("0019")
    judge, lines = FrameJudge(), []
    for step in itertools.takewhile(lambda s: s.index < 200, track_frames(seq, "pointrcnn")):
        j = judge.judge(step)
        lines += [(step.index, j.describe(i)) for i in np.nonzero(j.errors)[0]]
    errors = {f for f, _ in lines}
    assert len(errors - {0, 50, 100, 150}) >= 10
    summary = record_sequence(seq, "pointrcnn", tmp_path / "r.rrd", (0, 200), render=RenderOptions(tmp_path / "png", 50))
    rendered = {int(p.name.split("_")[1]) for p in summary.renders}
    assert rendered == {0, 50, 100, 150} | errors and all(p.is_file() for p in summary.renders)
    # The errors panel lists exactly the judgement's association errors, line for line.
    from rerun.chunk import RrdReader

    from ssda_viz.recording import PATH_ERROR_LOG

    logged = [(f, t) for c in RrdReader(tmp_path / "r.rrd").store().stream().filter(content=f"/{PATH_ERROR_LOG}", components="TextLog:text")
              for f, texts in zip(c.to_record_batch().column("frame").to_pylist(), c.to_record_batch().column("TextLog:text").to_pylist())
              for t in texts if t.startswith("frame ")]
    assert sorted(logged) == sorted(lines) and len(lines) == 18


def test_the_birds_eye_render_draws_as_the_devkit_does():
    """Truth thin, black and on top; each track in its own colour (never red); association
    errors thick red; labels "Car 53" that do not overlap; the metric scale and the ego: counted
    in pixels against the boxes drawn."""
    from ssda_viz import bev as B
    from ssda_viz import recording as R

    view = B.BevView(width=800, height=600)
    truth = Boxes(np.array([[20.0, 0.0, 0, 0.0, 4.0, 2.0, 1.5], [30.0, 8.0, 0, 0.5, 4.0, 2.0, 1.5]]), np.array(["Car", "Car"]),
                  track_ids=np.array([1, 2]))
    # Ten tracks crowded at one spot (their labels must find free places), one more at the truth.
    crowd = np.array([[40.0 + 0.3 * k, -10.0 + 0.3 * k, 0, 0, 1.0, 1.0, 1.5] for k in range(10)])
    tracks = Boxes(np.r_[truth.params[:1], crowd], np.array(["Car"] * 11), track_ids=np.r_[1000053, 1000060 + np.arange(10)])
    errors = Boxes(truth.params[1:], np.array(["Car"]))
    colours = R.track_colors(tracks.track_ids)
    img = B.draw_bev(B.BevFrame(None, truth, tracks.select([]), tracks, colours, errors), view, "0019 frame 5").astype(int)

    def near(xy, radius):
        c, r = view.pixels(np.array([xy]))[0]
        return img[int(r) - radius:int(r) + radius, int(c) - radius:int(c) + radius]

    # The truth box at the track: its outline black (on top of the track's), 1 px: about its
    # perimeter in pixels (4 + 2 + 4 + 2 m at the view's scale), not more.
    patch = near((20.0, 0.0), 40)
    black = (patch == 0).all(axis=2).sum()
    perimeter = 12.0 * view.scale
    assert 0.6 * perimeter < black < 1.6 * perimeter, (black, perimeter)
    # The track's colour shows beside it, and no track colour is red.
    want = np.asarray(colours[0], int)
    assert (np.abs(patch - want).sum(axis=2) < 30).sum() > 20
    assert all(not (c[0] > 180 and c[1] < 90 and c[2] < 90) for c in R.track_colors(np.arange(5000)))
    # The error: a thick red outline, several times the truth's width.
    red = (np.abs(near((30.0, 8.0), 45) - B.ERROR).sum(axis=2) < 40).sum()
    assert red > 3 * perimeter, (red, perimeter)
    # Labels "Car 53" (the class and the id within it), placed without overlapping.
    assert R.short_track("Car", 1000053) == "Car 53"
    # The scale bar: a 10 m black line bottom right.
    row = img[view.height - 28, :, :]
    bar = (row == B.TEXT).all(axis=1).sum()
    assert abs(bar - 10 * view.scale) < 6
    # The ego at the origin: its grey fill.
    assert (near((0.0, 0.0), 4) == B.EGO_FILL).all(axis=2).sum() > 10


def test_labels_never_overlap():
    from ssda_viz import bev as B

    view = B.BevView(width=400, height=300)
    crowd = Boxes(np.array([[30.0 + 0.2 * k, 0.2 * k, 0, 0, 1.0, 1.0, 1.5] for k in range(30)]), np.array(["Car"] * 30),
                  track_ids=np.arange(30))
    from PIL import Image, ImageDraw

    draw = ImageDraw.Draw(Image.new("RGB", (view.width, view.height)))
    placed = []
    original = draw.text

    def spy(xy, text, **kw):
        _, _, w, h = B._font().getbbox(text)
        placed.append((xy[0], xy[1], xy[0] + w, xy[1] + h))
        return original(xy, text, **kw)

    draw.text = spy
    left_out = B._place_labels(draw, view, crowd, [f"Car {k}" for k in range(30)], np.zeros((30, 3), np.uint8))
    assert len(placed) + left_out == 30 and len(placed) >= 8
    for i, a in enumerate(placed):
        for b in placed[i + 1:]:
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]), (a, b)
