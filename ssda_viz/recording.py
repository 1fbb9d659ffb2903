"""Rerun logging: one typed function per kind of data, stable entity paths, a
``RecordingStream`` passed in. ``docs/recording.md`` documents every path.

Timelines: ``frame`` (sequence index) and ``sensor_time`` (timestamp from the sequence start).
"""

from __future__ import annotations

import colorsys
import functools
import os
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from ssda_core.data import CLASSES, Boxes
from ssda_core.io import PartialFile

from .heatmap import heatmap_image, png_bytes
from .render import pack_rgba

_TENSOR_TYPE = rr.encodings.TensorDataBatch._ARROW_DATATYPE  # Rerun's Arrow type of one tensor

# Entity paths (documented in docs/recording.md).
PATH_POINTS = "world/lidar"
PATH_GT = "world/ground_truth"
PATH_DETECTIONS = "world/detections"
PATH_PREDICTED = "world/tracks/predicted"
PATH_UPDATED = "world/tracks/updated"
PATH_ERRORS = "world/errors"
PATH_ASSOCIATION = "association"  # + /<Class>/{mahalanobis,score,matches,confidence,heatmap,labels}
PATH_AC_FRAME = "confidence/frame"
PATH_AC_CORRECT = "confidence/running_correct"
PATH_AC_INCORRECT = "confidence/running_incorrect"
PATH_SERIES = "series"  # + /{tracks,matches,mean_ac,association_errors}

# The colours of a judgement, the same in the recording (histograms, error boxes) and the report.
CORRECT_RGB = (46, 157, 87)
INCORRECT_RGB = (217, 72, 59)
NEUTRAL_RGB = (51, 103, 214)  # what is not judged: all of a frame's ACs
HISTOGRAM_COLOURS = {PATH_AC_FRAME: NEUTRAL_RGB, PATH_AC_CORRECT: CORRECT_RGB, PATH_AC_INCORRECT: INCORRECT_RGB}
PATH_TRACK = "world/track"  # + /<id>: one track's box over time, + /<id>/trail: its past centres
PATH_TRACK_SERIES = "track"  # + /<id>/{ac,cac5,judgement}: one track's confidence and judgement over time
TRAIL_FRAMES = 50  # past centres a trail shows
PATH_ERROR_LOG = "log/errors"  # association errors only (ID switch, object <-> false positive)
PATH_MISSED_LOG = "log/missed_matches"  # live tracks left unmatched though their object was detected
PATH_CARRIED_LOG = "log/carried_false_positives"  # false positives carried on: the detector's errors, not association errors
PATH_COMPARE = "world/compare"  # + /<id>: sequence --compare: the second tracker's boxes, one entity per track, "B Car 53"
PATH_COMPARE_LOG = "log/compare"  # the frames where the two trackers' judgements differ, kind by kind
COMPARE_RGB = (255, 150, 40)
PATH_EGO = "world/ego"  # the ego vehicle's box (static), moved by the ego pose in world coordinates
# The parents whose Transform3D carries the ego pose in world coordinates: every per-frame
# entity of the 3D view lies under one of them (a transform applies to an entity's children).
POSED = ("world/lidar", "world/ground_truth", "world/detections", "world/tracks", "world/errors", "world/track",
         "world/compare", PATH_EGO)
COORDINATES = ("ego", "world")
PATH_RENDER = "renders"  # + /<view>
PATH_HARD_NEGATIVES = "hard_negatives"

CLASS_IDS = {name: i + 1 for i, name in enumerate(("Car", "Pedestrian", "Cyclist", "Van", "Truck", "Other"))}
AC_BINS = np.linspace(0.0, 1.0, 21)


def class_id(name: str) -> int:
    return CLASS_IDS.get(str(name), CLASS_IDS["Other"])


ID_STRIDE = 1_000_000  # each class's track ids count from its own million (the tracker's and a results folder's)


