"""The visual debugger: run the tracker over a sequence and stream every frame into a Rerun
recording (points, truth, detections, tracks, association matrices, confidences, errors),
with optional headless renders."""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ssda_core.data import CLASSES, FRAME_PERIOD_S, Boxes, point_box_labels
from ssda_core.errors import ConfigError
from ssda_core.evaluation import COUNTED, KIND_NAMES, MISSED, FrameJudge, FrameJudgement
from ssda_core.io import PartialFile, short_write
from ssda_core.tracking import TrackerConfig, replay_frames, track_frames

from . import recording as R
from .bev import BevFrame, BevView, draw_bev
from .render import (
    DETECTION_RGB,
    TRUTH_RGB,
    BoxLayer,
    View,
    annotate,
    contact_sheet,
    paint_by_label,
    render_layers,
    write_png,
    xyz_and_height_colors,
)


@dataclass(frozen=True)
class RenderOptions:
    directory: Path
    every: int = 1
    view: str = "bev"
    log_images: bool = True
    video: Path | None = None  # also write the renders as an MP4 (H.264, through imageio's ffmpeg)
    size: tuple[int, int] = (1024, 768)  # width, height in pixels


SHEET_THUMBS = 48  # renders a contact sheet shows at most (every other one dropped beyond): memory stays bounded


class _Renders:
    """Where each render goes: a PNG, the contact sheet's thumbnails (at most
    :data:`SHEET_THUMBS`, spread over the sequence) and, with ``video``, a frame of the MP4,
    written under a partial name and renamed when the recording ends well."""

    def __init__(self, options: RenderOptions, fps: float):
        self.options = options
        self.thumbs: list[np.ndarray] = []
        self.keep_every, self.seen = 1, 0
        self._writer = self._video = None
        if options.video is not None:
            import imageio.v2 as imageio

            # A partial name of this run's own (two runs writing one video never mix), checked
            # whole before the rename: ffmpeg only logs a full disk and leaves an MP4 that will
            # not open.
            self._video = PartialFile(options.video, ".partial.mp4", verify=self._verify)
            self._writer = imageio.get_writer(self._video.path, format="FFMPEG", fps=fps, codec="libx264", quality=7,
                                              macro_block_size=16, ffmpeg_log_level="quiet")

    def add(self, image: np.ndarray) -> None:
        from PIL import Image

        if self.seen % self.keep_every == 0:
            h, w = image.shape[:2]
            self.thumbs.append(np.asarray(Image.fromarray(image).resize((320, int(h * 320 / w)))))
            if len(self.thumbs) > SHEET_THUMBS:
                self.thumbs, self.keep_every = self.thumbs[::2], 2 * self.keep_every
        self.seen += 1
        if self._writer is not None:
            try:
                self._writer.append_data(image)
            except OSError as e:  # ffmpeg gone (its pipe broken): it could not write the file
                raise short_write(self.options.video, f"ffmpeg stopped: {e.strerror or e}") from None

    def _verify(self, partial: Path) -> str | None:
        import imageio_ffmpeg

        try:
            self._writer.close()
            frames, _ = imageio_ffmpeg.count_frames_and_secs(str(partial))
        except (OSError, RuntimeError) as e:
            return f"an MP4 ffmpeg cannot read back ({type(e).__name__})"
        if frames != self.seen:
            return f"an MP4 of {frames} frames, where {self.seen} were written"
        return None

    def close(self, ok: bool) -> None:
        if self._writer is None:
            return
        if ok:
            self._video.commit()  # checked, then renamed (or deleted, raising)
            return
        try:
            self._writer.close()
        except Exception:  # ffmpeg already gone: the partial file goes all the same
            pass
        self._video.discard()


