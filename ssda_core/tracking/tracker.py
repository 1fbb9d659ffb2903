"""Probabilistic 3D multi-object tracker (Chiu et al. 2020) with association confidence.

Per class, every track is a constant-velocity Kalman filter over the 11-variable state
``(x, y, z, yaw, l, w, h, vx, vy, vz, vyaw)`` observing ``(x, y, z, yaw, l, w, h)``. Tracks and
detections are associated on the Mahalanobis distance ``sqrt(d^T S^-1 d)``,
``S = H P H^T + R``, the yaw difference folded into [-pi/2, pi/2) (a box and its 180-degree
twin are the same box), by greedy matching in ascending distance under a gate (or the
Hungarian algorithm).

The filters of one class are stepped together as stacked arrays, in compiled loops
(:mod:`ssda_core.tracking.kernels`): the same equations as filterpy's ``KalmanFilter`` (a
test checks every step against it), without a Python object per track on the hot path.

Association confidence of a match (i, j) (track i, detection j) of a frame::

    AC = 1 - exp(-min(min_{k != j} m_ik / (m_ij + eps), min_{k != i} m_kj / (m_ij + eps))),  eps = 1e-4

over the full Mahalanobis matrix of the class. A row (or column) with no competitor counts
as an infinite ratio, so a lone match gets AC = 1. The cumulative confidence between two
frames of a track, CAC, is the product of the per-frame ACs between them
(:func:`cumulative_confidence`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.data.geometry import fold_angle_half_pi
from ssda_core.errors import ConfigError, DataFormatError
from ssda_core.tracking import kernels
from ssda_core.tracking.costs import MahalanobisCost

STATE_DIM = 11
OBS_DIM = 7
STATE_NAMES = ("x", "y", "z", "yaw", "l", "w", "h", "vx", "vy", "vz", "vyaw")
CONFIDENCE_EPS = 1e-4


@dataclass(frozen=True)
class ClassTrackerConfig:
    """Tracker settings of one class. Covariances are diagonals: P0 and Q (11,), R (7,).

    ``Q`` is the process noise of one step of ``frame_period`` seconds (the period it was fitted
    at: KITTI 0.1). On data at another period a step of dt seconds adds ``Q * dt /
    frame_period`` (white-noise motion: its variance grows linearly in time), so a 10 Hz config
    tracks 2 Hz key frames with five steps' noise per frame; velocities are per second and P0,
    R and the gate (a Mahalanobis distance, unitless) need no change. ``min_hits`` and
    ``max_age`` count frames (evidence, not time) at any period.
    """

    P0: tuple[float, ...]
    Q: tuple[float, ...]
    R: tuple[float, ...]
    gate: float = 11.0
    min_hits: int = 3
    max_age: int = 2
    matching: str = "greedy"  # or "hungarian"
    # Also report tracks that missed this frame (their predicted box) while they live.
    report_coasting: bool = False
    # Report a track before min_hits in a frame whose matched detection scores at least this
    # (None: never): a confident detector needs no waiting to be believed. In the detection
    # source's own units (the shipped 4.0 is PointRCNN's raw score on KITTI).
    confirm_score: float | None = None
    frame_period: float = 0.1
    # Or the threshold as a quantile (0-1) of the class's detection scores in the run, for a
    # detector in other units: resolve_score_thresholds turns it into a confirm_score.
    confirm_quantile: float | None = None

    def __post_init__(self) -> None:
        for name, n in (("P0", STATE_DIM), ("Q", STATE_DIM), ("R", OBS_DIM)):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise ConfigError(f"tracker config {name}: expected {n} positive finite variances, got {list(v)}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if self.gate <= 0:
            raise ConfigError(f"tracker config gate must be positive, got {self.gate}")
        if isinstance(self.frame_period, bool) or not isinstance(self.frame_period, (int, float)) or not 0 < self.frame_period < 3600:
            raise ConfigError(f"tracker config frame_period must be a positive number of seconds, got {self.frame_period!r}")
        if self.min_hits < 1 or self.max_age < 1:
            raise ConfigError("tracker config min_hits and max_age must be at least 1")
        if self.confirm_score is not None and (isinstance(self.confirm_score, bool) or not isinstance(self.confirm_score, (int, float))
                                               or np.isnan(self.confirm_score)):
            raise ConfigError(f"tracker config confirm_score must be a number or null, got {self.confirm_score!r}")
        if self.matching not in ("greedy", "hungarian"):
            raise ConfigError(f"tracker config matching must be 'greedy' or 'hungarian', got {self.matching!r}")
        q = self.confirm_quantile
        if q is not None and (isinstance(q, bool) or not isinstance(q, (int, float)) or not 0 < q < 1):
            raise ConfigError(f"tracker config confirm_quantile must be a number between 0 and 1 (exclusive) or null, got {q!r}")
        if q is not None and self.confirm_score is not None:
            raise ConfigError("tracker config: give confirm_score (the source's units) or confirm_quantile, not both")


# The size group of a class by its name (any case), and the fitted class whose settings a group
# borrows when a config has none of its own (the shipped default is fitted on KITTI's three):
# like size and motion. There is no truck-like fit to ship, so truck-like classes take Car's
# (stated in `info` and `track --json`); `fit-covariance` on labelled data replaces them.
SIZE_GROUPS = {"car": "car-like", "van": "car-like", "truck": "truck-like", "bus": "truck-like", "trailer": "truck-like",
               "construction_vehicle": "truck-like", "pedestrian": "pedestrian-like", "person_sitting": "pedestrian-like",
               "cyclist": "two-wheeler", "bicycle": "two-wheeler", "motorcycle": "two-wheeler"}
GROUP_DEFAULTS = {"car-like": "Car", "truck-like": "Car", "pedestrian-like": "Pedestrian", "two-wheeler": "Cyclist"}
STAND_IN = {name: GROUP_DEFAULTS[group] for name, group in SIZE_GROUPS.items()}


@dataclass(frozen=True)
class TrackerConfig:
    """Per-class settings; ``classes`` maps a class name (e.g. "Car") to its config."""

    classes: dict[str, ClassTrackerConfig]

    def for_class(self, name: str) -> ClassTrackerConfig:
        """The class's settings; a class without its own (a nuScenes class, a KITTI-layout
        folder's Truck or Bus) takes those of its size group's default (:data:`STAND_IN`) until
        ``fit-covariance`` fits it."""
        if name in self.classes:
            return self.classes[name]
        if STAND_IN.get(name.lower()) in self.classes:
            return self.classes[STAND_IN[name.lower()]]
        groups = ", ".join(sorted(SIZE_GROUPS))
        raise ConfigError(f"no tracker settings for class {name!r}: this config has {', '.join(self.classes)} and size-group "
                          f"defaults for {groups}; fit its own with fit-covariance")

    def describe(self, classes) -> dict[str, str]:
        """class -> :meth:`settings_of`: what ``info`` and ``track --json`` report."""
        return {c: self.settings_of(c) for c in classes}

    def settings_of(self, name: str) -> str:
        """Where a class's settings come from, in words: its own, or a size group's default.

        Example:
            >>> config = TrackerConfig.default()
            >>> config.settings_of("Car"), config.settings_of("Bus"), config.settings_of("motorcycle")
            ('its own', "Car's (truck-like: no truck-like fit shipped)", "Cyclist's (two-wheeler)")
        """
        if name in self.classes:
            return "its own"
        group = SIZE_GROUPS.get(name.lower())
        if group is None or GROUP_DEFAULTS[group] not in self.classes:
            return "none"
        note = ": no truck-like fit shipped" if group == "truck-like" else ""
        return f"{GROUP_DEFAULTS[group]}'s ({group}{note})"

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
        from ssda_core.io import read_json

        data = read_json(path, "covariance file not found")
        if not isinstance(data, dict):
            raise DataFormatError(path, "expected an object of class name -> tracker settings")
        classes = data.get("classes", data)
        period = (data.get("source") or {}).get("frame_period_s") if "classes" in data else None
        if period is not None and isinstance(classes, dict):  # written before the classes carried it
            classes = {k: ({"frame_period": period, **v} if isinstance(v, dict) else v) for k, v in classes.items()}
        return TrackerConfig.from_json(classes, str(path))

    @staticmethod
    def default() -> TrackerConfig:
        """Covariances fitted on KITTI ``train`` with PointRCNN (see ``ssda-viz fit-covariance``)."""
        text = resources.files("ssda_core").joinpath("defaults/covariance_kitti_pointrcnn.json").read_text()
        data = json.loads(text)
        return TrackerConfig.from_json(data.get("classes", data), "ssda_core/defaults/covariance_kitti_pointrcnn.json")


def resolve_score_thresholds(config: TrackerConfig, scores: dict[str, np.ndarray]) -> tuple[TrackerConfig, dict[str, dict]]:
    """Each class's ``confirm_quantile`` turned into a ``confirm_score`` in the source's units,
    and what every class's threshold means on these detections.

    Args:
        config: the tracker's settings.
        scores: class -> (N,) the detection scores of the run (every sequence tracked).

    Returns:
        (the settings with no quantile left, class -> {"confirm_score", "from", "reached_by"}):
        where the threshold came from ("config" or "quantile q") and the share of the class's
        detections scoring at least it (0 for a threshold none reaches: a PointRCNN threshold
        on scores in 0-1 never confirms a track early).

    Example:
        >>> base = TrackerConfig.default()
        >>> config = TrackerConfig({"Car": base.for_class("Car"), "Pedestrian": replace(base.for_class("Pedestrian"),
        ...                         confirm_score=None, confirm_quantile=0.75)})
        >>> resolved, report = resolve_score_thresholds(config, {"Car": np.ones(3), "Pedestrian": np.array([0.1, 0.2, 0.3, 0.9])})
        >>> resolved.for_class("Pedestrian").confirm_score, report["Pedestrian"]
        (0.45, {'confirm_score': 0.45, 'from': 'quantile 0.75', 'reached_by': 0.25})
    """
    classes, report = {}, {}
    for c, cfg in config.classes.items():
        s = np.asarray(scores.get(c, np.zeros(0)), dtype=np.float64)
        s = s[np.isfinite(s)]
        if cfg.confirm_quantile is not None:
            cfg = replace(cfg, confirm_score=float(np.quantile(s, cfg.confirm_quantile)) if len(s) else None, confirm_quantile=None)
            how = f"quantile {config.classes[c].confirm_quantile:g}"
        else:
            how = "config"
        classes[c] = cfg
        if cfg.confirm_score is not None:
            reached = float(np.mean(s >= cfg.confirm_score)) if len(s) else 0.0
            report[c] = {"confirm_score": round(cfg.confirm_score, 6), "from": how, "reached_by": round(reached, 4)}
    return TrackerConfig(classes), report


def transition_matrix(dt: float) -> np.ndarray:
    f = np.eye(STATE_DIM)
    f[0, 7] = f[1, 8] = f[2, 9] = f[3, 10] = dt
    return f




def association_confidence(mahalanobis: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """The association confidence AC of each match, from its distance to its nearest competitors
    (the formula is in the module doc).

    Args:
        mahalanobis: (T, D) distances of a class's tracks (rows) to its detections (columns).
        rows: (M,) the matched rows.
        cols: (M,) the matched columns.

    Returns:
        (M,) AC in [0, 1]; a match with no competitor in its row or column has AC 1.

    Example:
        >>> m = np.array([[1.0, 4.0], [3.0, 2.0]])
        >>> association_confidence(m, np.array([0, 1]), np.array([0, 1])).round(3)
        array([0.95 , 0.777])
        >>> association_confidence(np.array([[2.0]]), np.array([0]), np.array([0]))
        array([1.])
    """
    m = np.ascontiguousarray(mahalanobis, dtype=np.float64).reshape(np.shape(mahalanobis))
    rows = np.ascontiguousarray(rows, dtype=np.int64)
    cols = np.ascontiguousarray(cols, dtype=np.int64)
    if len(rows) == 0:
        return np.zeros(0)
    return kernels.association_confidence(m, rows, cols, CONFIDENCE_EPS)


def cumulative_confidence(confidences: np.ndarray, start: int, end: int) -> float:
    """The cumulative confidence CAC of a track between two of its positions: the product of the
    ACs of its associations after ``start`` up to and including ``end``.

    Args:
        confidences: (K,) a track's per-frame AC, in order.
        start: the earlier position (its own AC is not counted).
        end: the later position, ``start < end < K``.

    Returns:
        CAC in [0, 1].

    Raises:
        ValueError: positions out of order or out of range.

    Example:
        >>> cumulative_confidence(np.array([1.0, 0.9, 0.5, 0.8]), 0, 2)
        0.45
    """
    c = np.asarray(confidences, dtype=np.float64)
    if not 0 <= start < end <= len(c) - 1:
        raise ValueError(f"need 0 <= start < end < {len(c)}, got {start}, {end}")
    return float(np.prod(c[start + 1:end + 1]))


def greedy_match(cost: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy matching: pairs taken in ascending cost (ties in row-major order), each row and
    column used once, and only pairs with cost < ``gate``.

    Args:
        cost: (T, D) costs (NaN and inf are never matched).
        gate: the largest cost (exclusive) a pair may have.

    Returns:
        (M,) rows and (M,) columns of the matches, in the order taken.

    Example:
        >>> greedy_match(np.array([[1.0, 4.0], [3.0, 2.0]]), gate=11.0)
        (array([0, 1]), array([0, 1]))
        >>> greedy_match(np.array([[12.0, 0.5]]), gate=11.0)
        (array([0]), array([1]))
    """
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    if cost.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return kernels.greedy_match(cost, float(gate))


