"""Probabilistic 3D multi-object tracker (Chiu et al. 2020) with association confidence.

Per class, every track is a constant-velocity Kalman filter over the 11-variable state
``(x, y, z, yaw, l, w, h, vx, vy, vz, vyaw)`` observing ``(x, y, z, yaw, l, w, h)``. Tracks and
detections are associated on the Mahalanobis distance ``sqrt(d^T S^-1 d)``,
``S = H P H^T + R``, the yaw difference folded into [-pi/2, pi/2) (a box and its 180-degree
twin are the same box), by greedy matching in ascending distance under a gate (or the
Hungarian algorithm).

The filters of one class are stepped together as stacked arrays: the same equations as
filterpy's ``KalmanFilter`` (a test checks every step against it), without a Python object
per track on the hot path.

Association confidence of a match (i, j) (track i, detection j) of a frame::

    AC = 1 - exp(-min(min_{k != j} m_ik / (m_ij + eps), min_{k != i} m_kj / (m_ij + eps))),  eps = 1e-4

over the full Mahalanobis matrix of the class. A row (or column) with no competitor counts
as an infinite ratio, so a lone match gets AC = 1. The cumulative confidence between two
frames of a track, CAC, is the product of the per-frame ACs between them
(:func:`cumulative_confidence`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from .boxes import CLASSES, Boxes
from .errors import ConfigError, DataFormatError
from .geometry import fold_angle_half_pi, wrap_angle

STATE_DIM = 11
OBS_DIM = 7
STATE_NAMES = ("x", "y", "z", "yaw", "l", "w", "h", "vx", "vy", "vz", "vyaw")
CONFIDENCE_EPS = 1e-4


@dataclass(frozen=True)
class ClassTrackerConfig:
    """Tracker settings of one class. Covariances are diagonals: P0 and Q (11,), R (7,)."""

    P0: tuple[float, ...]
    Q: tuple[float, ...]
    R: tuple[float, ...]
    gate: float = 11.0
    min_hits: int = 3
    max_age: int = 2
    matching: str = "greedy"  # or "hungarian"
    # Also report tracks that missed this frame (their predicted box) while they live.
    report_coasting: bool = False

    def __post_init__(self) -> None:
        for name, n in (("P0", STATE_DIM), ("Q", STATE_DIM), ("R", OBS_DIM)):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ConfigError(f"tracker config {name}: expected {n} positive finite variances, got {list(v)}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if self.gate <= 0:
            raise ConfigError(f"tracker config gate must be positive, got {self.gate}")
        if self.min_hits < 1 or self.max_age < 1:
            raise ConfigError("tracker config min_hits and max_age must be at least 1")
        if self.matching not in ("greedy", "hungarian"):
            raise ConfigError(f"tracker config matching must be 'greedy' or 'hungarian', got {self.matching!r}")


@dataclass(frozen=True)
class TrackerConfig:
    """Per-class settings; ``classes`` maps a class name (e.g. "Car") to its config."""

    classes: dict[str, ClassTrackerConfig]

    def for_class(self, name: str) -> ClassTrackerConfig:
        if name not in self.classes:
            raise ConfigError(f"no tracker settings for class {name!r}; have {', '.join(self.classes)}")
        return self.classes[name]

    def with_overrides(self, **kwargs) -> TrackerConfig:
        return TrackerConfig({k: replace(v, **kwargs) for k, v in self.classes.items()})

    def to_json(self) -> dict:
        return {k: {f: getattr(v, f) for f in v.__dataclass_fields__} for k, v in self.classes.items()}

    @staticmethod
    def from_json(data: dict, source: str = "<config>") -> TrackerConfig:
        try:
            classes = {str(k): ClassTrackerConfig(**v) for k, v in data.items()}
        except TypeError as e:
            raise DataFormatError(source, f"bad tracker config: {e}") from None
        except ConfigError as e:
            raise DataFormatError(source, str(e)) from None
        return TrackerConfig(classes)

    @staticmethod
    def load(path: str | Path) -> TrackerConfig:
        from .io import read_json

        data = read_json(path, "covariance file not found")
        if not isinstance(data, dict):
            raise DataFormatError(path, "expected an object of class name -> tracker settings")
        return TrackerConfig.from_json(data.get("classes", data), str(path))

    @staticmethod
    def default() -> TrackerConfig:
        """Covariances fitted on KITTI ``train`` with PointRCNN (see ``ssda-viz fit-covariance``)."""
        text = resources.files("ssda_core").joinpath("data/covariance_kitti_pointrcnn.json").read_text()
        data = json.loads(text)
        return TrackerConfig.from_json(data.get("classes", data), "ssda_core/data/covariance_kitti_pointrcnn.json")


def transition_matrix(dt: float) -> np.ndarray:
    f = np.eye(STATE_DIM)
    f[0, 7] = f[1, 8] = f[2, 9] = f[3, 10] = dt
    return f


H = np.eye(OBS_DIM, STATE_DIM)
_EYE_STATE = np.eye(STATE_DIM)


def association_confidence(mahalanobis: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """AC of each match (rows[k], cols[k]) of a (T, D) Mahalanobis matrix; see the module doc."""
    m = np.asarray(mahalanobis, dtype=np.float64)
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    if len(rows) == 0:
        return np.zeros(0)
    own = m[rows, cols]
    row_vals = m[rows].copy()
    row_vals[np.arange(len(rows)), cols] = np.inf
    col_vals = m[:, cols].T.copy()
    col_vals[np.arange(len(rows)), rows] = np.inf
    row_comp = row_vals.min(1) if m.shape[1] > 1 else np.full(len(rows), np.inf)
    col_comp = col_vals.min(1) if m.shape[0] > 1 else np.full(len(rows), np.inf)
    ratio = np.minimum(row_comp, col_comp) / (own + CONFIDENCE_EPS)
    return 1.0 - np.exp(-ratio)


def cumulative_confidence(confidences: np.ndarray, start: int, end: int) -> float:
    """CAC between positions ``start`` < ``end`` of a track's per-frame AC list: the product of
    the ACs of the associations after ``start`` up to and including ``end``."""
    c = np.asarray(confidences, dtype=np.float64)
    if not 0 <= start < end <= len(c) - 1:
        raise ValueError(f"need 0 <= start < end < {len(c)}, got {start}, {end}")
    return float(np.prod(c[start + 1:end + 1]))


def greedy_match(cost: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs in ascending cost, each row and column used once, cost < gate."""
    if cost.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    flat = np.argsort(cost, axis=None, kind="stable")
    flat = flat[cost.ravel()[flat] < gate]
    n_rows, n_cols = cost.shape
    row_used = np.zeros(n_rows, bool)
    col_used = np.zeros(n_cols, bool)
    rows, cols = [], []
    for idx in flat.tolist():
        r, c = divmod(idx, n_cols)
        if row_used[r] or col_used[c]:
            continue
        row_used[r] = col_used[c] = True
        rows.append(r)
        cols.append(c)
        if len(rows) == min(n_rows, n_cols):
            break
    return np.array(rows, np.int64), np.array(cols, np.int64)