def short_track(class_name: str, track_id: int) -> str:
    """A track's short label, its class and its id within the class: ``Car 53`` for 1000053.

    Example:
        >>> short_track("Pedestrian", 1000053), short_track("Car", 7)
        ('Pedestrian 53', 'Car 7')
    """
    return f"{class_name} {int(track_id) % ID_STRIDE}"


def track_color(track_id: int) -> tuple[int, int, int]:
    """A stable, well-spread colour per track id (golden-ratio hue steps), never red: the hues
    within about 25 degrees of red belong to the association errors alone."""
    h = 0.07 + 0.80 * ((int(track_id) * 0.618033988749895) % 1.0)
    r, g, b = colorsys.hsv_to_rgb(h, 0.75, 0.95)
    return int(r * 255), int(g * 255), int(b * 255)


def track_colors(ids: np.ndarray) -> np.ndarray:
    """(N,) ids -> (N, 3) uint8 :func:`track_color` (cached: the same ids come every frame)."""
    return np.array([_cached_track_color(int(i)) for i in ids], dtype=np.uint8).reshape(-1, 3)


_cached_track_color = functools.lru_cache(maxsize=1 << 16)(track_color)


def recording_problem(path: str | Path) -> str | None:
    """What is wrong with a ``.rrd`` file, or None for a whole one: Rerun writes the footer (the
    manifest of its chunks) last, so a file cut short by a full disk, truncated, empty or not a
    recording at all has none or a broken one. Reads the footer only (milliseconds for any size)."""
    import warnings

    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a file without a footer is also a warning; the error below says it
            RrdReader(path).store()
    except Exception as e:  # Rerun raises RuntimeError / ValueError for each way a file is damaged
        said = (str(e).splitlines() or [type(e).__name__])[0]
        return f"not a whole Rerun recording: {said.rsplit(': ', 1)[-1]}"
    return None


def recording_frames(path: str | Path) -> tuple[int, int] | None:
    """The first and last frame of a recording ssda wrote (its per-frame series, logged every
    frame, small to read), or None where it has none."""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        store = RrdReader(path).store()
    frames: list[int] = []
    for chunk in store.stream().filter(content=f"/{PATH_SERIES}/**"):
        batch = chunk.to_record_batch()
        if "frame" in batch.schema.names:
            frames += [f for f in batch.column("frame").to_pylist() if f is not None]
    return (min(frames), max(frames)) if frames else None