def hungarian_match(cost: np.ndarray, gate: float) -> tuple[np.ndarray, np.ndarray]:
    if cost.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # Pairs outside the gate (or at an infinite / NaN cost) get a finite cost above every
    # allowed one, so the assignment is always feasible (an infinite gate with infinite costs,
    # as a learned association gives, made scipy refuse the matrix), and are dropped after.
    allowed = np.isfinite(cost) & (cost < gate)
    big = 2.0 * float(np.abs(cost[allowed]).max()) + 1e6 if allowed.any() else 1e6
    # Imported here: scipy.optimize costs about a second, which the track path need not pay.
    from scipy.optimize import linear_sum_assignment

    r, c = linear_sum_assignment(np.where(allowed, cost, big))
    keep = allowed[r, c]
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
    """Stacked filter state of one class's live tracks: one (T, 30) array, so that births and
    deaths touch one array (per-row views: ``x``, ``cov``, ``ids``, ``hits``, ``age``, ``score``).

    With diagonal P0, Q and R, F coupling each of x, y, z, yaw only with its own velocity, and
    H = [I 0], the covariance stays block diagonal: 2 x 2 blocks (position, its velocity) and
    1 x 1 blocks for the sizes. ``cov`` (T, 15) holds exactly those entries: the 7 observed
    variances, the 4 position-velocity covariances, the 4 velocity variances.
    """

    X, COV, ID, HITS, AGE, SCORE = slice(0, 11), slice(11, 26), 26, 27, 28, 29
    WIDTH = 30

    def __init__(self) -> None:
        self.data = np.zeros((0, self.WIDTH))

    @property
    def x(self) -> np.ndarray:
        return self.data[:, self.X]

    @property
    def cov(self) -> np.ndarray:
        return self.data[:, self.COV]

    @property
    def ids(self) -> np.ndarray:
        return self.data[:, self.ID].astype(np.int64)

    @property
    def hits(self) -> np.ndarray:
        return self.data[:, self.HITS]

    @property
    def P(self) -> np.ndarray:
        """The full (T, 11, 11) covariances."""
        c = self.cov
        P = np.zeros((len(c), STATE_DIM, STATE_DIM))
        i7, i4 = np.arange(OBS_DIM), np.arange(4)
        P[:, i7, i7] = c[:, :7]
        P[:, i4, i4 + 7] = P[:, i4 + 7, i4] = c[:, 7:11]
        P[:, i4 + 7, i4 + 7] = c[:, 11:15]
        return P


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
        if config.confirm_quantile is not None:
            raise ConfigError(f"{class_name}: confirm_quantile {config.confirm_quantile:g} is not resolved to a score; "
                              "track resolves it over the run's detections (tracking.resolve_score_thresholds)")
        self.class_name = class_name
        self.config = config
        self._r_diag = np.asarray(config.R)
        p0 = np.asarray(config.P0)
        self._cov0 = np.r_[p0[:OBS_DIM], np.zeros(4), p0[OBS_DIM:]]  # see _Tracks
        q = np.asarray(config.Q)
        self._q_obs, self._q_vel = q[:OBS_DIM], q[OBS_DIM:]
        self.tracks = _Tracks()
        self.next_id = id_offset
        self.frame_count = 0
        self.last_timestamp: float | None = None

    def step(self, frame: int, timestamp: float, det_params: np.ndarray, association_cost=None, det_scores=None):
        """Advance to a frame with this class's detections (D, 7).

        ``association_cost``: optional callable (mahalanobis (T, D), predicted (T, 7), track ids (T,)) -> (T, D)
        score to match on instead of the Mahalanobis distance (the gate still applies to it and
        to the Mahalanobis distance).

        Returns (record, reported): reported = (track ids, detection columns (-1 for a coasting
        track), boxes (R, 7), scores (R,): the matched detection's, or the last one's) for the
        tracks reported in this frame.
        """
        cfg = self.config
        dt = cfg.frame_period if self.last_timestamp is None else max(timestamp - self.last_timestamp, 1e-3)
        self.last_timestamp = timestamp
        # Q is per step of the config's period: a step of dt adds dt / period of it (rounded,
        # so that 10 Hz timestamps' float noise leaves a 10 Hz config's arithmetic exact).
        steps = round(dt / cfg.frame_period, 6)
        q_obs, q_vel = (self._q_obs, self._q_vel) if steps == 1.0 else (self._q_obs * steps, self._q_vel * steps)
        self.frame_count += 1
        t = self.tracks
        d = t.data
        z = np.ascontiguousarray(det_params, dtype=np.float64).reshape(-1, OBS_DIM)
        n_t, n_d = len(d), len(z)
        if n_t == 0 and n_d == 0:  # nothing to track (frequent for rare classes): skip the work
            return _empty_record(frame, self.class_name), _EMPTY_REPORT
        det_scores = np.ones(n_d) if det_scores is None else np.ascontiguousarray(det_scores, dtype=np.float64)
        record_ids = d[:, t.ID].astype(np.int64)
        # Predict in place; S = H P H^T + R is diagonal (see _Tracks), inv_var its reciprocals.
        predicted, inv_var, maha = kernels.predict_and_distances(d, dt, q_obs, q_vel, self._r_diag, z)
        if self.mahalanobis is not mahalanobis_matrix:  # a replacement (the benchmark's per-pair loop) gets the full inverse
            S_inv = np.zeros((n_t, OBS_DIM, OBS_DIM))
            S_inv[:, np.arange(OBS_DIM), np.arange(OBS_DIM)] = inv_var
            maha = self.mahalanobis(predicted, S_inv, z)

        if association_cost is None:
            score, cost, gate = maha, maha, cfg.gate
        else:  # match on the model's score; the Mahalanobis gate still applies
            score = np.ascontiguousarray(association_cost(maha, predicted, record_ids), dtype=np.float64)
            cost, gate = np.where(maha < cfg.gate, score, np.inf), np.inf
        rows, cols = (greedy_match if cfg.matching == "greedy" else hungarian_match)(cost, gate)
        confidence = kernels.association_confidence(score, rows, cols, CONFIDENCE_EPS)

        # Update, age, births, reports, deaths (see the kernel).
        t.data, updated, born_ids, unmatched, *reported = kernels.update_birth_report(
            d, rows, cols, z, det_scores, inv_var, self._r_diag, self._cov0, self.next_id,
            self.frame_count, cfg.min_hits, cfg.max_age, cfg.report_coasting,
            np.inf if cfg.confirm_score is None else float(cfg.confirm_score))
        self.next_id += len(unmatched)

        record = AssociationRecord(
            frame=frame,
            class_name=self.class_name,
            track_ids=record_ids,
            detection_indices=np.arange(n_d),
            mahalanobis=maha,
            association=score,
            matches=np.column_stack([rows, cols]) if len(rows) else np.zeros((0, 2), np.int64),
            confidence=confidence,
            predicted=predicted,
            updated=updated,
            born=born_ids,
            born_detections=unmatched,
        )
        return record, tuple(reported)


