"""What every data source gives: frames and sequences, named splits, and a frame's boxes of
one detection source."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.errors import ConfigError

FRAME_PERIOD_S = 0.1  # KITTI and the simulator record at 10 Hz
# The periods a dataset may state (dataset.json) and --frame-rate may give: one range, so that a
# dataset detect writes from a rate it took is one every reader takes.
FRAME_PERIOD_RANGE_S = (1e-3, 3600.0)


def is_frame_period(seconds) -> bool:
    """Whether ``seconds`` is a frame period ssda takes: a number in [1 ms, 1 hour).

    Example:
        >>> is_frame_period(0.1), is_frame_period(1e300), is_frame_period(0), is_frame_period(True)
        (True, False, False, False)
    """
    low, high = FRAME_PERIOD_RANGE_S
    return not isinstance(seconds, bool) and isinstance(seconds, (int, float)) and low <= seconds < high


@dataclass(frozen=True)
class Frame:
    """One time step of a sequence.

    index: the sequence's 0-based frame index. timestamp: seconds from the sequence start.
    points: (N, 4) float32 (x, y, z, intensity) in the LiDAR frame, or None where the dataset has none.
    gt: ground-truth boxes with track ids (None where the dataset has no labels).
    detections: source name -> Boxes with scores.
    ego_pose: (4, 4) world-from-LiDAR, or None.
    dontcare: (K, 4) image boxes of KITTI DontCare regions.
    """

    index: int
    timestamp: float
    load_points: Callable[[], np.ndarray | None] = field(repr=False, compare=False)
    gt: Boxes | None
    detections: dict[str, Boxes]
    ego_pose: np.ndarray | None = None
    dontcare: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    @property
    def points(self) -> np.ndarray | None:
        return self.load_points()


class Sequence(Protocol):
    """One sequence of a dataset, as every command reads it: ``name`` ("0019"), ``num_frames``,
    frames by index (:class:`Frame`, points loaded on demand), ``timestamps`` (F,) in seconds,
    ``has_points``, the whole sequence's truth boxes ``gt`` (None without labels) and
    ``detections(source)``, each with a ``frames`` column.
    """
    name: str
    num_frames: int

    def __len__(self) -> int: ...
    def __getitem__(self, index: int) -> Frame: ...
    @property
    def timestamps(self) -> np.ndarray: ...
    def __iter__(self) -> Iterator[Frame]: ...
    @property
    def has_points(self) -> bool: ...
    @property
    def gt(self) -> Boxes | None: ...
    @property
    def detection_sources(self) -> tuple[str, ...]: ...  # those this sequence has
    def detections(self, source: str) -> Boxes: ...


class Dataset(Protocol):
    """What every reader opens (KITTI tracking, AV2, nuScenes; what ``simulate`` writes is the
    KITTI layout) and every command codes against: a root folder, its kind (the reader's name),
    class set, sequences with their ids, named splits and detection sources."""

    root: Path
    kind: str
    classes: tuple[str, ...]

    @property
    def name(self) -> str: ...
    @property
    def sequence_ids(self) -> tuple[int, ...]: ...
    @property
    def splits(self) -> dict[str, tuple[int, ...]]: ...
    @property
    def detection_sources(self) -> list[str]: ...
    def sequences(self, split: str | None = None) -> list[Sequence]: ...
    def sequence(self, sequence_id) -> Sequence: ...


def resolve_split(split: str | None, splits: dict[str, tuple[int, ...]], ids: tuple[int, ...], where: str) -> tuple[int, ...]:
    """The sequence ids a split names.

    Args:
        split: a split's name (one of ``splits``), a comma list of sequence ids ("0,3"), or
            None / "" for every sequence.
        splits: the dataset's named splits, name -> sequence ids.
        ids: every sequence id of the dataset.
        where: the dataset, for the error message.

    Returns:
        The ids, in the split's order.

    Raises:
        ConfigError: an unknown split name, or ids not in the dataset.

    Example:
        >>> resolve_split("val", {"val": (2,)}, (0, 1, 2), "world")
        (2,)
        >>> resolve_split("1,0", {}, (0, 1, 2), "world")
        (1, 0)
    """
    if split is None or split == "":
        return ids
    if split in splits:
        return splits[split]
    parts = [p.strip() for p in split.split(",") if p.strip()]
    if parts and all(p.isdigit() for p in parts):
        chosen = tuple(int(p) for p in parts)
        unknown = [i for i in chosen if i not in ids]
        if unknown:
            raise ConfigError(f"{where}: split {split!r} names sequences not in the dataset: {unknown}")
        return chosen
    raise ConfigError(f"{where}: unknown split {split!r}; known: {', '.join(sorted(splits))}, or a comma list of sequence ids")


class FrameSequence:
    """What every reader's sequence shares: its length, iteration over its frames and the check
    of a frame index (``num_frames``, ``name`` and ``__getitem__`` are the reader's own)."""

    _unit = "sequence"  # how an out-of-range message names it ("scene" for nuScenes)

    def __len__(self) -> int:
        return self.num_frames

    def __iter__(self) -> Iterator[Frame]:
        for i in range(self.num_frames):
            yield self[i]

    def _check_index(self, index: int) -> None:
        if not 0 <= index < self.num_frames:
            raise IndexError(f"{self._unit} {self.name} has frames 0..{self.num_frames - 1}, not {index}")


def frame_period(sequences) -> float:
    """The median time between frames of ``sequences`` (KITTI 0.1 s; nuScenes key frames 0.5 s):
    what per-step motion variances are fitted per. FRAME_PERIOD_S without two frames."""
    steps = np.concatenate([np.diff(s.timestamps) for s in sequences] or [np.zeros(0)])
    steps = steps[steps > 0]
    return float(np.median(steps)) if len(steps) else FRAME_PERIOD_S


def rows_by_frame(frames: np.ndarray, num_frames: int) -> list[np.ndarray]:
    """The row indices of each frame 0..num_frames-1 in a table's ``frames`` column (in table
    order), from one sort: what a sequence selects a frame's boxes by."""
    order = np.argsort(frames, kind="stable")
    starts = np.searchsorted(frames[order], np.arange(num_frames + 1))
    return [order[starts[i]:starts[i + 1]] for i in range(num_frames)]


def truth_as_detections(gt: Boxes | None, classes=CLASSES) -> Boxes:
    """Truth boxes of ``classes`` as detections of score 1 (the paper's ground-truth-detection
    regime), keeping their track ids (the oracle's associations) and image boxes.

    Raises:
        ConfigError: ``gt`` is None (a dataset without labels).
    """
    if gt is None:
        raise ConfigError("detections gt needs ground truth, and this dataset has none", field="detections")
    g = gt.select(np.isin(gt.class_names, classes))
    return Boxes(g.params, g.class_names, scores=np.ones(len(g)), track_ids=g.track_ids, frames=g.frames, bbox2d=g.bbox2d)


def frame_detections(frame, source: str, classes=CLASSES) -> Boxes:
    """A frame's detections of ``source``, of ``classes`` only.

    Args:
        frame: a :class:`Frame`.
        source: one of the dataset's detection sources, or "gt" (the frame's truth boxes as
            detections of score 1, keeping their track ids).
        classes: the class names kept.

    Returns:
        The detections (N boxes).

    Raises:
        ConfigError: "gt" on a frame without labels.

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> frame = SimulatedSequence(SimConfig(frames=2, actors=3))[0]
        >>> boxes = frame_detections(frame, "gt", classes=("Car",))
        >>> set(boxes.class_names) <= {"Car"}, bool((boxes.scores == 1).all())
        (True, True)
    """
    if source == "gt":
        return truth_as_detections(frame.gt, classes)
    d = frame.detections[source]
    return d.select(np.isin(d.class_names, classes))