class Recording:
    """A ``.rrd`` file being written: opened under a name of its own beside the final one,
    checked whole on :meth:`close` (Rerun's file sink only logs a failed write, so a full disk
    would otherwise leave a recording cut short) and renamed; an interrupted or failed run
    never leaves a partial recording under the final name."""

    def __init__(self, path: str | Path, application_id: str = "ssda", recording_id: str | None = None,
                 viewer_url: str | None = None, blueprint: rrb.Blueprint | None = None):
        """``viewer_url`` (``rerun+http://HOST:PORT/proxy``): also stream to that viewer, live;
        ``blueprint``: the layout it opens with (:func:`default_blueprint` when None)."""
        blueprint = blueprint if blueprint is not None else default_blueprint()
        self.path = Path(path)
        # A name of its own (mkstemp): two runs writing the same path never share a partial file.
        self._file = PartialFile(self.path, ".partial", verify=self._verify)
        self._tmp = self._file.path
        self.stream = rr.RecordingStream(application_id, recording_id=recording_id or self.path.stem)
        if viewer_url is None:
            self.stream.save(str(self._tmp), default_blueprint=blueprint)
        else:
            self.stream.set_sinks(rr.FileSink(str(self._tmp)), rr.GrpcSink(viewer_url), default_blueprint=blueprint)
        self._closed = False

    def _verify(self, tmp: Path) -> str | None:
        rr.disconnect(recording=self.stream)  # flushes the file sink and closes the file
        return recording_problem(tmp)

    def close(self) -> Path:
        if not self._closed:
            self._closed = True
            self._file.commit()  # verified, then renamed (or deleted, raising)
        return self.path

    def abort(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                rr.disconnect(recording=self.stream)
            finally:
                self._file.discard()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


MODES = ("track", "results", "compare")


def default_blueprint(mode: str = "track", classes=CLASSES, truth: bool = True, renders: bool = False,
                      hard_negatives: bool = False, world: bool = False) -> rrb.Blueprint:
    """The layout a recording opens with, one per mode and without a panel that would stay
    empty: ``track`` (the tracker run here: the 3D view beside the association heat maps, one
    tab per class; confidence histograms and series below; the errors log), ``results`` (a
    results folder replayed: no matrices, no AC) and ``compare`` (as ``results``, with the two
    trackers' differences). ``truth``: the dataset has labels (else no judgement panels);
    ``renders`` / ``hard_negatives``: the recording holds them; ``world``: world coordinates (the
    3D view's eye follows the ego).

    Example:
        >>> type(default_blueprint("compare", ("Car",), renders=True)).__name__
        'Blueprint'
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    tracked = mode == "track"
    # The tracks as one entity each (world/track/<id>: select one to follow it); the batch of
    # all tracks (world/tracks/updated) would draw them twice.
    view3d = rrb.Spatial3DView(origin="world", name="3D: points, truth, detections, tracks"
                               + (" (B: the compared tracker)" if mode == "compare" else ""),
                               contents=["+ /world/**", f"- /{PATH_UPDATED}"],
                               # From behind and above the ego, looking 25 m ahead: the tracks
                               # at their usual range fill the view (the viewer's own default
                               # frames the whole sequence's bounds, far away).
                               eye_controls=rrb.EyeControls3D(position=[-20.0, 0.0, 30.0], look_target=[25.0, 0.0, 0.0],
                                                              eye_up=[0.0, 0.0, 1.0],
                                                              tracking_entity=f"/{PATH_EGO}" if world else None))
    if tracked:
        matrices = rrb.Tabs(*[rrb.Spatial2DView(origin=f"{PATH_ASSOCIATION}/{c}/heatmap", name=f"{c}: Mahalanobis")
                              for c in classes], name="association heat maps (tracks x detections)")
        top = rrb.Horizontal(view3d, matrices, column_shares=[3, 2])
    else:
        top = view3d
    counts = ["tracks"] + (["matches"] if tracked else []) + (["association_errors"] if truth else [])
    charts = []
    if tracked:
        charts.append(rrb.BarChartView(origin=PATH_AC_FRAME, name="AC this frame"))
        if truth:
            charts += [rrb.BarChartView(origin=PATH_AC_CORRECT, name="AC of correct associations (running)"),
                       rrb.BarChartView(origin=PATH_AC_INCORRECT, name="AC of incorrect associations (running)")]
    charts.append(rrb.TimeSeriesView(origin=PATH_SERIES, name=", ".join(counts).replace("_", " ") + " (counts)",
                                     contents=[f"+ /{PATH_SERIES}/{n}" for n in counts]))
    if tracked:
        charts.append(rrb.TimeSeriesView(origin=PATH_SERIES, name="mean AC of the frame's matches (0-1)",
                                         contents=[f"+ /{PATH_SERIES}/mean_ac"], axis_y=rrb.ScalarAxis(range=(0.0, 1.0))))
    logs = []
    if truth:
        # The error log wide enough to read its lines; what is not an association error in
        # panels of its own, hidden until asked for.
        logs += [rrb.TextLogView(origin=PATH_ERROR_LOG, name="association errors (ID switch, object <-> false positive)")]
        if mode == "compare":
            logs.append(rrb.TextLogView(origin=PATH_COMPARE_LOG, name="A vs B: frames whose judgements differ"))
        if tracked:  # a results folder has no detections to miss
            logs.append(rrb.TextLogView(origin=PATH_MISSED_LOG, name="missed matches", visible=False))
        logs.append(rrb.TextLogView(origin=PATH_CARRIED_LOG, name="false positives carried on", visible=False))
    if renders:
        logs.append(rrb.Spatial2DView(origin=PATH_RENDER, name="render (--render)"))
    if hard_negatives:
        logs.append(rrb.Spatial3DView(origin=PATH_HARD_NEGATIVES, name="hard negatives: anchor | positive | negative"))
    rows = [top, rrb.Horizontal(*charts)] + ([rrb.Horizontal(*logs)] if logs else [])
    return rrb.Blueprint(rrb.Vertical(*rows, row_shares=[3, 1, 1][:len(rows)]), collapse_panels=True)


def panel_origins(blueprint: rrb.Blueprint) -> list[str]:
    """The entity path each visible panel of ``blueprint`` shows (its origin), in layout order.

    Example:
        >>> panel_origins(default_blueprint("results", ("Car",)))
        ['world', 'series', 'log/errors']
    """
    out = []

    def walk(part) -> None:
        if getattr(part, "visible", None) is False:
            return
        if hasattr(part, "origin"):
            out.append(str(part.origin))
        for child in getattr(part, "contents", None) or []:
            if not isinstance(child, str):
                walk(child)

    walk(blueprint.root_container)
    return out


# ------------------------------------------------------------------ one function per kind of data

def log_static(rec: rr.RecordingStream, properties: dict[str, str]) -> None:
    """Static data, once: the class annotation context, series styles, recording properties."""
    rec.log(
        "world",
        rr.AnnotationContext([rr.AnnotationInfo(id=i, label=n) for n, i in CLASS_IDS.items()]),
        static=True,
    )
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name, color in (("tracks", (80, 160, 255)), ("matches", (120, 220, 120)), ("mean_ac", (250, 200, 60)), ("association_errors", (240, 80, 80))):
        rec.log(f"{PATH_SERIES}/{name}", rr.SeriesLines(colors=[color], names=[name]), static=True)
    rec.send_property("ssda", rr.AnyValues(**{k: str(v) for k, v in properties.items()}))


def set_time(rec: rr.RecordingStream, frame: int, timestamp_s: float) -> None:
    rec.set_time("frame", sequence=int(frame))
    rec.set_time("sensor_time", duration=float(timestamp_s))


class FrameColumns:
    """Per-frame data held back and sent as columns: one ``send_columns`` call per entity every
    ``every`` frames (and on :meth:`flush`) instead of one ``log`` call per entity per frame.

    For the small arrays of a frame (boxes, matrices, histograms) Rerun's per-call cost in
    Python is most of the logging cost, and it is paid once per batch here. Rows keep their own
    frame and sensor time, so the recording is the same as with one call per frame; a viewer
    streaming it sees frames arrive ``every`` at a time. Static parts of an entity (fill mode,
    colour map, bins) are logged once, the first time the entity appears.
    """

    def __init__(self, rec: rr.RecordingStream, every: int = 10):
        self.rec = rec
        self.every = max(1, int(every))
        # (entity, kind) -> the rows held: one entity may hold two kinds (boxes and the ego pose's transform)
        self._rows: dict[tuple[str, str], tuple[list[int], list[float], list]] = {}
        self._static: set[str] = set()
        self._frame = 0
        self._time = 0.0
        self._frames_held = 0

    def begin_frame(self, frame: int, timestamp_s: float) -> None:
        """Start a frame (flushing every ``every`` frames); also sets the stream's time for the
        data logged directly (images, hard negatives)."""
        if self._frames_held >= self.every:
            self.flush()
        self._frame, self._time = int(frame), float(timestamp_s)
        self._frames_held += 1
        set_time(self.rec, frame, timestamp_s)

    def add(self, path: str, kind: str, payload) -> None:
        rows = self._rows.setdefault((path, kind), ([], [], []))
        rows[0].append(self._frame)
        rows[1].append(self._time)
        rows[2].append(payload)

    def log_static_once(self, path: str, make_archetype: Callable[[], object]) -> None:
        """Log ``make_archetype()`` as the path's static part the first time only: building
        an archetype costs about half a millisecond, too much to throw away every frame."""
        if path not in self._static:
            self._static.add(path)
            self.rec.log(path, make_archetype(), static=True)

    def flush(self) -> None:
        for (path, kind), (frames, times, payloads) in self._rows.items():
            indexes = [rr.TimeColumn("frame", sequence=np.asarray(frames, np.int64)),
                       rr.TimeColumn("sensor_time", duration=np.asarray(times, np.float64))]
            self.rec.send_columns(path, indexes=indexes, columns=_COLUMNS[kind](payloads))
        self._rows = {}
        self._frames_held = 0


def _lengths(payloads, key: int = 0) -> np.ndarray:
    return np.fromiter((len(p[key]) for p in payloads), np.int64, len(payloads))


def _cat(payloads, key: int, width: int, dtype) -> np.ndarray:
    parts = [p[key] for p in payloads]
    return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros((0, width), dtype)


def _boxes_columns(payloads):
    fields = dict(
        centers=_cat(payloads, 0, 3, np.float32),
        half_sizes=_cat(payloads, 1, 3, np.float32),
        quaternions=_cat(payloads, 2, 4, np.float32),
        colors=np.concatenate([p[3] for p in payloads]),
        class_ids=np.concatenate([p[4] for p in payloads]),
    )
    if payloads[0][5] is not None:
        fields["labels"] = [label for p in payloads for label in p[5]]
    return rr.Boxes3D.columns(**fields).partition(_lengths(payloads))


def tensor_batch(arrays: list[np.ndarray], dim_names: list[str] | None = None) -> pa.Array:
    """Many float32 tensors of any shapes as one Arrow column of Rerun's ``TensorData``.

    Rerun's Python ``TensorData`` converter takes one tensor at a time (about half a
    millisecond each); this builds the same Arrow layout (shape list, names, dense-union
    buffer with the F32 arm) for a whole batch at once. Read back, each row equals what
    ``rr.Tensor(array, dim_names=...)`` would have logged (tested)."""
    arrays = [np.ascontiguousarray(a, dtype=np.float32) for a in arrays]
    n = len(arrays)
    shape_type, names_type, union_type = (_TENSOR_TYPE.field(k).type for k in ("shape", "names", "buffer"))
    ndims = np.cumsum([0] + [a.ndim for a in arrays]).astype(np.int32)
    dims = np.concatenate([np.asarray(a.shape, np.uint64) for a in arrays]) if n else np.zeros(0, np.uint64)
    shape = pa.ListArray.from_arrays(pa.array(ndims), pa.array(dims, pa.uint64()), type=shape_type)
    names = pa.array([list(dim_names) if dim_names else None] * n, type=names_type)
    arm = [f.name for f in union_type].index("F32")
    sizes = np.cumsum([0] + [a.size for a in arrays]).astype(np.int32)
    flat = np.concatenate([a.ravel() for a in arrays]) if n else np.zeros(0, np.float32)
    children = [pa.nulls(0, type=f.type) for f in union_type]
    children[arm] = pa.ListArray.from_arrays(pa.array(sizes), pa.array(flat, pa.float32()), type=union_type[arm].type)
    buffer = pa.Array.from_buffers(
        type=union_type, length=n,
        buffers=[None, pa.py_buffer(np.full(n, union_type.type_codes[arm], np.int8)), pa.py_buffer(np.arange(n, dtype=np.int32))],
        children=children,
    )
    return pa.StructArray.from_arrays([shape, names, buffer], fields=list(_TENSOR_TYPE))


def _tensor_columns(payloads):
    return rr.Tensor.columns(data=tensor_batch(payloads, ["layer", "track", "detection"]))


def _strip_columns(payloads):
    return rr.LineStrips3D.columns(strips=[np.asarray(p[0], np.float32) for p in payloads],
                                   colors=pack_rgba(np.array([p[1] for p in payloads], np.uint8).reshape(-1, 3))).partition(
        np.ones(len(payloads), np.int64))


def _scalar_columns(payloads):
    return rr.Scalars.columns(scalars=np.asarray(payloads, np.float64))


def _transform_columns(payloads):
    return rr.Transform3D.columns(translation=np.array([p[0] for p in payloads], np.float32).reshape(-1, 3),
                                  mat3x3=np.array([p[1] for p in payloads], np.float32).reshape(-1, 3, 3))


def _png_columns(payloads):
    return rr.EncodedImage.columns(blob=payloads, media_type=["image/png"] * len(payloads))


def _bars_columns(payloads):
    return rr.BarChart.columns(values=tensor_batch(payloads))


def _markdown_columns(payloads):
    return rr.TextDocument.columns(text=payloads)


def _text_log_columns(payloads):
    return rr.TextLog.columns(text=[t for t, _ in payloads], level=[level for _, level in payloads])


_COLUMNS = {"transform": _transform_columns, "boxes": _boxes_columns, "tensor": _tensor_columns, "png": _png_columns, "strip": _strip_columns, "scalar": _scalar_columns,
            "bars": _bars_columns, "markdown": _markdown_columns, "text_log": _text_log_columns}


def log_points(rec: rr.RecordingStream, points: np.ndarray, colors: np.ndarray) -> None:
    """points (N, 3+); colors (N,) uint32 packed (see :func:`pack_rgba`) or (N, 3) uint8.
    Logged at once, not through :class:`FrameColumns`: one call per frame is cheap for one
    big array, and batching would copy every point again. The radius is static
    (:func:`log_points_static`)."""
    colors = np.asarray(colors)
    if colors.ndim == 2:
        colors = pack_rgba(colors)
    xyz = np.ascontiguousarray(np.asarray(points)[:, :3], dtype=np.float32)
    rec.log(PATH_POINTS, rr.Points3D.from_fields(positions=xyz, colors=colors))


def log_points_static(rec: rr.RecordingStream) -> None:
    """What every frame's points share, once: the radius."""
    rec.log(PATH_POINTS, rr.Points3D.from_fields(radii=0.03), static=True)