@dataclass
class RecordSummary:
    """What :func:`record_sequence` recorded. ``judgement``: the recorded frames' associations
    per kind and their missed matches (:data:`~ssda_core.evaluation.judgement.COUNTED`; the
    report's counts for the same frames); ``errors``: the association errors among them
    (:data:`~ssda_core.evaluation.judgement.ERROR_KINDS`)."""

    path: Path
    frames: int = 0
    boxes_per_frame: list[int] = field(default_factory=list)  # reported tracks
    matrix_shapes: list[dict[str, tuple[int, int]]] = field(default_factory=list)
    errors: int = 0
    judgement: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTED, 0))
    # With a second results folder (compare): its counts, and the frames whose association
    # errors differ between the two.
    compare_judgement: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTED, 0))
    differing_frames: list[int] = field(default_factory=list)
    renders: list[Path] = field(default_factory=list)
    panels: list[str] = field(default_factory=list)  # the entity each visible panel of the layout shows
    contact_sheet: Path | None = None
    video: Path | None = None


def record_sequence(
    sequence,
    source: str,
    path: str | Path,
    frames: tuple[int, int] | None = None,
    properties: dict[str, str] | None = None,
    config: TrackerConfig | None = None,
    classes=CLASSES,
    point_stride: int = 1,
    render: RenderOptions | None = None,
    on_frame: Callable[[], None] | None = None,
    embedding=None,
    hard_negative_anchors: int = 3,
    flush_every: int = 10,
    viewer_url: str | None = None,
    compute=None,
    association=None,
    results: Boxes | None = None,
    compare: Boxes | None = None,
    world: bool = False,
) -> RecordSummary:
    """Track ``sequence`` with detections ``source`` ("gt" for truth boxes) and record it.

    ``frames`` (A, B): record frames A..B-1. The sequence is still tracked and judged from its
    first frame (the frames before A are not recorded), so any window shows what the full run
    shows in it. ``on_frame`` is called once per frame tracked (B of them).

    With an ``embedding`` model (and point clouds), also log hard negatives for a few anchors
    per frame (see :func:`_log_hard_negatives`), embedded through
    :class:`ssda_core.embedding.model.FastEmbedding` on ``compute`` (a
    :class:`ssda_core.embedding.compute.ComputePlan`; default what this machine does natively). Per-frame data is sent ``flush_every`` frames
    at a time (see :class:`~ssda_viz.recording.FrameColumns`). With ``viewer_url`` the
    recording also streams live to that viewer. ``config`` and ``association`` (a
    :class:`ssda_core.tracking.costs.AssociationCost`, e.g. a learned association) track as ``track`` does.

    ``results`` (any tracker's boxes with track ids and frames, e.g.
    :func:`ssda_core.evaluation.kitti_mot.results_boxes`) records those tracks instead of
    running the tracker: no matrices then, and each track's step from its box in one frame to
    its box in the next is judged against the truth like an association
    (:meth:`~ssda_core.evaluation.judgement.FrameJudge.judge_tracks`). ``compare`` (with
    ``results``): a second tracker's boxes, recorded beside them (``world/compare``) and judged
    the same way; the frames whose judgements differ are listed (``log/compare``,
    ``summary.differing_frames``).

    ``world``: record in world coordinates: each frame's ego pose, relative to the first frame
    recorded, is logged as the transform of the 3D entities' parents (:data:`ssda_viz.recording.POSED`),
    so the world stays still and the ego moves (the sequence must have ego poses)."""
    start, stop = frames if frames is not None else (0, sequence.num_frames)
    if embedding is not None:
        from ssda_core.embedding import FastEmbedding

        embedding = FastEmbedding(embedding, compute)
    summary = RecordSummary(Path(path))
    renders = _Renders(render, fps=1.0 / (FRAME_PERIOD_S * render.every)) if render is not None else None
    previous_crops: dict[int, np.ndarray] = {}  # track id -> crop of its last detection
    config = config if config is not None else TrackerConfig.default()
    gates = {c: config.for_class(c).gate for c in classes}
    steps = (replay_frames(sequence, source, results, classes) if results is not None
             else track_frames(sequence, source, config, classes, association=association))
    judge, judge_compare = FrameJudge(), FrameJudge()
    # The logger stops before the recording closes (or is discarded, on an error); the video
    # is renamed into place only if everything went well.
    blueprint = R.default_blueprint("compare" if compare is not None else "results" if results is not None else "track",
                                    classes, truth=sequence.gt is not None, renders=render is not None and render.log_images,
                                    hard_negatives=embedding is not None and sequence.has_points, world=world)
    summary.panels = R.panel_origins(blueprint)
    posed = [p for p in R.POSED if p != R.PATH_COMPARE or compare is not None]
    with _closing(renders), R.Recording(path, viewer_url=viewer_url, blueprint=blueprint) as rec_file, _FrameLogger(rec_file.stream, summary, gates, start, stop, point_stride, flush_every, posed if world else None) as logger:
        rec = rec_file.stream
        R.log_static(rec, {"source": source, "sequence": sequence.name, "classes": ",".join(classes),
                           "coordinates": "world" if world else "ego", **(properties or {})})
        R.log_ego_box(rec)
        for step in steps:
            f, frame = step.index, step.frame
            if f >= stop:
                break
            judged = judge.judge(step) if frame.gt is not None else None
            other = compare.in_frame(f) if compare is not None else None
            judged_other = judge_compare.judge_tracks(f, other, frame.gt) if other is not None and frame.gt is not None else None
            if f < start:
                if on_frame is not None:
                    on_frame()
                continue
            if world and frame.ego_pose is None:
                raise ConfigError(f"coordinates world: {sequence.name} frame {f} has no ego pose (the dataset holds none: "
                                  "record it in ego coordinates)", field="coordinates")
            points = frame.points
            errors = error_boxes(step, judged)  # the same red boxes in the recording and the render
            logger.submit(step, points, judged, errors, other, judged_other)
            R.set_time(rec, f, step.timestamp)  # for what this thread logs directly: renders, hard negatives

            # Every render-every-th frame, and every frame with an association error whatever
            # render-every says (those go to the PNGs only: the video and the contact sheet keep
            # their even pace).
            regular = render is not None and (f - start) % render.every == 0
            if render is not None and (regular or (judged is not None and judged.errors.any())):
                image = _render(points, frame.gt, step.detections, step.output.tracks, errors, classes,
                                render.view, render.size, f"{sequence.name} frame {f}")
                png = render.directory / f"{sequence.name}_{f:06d}_{render.view}.png"
                write_png(png, image)
                summary.renders.append(png)
                if regular:
                    renders.add(image)
                if render.log_images:
                    R.log_image(rec, f"{R.PATH_RENDER}/{render.view}", image)

            if embedding is not None and points is not None:
                previous_crops = _log_hard_negatives(rec, embedding, step.output.records, step.detections, points,
                                                     previous_crops, hard_negative_anchors)
            if on_frame is not None:
                on_frame()
    if renders is not None:
        if renders.thumbs:
            sheet = render.directory / f"{sequence.name}_contact_sheet.png"
            write_png(sheet, contact_sheet(renders.thumbs, thumb_width=320))
            summary.contact_sheet = sheet
        summary.video = render.video
    return summary


