"""Real recordings written and read back with rerun.chunk.RrdReader; the real viewer."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import cli, run_cli
from rerun.chunk import RrdReader

from ssda_core.sim.world import SimConfig, SimulatedSequence
from ssda_viz import recording as R
from ssda_viz.debugger import record_sequence

DOCUMENTED = [
    R.PATH_POINTS, R.PATH_GT, R.PATH_DETECTIONS, R.PATH_PREDICTED, R.PATH_UPDATED, R.PATH_ERRORS,
    R.PATH_AC_FRAME, R.PATH_AC_CORRECT, R.PATH_AC_INCORRECT, R.PATH_ERROR_LOG,
    f"{R.PATH_SERIES}/tracks", f"{R.PATH_SERIES}/matches", f"{R.PATH_SERIES}/mean_ac", f"{R.PATH_SERIES}/association_errors",
] + [f"{R.PATH_ASSOCIATION}/Car/{k}" for k in ("matrices", "heatmap")] + [f"{R.PATH_ASSOCIATION}/labels"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    seq = SimulatedSequence(SimConfig(frames=8, actors=16), seed=2)
    path = tmp_path_factory.mktemp("rec") / "seq.rrd"
    summary = record_sequence(seq, "simulated", path, point_stride=4)
    return path, summary


def _rows(store, entity, component):
    out = []
    for chunk in store.stream().filter(content=f"/{entity}", components=component):
        batch = chunk.to_record_batch()
        frames = batch.column("frame").to_pylist()
        values = batch.column(component).to_pylist()
        out.extend(zip(frames, values))
    return sorted(out, key=lambda fv: fv[0])


def test_documented_paths_and_blueprint(recorded):
    path, _ = recorded
    reader = RrdReader(path)
    paths = set(reader.store().schema().entity_paths())
    missing = [p for p in DOCUMENTED if f"/{p}" not in paths]
    assert not missing, missing
    assert any(b.kind == "blueprint" for b in reader.blueprints())
    doc = (Path(__file__).resolve().parents[2] / "docs" / "recording.md").read_text()
    for p in DOCUMENTED:
        documented = p.replace("/Car/", "/<Class>/")
        assert f"`/{documented}`" in doc or f"`/{p}`" in doc or f"`/{documented.rsplit('/', 1)[0]}" in doc, p


def test_box_counts_and_matrix_shapes_equal_the_trackers(recorded):
    path, summary = recorded
    store = RrdReader(path).store()
    tracks = _rows(store, R.PATH_UPDATED, "Boxes3D:centers")
    assert [f for f, _ in tracks] == list(range(8))
    assert [len(v) for _, v in tracks] == summary.boxes_per_frame
    assert sum(summary.boxes_per_frame) > 0
    matrices = _rows(store, f"{R.PATH_ASSOCIATION}/Car/matrices", "Tensor:data")
    assert len(matrices) == 8
    for (f, v), shapes in zip(matrices, summary.matrix_shapes):
        shape = tuple(d["size"] if isinstance(d, dict) else d for d in v[0]["shape"])
        assert shape == (len(R.MATRIX_LAYERS), *shapes["Car"]), (f, shape, shapes["Car"])


def test_rrd_verify_passes(recorded):
    path, _ = recorded
    rerun_bin = Path(sys.executable).parent / "rerun"
    r = subprocess.run([str(rerun_bin), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120, env={**os.environ, "CI": "true"})
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.slow
def test_cli_writes_default_name_and_bad_input(tmp_path, kitti_root):
    r = cli("sequence", "--sim-frames", "3", "--point-stride", "8", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "ssda_sim_0000.rrd").is_file() and "rerun ssda_sim_0000.rrd" in r.stdout
    # No dataset: --frames A:B sizes the simulated sequence (simulated as it is recorded).
    r = cli("sequence", "--frames", "7:10", "--point-stride", "16", "--out", tmp_path / "f.rrd", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["frames"] == 3
    # Real KITTI labels and PointRCNN detections (no points).
    r = cli("sequence", kitti_root, "--seq", "19", "--detections", "pointrcnn", "--frames", "0:5", "--out", tmp_path / "k.rrd")
    assert r.returncode == 0, r.stderr
    paths = set(RrdReader(tmp_path / "k.rrd").store().schema().entity_paths())
    assert f"/{R.PATH_GT}" in paths and f"/{R.PATH_POINTS}" not in paths
    assert "no point clouds in this sequence: the recording holds boxes only" in r.stdout
    # ... and the recording says so itself, in its log.
    from ssda_viz.debugger import NO_POINTS

    lines = [t for _, v in _rows(RrdReader(tmp_path / "k.rrd").store(), R.PATH_ERROR_LOG, "TextLog:text") for t in v]
    assert NO_POINTS in lines
    for args, needle in [
        (["--seq", "77"], "no sequence '77'"),
        (["--frames", "0:5000"], "out of bounds"),
        (["--out", "/proc/nope/x.rrd"], "cannot write"),
        (["--checkpoint", str(tmp_path / "none.pt")], "checkpoint not found"),
    ]:
        r = cli("sequence", kitti_root, "--detections", "pointrcnn", *args)
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)
    assert not list(tmp_path.glob("*.partial"))


def test_av2_sample_records_points_and_truth(tmp_path, av2_root):
    r = cli("sequence", av2_root, "--frames", "116:118", "--out", tmp_path / "av2.rrd", "--point-stride", "4")
    assert r.returncode == 0, r.stderr
    store = RrdReader(tmp_path / "av2.rrd").store()
    pts = _rows(store, R.PATH_POINTS, "Points3D:positions")
    assert [f for f, _ in pts] == [116, 117] and len(pts[0][1]) > 20000


def test_a_near_box_world_is_recorded_and_detected_in_its_whole_sweeps(tmp_path):
    """The experiment's and the demo's worlds keep only the points near the boxes: ``sequence``
    records, and ``detect`` detects in, the whole sweeps of the seed, the same points as the
    world that keeps them all."""
    from ssda_core.sim.world import write_dataset

    config = SimConfig(frames=3, actors=6)
    near = write_dataset(tmp_path / "near", 1, config, seed=3, points="near-boxes")
    whole = write_dataset(tmp_path / "whole", 1, config, seed=3)
    counts = {}
    for name, root in (("near", near), ("whole", whole)):
        r = cli("sequence", root, "--out", tmp_path / f"{name}.rrd")
        assert r.returncode == 0, r.stderr
        counts[name] = [len(p) for _, p in _rows(RrdReader(tmp_path / f"{name}.rrd").store(), R.PATH_POINTS, "Points3D:positions")]
        assert cli("detect", root).returncode == 0
    assert counts["near"] == counts["whole"] and len(counts["whole"]) == 3 and min(counts["whole"]) > 50_000
    for c in ("Car", "Pedestrian", "Cyclist"):
        assert (near / "detections/geometric" / c / "0000.txt").read_text() == (whole / "detections/geometric" / c / "0000.txt").read_text()


def test_partial_recording_never_left_under_final_name(tmp_path):
    seq = SimulatedSequence(SimConfig(frames=4, actors=5), seed=1)
    calls = []

    def boom():
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        record_sequence(seq, "simulated", tmp_path / "x.rrd", on_frame=boom)
    assert list(tmp_path.iterdir()) == []


def _headless_viewer():
    """The real viewer, headless on loopback (:func:`ssda_viz.viewer.headless_viewer`)."""
    from ssda_viz.viewer import headless_viewer

    return headless_viewer()


def _screenshot_is_not_blank(client, shot: Path) -> None:
    from ssda_viz.viewer import save_screenshot

    img = save_screenshot(client, shot).astype(int)
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert img.std() > 5, "blank screenshot"
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50


def test_recording_opens_in_the_real_viewer(recorded, tmp_path):
    """Open the file in the real viewer and take a screenshot of one frame."""
    path, _ = recorded
    with _headless_viewer() as (_, client):
        client.open(str(path))
        client.set_time("frame", sequence=5, play_state="paused")
        _screenshot_is_not_blank(client, tmp_path / "shot.png")


@pytest.mark.parametrize("mode", ["track", "results", "compare"])
def test_each_layout_as_the_real_viewer_shows_it(tmp_path, mode):
    """Each mode's recording in the real viewer (headless, its own screenshot call): not blank,
    and in the tracking layout the heat map takes a readable share of the screen (its viridis
    cells, counted in the screenshot's right two fifths, where its tab is)."""
    from PIL import Image

    seq = SimulatedSequence(SimConfig(frames=6, actors=12), seed=4)
    boxes = {"track": {}, "results": {"results": seq.gt},
             "compare": {"results": seq.gt, "compare": seq.gt.select(seq.gt.track_ids % 2 == 0)}}[mode]
    record_sequence(seq, "simulated", tmp_path / "r.rrd", point_stride=8, **boxes)
    with _headless_viewer() as (_, client):
        client.open(str(tmp_path / "r.rrd"))
        client.set_time("frame", sequence=5, play_state="paused")
        _screenshot_is_not_blank(client, tmp_path / "shot.png")
    img = np.asarray(Image.open(tmp_path / "shot.png").convert("RGB")).astype(int)
    from ssda_viz.heatmap import viridis

    ramp = viridis(np.linspace(0, 1, 32)).astype(int)
    right = img[:, int(img.shape[1] * 0.6):].reshape(-1, 3)[::7]
    near = (np.abs(right[:, None, :] - ramp[None]).sum(axis=2).min(axis=1) < 12).mean()
    if mode == "track":  # measured: 15 % of the sampled pixels, 0 in the other layouts
        assert near > 0.05, near
    else:  # no matrices in a replayed results folder: the 3D view over the whole width
        assert near < 0.01, near


def test_streams_live_into_a_viewer_while_writing_the_file(tmp_path):
    """What --spawn does once the viewer is up: the same recording goes to the file and, live,
    to the viewer, which then shows it."""
    seq = SimulatedSequence(SimConfig(frames=6, actors=10), seed=3)
    with _headless_viewer() as (url, client):
        summary = record_sequence(seq, "simulated", tmp_path / "live.rrd", point_stride=4, viewer_url=url)
        _screenshot_is_not_blank(client, tmp_path / "live.png")
    tracks = _rows(RrdReader(tmp_path / "live.rrd").store(), R.PATH_UPDATED, "Boxes3D:centers")
    assert [len(v) for _, v in tracks] == summary.boxes_per_frame


def test_spawn_without_a_display_fails_before_writing(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = run_cli("sequence", "--sim-frames", "3", "--spawn", "--out", tmp_path / "s.rrd", env=env)
    assert r.returncode == 2 and "--spawn: no display" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_hard_negatives_with_a_checkpoint(tmp_path):
    import torch

    from ssda_core.embedding.model import EmbeddingConfig, PointNetEmbedding
    from ssda_core.embedding.train import ARCHITECTURE, save_checkpoint

    torch.manual_seed(0)
    cfg = EmbeddingConfig(widths=(16, 32, 64))
    model = PointNetEmbedding(cfg).eval()
    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, {"architecture": ARCHITECTURE, "embedding": cfg.to_json(), "model": model.state_dict()})
    out = tmp_path / "hn.rrd"
    r = cli("sequence", "--sim-frames", "5", "--point-stride", "8", "--checkpoint", ckpt, "--out", out)
    assert r.returncode == 0, r.stderr
    store = RrdReader(out).store()
    paths = set(store.schema().entity_paths())
    for k in ("anchor", "positive", "negative", "info"):
        assert f"/{R.PATH_HARD_NEGATIVES}/0/{k}" in paths, k
    anchors = _rows(store, f"{R.PATH_HARD_NEGATIVES}/0/anchor", "Points3D:positions")
    assert anchors and len(anchors[0][1]) == 150  # an aligned crop of 150 points


def _tensor_rows(path: Path, entity: str, component: str = "Tensor:data"):
    rows = _rows(RrdReader(path).store(), entity, component)
    out = []
    for f, v in rows:
        t = v[0]
        shape = [d["size"] if isinstance(d, dict) else d for d in t["shape"]]
        buf = t["buffer"]
        values = buf[1] if isinstance(buf, tuple) else buf
        out.append((f, shape, t["names"], np.asarray(values, np.float32).reshape(shape)))
    return out


def test_tensor_batch_reads_back_like_one_tensor_per_log(tmp_path):
    """The hand-built Arrow column equals what rr.Tensor logs one at a time (any shapes, empty too)."""
    import rerun as rr

    rng = np.random.default_rng(0)
    arrays = [rng.random((4, t, d)).astype(np.float32) for t, d in ((3, 5), (0, 2), (1, 1), (6, 0), (2, 7))]
    names = ["layer", "track", "detection"]
    for kind in ("batched", "single"):
        rec = rr.RecordingStream("test", recording_id=kind)
        rec.save(str(tmp_path / f"{kind}.rrd"))
        if kind == "batched":
            rec.send_columns("m", indexes=[rr.TimeColumn("frame", sequence=np.arange(len(arrays)))],
                             columns=rr.Tensor.columns(data=R.tensor_batch(arrays, names)))
        else:
            for f, a in enumerate(arrays):
                rec.set_time("frame", sequence=f)
                rec.log("m", rr.Tensor(a, dim_names=names))
        rr.disconnect(recording=rec)
    batched, single = (_tensor_rows(tmp_path / f"{k}.rrd", "m") for k in ("batched", "single"))
    assert len(batched) == len(single) == len(arrays)
    for (fb, sb, nb, vb), (fs, ss, ns, vs), a in zip(batched, single, arrays):
        assert fb == fs and sb == ss == list(a.shape) and nb == ns == names
        np.testing.assert_array_equal(vb, vs)
        np.testing.assert_array_equal(vb, a)


def test_recorded_matrices_and_points_equal_the_trackers(tmp_path):
    """Rows sent in batches of frames carry each frame's own data: the Car Mahalanobis layer
    equals an independent tracker run frame by frame, and the points inside a reported track's
    box carry that track's colour (they are coloured on a background thread)."""
    from ssda_core.data.geometry import points_in_boxes
    from ssda_core.tracking.tracker import Tracker
    from ssda_viz.render import height_colors_rgba

    seq = SimulatedSequence(SimConfig(frames=13, actors=12), seed=4)
    path = tmp_path / "m.rrd"
    record_sequence(seq, "simulated", path, point_stride=3, flush_every=4)
    tensors = _tensor_rows(path, f"{R.PATH_ASSOCIATION}/Car/matrices")
    store = RrdReader(path).store()
    positions = dict(_rows(store, R.PATH_POINTS, "Points3D:positions"))
    colors = dict(_rows(store, R.PATH_POINTS, "Points3D:colors"))
    assert [f for f, *_ in tensors] == list(range(13)) and sorted(positions) == list(range(13))
    tracker = Tracker()
    checked_points = 0
    for f in range(13):
        frame = seq[f]
        out = tracker.step(f, float(seq.timestamps[f]), frame.detections["simulated"])
        car = next(r for r in out.records if r.class_name == "Car")
        np.testing.assert_allclose(tensors[f][3][0], car.mahalanobis.astype(np.float32), rtol=0, atol=0)
        pts = frame.points[::3]
        np.testing.assert_array_equal(np.asarray(positions[f], np.float32), pts[:, :3])
        got = np.asarray(colors[f], np.uint32)
        inside = points_in_boxes(pts, out.tracks.params)
        alone = inside.sum(0) == 1  # points in two overlapping boxes take the later's colour
        for k in range(len(out.tracks)):
            idx = inside[k] & alone
            assert (got[idx] == R.pack_rgba(R.track_colors(out.tracks.track_ids[k:k + 1]))[0]).all()
            checked_points += idx.sum()
        outside = ~inside.any(0)
        np.testing.assert_array_equal(got[outside], height_colors_rgba(pts[outside]))
    assert checked_points > 100


class _BrokenPoints:
    """A real simulated sequence whose third frame has malformed points (one column)."""

    def __init__(self, seq):
        self._seq = seq
        self.name, self.num_frames, self.timestamps = seq.name, seq.num_frames, seq.timestamps
        self.gt, self.has_points = seq.gt, seq.has_points  # the rest of the Sequence protocol

    def __getitem__(self, f):
        frame = self._seq[f]
        if f != 2:
            return frame

        class Frame:
            gt, detections, timestamp = frame.gt, frame.detections, frame.timestamp
            points = frame.points[:, :1].copy()
        return Frame()


def test_an_error_on_the_points_thread_surfaces_and_leaves_no_recording(tmp_path):
    seq = _BrokenPoints(SimulatedSequence(SimConfig(frames=5, actors=5), seed=1))
    with pytest.raises(ValueError, match="points must be"):
        record_sequence(seq, "simulated", tmp_path / "x.rrd")
    assert list(tmp_path.iterdir()) == []


def test_bar_chart_bins_are_static_and_counts_per_frame(recorded):
    path, summary = recorded
    store = RrdReader(path).store()
    counts = _rows(store, R.PATH_AC_FRAME, "BarChart:values")
    assert [f for f, _ in counts] == list(range(8))
    static = [c for c in store.stream().filter(content=f"/{R.PATH_AC_FRAME}", components="BarChart:abscissa")]
    assert static and all(c.is_static for c in static)
    # The judgement's colours, as in the report: correct green, incorrect red.
    for path, rgb in ((R.PATH_AC_CORRECT, R.CORRECT_RGB), (R.PATH_AC_INCORRECT, R.INCORRECT_RGB)):
        chunks = list(store.stream().filter(content=f"/{path}", components="BarChart:color"))
        packed = chunks[0].to_record_batch().column("BarChart:color").to_pylist()[0][0]
        assert packed >> 8 == (rgb[0] << 16) | (rgb[1] << 8) | rgb[2], path
    from ssda_viz.report import CORRECT, INCORRECT

    assert CORRECT == "#%02x%02x%02x" % R.CORRECT_RGB and INCORRECT == "#%02x%02x%02x" % R.INCORRECT_RGB


def test_track_colours_equal_the_scalar_ones_cached_or_not():
    ids = np.r_[np.arange(0, 3000), np.arange(1_000_000, 1_001_000), 2_000_000 + np.arange(500)]
    for _ in range(2):  # computed, then from the cache
        np.testing.assert_array_equal(R.track_colors(ids), np.array([R.track_color(i) for i in ids], np.uint8))
    assert R.track_colors([]).shape == (0, 3)


def test_heatmaps_are_readable_images_of_the_recorded_matrices(recorded):
    """Each frame's heat map is a PNG of its matrix: one cell per (track, detection), the matched
    cells outlined (white; association errors red, missed matches orange: over the classes, as
    many of each as the judgement counts), a colour scale below; every frame of a class on one
    canvas size (the viewer's panel keeps its scale); a frame with no tracks or no detections is
    a line of text, never a cell."""
    import io

    from PIL import Image

    from ssda_core.data import CLASSES
    from ssda_viz import heatmap as H

    path, summary = recorded
    store = RrdReader(path).store()
    left, seen = H.left_margin(["x" * H.LABEL_CHARS]), {"matched": 0, "wrong": 0, "missed": 0}
    for c in CLASSES:
        matrices = dict(_rows(store, f"{R.PATH_ASSOCIATION}/{c}/matrices", "Tensor:data"))
        images = _rows(store, f"{R.PATH_ASSOCIATION}/{c}/heatmap", "EncodedImage:blob")
        assert [f for f, _ in images] == sorted(matrices)
        shapes = {f: tuple(d["size"] if isinstance(d, dict) else d for d in v[0]["shape"])[1:] for f, v in matrices.items()}
        size = H.canvas_size((max(t for t, _ in shapes.values()), max(d for _, d in shapes.values())), [])
        for f, blob in images:
            img = np.asarray(Image.open(io.BytesIO(bytes(blob[0]))).convert("RGB"))
            assert (img.shape[1], img.shape[0]) == size, (c, f)
            T, D = shapes[f]
            if T == 0 or D == 0:
                assert not (img[44:] != H.BACKGROUND).any()  # the sentence at the top, not a cell
                continue
            matched = np.asarray(matrices[f][0]["buffer"], np.float32).reshape(4, T, D)[2] > 0
            corners = np.array([[tuple(img[44 + i * H.CELL + 1, left + j * H.CELL + 1]) for j in range(D)] for i in range(T)])
            white, red, orange = (np.all(corners == rgb, axis=-1) for rgb in (H.MATCH_OUTLINE, H.ERROR_OUTLINE, H.MISSED_OUTLINE))
            assert np.array_equal(white | red, matched) and not (orange & matched).any(), (c, f)
            seen["matched"] += int(matched.sum())
            seen["wrong"] += int(red.sum())
            seen["missed"] += int(orange.sum())
    judged = summary.judgement
    assert seen["matched"] == sum(judged[k] for k in ("correct", "id_switch", "truth_to_fp", "fp_to_fp"))
    assert seen["wrong"] == judged["id_switch"] + judged["truth_to_fp"] > 0 and seen["missed"] == judged["missed"], (seen, judged)


@pytest.mark.parametrize("mode", ["track", "results", "compare"])
def test_each_mode_opens_a_layout_without_an_empty_panel(tmp_path, mode):
    """The tracker run, a results folder replayed and two compared each get their own layout,
    and every panel it shows has data in the recording (no "No data available")."""
    seq = SimulatedSequence(SimConfig(frames=6, actors=10), seed=4)
    boxes = {"results": seq.gt} if mode != "track" else {}
    if mode == "compare":
        boxes["compare"] = seq.gt.select(seq.gt.track_ids % 2 == 0)  # B: half the truth
    summary = record_sequence(seq, "simulated", tmp_path / "r.rrd", point_stride=8, **boxes)
    assert summary.panels[0] == "world" and (("association/Car/heatmap" in summary.panels) == (mode == "track"))
    assert ("log/compare" in summary.panels) == (mode == "compare")
    paths = RrdReader(tmp_path / "r.rrd").store().schema().entity_paths()
    empty = [o for o in summary.panels if not any(p == f"/{o}" or p.startswith(f"/{o}/") for p in paths)]
    assert not empty, (mode, empty)


def test_an_empty_matrix_is_a_sentence():
    from ssda_viz.heatmap import draw_heatmap

    img = draw_heatmap("Car", np.zeros((0, 3)), np.zeros((0, 3), bool), 11.0, [], ["d0 .9", "d1 .8", "d2 .1"])
    assert img.shape[0] == 40 and (img > 200).any()  # text on the dark background
    cells = draw_heatmap("Car", np.array([[0.0]]), np.array([[True]]), 11.0, ["track 1"], ["d0 .9"])
    # A distance of 0 is the colour map's dark end, outlined as a match.
    assert tuple(cells[44 + 19, 70 + 3]) == tuple(int(c) for c in (68, 1, 84))


def test_debugger_and_report_judge_every_association_alike(tmp_path):
    """One judgement: the debugger's counts per kind and of missed matches equal the library's
    (which the report and report --json use) for the same sequence; every association that is
    not correct is in the error log under its kind, carried false positives at INFO level."""
    from ssda_core.evaluation.judgement import KIND_NAMES, KINDS, judge_sequence

    seq = SimulatedSequence(SimConfig(frames=40, actors=25), seed=4)
    summary = record_sequence(seq, "simulated", tmp_path / "j.rrd", point_stride=16)
    missed: list = []
    judged = judge_sequence(seq, "simulated", missed=missed)[1]
    library = {k: int((judged.kind == k).sum()) for k in KINDS}
    assert summary.judgement == {**library, "missed": len(missed)}
    assert summary.judgement["fp_to_fp"] > 0 and summary.judgement["correct"] > 0
    store = RrdReader(tmp_path / "j.rrd").store()
    texts = [t for _, v in _rows(store, R.PATH_ERROR_LOG, "TextLog:text") for t in v if t.startswith("frame ")]
    # The errors panel holds the association errors and nothing else of the judgement.
    for kind in ("id_switch", "truth_to_fp"):
        assert sum(KIND_NAMES[kind] in t for t in texts) == library[kind], kind
    assert len(texts) == library["id_switch"] + library["truth_to_fp"]
    carried = [t for _, v in _rows(store, R.PATH_CARRIED_LOG, "TextLog:text") for t in v]
    assert len(carried) == library["fp_to_fp"] > 0 and all(KIND_NAMES["fp_to_fp"] in t for t in carried)
    assert all(lv == ["INFO"] for _, lv in _rows(store, R.PATH_CARRIED_LOG, "TextLog:level"))
    missed_lines = [t for _, v in _rows(store, R.PATH_MISSED_LOG, "TextLog:text") for t in v]
    assert len(missed_lines) == len(missed)
    # The error count is the association errors: not the missed matches, nor the carried false positives.
    assert summary.errors == library["id_switch"] + library["truth_to_fp"]


def test_each_track_has_its_own_entities(recorded):
    """world/track/<id>: the track's box in the frames it is reported, with a trail ending at
    its centre; track/<id>/ac: one AC per association it made (as many as the matrices' matches),
    its judgement beside it."""
    path, summary = recorded
    store = RrdReader(path).store()
    updated = _rows(store, R.PATH_UPDATED, "Boxes3D:labels")
    reported: dict[int, list[int]] = {}
    for f, labels in updated:
        for label in labels:
            reported.setdefault(int(label.split()[1]), []).append(f)
    assert reported
    for tid, frames in reported.items():
        rows = _rows(store, f"{R.PATH_TRACK}/{tid}", "Boxes3D:centers")
        boxes = [(f, v) for f, v in rows if v]
        assert [f for f, _ in boxes] == frames, tid
        # Emptied the first frame after each run of frames it is reported in (not drawn while it is not).
        assert [f for f, v in rows if not v] == [f + 1 for f in frames if f + 1 not in frames and f + 1 < summary.frames], tid
        trail = [(f, v) for f, v in _rows(store, f"{R.PATH_TRACK}/{tid}/trail", "LineStrips3D:strips") if len(v[0])]
        assert [f for f, _ in trail] == frames
        last = np.asarray(trail[-1][1][0], np.float32)[-1]
        assert np.allclose(last, np.asarray(boxes[-1][1][0], np.float32), atol=1e-4)
        assert len(trail[-1][1][0]) <= min(len(frames), R.TRAIL_FRAMES)
    matches = sum(int((np.asarray(v[0]["buffer"], np.float32).reshape(4, *[d["size"] if isinstance(d, dict) else d
                                                                           for d in v[0]["shape"]][1:])[2] > 0).sum())
                  for c in ("Car", "Pedestrian", "Cyclist")
                  for _, v in _rows(store, f"{R.PATH_ASSOCIATION}/{c}/matrices", "Tensor:data"))
    paths = set(store.schema().entity_paths())
    acs = [p for p in paths if p.startswith(f"/{R.PATH_TRACK_SERIES}/") and p.endswith("/ac")]
    n_ac = sum(len(_rows(store, p[1:], "Scalars:scalars")) for p in acs)
    judged = sum(len(_rows(store, p[1:].replace("/ac", "/judgement"), "TextLog:text")) for p in acs)
    assert n_ac == matches > 0 and judged == n_ac
    kinds = [t for p in acs for _, v in _rows(store, p[1:].replace("/ac", "/judgement"), "TextLog:text") for t in v]
    assert kinds.count("correct") == summary.judgement["correct"]


def test_the_last_frame_shows_exactly_the_live_tracks(tmp_path, kitti_dataset):
    """Issue 30: on KITTI val sequence 19, frames 0:200, a track's entity holds a box at frame 199
    only if the tracker reports it there (ended tracks were drawn to the end: track 33, reported
    at frame 18 only, was still drawn at 199)."""
    from ssda_core.tracking import track_frames

    seq = kitti_dataset.sequence("0019")
    record_sequence(seq, "pointrcnn", tmp_path / "s.rrd", (0, 200))
    live = next(s for s in track_frames(seq, "pointrcnn") if s.index == 199).output.tracks.track_ids
    store = RrdReader(tmp_path / "s.rrd").store()
    paths = [p[1:] for p in store.schema().entity_paths() if p.count("/") == 3 and p.startswith(f"/{R.PATH_TRACK}/")]
    drawn = set()
    for path in paths:
        latest = [v for f, v in _rows(store, path, "Boxes3D:centers") if f <= 199]
        if latest and latest[-1]:
            drawn.add(int(path.rsplit("/", 1)[1]))
    assert len(paths) > 3 * len(live) > 0
    assert drawn == set(map(int, live))


def test_a_results_recording_logs_no_value_where_there_is_none(tmp_path):
    """Issue 30: with --results there are no matches and no ACs; the series of them are absent
    (they were 0.0 on every frame), the track counts and association errors are there."""
    seq = SimulatedSequence(SimConfig(frames=6, actors=6), seed=1)
    record_sequence(seq, "simulated", tmp_path / "r.rrd", point_stride=16, results=seq.gt)
    store = RrdReader(tmp_path / "r.rrd").store()
    values = {n: _rows(store, f"{R.PATH_SERIES}/{n}", "Scalars:scalars") for n in ("tracks", "association_errors", "matches", "mean_ac")}
    assert len(values["tracks"]) == len(values["association_errors"]) == 6
    assert values["matches"] == [] and values["mean_ac"] == []


def test_the_screenshot_command_saves_the_layout_at_a_frame(recorded, tmp_path):
    """`ssda-viz screenshot RRD --frame N --out PNG`: the real viewer's picture of the recording
    (what docs/recording.md shows); a missing recording is one line, exit 2."""
    from PIL import Image

    path, _ = recorded
    r = cli("screenshot", path, "--frame", "5", "--out", tmp_path / "shot.png")
    assert r.returncode == 0, r.stderr
    img = np.asarray(Image.open(tmp_path / "shot.png").convert("RGB")).astype(int)
    assert img.shape[1] >= 800 and img.std() > 5 and len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    r = cli("screenshot", tmp_path / "none.rrd", "--out", tmp_path / "no.png")
    assert r.returncode == 2 and r.stderr.strip() == f"error: {tmp_path / 'none.rrd'}: recording not found"
    assert not (tmp_path / "no.png").exists()


def test_world_coordinates_keep_the_world_still_and_move_the_ego(tmp_path):
    """`--coordinates world`: each frame's ego pose (relative to the first recorded) is the
    transform of the 3D entities' parents, so a parked car's truth box, moved by it, stays at
    one place in the world while the ego drives; the ego's own box moves by the same pose. In
    ego coordinates no transform is logged. A dataset without poses is one line, exit 2."""
    seq = SimulatedSequence(SimConfig(frames=8, actors=10), seed=5)
    record_sequence(seq, "simulated", tmp_path / "w.rrd", point_stride=8, world=True)
    store = RrdReader(tmp_path / "w.rrd").store()
    poses = {}
    for f, t in _rows(store, R.PATH_GT, "Transform3D:translation"):
        poses.setdefault(f, {})["t"] = np.asarray(t[0], float)
    for f, m in _rows(store, R.PATH_GT, "Transform3D:mat3x3"):
        poses[f]["m"] = np.asarray(m[0], float).reshape(3, 3).T  # stored column-major
    assert sorted(poses) == list(range(8))
    np.testing.assert_allclose(poses[0]["t"], 0, atol=1e-5)
    origin = np.linalg.inv(seq[0].ego_pose)
    for f in range(8):
        want = origin @ seq[f].ego_pose
        np.testing.assert_allclose(poses[f]["t"], want[:3, 3], atol=1e-3)
        np.testing.assert_allclose(poses[f]["m"], want[:3, :3], atol=1e-5)
    assert np.linalg.norm(poses[7]["t"]) > 1.0  # the ego drove
    # A pedestrian walking 0.7 s moves under a metre in the world, moved by the logged poses, while
    # in the LiDAR's coordinates it moves with the ego (measured: 7.3 m in the LiDAR's, 0.72 m in the world).
    gt = seq.gt
    first, last = gt.select(gt.frames == 0), gt.select(gt.frames == 7)
    moves = []
    for tid in np.intersect1d(first.track_ids, last.track_ids):
        a = first.params[first.track_ids == tid][0, :3]
        b = last.params[last.track_ids == tid][0, :3]
        world_move = np.linalg.norm((poses[0]["m"] @ a + poses[0]["t"]) - (poses[7]["m"] @ b + poses[7]["t"]))
        moves.append((np.linalg.norm(a - b), world_move))
    assert any(lidar > 5.0 and world < 1.0 for lidar, world in moves), moves
    # Every posed parent carries the pose; ego coordinates log none.
    paths = store.schema().entity_paths()
    assert all(any(c.num_rows for c in store.stream().filter(content=f"/{p}", components="Transform3D:translation"))
               for p in R.POSED if p != R.PATH_COMPARE and f"/{p}" in paths)
    record_sequence(seq, "simulated", tmp_path / "e.rrd", point_stride=8)
    assert not _rows(RrdReader(tmp_path / "e.rrd").store(), R.PATH_GT, "Transform3D:translation")


def test_world_coordinates_without_poses_is_one_line(kitti_root, tmp_path):
    r = cli("sequence", kitti_root, "--seq", "1", "--detections", "pointrcnn", "--frames", "0:3",
                "--coordinates", "world", "--out", tmp_path / "k.rrd")
    assert r.returncode == 2 and r.stderr.strip().startswith("error: --coordinates world: 0001 frame 0 has no ego pose")
    assert not list(tmp_path.iterdir())