def log_boxes(out: FrameColumns, path: str, boxes: Boxes, colors: np.ndarray, labels: list[str] | None = None) -> None:
    """Boxes in the library convention as wireframes (centre, full size, yaw about +z); colors
    (N, 3) uint8 or (N,) uint32 packed. A path is labelled or not on every frame alike."""
    p = boxes.params
    half = p[:, 3] / 2  # yaw about +z as quaternions (x, y, z, w): one array, no object per box
    quats = np.stack([np.zeros(len(p)), np.zeros(len(p)), np.sin(half), np.cos(half)], 1)
    colors = np.asarray(colors)
    if colors.ndim == 2 or len(colors) == 0:
        colors = pack_rgba(colors)
    class_ids = np.fromiter((class_id(c) for c in boxes.class_names), np.uint16, len(p))
    out.log_static_once(path, lambda: rr.Boxes3D.from_fields(fill_mode=rr.components.FillMode.MajorWireframe, show_labels=labels is not None))
    out.add(path, "boxes", (p[:, :3], p[:, 4:7] / 2, quats, colors, class_ids, labels))


def log_ego_pose(out: FrameColumns, pose: np.ndarray, parents=POSED) -> None:
    """The ego pose of this frame (4, 4), relative to the first frame recorded, on each entity
    parent of ``parents``: the world stays still in the 3D view and the ego (``world/ego``) moves."""
    for path in parents:
        out.add(path, "transform", (pose[:3, 3], pose[:3, :3]))