LISTED = 4  # tracks named per kind and side in a comparison line


def compare_line(frame: int, a: FrameJudgement, b: FrameJudgement) -> str:
    """The line naming how two trackers' judgements of a frame differ: each kind (of
    :data:`~ssda_core.evaluation.COUNTED` but correct) whose count per class differs, both
    sides' count and tracks; "" where they agree. Track ids are each tracker's own, so tracks
    are compared by count, and named to be found.

    Example:
        >>> from ssda_core.evaluation import FrameJudge
        >>> empty = FrameJudge().judge_tracks(0, Boxes(np.zeros((0, 7)), np.zeros(0, str)), None)
        >>> compare_line(0, empty, empty)
        ''
    """
    parts = []
    for kind in (k for k in COUNTED if k != "correct"):
        sides = [sorted(zip(j.class_name[j.kind == kind], j.track[j.kind == kind])) for j in (a, b)]
        if sorted(c for c, _ in sides[0]) == sorted(c for c, _ in sides[1]):
            continue

        def named(side) -> str:
            names = [R.short_track(c, t) for c, t in side[:LISTED]]
            return f"{len(side)}" + (f" ({', '.join(names)}{', ...' if len(side) > LISTED else ''})" if side else "")

        parts.append(f"{KIND_NAMES[kind]} A {named(sides[0])}, B {named(sides[1])}")
    return f"frame {frame}: " + "; ".join(parts) if parts else ""