class Tracker:
    """All classes of a sequence. Track ids are unique per class; ``id_stride`` separates
    classes so that ids are unique over the whole sequence too."""

    def __init__(self, config: TrackerConfig | None = None, classes=CLASSES, id_stride: int = 1_000_000):
        self.config = config or TrackerConfig.default()
        self.classes = tuple(classes)
        self.trackers = {c: ClassTracker(c, self.config.for_class(c), i * id_stride) for i, c in enumerate(self.classes)}

    def step(self, frame: int, timestamp: float, detections: Boxes, cost=None) -> FrameOutput:
        """Track one frame's detections (all classes mixed; other classes are ignored).
        ``cost``: an :class:`~ssda_core.tracking.costs.AssociationCost` to match on (None: the
        Mahalanobis distance); its ``prepare`` and ``update`` are the caller's to call."""
        records, parts, det_index = [], [], []
        for c, tracker in self.trackers.items():
            idx = np.nonzero(detections.class_names == c)[0]
            cost_fn = None
            # The Mahalanobis distance itself is the default path (no cost callable to call).
            if cost is not None and not isinstance(cost, MahalanobisCost):
                cost_fn = _class_cost(cost, detections.select(idx), idx)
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

    def track_sequence(self, detections: Boxes, timestamps: np.ndarray, records: bool = False) -> SequenceOutput:
        """Track a whole sequence's detections at once, every class matching greedily on the
        Mahalanobis distance: what stepping every frame in order gives (the same reported tracks
        and records, bit for bit: a test compares them), with the frame loop compiled
        (:func:`ssda_core.tracking.kernels.track_class`). This tracker must not have stepped yet.
        :func:`ssda_core.tracking.stream.track_sequence` is the way in (it steps the frames of a
        Hungarian setting through the frame stream instead).

        Args:
            detections: the (N,) detections of all frames, with their ``frames`` column (rows
                of other classes, or of frames outside ``0..F-1``, are ignored); within a frame
                in the order :meth:`step` would be given them.
            timestamps: (F,) seconds of each frame.
            records: also return the association records (the arrays ``track --records`` stores).

        Returns:
            A :class:`SequenceOutput`.

        Raises:
            ValueError: the tracker has stepped, or a class matches with the Hungarian algorithm.

        Example:
            >>> from ssda_core.sim import SimConfig, SimulatedSequence
            >>> from ssda_core.tracking.stream import track_sequence
            >>> out = track_sequence(SimulatedSequence(SimConfig(frames=4, actors=4)), "simulated", records=True)
            >>> bool(np.all(np.diff(out.tracks.frames) >= 0)), sorted(out.records)[:3]
            (True, ['association', 'born', 'born_detections'])
        """
        if any(t.frame_count for t in self.trackers.values()):
            raise ValueError("track_sequence needs a tracker that has not stepped")
        if any(t.config.matching != "greedy" for t in self.trackers.values()):
            raise ValueError("track_sequence compiles greedy matching only (stream.track_sequence steps the others)")
        if not self.trackers:
            from ssda_core.tracking.records import record_arrays  # records.py imports this module

            return SequenceOutput(Boxes.empty(), np.zeros(0, np.int64), record_arrays([]) if records else None)
        timestamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
        n_frames = len(timestamps)
        names, name_code = np.unique(detections.class_names, return_inverse=True)  # compared as codes, not strings
        tracked = np.isin(names, self.classes)[name_code]
        keep = np.nonzero(tracked & (detections.frames >= 0) & (detections.frames < n_frames))[0]
        keep = keep[np.argsort(detections.frames[keep], kind="stable")]
        dets, dets_code = detections.select(keep), name_code.reshape(-1)[keep]
        frame_start = np.searchsorted(dets.frames, np.arange(n_frames + 1))
        in_frame = np.arange(len(dets)) - frame_start[dets.frames]  # each row's index among its frame's detections
        scores = np.nan_to_num(dets.scores, nan=1.0)
        gaps = np.maximum(np.diff(timestamps), 1e-3)
        parts, class_records, steps_of = [], [], {}
        for ci, (c, tracker) in enumerate(self.trackers.items()):
            cfg = tracker.config
            rows = np.nonzero(dets_code == np.searchsorted(names, c))[0] if c in names else np.zeros(0, np.int64)
            offsets = np.searchsorted(dets.frames[rows], np.arange(n_frames + 1))
            dts = np.r_[cfg.frame_period, gaps][:n_frames]
            if cfg.frame_period not in steps_of:  # as step rounds it, in Python (numpy's round differs in the last bit)
                steps_of[cfg.frame_period] = np.array([round(x, 6) for x in (dts / cfg.frame_period).tolist()])
            steps = steps_of[cfg.frame_period]
            reported, recs, tracker.next_id = kernels.track_class(
                np.ascontiguousarray(dets.params[rows]), np.ascontiguousarray(scores[rows]), offsets, dts, steps,
                tracker._q_obs, tracker._q_vel, tracker._r_diag, tracker._cov0, float(cfg.gate), tracker.next_id,
                cfg.min_hits, cfg.max_age, cfg.report_coasting, np.inf if cfg.confirm_score is None else float(cfg.confirm_score),
                CONFIDENCE_EPS, records)
            tracker.frame_count = n_frames
            frames, ids, cols, boxes, rep_scores = reported
            matched = cols >= 0
            src = np.full(len(cols), -1, np.int64)
            src[matched] = rows[offsets[frames[matched]] + cols[matched]]
            parts.append((frames, np.full(len(ids), ci), ids, src, boxes, rep_scores))
            if records:
                class_records.append((c, rows, offsets, in_frame[rows], recs))
        for t in self.trackers.values():  # left as stepping leaves it
            t.last_timestamp = float(timestamps[-1]) if n_frames else None
        frames, class_index, ids, src, boxes, rep_scores = (np.concatenate([p[k] for p in parts]) for k in range(6))
        order = np.argsort(frames * len(self.classes) + class_index, kind="stable")  # as step reports: frame, then class
        frames, class_index, ids, src, boxes, rep_scores = (a[order] for a in (frames, class_index, ids, src, boxes, rep_scores))
        bbox = np.full((len(src), 4), np.nan)
        bbox[src >= 0] = dets.bbox2d[src[src >= 0]]
        names = np.array(self.classes)[class_index] if len(class_index) else np.zeros(0, dtype=str)
        tracks = Boxes(boxes, names, scores=rep_scores, track_ids=ids, frames=frames, bbox2d=bbox)
        return SequenceOutput(tracks, np.where(src >= 0, in_frame[np.maximum(src, 0)], -1) if len(src) else np.zeros(0, np.int64),
                              _records_by_frame(class_records, n_frames) if records else None)