def log_ego_box(rec: rr.RecordingStream) -> None:
    """The ego vehicle, once: a car-sized grey box at the LiDAR's origin."""
    rec.log(PATH_EGO, rr.Boxes3D(centers=[[0.0, 0.0, -0.9]], half_sizes=[[2.25, 0.95, 0.8]], colors=[[150, 150, 150]],
                                 labels=["ego"]), static=True)


def log_track(out: FrameColumns, track_id: int, box: Boxes, color: np.ndarray, trail: np.ndarray | None,
              base: str = PATH_TRACK, label: str | None = None) -> None:
    """One track's own entities this frame: its box at ``<base>/<id>`` (``world/track/<id>``, so
    that selecting it in the viewer selects the track over time; ``world/compare/<id>`` for the
    compared tracker) and its trail, the line through its last :data:`TRAIL_FRAMES` centres
    (K, 3), at ``<base>/<id>/trail`` (none when ``trail`` is None)."""
    log_boxes(out, f"{base}/{track_id}", box, np.asarray(color, np.uint8).reshape(1, 3), [label or f"track {track_id}"])
    if trail is not None:
        out.add(f"{base}/{track_id}/trail", "strip", (trail, tuple(int(v) for v in np.asarray(color).ravel()[:3])))


def log_track_ended(out: FrameColumns, track_id: int, base: str = PATH_TRACK, trail: bool = True) -> None:
    """A track no longer reported: its box (and trail) are emptied this frame, so the viewer
    draws at each frame only the tracks reported in it (issue 30: ended tracks stayed)."""
    log_boxes(out, f"{base}/{track_id}", Boxes(np.zeros((0, 7)), np.zeros(0, str)), np.zeros((0, 3), np.uint8), [])
    if trail:
        out.add(f"{base}/{track_id}/trail", "strip", (np.zeros((0, 3), np.float32), (0, 0, 0)))


