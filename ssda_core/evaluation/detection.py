"""Detection quality against truth: recall and precision by class and range (issue 33).

A detection matches a truth box of its class at an IoU threshold, greedily by score (the
highest-scored detection takes its best free truth first), one frame at a time. Truth boxes
with no LiDAR point are not counted (no detector can see them; Argoverse 2's evaluation drops
them too). A detection that matches no truth of its class but overlaps a truth box of an
``ignore`` class (a van or truck for a "Car" detector) counts neither way. Ranges are the
bird's-eye distance of a box's centre from the sensor: a truth box counts in its range, a
detection in its own.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ssda_core.data.boxes import Boxes
from ssda_core.data.geometry import iou3d_matrix

__all__ = ["IOU_KINDS", "RANGES", "DetectionCounts", "detection_quality", "iou_matrix"]

# name -> (3D or bird's-eye, threshold): the three.
IOU_KINDS = {"3d@0.25": ("3d", 0.25), "3d@0.5": ("3d", 0.5), "bev@0.3": ("bev", 0.3)}
RANGES = ((0.0, 20.0), (20.0, 40.0), (40.0, np.inf))


def iou_matrix(a: np.ndarray, b: np.ndarray, kind: str) -> np.ndarray:
    """(N, M) IoU of (N, 7) and (M, 7) boxes, "3d" or "bev" (bird's-eye: heights ignored).

    Example:
        >>> a = np.array([[0, 0, 0, 0, 4, 2, 2]]); b = np.array([[0, 0, 1, 0, 4, 2, 2]])
        >>> float(iou_matrix(a, b, "3d")[0, 0]), float(iou_matrix(a, b, "bev")[0, 0])
        (0.3333333333333333, 1.0)
    """
    if kind == "3d":
        return iou3d_matrix(a, b)
    flat_a, flat_b = np.array(a, dtype=np.float64).reshape(-1, 7), np.array(b, dtype=np.float64).reshape(-1, 7)
    flat_a[:, 2], flat_a[:, 6] = 0.0, 1.0
    flat_b[:, 2], flat_b[:, 6] = 0.0, 1.0
    return iou3d_matrix(flat_a, flat_b)


@dataclass
class DetectionCounts:
    """Matched and total counts of one class, IoU kind and range."""

    truth: int = 0
    found: int = 0  # truth boxes matched
    detections: int = 0  # detections counted (ignored ones left out)
    correct: int = 0  # detections matched

    @property
    def recall(self) -> float:
        return self.found / self.truth if self.truth else float("nan")

    @property
    def precision(self) -> float:
        return self.correct / self.detections if self.detections else float("nan")

    def to_json(self) -> dict:
        return {"truth": self.truth, "found": self.found, "detections": self.detections, "correct": self.correct,
                "recall": self.recall, "precision": self.precision}


def _bins(params: np.ndarray) -> np.ndarray:
    distance = np.hypot(params[:, 0], params[:, 1])
    return np.searchsorted([hi for _, hi in RANGES[:-1]], distance, side="right")


def _sum(cells) -> DetectionCounts:
    return DetectionCounts(*(sum(getattr(x, f) for x in cells) for f in ("truth", "found", "detections", "correct")))


def detection_quality(frames: Iterable[tuple[Boxes, Boxes]], classes: tuple[str, ...],
                      ignore: dict[str, tuple[str, ...]] | None = None) -> dict:
    """Recall and precision over frames of (detections, truth).

    Args:
        frames: per frame, the detections (scores set) and the truth (num_points where known),
            in the same frame of reference, restricted to the region the truth covers.
        classes: the classes scored.
        ignore: per class, truth classes a detection of it may hit without being wrong.

    Returns:
        ``{class: {iou kind: {range "0-20" / "20-40" / "40+" / "0-40" / "all": counts' to_json()}}}``.

    Example:
        >>> truth = Boxes(np.array([[10, 0, 0, 0, 4, 2, 1.5], [30, 5, 0, 0, 4, 2, 1.5]]), ["Car", "Car"], num_points=[50, 0])
        >>> found = Boxes(np.array([[10.2, 0, 0, 0, 4, 2, 1.5], [50, 0, 0, 0, 4, 2, 1.5]]), ["Car", "Car"], scores=[0.9, 0.5])
        >>> car = detection_quality([(found, truth)], ("Car",))["Car"]["3d@0.25"]
        >>> car["all"]["recall"], car["all"]["precision"], car["40+"]["detections"]
        (1.0, 0.5, 1)
    """
    ignore = ignore or {}
    names = [f"{lo:g}-{hi:g}" if np.isfinite(hi) else f"{lo:g}+" for lo, hi in RANGES]
    counts = {c: {k: [DetectionCounts() for _ in RANGES] for k in IOU_KINDS} for c in classes}
    for detections, truth in frames:
        seen = truth.num_points != 0  # -1 (unknown) counts
        for c in classes:
            det = detections.select(detections.class_names == c)
            det = det.select(np.argsort(-np.nan_to_num(det.scores, nan=-np.inf), kind="stable"))
            gt = truth.select((truth.class_names == c) & seen)
            other = truth.select(np.isin(truth.class_names, ignore.get(c, ())))
            det_bin, gt_bin = _bins(det.params), _bins(gt.params)
            for kind, (space, threshold) in IOU_KINDS.items():
                iou = iou_matrix(det.params, gt.params, space)
                hits_other = (iou_matrix(det.params, other.params, space) >= threshold).any(1) if len(other) \
                    else np.zeros(len(det), bool)
                taken = np.zeros(len(gt), bool)
                matched = np.zeros(len(det), bool)
                for i in range(len(det)):
                    row = np.where(taken, -1.0, iou[i]) if len(gt) else np.zeros(0)
                    if len(row) and row.max() >= threshold:
                        j = int(row.argmax())
                        taken[j] = matched[i] = True
                counted = matched | ~hits_other
                for b in range(len(RANGES)):
                    cell = counts[c][kind][b]
                    cell.truth += int((gt_bin == b).sum())
                    cell.found += int(((gt_bin == b) & taken).sum())
                    cell.detections += int(((det_bin == b) & counted).sum())
                    cell.correct += int(((det_bin == b) & matched).sum())
    out = {}
    for c in classes:
        out[c] = {}
        for kind in IOU_KINDS:
            cells = counts[c][kind]
            near = _sum(cells[:2])
            out[c][kind] = {**{n: x.to_json() for n, x in zip(names, cells)}, "0-40": near.to_json(), "all": _sum(cells).to_json()}
    return out
