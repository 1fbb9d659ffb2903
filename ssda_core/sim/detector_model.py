"""A model of a 3D detector's errors, for the simulated detector.

Fitted from real detections against ground truth (``fit_detector_model``; the shipped
defaults in ``defaults/detector_pointrcnn.json`` come from PointRCNN on KITTI ``train``, made by
``scripts/fit_detector_model.py``). Per class:

- ``detection_rate[occlusion][distance_bin]``: fraction of labelled, untruncated boxes matched by
  a detection (3D IoU >= 0.25), by KITTI occlusion level (0, 1, 2) and distance bin
  (``DISTANCE_BINS`` metres);
- ``error_std`` (7,): spread of detection-minus-truth errors of matched boxes
  (x, y, z, yaw folded to [-pi/2, pi/2), l, w, h), LiDAR frame;
- ``flip_rate``: fraction of matched detections whose yaw is off by more than pi/2;
- ``tp_score`` / ``fp_score`` (mean, std) by occlusion level for matched ones, overall for false
  positives; ``fp_per_frame``: mean number of unmatched detections per frame;
- ``fp_persistent_share`` and ``fp_persistent_frames``: the share of those false positives that
  stay on one physical thing, and for how many frames on average (geometric), as a real
  detector's do (a wall, a pole, an unlabelled or badly localised object). Fitted by simulation
  so that the simulated tracker's false-positive-only tracks are as long as PointRCNN's on
  KITTI (``scripts/fit_detector_model.py``; 0 and 1: every false positive on its own).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources

import numpy as np

from ssda_core.data.boxes import CLASSES
from ssda_core.data.geometry import fold_angle_half_pi, iou3d_matrix, wrap_angle
from ssda_core.errors import ConfigError

DISTANCE_BINS = (0.0, 20.0, 40.0, 1e9)


@dataclass(frozen=True)
class ClassDetectorModel:
    detection_rate: tuple[tuple[float, ...], ...]  # [occlusion 0..2][distance bin]
    error_std: tuple[float, ...]
    flip_rate: float
    tp_score: tuple[tuple[float, float], ...]  # (mean, std) per occlusion level 0..2
    fp_score: tuple[float, float]
    fp_per_frame: float
    mean_size: tuple[float, float, float]  # l, w, h of the class's truth boxes
    fp_persistent_share: float = 0.0
    fp_persistent_frames: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.fp_persistent_share <= 1.0 or self.fp_persistent_frames < 1.0:
            raise ConfigError(f"detector model: fp_persistent_share must be in [0, 1] and fp_persistent_frames >= 1, "
                              f"got {self.fp_persistent_share}, {self.fp_persistent_frames}")

    def rate(self, occlusion: np.ndarray, distance: np.ndarray) -> np.ndarray:
        table = np.asarray(self.detection_rate)
        occ = np.clip(np.asarray(occlusion), 0, 2)
        b = np.clip(np.searchsorted(DISTANCE_BINS, distance, side="right") - 1, 0, len(DISTANCE_BINS) - 2)
        return table[occ, b]


@dataclass(frozen=True)
class DetectorModel:
    """What the simulated detector imitates of a real one, per class (``classes``: class name ->
    its measured rates, errors and score distributions); :func:`fit_detector_model` measures it,
    and ``ssda_core/defaults/detector_pointrcnn.json`` holds PointRCNN's on KITTI train.
    """
    classes: dict[str, ClassDetectorModel]

    def to_json(self) -> dict:
        return {c: {f: getattr(m, f) for f in m.__dataclass_fields__} for c, m in self.classes.items()}

    @staticmethod
    def from_json(data: dict) -> "DetectorModel":
        def tup(v):
            return tuple(tup(x) for x in v) if isinstance(v, list) else v

        return DetectorModel({c: ClassDetectorModel(**{k: tup(v) for k, v in m.items()}) for c, m in data.items()})

    @staticmethod
    def default() -> "DetectorModel":
        text = resources.files("ssda_core").joinpath("defaults/detector_pointrcnn.json").read_text()
        data = json.loads(text)
        return DetectorModel.from_json(data["classes"])


def _greedy_iou(gt: np.ndarray, det: np.ndarray, min_iou: float):
    from ssda_core.tracking.tracker import greedy_match

    iou = iou3d_matrix(gt, det)
    return greedy_match(-iou, -min_iou + 1e-12)


def fit_detector_model(sequences, source: str, classes=CLASSES, min_iou: float = 0.25) -> tuple[DetectorModel, dict]:
    """Measure a :class:`DetectorModel` (what the simulated detector imitates) from a real
    detector's boxes against the labels.

    Per class: detection rate by occlusion level and distance bin, box error spread, yaw-flip
    rate, true and false positive score distributions, false positives per frame, mean size.
    Detections are matched to truth greedily by 3D IoU.

    Args:
        sequences: labelled :class:`~ssda_core.data.base.Sequence` objects.
        source: the detection source measured.
        classes: the classes measured.
        min_iou: a detection matches a truth box at this 3D IoU or more.

    Returns:
        The model, and per class the counts it rests on (``matched``, ``truth_boxes``, ``frames``,
        ``false_positives``).

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> seq = SimulatedSequence(SimConfig(frames=4, actors=4, classes=("Car",)))
        >>> model, counts = fit_detector_model([seq], "simulated", classes=("Car",))
        >>> sorted(model.classes), sorted(counts["Car"])
        (['Car'], ['false_positives', 'frames', 'matched', 'truth_boxes'])
    """
    n_bins = len(DISTANCE_BINS) - 1
    models, counts = {}, {}
    for c in classes:
        hit = np.zeros((3, n_bins))
        tot = np.zeros((3, n_bins))
        errors, flips, fp_scores, sizes = [], [], [], []
        tp_scores: list[list[float]] = [[], [], []]
        n_frames = 0
        n_fp = 0
        for seq in sequences:
            gt_all, det_all = seq.gt.of_class(c), seq.detections(source).of_class(c)
            for f in range(seq.num_frames):
                n_frames += 1
                g = gt_all.in_frame(f)
                d = det_all.in_frame(f)
                rows, cols = _greedy_iou(g.params, d.params, min_iou) if len(g) and len(d) else (np.zeros(0, int), np.zeros(0, int))
                n_fp += len(d) - len(cols)
                matched_det = np.zeros(len(d), bool)
                matched_det[cols] = True
                fp_scores.extend(d.scores[~matched_det].tolist())
                if len(g) == 0:
                    continue
                sizes.append(g.params[:, 4:7])
                ok = (g.truncation <= 0) & (g.occlusion >= 0) & (g.occlusion <= 2)
                dist = np.hypot(g.params[:, 0], g.params[:, 1])
                b = np.clip(np.searchsorted(DISTANCE_BINS, dist, side="right") - 1, 0, n_bins - 1)
                matched_gt = np.zeros(len(g), bool)
                matched_gt[rows] = True
                for i in np.nonzero(ok)[0]:
                    tot[g.occlusion[i], b[i]] += 1
                    hit[g.occlusion[i], b[i]] += matched_gt[i]
                err = d.params[cols] - g.params[rows]
                raw_yaw = wrap_angle(err[:, 3])
                flips.extend((np.abs(raw_yaw) > np.pi / 2).tolist())
                err[:, 3] = fold_angle_half_pi(err[:, 3])
                errors.append(err)
                for r, cc in zip(rows, cols):
                    if ok[r]:
                        tp_scores[int(g.occlusion[r])].append(float(d.scores[cc]))
        err = np.concatenate(errors) if errors else np.zeros((0, 7))
        rate = np.where(tot > 0, hit / np.maximum(tot, 1), np.nan)
        # Bins without truth borrow the nearest measured bin of the same occlusion level.
        for o in range(3):
            row = rate[o]
            if np.all(np.isnan(row)):
                row[:] = np.nanmean(rate) if np.any(~np.isnan(rate)) else 0.5
            for k in range(n_bins):
                if np.isnan(row[k]):
                    near = min((j for j in range(n_bins) if not np.isnan(row[j])), key=lambda j: abs(j - k))
                    row[k] = row[near]
        all_tp = [s for lvl in tp_scores for s in lvl]
        tp = tuple(
            (float(np.mean(v)), float(np.std(v))) if len(v) >= 5 else (float(np.mean(all_tp)), float(np.std(all_tp)))
            for v in tp_scores
        )
        models[c] = ClassDetectorModel(
            detection_rate=tuple(tuple(float(x) for x in r) for r in rate),
            error_std=tuple(float(x) for x in err.std(0)),
            flip_rate=float(np.mean(flips)) if flips else 0.0,
            tp_score=tp,
            fp_score=(float(np.mean(fp_scores)), float(np.std(fp_scores))) if fp_scores else (0.0, 1.0),
            fp_per_frame=n_fp / max(n_frames, 1),
            mean_size=tuple(float(x) for x in np.concatenate(sizes).mean(0)),
        )
        counts[c] = {"matched": int(len(err)), "truth_boxes": int(tot.sum()), "frames": n_frames, "false_positives": n_fp}
    return DetectorModel(models), counts