def log_track_association(out: FrameColumns, track_id: int, ac: float, cac5: float, judgement: str | None) -> None:
    """A matched track's AC this frame, its CAC over its last 5 associations, and (with truth)
    the judgement of the association (``track/<id>/{ac,cac5,judgement}``)."""
    base = f"{PATH_TRACK_SERIES}/{track_id}"
    out.add(f"{base}/ac", "scalar", float(ac))
    out.add(f"{base}/cac5", "scalar", float(cac5))
    if judgement is not None:
        level = rr.TextLogLevel.INFO if judgement == "correct" else rr.TextLogLevel.WARN
        out.add(f"{base}/judgement", "text_log", (judgement, level))


MATRIX_LAYERS = ("mahalanobis", "score", "matched", "confidence")


def log_association_matrices(out: FrameColumns, path: str, mahalanobis: np.ndarray, score: np.ndarray,
                             matched: np.ndarray, confidence: np.ndarray) -> None:
    """A class's (4, tracks, detections) tensor, layers :data:`MATRIX_LAYERS`: the Mahalanobis
    distances, the score matched on, the matches (1 / 0), each match's AC (0 elsewhere)."""
    out.add(path, "tensor", np.stack([mahalanobis, score, matched, confidence]).astype(np.float32))


class HeatmapStream:
    """A class's matrices as readable PNGs (:func:`ssda_viz.heatmap.heatmap_image`: values in
    the cells, matches outlined, association errors red, missed matches orange, rows = tracks
    and columns = detections labelled, a colour scale with the gate), all on one canvas size: the
    most rows and columns any frame of the sequence needs. That size is known only when the
    sequence ends, so the matrices are held (a few kB a frame) and the images drawn and sent
    then, ``chunk`` frames per call; a live viewer gets them at the end of the recording."""

    def __init__(self, rec: rr.RecordingStream, path: str, title: str, gate: float, chunk: int = 50):
        self.rec, self.path, self.title, self.gate, self.chunk = rec, path, title, gate, chunk
        self._frames: list[tuple] = []

    def add(self, frame: int, timestamp_s: float, mahalanobis: np.ndarray, matched: np.ndarray, wrong: np.ndarray,
            missed: np.ndarray, rows: list[str], cols: list[str]) -> None:
        self._frames.append((frame, timestamp_s, mahalanobis, matched, wrong, missed, rows, cols))

    def cells(self) -> tuple[int, int]:
        """The canvas in cells: the most tracks and detections of any frame."""
        return (max((len(f[6]) for f in self._frames), default=1), max((len(f[7]) for f in self._frames), default=1))

    def send(self) -> None:
        cells = self.cells()

        def png(f: tuple) -> bytes:
            _, _, m, ok, wrong, missed, rows, cols = f
            return png_bytes(heatmap_image(self.title, m, ok, self.gate, rows, cols, wrong, missed, cells))

        # The images are drawn when the sequence ends, with nothing else left to do: on every
        # core (Pillow's fills and zlib let the GIL go: `sequence` of KITTI 0019 took 30 s for 45 s on 2 cores).
        with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1), thread_name_prefix="ssda-heatmap") as pool:
            for at in range(0, len(self._frames), self.chunk):
                part = self._frames[at:at + self.chunk]
                self._send_part(part, list(pool.map(png, part)))
        self._frames = []

    def _send_part(self, part: list[tuple], pngs: list[bytes]) -> None:
        indexes = [rr.TimeColumn("frame", sequence=np.array([f[0] for f in part], np.int64)),
                   rr.TimeColumn("sensor_time", duration=np.array([f[1] for f in part], np.float64))]
        self.rec.send_columns(self.path, indexes=indexes, columns=_COLUMNS["png"](pngs))