def judged_cells(judged: FrameJudgement | None, record) -> tuple[np.ndarray, np.ndarray]:
    """(T, D) bool masks of a class's matrix (``record``): the matches that are association
    errors, and the missed matches (a track beside its object's detection, unmatched)."""
    shape = record.mahalanobis.shape
    wrong, missed = np.zeros(shape, bool), np.zeros(shape, bool)
    if judged is None:
        return wrong, missed
    row_of = {int(t): r for r, t in enumerate(record.track_ids)}
    col_of = {int(d): j for j, d in enumerate(record.detection_indices)}
    for i in np.nonzero((judged.class_name == record.class_name) & (judged.errors | (judged.kind == MISSED)))[0]:
        r, j = row_of.get(int(judged.track[i])), col_of.get(int(judged.detection[i]))
        if r is not None and j is not None:
            (missed if judged.kind[i] == MISSED else wrong)[r, j] = True
    return wrong, missed


def error_boxes(step, judged: FrameJudgement | None) -> Boxes:
    """The boxes of a frame's association errors, drawn red on every surface: each wrong
    association's track (its prediction; a results folder's track: its box) and the detection
    it took."""
    if judged is None or not judged.errors.any():
        return Boxes(np.zeros((0, 7)), np.zeros(0, str))
    i = np.nonzero(judged.errors)[0]
    tracks = Boxes(judged.track_box[i], judged.class_name[i], track_ids=judged.track[i])
    taken = judged.detection[i][judged.detection[i] >= 0]
    return Boxes.concatenate([tracks, step.detections.select(taken)])


@contextmanager
def _closing(renders: "_Renders | None"):
    try:
        yield
    except BaseException:
        if renders is not None:
            renders.close(ok=False)
        raise
    if renders is not None:
        renders.close(ok=True)


def box_layers(gt: Boxes | None, dets: Boxes, tracks: Boxes, errors: Boxes, classes,
               shown: dict[str, bool] | None = None) -> list[BoxLayer]:
    """A frame's boxes as render layers, in the judgement's colours: detections, the reported
    tracks with their ids, the association errors in red (the error log's boxes: a track's
    prediction and the detection it took or missed) and, drawn last so that it shows over the
    tracks, the truth (when the dataset has it);
    ``shown`` (layer name -> bool, e.g. the window's toggles) leaves layers out."""
    shown = shown or {}
    layers = []
    if shown.get("detections", True):
        layers.append(BoxLayer("detections", dets, np.tile(np.uint8(DETECTION_RGB), (len(dets), 1)), legend_rgb=DETECTION_RGB))
    if shown.get("tracks", True):
        layers.append(BoxLayer("tracks (id)", tracks, R.track_colors(tracks.track_ids), [str(i) for i in tracks.track_ids]))
    if gt is not None and shown.get("errors", True):
        layers.append(BoxLayer("association errors", errors, np.tile(np.uint8(R.INCORRECT_RGB), (len(errors), 1)),
                               legend_rgb=R.INCORRECT_RGB))
    if gt is not None and shown.get("truth", True):  # last: drawn over the tracks, as the devkit draws truth
        g = gt.select(np.isin(gt.class_names, classes))
        layers.append(BoxLayer("truth", g, np.tile(np.uint8(TRUTH_RGB), (len(g), 1)), legend_rgb=TRUTH_RGB))
    return layers


