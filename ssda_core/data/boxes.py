"""Arrays of 3D boxes with their labels, in the library's box convention (see :mod:`geometry`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ssda_core.data.geometry import BOX_DIM

# Canonical class names used across the library (KITTI spelling).
CLASSES = ("Car", "Pedestrian", "Cyclist")


def _col(n: int, value, dtype) -> np.ndarray:
    return np.full(n, value, dtype=dtype)


@dataclass(frozen=True)
class Boxes:
    """N boxes of one frame or of many frames.

    params:      (N, 7) float64, (x, y, z, yaw, l, w, h), LiDAR frame, metres / radians.
    class_names: (N,) str, e.g. "Car", "Van", "Pedestrian".
    scores:      (N,) float64 detection scores; NaN where unknown (ground truth).
    track_ids:   (N,) int64; -1 where unknown (detections).
    frames:      (N,) int64 frame index; -1 where unknown.
    bbox2d:      (N, 4) float64 image box (x1, y1, x2, y2) in pixels; NaN where unknown.
    truncation:  (N,) float64 KITTI truncation; -1 where unknown.
    occlusion:   (N,) int64 KITTI occlusion level; -1 where unknown.
    num_points:  (N,) int64 LiDAR points inside the box; -1 where unknown.
    """

    params: np.ndarray
    class_names: np.ndarray
    scores: np.ndarray = field(default=None)  # type: ignore[assignment]
    track_ids: np.ndarray = field(default=None)  # type: ignore[assignment]
    frames: np.ndarray = field(default=None)  # type: ignore[assignment]
    bbox2d: np.ndarray = field(default=None)  # type: ignore[assignment]
    truncation: np.ndarray = field(default=None)  # type: ignore[assignment]
    occlusion: np.ndarray = field(default=None)  # type: ignore[assignment]
    num_points: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        params = np.asarray(self.params, dtype=np.float64).reshape(-1, BOX_DIM)
        n = len(params)
        object.__setattr__(self, "params", params)
        names = np.asarray(self.class_names, dtype=str).reshape(-1)
        if len(names) == 1 and n != 1:
            names = np.repeat(names, n)
        object.__setattr__(self, "class_names", names)
        defaults = {
            "scores": (np.nan, np.float64),
            "track_ids": (-1, np.int64),
            "frames": (-1, np.int64),
            "truncation": (-1.0, np.float64),
            "occlusion": (-1, np.int64),
            "num_points": (-1, np.int64),
        }
        for name, (value, dtype) in defaults.items():
            arr = getattr(self, name)
            arr = _col(n, value, dtype) if arr is None else np.asarray(arr, dtype=dtype).reshape(-1)
            object.__setattr__(self, name, arr)
        bbox = self.bbox2d
        bbox = np.full((n, 4), np.nan) if bbox is None else np.asarray(bbox, dtype=np.float64).reshape(-1, 4)
        object.__setattr__(self, "bbox2d", bbox)
        for name in ("class_names", "scores", "track_ids", "frames", "bbox2d", "truncation", "occlusion", "num_points"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Boxes.{name} has {len(getattr(self, name))} rows, params has {n}")

    def __len__(self) -> int:
        return len(self.params)

    @classmethod
    def empty(cls) -> Boxes:
        return cls(np.zeros((0, BOX_DIM)), np.zeros(0, dtype=str))

    def select(self, index) -> Boxes:
        """Subset by boolean mask or integer index array."""
        return Boxes(
            self.params[index],
            self.class_names[index],
            self.scores[index],
            self.track_ids[index],
            self.frames[index],
            self.bbox2d[index],
            self.truncation[index],
            self.occlusion[index],
            self.num_points[index],
        )

    def of_class(self, class_name: str) -> Boxes:
        return self.select(np.char.lower(self.class_names) == class_name.lower())

    def in_frame(self, frame: int) -> Boxes:
        return self.select(self.frames == frame)

    @staticmethod
    def concatenate(parts: list[Boxes]) -> Boxes:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Boxes.empty()
        return Boxes(
            np.concatenate([p.params for p in parts]),
            np.concatenate([p.class_names for p in parts]),
            np.concatenate([p.scores for p in parts]),
            np.concatenate([p.track_ids for p in parts]),
            np.concatenate([p.frames for p in parts]),
            np.concatenate([p.bbox2d for p in parts]),
            np.concatenate([p.truncation for p in parts]),
            np.concatenate([p.occlusion for p in parts]),
            np.concatenate([p.num_points for p in parts]),
        )