def log_axis_labels(out: FrameColumns, path: str, axes: dict[str, tuple[list[str], list[str]]]) -> None:
    """One markdown document naming every class's matrix rows (tracks) and columns (detections)."""
    text = "\n\n".join(
        f"**{c}** rows (tracks): " + (", ".join(rows) or "none") + "; columns (detections): " + (", ".join(cols) or "none")
        for c, (rows, cols) in axes.items()
    )
    out.log_static_once(path, lambda: rr.TextDocument.from_fields(media_type=rr.MediaType.MARKDOWN))
    out.add(path, "markdown", text)


def log_histogram(out: FrameColumns, path: str, values: np.ndarray, bins: np.ndarray = AC_BINS) -> None:
    """Counts of ``values`` in ``bins`` as a bar chart (the bins are logged once per path)."""
    counts, _ = np.histogram(np.asarray(values, dtype=np.float64), bins=bins)
    # Described batches, not BarChart.from_fields: its values converter warns on a chart
    # without values (rerun 0.41), and static values would hide the per-frame ones.
    out.log_static_once(path, lambda: [
        rr.components.TensorDataBatch((bins[:-1] + bins[1:]) / 2).described(rr.BarChart.descriptor_abscissa()),
        rr.components.LengthBatch(np.diff(bins)).described(rr.BarChart.descriptor_widths()),
        rr.components.ColorBatch([HISTOGRAM_COLOURS.get(path, NEUTRAL_RGB)]).described(rr.BarChart.descriptor_color()),
    ])
    out.add(path, "bars", counts.astype(np.float32))