def _render(points, gt: Boxes | None, dets: Boxes, tracks: Boxes, errors: Boxes, classes, view: str,
            size: tuple[int, int], title: str) -> np.ndarray:
    """A headless render of a frame: "bev" drawn as the devkit draws a tracking frame
    (:func:`ssda_viz.bev.draw_bev`), "chase" by Open3D (:func:`box_layers`, each layer in the
    legend); the frame in the title."""
    title = title if gt is not None else f"{title} (no truth)"
    if view == "bev":
        truth = gt.select(np.isin(gt.class_names, classes)) if gt is not None else None
        frame = BevFrame(points, truth, dets, tracks, (R.track_colors(tracks.track_ids) * 0.8).astype(np.uint8), errors)
        return draw_bev(frame, BevView(width=size[0], height=size[1]), title)
    camera = View(kind=view, width=size[0], height=size[1])
    layers = box_layers(gt, dets, tracks, errors, classes)
    return annotate(render_layers(points, layers, camera), camera, layers, title)


class _FrameLogger:
    """Logs each tracked frame (points, boxes, matrices, judgement, histograms, series) on one
    background thread while the main thread simulates and tracks the next frame: on two
    cores, the logging then overlaps the work it would otherwise add to. Compiled kernels,
    numpy and Rerun's encoder release the GIL for most of the points' work. Frames are logged
    in order, at most one in flight (memory stays bounded); an error surfaces at the next
    :meth:`submit` or when the block ends. The summary's per-frame fields are filled here."""

    def __init__(self, rec, summary: RecordSummary, gates: dict[str, float], start: int, stop: int,
                 point_stride: int, flush_every: int, posed: list[str] | None = None):
        self._rec = rec
        self._summary = summary
        self._gates = gates
        self._start, self._stop = start, stop
        self._point_stride = point_stride
        self._columns = R.FrameColumns(rec, every=flush_every)
        self._correct_ac: list[float] = []
        self._incorrect_ac: list[float] = []
        self._series_frames: list[int] = []
        self._series_times: list[float] = []
        self._series: dict[str, list[float]] = {"tracks": [], "matches": [], "mean_ac": [], "association_errors": []}
        self._trails: dict[int, deque] = {}  # track id -> its last centres
        self._shown: set[int] = set()  # the tracks whose entities hold a box now
        self._shown_compare: set[int] = set()  # the same for the compared tracker's
        self._recent_ac: dict[int, deque] = {}  # track id -> its last 5 ACs
        self._posed = posed  # world coordinates: the entities whose transform is the ego pose; None: ego coordinates
        self._origin_inv: np.ndarray | None = None  # the first recorded frame's pose, inverted
        self._heatmaps: dict[str, R.HeatmapStream] = {}  # class -> its matrices, drawn at the end on one canvas
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="ssda-logger")
        self._pending = None
        self._points_static_logged = False

    def submit(self, step, points: np.ndarray | None, judged: FrameJudgement | None, errors: Boxes,
               compare: Boxes | None = None, judged_compare: FrameJudgement | None = None) -> None:
        self._wait()
        self._pending = self._pool.submit(self._log_frame, step, points, judged, errors, compare, judged_compare)

    def __enter__(self) -> "_FrameLogger":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._wait()
                self._pool.submit(self._finish).result()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def _wait(self) -> None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            pending.result()

    def _finish(self) -> None:
        self._columns.flush()
        for heatmaps in self._heatmaps.values():
            heatmaps.send()
        # The scalar series go in one call each at the end.
        R.send_series(self._rec, self._series_frames, self._series_times, self._series)

    def _log_frame(self, step, points: np.ndarray | None, judged: FrameJudgement | None, errors: Boxes,
                   compare: Boxes | None, judged_compare: FrameJudgement | None) -> None:
        out_columns, summary = self._columns, self._summary
        f, ts, gt, dets, out = step.index, step.timestamp, step.frame.gt, step.detections, step.output
        out_columns.begin_frame(f, ts)  # also sets this thread's time (Rerun's time is per thread)
        if f == self._start:
            R.log_error(out_columns, "association errors (ID switch, object <-> false positive) are listed here, frame by "
                        "frame; missed matches and false positives carried on have panels of their own. Track ids: each "
                        "class counts from its own million (the first class 0.., the second 1000000.., the third "
                        "2000000..)", level="INFO")
            # Say what the recording cannot hold, in the recording itself.
            if gt is None:
                R.log_error(out_columns, NO_TRUTH, level="WARN")
            if points is None:
                R.log_error(out_columns, NO_POINTS, level="WARN")
        tracks = out.tracks
        pose = np.eye(4)  # this frame's LiDAR in the recording's coordinates
        if self._posed is not None:
            if self._origin_inv is None:
                self._origin_inv = np.linalg.inv(step.frame.ego_pose)
            pose = self._origin_inv @ step.frame.ego_pose
            R.log_ego_pose(out_columns, pose, self._posed)
        if points is not None:
            self._log_points(points[::self._point_stride], tracks)
        if gt is not None:
            # Truth labelled by object, as the error lines name them ("object 17").
            R.log_boxes(out_columns, R.PATH_GT, gt, np.full((len(gt), 3), 200, np.uint8), [f"object {i}" for i in gt.track_ids])
        R.log_boxes(out_columns, R.PATH_DETECTIONS, dets, np.tile(np.uint8([255, 220, 60]), (len(dets), 1)), [f"{s:.2f}" for s in dets.scores])
        colours = R.track_colors(tracks.track_ids)
        R.log_boxes(out_columns, R.PATH_UPDATED, tracks, colours, [f"track {i}" for i in tracks.track_ids])
        for k, tid in enumerate(map(int, tracks.track_ids)):
            # The trail's centres kept in the recording's coordinates and drawn in this frame's
            # LiDAR coordinates (the track's entity is moved by the pose in world coordinates).
            trail = self._trails.setdefault(tid, deque(maxlen=R.TRAIL_FRAMES))
            trail.append(pose[:3, :3] @ tracks.params[k, :3] + pose[:3, 3])
            here = (np.array(trail) - pose[:3, 3]) @ pose[:3, :3]
            R.log_track(out_columns, tid, tracks.select([k]), colours[k], here,
                        label=R.short_track(tracks.class_names[k], tid))
        shown = set(map(int, tracks.track_ids))
        for tid in sorted(self._shown - shown):  # ended (or not reported this frame): off the screen
            R.log_track_ended(out_columns, tid)
            self._trails.pop(tid, None)
        self._shown = shown

        # The judgement: one log line per association that is not correct and per missed match.
        kind_of_track = {}
        if judged is not None:
            for i, kind in enumerate(judged.kind):
                kind_of_track[int(judged.track[i])] = str(kind)
                if kind == "correct":
                    continue
                # Each kind in its own stream: only association errors in the errors panel (a false
                # positive carried on is the detector's error; a missed match has no wrong link).
                if kind == "fp_to_fp":
                    R.log_error(out_columns, judged.describe(i), "INFO", R.PATH_CARRIED_LOG)
                elif kind == MISSED:
                    R.log_error(out_columns, judged.describe(i), "WARN", R.PATH_MISSED_LOG)
                else:
                    R.log_error(out_columns, judged.describe(i), "WARN")
                if np.isfinite(judged.confidence[i]):
                    self._incorrect_ac.append(float(judged.confidence[i]))
            ok = (judged.kind == "correct") & np.isfinite(judged.confidence)
            self._correct_ac.extend(judged.confidence[ok].tolist())
            for kind, n in judged.counts().items():
                summary.judgement[kind] += n
            summary.errors += int(judged.errors.sum())

        # Per class: predicted boxes of every live track, the matrices, each match's AC.
        predicted_parts, frame_ac, n_matches, n_tracks = [], [], 0, 0
        axes: dict[str, tuple[list[str], list[str]]] = {}
        shapes = {}
        for record in out.records:
            c = record.class_name
            T, D = record.mahalanobis.shape
            shapes[c] = (T, D)
            n_tracks += T
            n_matches += len(record.matches)
            frame_ac.extend(record.confidence.tolist())
            predicted_parts.append(Boxes(record.predicted, np.full(T, c), track_ids=record.track_ids))
            base = f"{R.PATH_ASSOCIATION}/{c}"
            matched = np.zeros((T, D), np.float32)
            ac = np.zeros((T, D), np.float32)
            if len(record.matches):
                matched[record.matches[:, 0], record.matches[:, 1]] = 1.0
                ac[record.matches[:, 0], record.matches[:, 1]] = record.confidence
            R.log_association_matrices(out_columns, f"{base}/matrices", record.mahalanobis, record.association, matched, ac)
            axes[c] = ([f"track {i}" for i in record.track_ids], [f"det {j} ({dets.scores[j]:.2f})" for j in record.detection_indices])
            wrong, missed = judged_cells(judged, record)
            heatmaps = self._heatmaps.get(c) or self._heatmaps.setdefault(
                c, R.HeatmapStream(self._rec, f"{base}/heatmap", c, self._gates[c]))
            heatmaps.add(f, ts, record.mahalanobis, matched > 0, wrong, missed, [f"track {i}" for i in record.track_ids],
                         [f"d{j} {dets.scores[j]:.2f}" for j in record.detection_indices])
            for (row, _col), ac in zip(record.matches, record.confidence):
                tid = int(record.track_ids[row])
                recent = self._recent_ac.setdefault(tid, deque(maxlen=5))
                recent.append(float(ac))
                R.log_track_association(out_columns, tid, float(ac), float(np.prod(recent)), kind_of_track.get(tid))
        if compare is not None:
            self._log_compared(out_columns, f, compare, judged, judged_compare)
        R.log_axis_labels(out_columns, f"{R.PATH_ASSOCIATION}/labels", axes)
        predicted = Boxes.concatenate(predicted_parts)
        R.log_boxes(out_columns, R.PATH_PREDICTED, predicted, R.track_colors(predicted.track_ids) // 2 + 60)
        R.log_boxes(out_columns, R.PATH_ERRORS, errors, np.tile(np.uint8(R.INCORRECT_RGB), (len(errors), 1)))

        R.log_histogram(out_columns, R.PATH_AC_FRAME, np.array(frame_ac))
        # The running histograms change slowly: every 5th frame and the last.
        if judged is not None and ((f - self._start) % 5 == 0 or f == self._stop - 1):
            R.log_histogram(out_columns, R.PATH_AC_CORRECT, np.array(self._correct_ac))
            R.log_histogram(out_columns, R.PATH_AC_INCORRECT, np.array(self._incorrect_ac))
        self._series_frames.append(f)
        self._series_times.append(ts)
        self._series["tracks"].append(len(tracks) if step.replayed else n_tracks)
        self._series["matches"].append(n_matches if not step.replayed else np.nan)  # a results folder has no matches
        self._series["mean_ac"].append(float(np.mean(frame_ac)) if frame_ac else np.nan)  # no match, no mean
        self._series["association_errors"].append(summary.errors if judged is not None else np.nan)
        summary.frames += 1
        summary.boxes_per_frame.append(len(tracks))
        summary.matrix_shapes.append(shapes)

    def _log_compared(self, out_columns, f: int, compare: Boxes, judged: FrameJudgement | None,
                      judged_compare: FrameJudgement | None) -> None:
        """The compared tracker B: one entity per track (emptied when it ends, as A's), and where
        the two judgements differ, one line naming each kind that differs with its tracks."""
        for k, tid in enumerate(map(int, compare.track_ids)):
            R.log_track(out_columns, tid, compare.select([k]), np.uint8(R.COMPARE_RGB), None, R.PATH_COMPARE,
                        f"B {R.short_track(compare.class_names[k], tid)}")
        shown = set(map(int, compare.track_ids))
        for tid in sorted(self._shown_compare - shown):
            R.log_track_ended(out_columns, tid, R.PATH_COMPARE, trail=False)
        self._shown_compare = shown
        if f == self._start:
            R.log_error(out_columns, "the frames where A's and B's judgements differ: each kind whose count differs, "
                        "with the tracks (class and per-class id) on each side", "INFO", R.PATH_COMPARE_LOG)
        if judged_compare is None or judged is None:
            return
        for kind, n in judged_compare.counts().items():
            self._summary.compare_judgement[kind] += n
        text = compare_line(f, judged, judged_compare)
        if text:
            self._summary.differing_frames.append(f)
            R.log_error(out_columns, text, "WARN", R.PATH_COMPARE_LOG)

    def _log_points(self, points: np.ndarray, tracks: Boxes) -> None:
        if not self._points_static_logged:
            R.log_points_static(self._rec)
            self._points_static_logged = True
        # Coloured by height; the points inside a reported track's box take the track's colour.
        xyz, colors = xyz_and_height_colors(points)
        if len(tracks):
            paint_by_label(colors, point_box_labels(xyz, tracks.params), R.pack_rgba(R.track_colors(tracks.track_ids)))
        R.log_points(self._rec, xyz, colors)


NO_TRUTH = "no ground truth in this sequence: nothing is judged (no errors, no correct / incorrect histograms)"
NO_POINTS = "no point cloud in this sequence: boxes only (no points, crops or hard negatives)"


def _log_hard_negatives(rec, embedder, records, dets: Boxes, points: np.ndarray, previous: dict, n_anchors: int) -> dict:
    """For the ``n_anchors`` least confident matches of the frame: the anchor (the track's
    previous detection), the positive (its match now) and the hardest negative (the other
    detection of the class now most similar to the anchor), as aligned crops side by side
    under ``/hard_negatives/<k>``, with their cosines and the positive pair's CAC (one step:
    the match's AC). Returns the crops of this frame's matched and new tracks."""
    from ssda_core.data import crop_and_align

    rng = np.random.default_rng(0)
    crops = {}  # detection index -> crop

    def crop(j):
        if j not in crops:
            crops[j] = crop_and_align(points[:, :3], dets.params[j], rng=rng).points
        return crops[j]

    candidates = []  # (ac, class record, row, col)
    current = {}
    for r in records:
        for (row, col), ac in zip(r.matches, r.confidence):
            tid = int(r.track_ids[row])
            current[tid] = int(r.detection_indices[col])
            if tid in previous:
                candidates.append((float(ac), r, int(row), int(col)))
        for tid, col in zip(r.born, r.born_detections):
            current[int(tid)] = int(r.detection_indices[col])
    candidates.sort(key=lambda c: c[0])
    for k, (ac, r, row, col) in enumerate(candidates[:n_anchors]):
        tid = int(r.track_ids[row])
        pos_j = int(r.detection_indices[col])
        neg_js = [int(j) for j in r.detection_indices if int(j) != pos_j]
        anchor = previous[tid]
        batch = np.stack([anchor, crop(pos_j)] + [crop(j) for j in neg_js]).astype(np.float32)
        e = embedder.normalized(batch).cpu()
        cos = (e[1:] @ e[0]).numpy()
        base = f"{R.PATH_HARD_NEGATIVES}/{k}"
        layout = [("anchor", anchor, (255, 255, 255)), ("positive", batch[1], (80, 220, 80))]
        text = f"track {tid}, AC / CAC of the positive pair {ac:.3f}; cos(anchor, positive) {cos[0]:.3f}"
        if neg_js:
            h = int(np.argmax(cos[1:]))
            layout.append(("negative", batch[2 + h], (240, 70, 70)))
            text += f"; hardest negative: detection {neg_js[h]}, cos {cos[1 + h]:.3f}"
        for slot, (name, pts, color) in enumerate(layout):
            shifted = np.asarray(pts[:, :3], np.float32) + np.float32([0.0, -6.0 * slot, 0.0])
            rec.log(f"{base}/{name}", rr_points(shifted, color))
        rec.log(f"{base}/info", _text(text))
    for j in current.values():
        crop(j)
    return {tid: crops[j] for tid, j in current.items()}


def rr_points(points: np.ndarray, color) -> object:
    import rerun as rr

    return rr.Points3D(points, colors=[color], radii=0.03)


def _text(text: str) -> object:
    import rerun as rr

    return rr.TextDocument(text)
