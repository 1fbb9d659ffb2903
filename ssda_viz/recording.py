"""Rerun logging: one typed function per kind of data, stable entity paths, a
``RecordingStream`` passed in. ``docs/recording.md`` documents every path.

Timelines: ``frame`` (sequence index) and ``sensor_time`` (timestamp from the sequence start).
"""

from __future__ import annotations

import colorsys
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ssda_core.boxes import CLASSES, Boxes
from ssda_core.errors import SsdaError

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
PATH_SERIES = "series"  # + /{tracks,matches,mean_ac,id_switches}
PATH_ERROR_LOG = "log/errors"
PATH_RENDER = "renders"  # + /<view>
PATH_HARD_NEGATIVES = "hard_negatives"

CLASS_IDS = {name: i + 1 for i, name in enumerate(("Car", "Pedestrian", "Cyclist", "Van", "Truck", "Other"))}
AC_BINS = np.linspace(0.0, 1.0, 21)


def class_id(name: str) -> int:
    return CLASS_IDS.get(str(name), CLASS_IDS["Other"])


def track_color(track_id: int) -> tuple[int, int, int]:
    """A stable, well-spread colour per track id (golden-ratio hue steps)."""
    h = (int(track_id) * 0.618033988749895) % 1.0
    r, g, b = colorsys.hsv_to_rgb(h, 0.75, 0.95)
    return int(r * 255), int(g * 255), int(b * 255)


def track_colors(ids: np.ndarray) -> np.ndarray:
    return np.array([track_color(i) for i in ids], dtype=np.uint8).reshape(-1, 3)


class Recording:
    """A ``.rrd`` file being written: opened under a temporary name, renamed on :meth:`close`
    (an interrupted run never leaves a partial recording under the final name)."""

    def __init__(self, path: str | Path, application_id: str = "ssda", recording_id: str | None = None):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".partial", dir=self.path.parent)
            os.close(fd)
        except OSError as e:
            raise SsdaError(f"{self.path}: cannot write ({e.strerror})") from None
        self._tmp = Path(tmp)
        self.stream = rr.RecordingStream(application_id, recording_id=recording_id or self.path.stem)
        self.stream.save(str(self._tmp), default_blueprint=default_blueprint())
        self._closed = False

    def close(self) -> Path:
        if not self._closed:
            rr.disconnect(recording=self.stream)
            os.replace(self._tmp, self.path)
            self._closed = True
        return self.path

    def abort(self) -> None:
        if not self._closed:
            try:
                rr.disconnect(recording=self.stream)
            finally:
                self._tmp.unlink(missing_ok=True)
                self._closed = True

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def default_blueprint() -> rrb.Blueprint:
    """3D view beside the association matrices; histograms and series below."""
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(origin="world", name="3D: points, truth, detections, tracks"),
                rrb.Vertical(
                    *[rrb.Spatial2DView(origin=f"{PATH_ASSOCIATION}/{c}/heatmap", name=f"{c}: Mahalanobis (tracks x detections)") for c in CLASSES],
                    rrb.TextDocumentView(origin=f"{PATH_ASSOCIATION}/labels", name="matrix axes"),
                ),
                column_shares=[3, 2],
            ),
            rrb.Horizontal(
                rrb.BarChartView(origin=PATH_AC_FRAME, name="AC this frame"),
                rrb.BarChartView(origin=PATH_AC_CORRECT, name="AC of correct associations (running)"),
                rrb.BarChartView(origin=PATH_AC_INCORRECT, name="AC of incorrect associations (running)"),
                rrb.TimeSeriesView(origin=PATH_SERIES, name="tracks, matches, mean AC, ID switches"),
                rrb.TextLogView(origin=PATH_ERROR_LOG, name="association errors"),
                rrb.Spatial3DView(origin=PATH_HARD_NEGATIVES, name="hard negatives: anchor | positive | negative"),
            ),
            row_shares=[3, 1],
        ),
        collapse_panels=True,
    )


# ------------------------------------------------------------------ one function per kind of data

def log_static(rec: rr.RecordingStream, properties: dict[str, str]) -> None:
    """Static data, once: the class annotation context, series styles, recording properties."""
    rec.log(
        "world",
        rr.AnnotationContext([rr.AnnotationInfo(id=i, label=n) for n, i in CLASS_IDS.items()]),
        static=True,
    )
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for name, color in (("tracks", (80, 160, 255)), ("matches", (120, 220, 120)), ("mean_ac", (250, 200, 60)), ("id_switches", (240, 80, 80))):
        rec.log(f"{PATH_SERIES}/{name}", rr.SeriesLines(colors=[color], names=[name]), static=True)
    rec.log(PATH_ERROR_LOG, rr.TextLog("wrong and missed associations are listed here, frame by frame", level=rr.TextLogLevel.INFO), static=True)
    rec.send_property("ssda", rr.AnyValues(**{k: str(v) for k, v in properties.items()}))


def set_time(rec: rr.RecordingStream, frame: int, timestamp_s: float) -> None:
    rec.set_time("frame", sequence=int(frame))
    rec.set_time("sensor_time", duration=float(timestamp_s))