def log_error(out: FrameColumns, text: str, level: str = rr.TextLogLevel.WARN, path: str = PATH_ERROR_LOG) -> None:
    """A line of the association-error log (``level`` INFO for the opening line)."""
    out.add(path, "text_log", (text, level))


def send_series(rec: rr.RecordingStream, frames: list[int], times: list[float], series: dict[str, list[float]]) -> None:
    """Whole scalar series in one call each (cheaper than a log call per frame); a NaN is a
    frame without a value (no match, no judgement, a results folder's matches): nothing is
    logged there, so a series that has no value anywhere is not in the recording."""
    frames, times = np.asarray(frames), np.asarray(times)
    for name, values in series.items():
        values = np.asarray(values, np.float64)
        has = np.isfinite(values)
        if not has.any():
            continue
        indexes = [rr.TimeColumn("frame", sequence=frames[has]), rr.TimeColumn("sensor_time", duration=times[has])]
        rec.send_columns(f"{PATH_SERIES}/{name}", indexes=indexes, columns=rr.Scalars.columns(scalars=values[has]))


def log_image(rec: rr.RecordingStream, path: str, image: np.ndarray) -> None:
    rec.log(path, rr.Image(image))


def rerun_command(path: str | Path) -> str:
    """A command that opens ``path`` from a fresh shell: the viewer installed beside this Python
    (the project's .venv) by its full path, else ``python -m rerun``."""
    exe = Path(sys.executable).parent / "rerun"
    return f"{exe} {path}" if exe.is_file() else f"{sys.executable} -m rerun {path}"