def hungarian_match(cost: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    if cost.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    big = 1e6 + gate
    r, c = linear_sum_assignment(np.where(cost < gate, cost, big))
    keep = cost[r, c] < gate
    return r[keep].astype(np.int64), c[keep].astype(np.int64)


@dataclass(frozen=True)
class AssociationRecord:
    """What the tracker did for one class in one frame.

    track_ids: (T,) ids of the tracks that existed before this frame's detections (the rows).
    detection_indices: (D,) indices into the frame's detections of this class (the columns).
    mahalanobis: (T, D) distances; association: (T, D) the score matched on (the Mahalanobis
      distance unless an association model is used; lower is better).
    matches: (M, 2) (row, column) pairs; confidence: (M,) AC of each match.
    predicted: (T, 7) predicted boxes; updated: (T, 7) boxes after the update (= predicted
      for unmatched tracks).
    born: (B,) new track ids; born_detections: (B,) the columns they started from.
    """

    frame: int
    class_name: str
    track_ids: np.ndarray
    detection_indices: np.ndarray
    mahalanobis: np.ndarray
    association: np.ndarray
    matches: np.ndarray
    confidence: np.ndarray
    predicted: np.ndarray
    updated: np.ndarray
    born: np.ndarray
    born_detections: np.ndarray


@dataclass
class _Tracks:
    """Stacked filter state of one class's live tracks."""

    x: np.ndarray = field(default_factory=lambda: np.zeros((0, STATE_DIM)))
    P: np.ndarray = field(default_factory=lambda: np.zeros((0, STATE_DIM, STATE_DIM)))
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    hits: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    age_since_update: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    last_score: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def keep(self, mask: np.ndarray) -> None:
        self.x, self.P, self.ids = self.x[mask], self.P[mask], self.ids[mask]
        self.hits, self.age_since_update = self.hits[mask], self.age_since_update[mask]
        self.last_score = self.last_score[mask]


@dataclass(frozen=True)
class FrameOutput:
    """Reported tracks of one frame (all classes): boxes with track ids and scores, the
    index of each one's matched detection in the frame's detections, and the records."""

    tracks: Boxes
    detection_index: np.ndarray
    records: list[AssociationRecord]


def mahalanobis_matrix(predicted: np.ndarray, S_inv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """All-pairs Mahalanobis distances. predicted (T, 7), S_inv (T, 7, 7), z (D, 7) -> (T, D);
    the yaw difference folded into [-pi/2, pi/2)."""
    diff = z[None, :, :] - predicted[:, None, :]  # (T, D, 7)
    diff[..., 3] = fold_angle_half_pi(diff[..., 3])
    return np.sqrt(np.maximum(np.einsum("tdi,tij,tdj->td", diff, S_inv, diff), 0.0))


def mahalanobis_matrix_loop(predicted: np.ndarray, S_inv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The same as :func:`mahalanobis_matrix`, one pair at a time (the benchmark's baseline)."""
    out = np.zeros((len(predicted), len(z)))
    for i in range(len(predicted)):
        for j in range(len(z)):
            d = z[j] - predicted[i]
            d[3] = fold_angle_half_pi(d[3])
            out[i, j] = np.sqrt(max(float(d @ S_inv[i] @ d), 0.0))
    return out


class ClassTracker:
    """Tracks of one class. Call :meth:`step` once per frame, in order."""

    mahalanobis = staticmethod(mahalanobis_matrix)

    def __init__(self, class_name: str, config: ClassTrackerConfig, id_offset: int = 0):
        self.class_name = class_name
        self.config = config
        self.P0 = np.diag(config.P0)
        self.Q = np.diag(config.Q)
        self.R = np.diag(config.R)
        self.tracks = _Tracks()
        self.next_id = id_offset
        self.frame_count = 0
        self.last_timestamp: float | None = None
        self._dt, self._F = None, None

    def _predict(self, dt: float) -> None:
        t = self.tracks
        if len(t.ids) == 0:
            return
        if dt != self._dt:
            self._dt, self._F = dt, transition_matrix(dt)
        f = self._F
        t.x = t.x @ f.T
        t.P = f @ t.P @ f.T + self.Q
        t.x[:, 3] = wrap_angle(t.x[:, 3])

    def step(self, frame: int, timestamp: float, det_params: np.ndarray, association_cost=None, det_scores=None):
        """Advance to a frame with this class's detections (D, 7).

        ``association_cost``: optional callable (mahalanobis (T, D), predicted (T, 7)) -> (T, D)
        score to match on instead of the Mahalanobis distance (the gate still applies to it and
        to the Mahalanobis distance).

        Returns (record, reported): reported = (track ids, detection columns (-1 for a coasting
        track), boxes (R, 7), scores (R,): the matched detection's, or the last one's) for the
        tracks reported in this frame.
        """
        cfg = self.config
        dt = 0.1 if self.last_timestamp is None else max(timestamp - self.last_timestamp, 1e-3)
        self.last_timestamp = timestamp
        self.frame_count += 1
        self._predict(dt)
        t = self.tracks
        z = np.asarray(det_params, dtype=np.float64).reshape(-1, OBS_DIM)
        n_t, n_d = len(t.ids), len(z)
        det_scores = np.ones(n_d) if det_scores is None else np.asarray(det_scores, dtype=np.float64)
        predicted = t.x[:, :OBS_DIM].copy()

        S = t.P[:, :OBS_DIM, :OBS_DIM] + self.R  # H P H^T + R with H = [I 0]
        S_inv = np.linalg.inv(S) if n_t and n_d else np.zeros((n_t, OBS_DIM, OBS_DIM))
        maha = self.mahalanobis(predicted, S_inv, z)

        score = maha if association_cost is None else association_cost(maha, predicted)
        cost = np.where(maha < cfg.gate, score, np.inf) if association_cost is not None else maha
        gate = cfg.gate if association_cost is None else np.inf
        match = greedy_match if cfg.matching == "greedy" else hungarian_match
        rows, cols = match(cost, gate)
        confidence = association_confidence(score, rows, cols)

        # Update matched tracks; flip the track's yaw by pi first when the detection points back.
        if len(rows):
            x = t.x[rows]
            P = t.P[rows]
            raw = z[cols, 3] - x[:, 3]
            flipped = np.abs(wrap_angle(raw)) > np.pi / 2
            x[flipped, 3] = wrap_angle(x[flipped, 3] + np.pi)
            y = z[cols] - x[:, :OBS_DIM]
            y[:, 3] = wrap_angle(y[:, 3])
            PHt = P[:, :, :OBS_DIM]  # P H^T
            K = PHt @ S_inv[rows]  # (M, 11, 7); S of a matched track is the one gated on
            x = x + np.einsum("mij,mj->mi", K, y)
            I_KH = _EYE_STATE - K @ H
            # Joseph form, as filterpy's KalmanFilter.update.
            P = I_KH @ P @ np.transpose(I_KH, (0, 2, 1)) + K @ self.R @ np.transpose(K, (0, 2, 1))
            x[:, 3] = wrap_angle(x[:, 3])
            t.x[rows] = x
            t.P[rows] = P
            t.hits[rows] += 1
            t.last_score[rows] = det_scores[cols]
        t.age_since_update += 1
        t.age_since_update[rows] = 0
        updated = t.x[:, :OBS_DIM].copy()
        record_ids = t.ids.copy()

        # Births from unmatched detections.
        free = np.ones(n_d, bool)
        free[cols] = False
        unmatched = np.nonzero(free)[0]
        born_ids = np.arange(self.next_id, self.next_id + len(unmatched), dtype=np.int64)
        self.next_id += len(unmatched)
        if len(unmatched):
            x0 = np.zeros((len(unmatched), STATE_DIM))
            x0[:, :OBS_DIM] = z[unmatched]
            t.x = np.concatenate([t.x, x0])
            t.P = np.concatenate([t.P, np.repeat(self.P0[None], len(unmatched), 0)])
            t.ids = np.concatenate([t.ids, born_ids])
            t.hits = np.concatenate([t.hits, np.ones(len(unmatched), np.int64)])
            t.age_since_update = np.concatenate([t.age_since_update, np.zeros(len(unmatched), np.int64)])
            t.last_score = np.concatenate([t.last_score, det_scores[unmatched]])

        # Report matched (and newly born) tracks that are confirmed, or any in the first frames.
        det_col = np.full(len(t.ids), -1, np.int64)
        det_col[rows] = cols
        det_col[n_t:] = unmatched
        confirmed = (t.hits >= cfg.min_hits) | (self.frame_count <= cfg.min_hits)
        report = confirmed & ((t.age_since_update == 0) | cfg.report_coasting)
        reported = (t.ids[report], det_col[report], t.x[report, :OBS_DIM].copy(), t.last_score[report])

        # Deaths.
        t.keep(t.age_since_update < cfg.max_age)

        record = AssociationRecord(
            frame=frame,
            class_name=self.class_name,
            track_ids=record_ids,
            detection_indices=np.arange(n_d),
            mahalanobis=maha,
            association=score,
            matches=np.stack([rows, cols], 1) if len(rows) else np.zeros((0, 2), np.int64),
            confidence=confidence,
            predicted=predicted,
            updated=updated,
            born=born_ids,
            born_detections=unmatched,
        )
        return record, reported


class Tracker:
    """All classes of a sequence. Track ids are unique per class; ``id_stride`` separates
    classes so that ids are unique over the whole sequence too."""

    def __init__(self, config: TrackerConfig | None = None, classes=CLASSES, id_stride: int = 1_000_000):
        self.config = config or TrackerConfig.default()
        self.classes = tuple(classes)
        self.trackers = {c: ClassTracker(c, self.config.for_class(c), i * id_stride) for i, c in enumerate(self.classes)}

    def step(self, frame: int, timestamp: float, detections: Boxes, association_costs: dict | None = None) -> FrameOutput:
        """Track one frame's detections (all classes mixed; other classes are ignored)."""
        records, parts, det_index = [], [], []
        for c, tracker in self.trackers.items():
            idx = np.nonzero(detections.class_names == c)[0]
            cost_fn = association_costs.get(c) if association_costs else None
            if cost_fn is not None:
                cost_fn = _bind(cost_fn, detections, idx)
            record, (ids, cols, boxes, scores) = tracker.step(
                frame, timestamp, detections.params[idx], cost_fn, np.nan_to_num(detections.scores[idx], nan=1.0)
            )
            records.append(replace(record, detection_indices=idx))
            matched = cols >= 0
            src = np.where(matched, idx[np.maximum(cols, 0)] if len(idx) else -1, -1)
            det_index.append(src)
            bbox = np.full((len(ids), 4), np.nan)
            bbox[matched] = detections.bbox2d[src[matched]]
            parts.append(
                Boxes(boxes, np.full(len(ids), c), scores=scores, track_ids=ids, frames=np.full(len(ids), frame), bbox2d=bbox)
            )
        return FrameOutput(Boxes.concatenate(parts), np.concatenate(det_index) if det_index else np.zeros(0, np.int64), records)


def _bind(cost_fn, detections: Boxes, idx: np.ndarray):
    def bound(maha, predicted):
        return cost_fn(maha, predicted, detections.select(idx))

    return bound


def track_sequence(sequence, source: str, config: TrackerConfig | None = None, classes=CLASSES, association_costs=None, progress=None):
    """Run the tracker over a whole sequence: yields one :class:`FrameOutput` per frame."""
    tracker = Tracker(config, classes)
    dets = sequence.detections(source) if source != "gt" else _gt_as_detections(sequence)
    order = np.argsort(dets.frames, kind="stable")
    bounds = np.searchsorted(dets.frames[order], np.arange(sequence.num_frames + 1))
    timestamps = sequence.timestamps
    for f in range(sequence.num_frames):
        frame_dets = dets.select(order[bounds[f]:bounds[f + 1]])
        out = tracker.step(f, float(timestamps[f]), frame_dets, association_costs)
        if progress is not None:
            progress()
        yield out


def _gt_as_detections(sequence) -> Boxes:
    """Ground-truth boxes as detections of score 1 (the paper's ground-truth-detection regime)."""
    gt = sequence.gt
    if gt is None:
        raise ConfigError(f"sequence {sequence.name} has no ground truth to use as detections")
    keep = np.isin(gt.class_names, CLASSES)
    gt = gt.select(keep)
    return Boxes(gt.params, gt.class_names, scores=np.ones(len(gt)), frames=gt.frames, bbox2d=gt.bbox2d)