def log_points(rec: rr.RecordingStream, points: np.ndarray, colors: np.ndarray) -> None:
    rec.log(PATH_POINTS, rr.Points3D(points[:, :3], colors=colors, radii=0.03))


def log_boxes(rec: rr.RecordingStream, path: str, boxes: Boxes, colors: np.ndarray | None = None, labels: list[str] | None = None) -> None:
    """Boxes in the library convention as wireframes (centre, full size, yaw about +z)."""
    p = boxes.params
    half = p[:, 3] / 2  # yaw about +z as quaternions (x, y, z, w): one array, no object per box
    quats = np.stack([np.zeros(len(p)), np.zeros(len(p)), np.sin(half), np.cos(half)], 1).astype(np.float32)
    rec.log(
        path,
        rr.Boxes3D(
            centers=p[:, :3],
            sizes=p[:, 4:7],
            quaternions=quats,
            colors=colors,
            labels=labels,
            class_ids=[class_id(c) for c in boxes.class_names],
            fill_mode=rr.components.FillMode.MajorWireframe,
            show_labels=labels is not None,
        ),
    )


MATRIX_LAYERS = ("mahalanobis", "score", "matched", "confidence")


def log_association_matrices(rec: rr.RecordingStream, path: str, mahalanobis: np.ndarray, score: np.ndarray,
                             matched: np.ndarray, confidence: np.ndarray) -> None:
    """A class's (4, tracks, detections) tensor, layers :data:`MATRIX_LAYERS`: the Mahalanobis
    distances, the score matched on, the matches (1 / 0), each match's AC (0 elsewhere).
    One log call instead of four."""
    stack = np.stack([mahalanobis, score, matched, confidence]).astype(np.float32)
    rec.log(path, rr.Tensor(stack, dim_names=["layer", "track", "detection"]))


def log_heatmap(rec: rr.RecordingStream, path: str, matrix: np.ndarray, high: float) -> None:
    """A matrix as a colour-mapped image (rows = tracks, columns = detections)."""
    m = np.nan_to_num(np.asarray(matrix, dtype=np.float32), nan=high, posinf=high)
    if m.size == 0:
        m = np.zeros((1, 1), np.float32)
    rec.log(path, rr.DepthImage(np.minimum(m, high), meter=1.0, colormap="viridis", depth_range=(0.0, high)))


def log_axis_labels(rec: rr.RecordingStream, path: str, axes: dict[str, tuple[list[str], list[str]]]) -> None:
    """One markdown document naming every class's matrix rows (tracks) and columns (detections)."""
    text = "\n\n".join(
        f"**{c}** rows (tracks): " + (", ".join(rows) or "none") + "; columns (detections): " + (", ".join(cols) or "none")
        for c, (rows, cols) in axes.items()
    )
    rec.log(path, rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))


def log_histogram(rec: rr.RecordingStream, path: str, values: np.ndarray, bins: np.ndarray = AC_BINS) -> None:
    counts, _ = np.histogram(np.asarray(values, dtype=np.float64), bins=bins)
    centres = (bins[:-1] + bins[1:]) / 2
    rec.log(path, rr.BarChart(counts.astype(np.float64), abscissa=centres, widths=np.diff(bins)))


def log_scalar(rec: rr.RecordingStream, name: str, value: float) -> None:
    rec.log(f"{PATH_SERIES}/{name}", rr.Scalars(float(value)))


def send_series(rec: rr.RecordingStream, frames: list[int], times: list[float], series: dict[str, list[float]]) -> None:
    """Whole scalar series in one call each (cheaper than a log call per frame)."""
    if not frames:
        return
    indexes = [rr.TimeColumn("frame", sequence=np.asarray(frames)), rr.TimeColumn("sensor_time", duration=np.asarray(times))]
    for name, values in series.items():
        rec.send_columns(f"{PATH_SERIES}/{name}", indexes=indexes, columns=rr.Scalars.columns(scalars=np.asarray(values, np.float64)))


def log_error(rec: rr.RecordingStream, text: str) -> None:
    rec.log(PATH_ERROR_LOG, rr.TextLog(text, level=rr.TextLogLevel.WARN))


def log_image(rec: rr.RecordingStream, path: str, image: np.ndarray) -> None:
    rec.log(path, rr.Image(image))


@dataclass
class Judge:
    """Correctness of associations against ground truth: a match is correct when the matched
    detection and the track's previous detection belong to the same ground-truth object
    (detections are assigned to truth by 3D IoU, greedily, IoU >= ``min_iou``)."""

    min_iou: float = 0.25
    track_object: dict[int, int] = field(default_factory=dict)  # track id -> truth id of its last detection
    object_track: dict[int, int] = field(default_factory=dict)  # truth id -> last track id
    id_switches: int = 0
    correct_ac: list[float] = field(default_factory=list)
    incorrect_ac: list[float] = field(default_factory=list)

    @staticmethod
    def assign(detections: Boxes, gt: Boxes, min_iou: float) -> np.ndarray:
        """Truth id of each detection (-1: none)."""
        from ssda_core.pseudo import assign_to_truth

        return assign_to_truth(detections, gt, min_iou)
