"""What a dataset holds, for ``ssda-viz info``."""

from __future__ import annotations

from collections import Counter

import numpy as np


def dataset_summary(dataset, split: str | None = None) -> dict:
    """What a dataset holds (``ssda-viz info``), counted over the sequences of ``split``.

    Args:
        dataset: a :class:`~ssda_core.data.base.Dataset`.
        split: a split name or comma list of ids; None for every sequence.

    Returns:
        A JSON-ready dict with the keys ``dataset``, ``kind``, ``sequences`` (count),
        ``sequence_ids``, ``frames``, ``track_ids`` (distinct (sequence, track) pairs), ``classes``
        (class -> {"boxes", "track_ids"}), ``other_categories`` (the same for label types outside
        the dataset's class set, e.g. KITTI's Van or AV2's BOLLARD: kept as the evaluation's
        ignored classes, never tracked or scored), ``detections`` (source -> class -> count),
        ``detection_sequences`` (source -> how many of the sequences it holds),
        ``has_points`` (any sequence with point clouds), ``splits`` (name -> sequence ids),
        ``other_class_folders`` (source -> detection folders of classes the library does not
        know, which are not read).

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> root = write_dataset(tempfile.mkdtemp() + "/world", 2, SimConfig(frames=3, actors=2))
        >>> s = dataset_summary(open_dataset(root), split="val")
        >>> s["sequences"], s["frames"], s["has_points"], list(s["detections"])
        (1, 3, True, ['simulated'])
    """
    from ssda_core.data.boxes import CLASSES

    known = set(getattr(dataset, "classes", CLASSES))
    sequences = dataset.sequences(split)
    frames = 0
    track_total = 0
    class_boxes: Counter[str] = Counter()
    class_tracks: Counter[str] = Counter()
    detections: dict[str, Counter[str]] = {s: Counter() for s in dataset.detection_sources}
    covered: Counter[str] = Counter()
    has_points = False
    for seq in sequences:
        frames += seq.num_frames
        has_points = has_points or seq.has_points
        gt = seq.gt
        if gt is not None and len(gt):
            track_total += len(np.unique(gt.track_ids[gt.track_ids >= 0]))
            names, counts = np.unique(gt.class_names, return_counts=True)
            class_boxes.update({str(n): int(c) for n, c in zip(names, counts)})
            for name in names:
                ids = gt.track_ids[(gt.class_names == name) & (gt.track_ids >= 0)]
                class_tracks[str(name)] += len(np.unique(ids))
        for source in seq.detection_sources:  # a source written for some sequences only is counted where it is
            covered[source] += 1
            det = seq.detections(source)
            names, counts = np.unique(det.class_names, return_counts=True)
            detections[source].update({str(n): int(c) for n, c in zip(names, counts)})
    return {
        "dataset": str(dataset.root),
        "kind": dataset.kind,
        "sequences": len(sequences),
        "sequence_ids": [int(s.sequence_id) for s in sequences],
        "frames": frames,
        "track_ids": track_total,
        "classes": {c: {"boxes": class_boxes[c], "track_ids": class_tracks[c]} for c in sorted(class_boxes) if c in known},
        "other_categories": {c: {"boxes": class_boxes[c], "track_ids": class_tracks[c]} for c in sorted(class_boxes)
                             if c not in known and c != "DontCare"},
        "detections": {s: dict(sorted(c.items())) for s, c in detections.items()},
        "detection_sequences": {s: covered[s] for s in detections},
        "has_points": has_points,
        "splits": {k: list(v) for k, v in dataset.splits.items()},
        # Detection folders of classes the library does not know: listed, not read.
        "other_class_folders": dataset.other_class_folders() if hasattr(dataset, "other_class_folders") else {},
    }