@dataclass(frozen=True)
class SequenceOutput:
    """A whole sequence tracked (:meth:`Tracker.track_sequence`): the reported tracks of every
    frame in frame order (as the frames' :class:`FrameOutput` tracks concatenated), each one's
    matched detection's index among its frame's detections (-1 coasting), and the association
    records as the flat arrays ``records/SSSS.npz`` holds (None unless asked for)."""

    tracks: Boxes
    detection_index: np.ndarray
    records: dict[str, np.ndarray] | None


def _segments(flat: np.ndarray, lengths: np.ndarray, order: np.ndarray) -> np.ndarray:
    """The segments of ``flat`` (consecutive, ``lengths`` long) taken in ``order``."""
    starts = np.r_[0, np.cumsum(lengths)[:-1]]
    taken = lengths[order]
    if not taken.sum():
        return flat[:0]
    new_starts = np.r_[0, np.cumsum(taken)[:-1]]
    return flat[np.repeat(starts[order] - new_starts, taken) + np.arange(taken.sum())]


def _records_by_frame(class_records, n_frames: int) -> dict[str, np.ndarray]:
    """The kernel's per-class record arrays merged into the frame-major order of
    :func:`ssda_core.tracking.records.record_arrays` (for each frame, each class in order)."""
    n_classes = len(class_records)
    counts = np.concatenate([r[4][0] for r in class_records]).reshape(-1, 4)  # class-major
    order = np.arange(n_frames * n_classes).reshape(n_classes, n_frames).T.ravel()  # frame-major -> class-major
    nt, nd, nm, nb = counts.T
    flat = {k: np.concatenate([r[4][i] for r in class_records]) for i, k in
            enumerate(("mahalanobis", "matches", "confidence", "track_ids", "predicted", "updated", "born", "born_detections"), 1)}
    det_idx = np.concatenate([r[3] for r in class_records])
    maha = _segments(flat["mahalanobis"], nt * nd, order)
    matches = _segments(flat["matches"], nm, order)
    return {
        "frame": np.repeat(np.arange(n_frames, dtype=np.int64), n_classes),
        "class_name": np.tile(np.array([r[0] for r in class_records], dtype=str), n_frames),
        "n_tracks": nt[order], "n_detections": nd[order], "n_matches": nm[order], "n_born": nb[order],
        "mahalanobis": maha, "association": maha, "matches": matches, "confidence": _segments(flat["confidence"], nm, order),
        "track_ids": _segments(flat["track_ids"], nt, order), "detection_indices": _segments(det_idx, nd, order),
        "predicted": _segments(flat["predicted"], nt, order), "updated": _segments(flat["updated"], nt, order),
        "born": _segments(flat["born"], nb, order), "born_detections": _segments(flat["born_detections"], nb, order),
    }


_EMPTY_REPORT = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, OBS_DIM)), np.zeros(0))


def _empty_record(frame: int, class_name: str) -> AssociationRecord:
    e_i, e_m = np.zeros(0, np.int64), np.zeros((0, 0))
    return AssociationRecord(frame, class_name, e_i, e_i, e_m, e_m, np.zeros((0, 2), np.int64), np.zeros(0),
                             np.zeros((0, OBS_DIM)), np.zeros((0, OBS_DIM)), e_i, e_i)


def _class_cost(cost, detections: Boxes, columns: np.ndarray):
    """``cost`` for one class's detections, as :meth:`ClassTracker.step` calls it."""
    return lambda maha, predicted, track_ids: cost.cost(maha, predicted, track_ids, detections, columns)
