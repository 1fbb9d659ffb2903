"""``ssda-viz detect``: the label-free geometric detector (:mod:`ssda_core.detection`) over a
dataset's sweeps, written as a detection source every later command reads (issue 33)."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import numpy as np

from ssda_core.data.boxes import Boxes
from ssda_core.detection import CLASS_PRIORS, GeometricConfig, detect_points
from ssda_core.errors import ConfigError, DataFormatError, MissingDataError
from ssda_core.io import output_folder

__all__ = ["detect_dataset"]

SOURCE = "geometric"


def detect_dataset(dataset: str | Path, out: str | Path | None = None, split: str | None = None,
                   config: GeometricConfig = GeometricConfig(), overwrite: bool = False, on_frame=None) -> dict:
    """Detect objects in every sweep of a KITTI-layout dataset and write them as its detection
    source ``geometric`` (``DATASET/detections/geometric/<Class>/SSSS.txt``, 15 columns, the
    KITTI results layout), so that ``track --detections geometric`` and the other commands read them.

    Args:
        dataset: a KITTI-layout folder with point clouds (``training/velodyne``), such as what
            ``simulate`` writes.
        out: where to write; ``DATASET/detections/geometric`` when None. Built under a partial
            folder and renamed; an earlier ``detect`` output there is replaced with ``overwrite``.
        split: the sequences detected (all when None).
        config: the detector's settings.
        overwrite: replace an earlier ``detect`` output at ``out``.
        on_frame: called after each sweep (progress).

    Returns:
        A summary: ``out``, ``sequences``, ``frames``, ``boxes`` by class, ``dropped_clusters``,
        ``sweeps_per_second`` and ``ms_per_sweep`` by stage.

    Raises:
        ConfigError: a dataset of another layout, or one without point clouds.
        DataFormatError: a sweep file of the wrong size, with NaN points, or empty.

    Example:
        >>> import tempfile
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> root = write_dataset(tempfile.mkdtemp() + "/world", 1, SimConfig(frames=2, actors=4))
        >>> summary = detect_dataset(root)
        >>> summary["frames"], sorted(summary["boxes"]), summary["out"].endswith("detections/geometric")
        (2, ['Car', 'Cyclist', 'Pedestrian'], True)
    """
    from ssda_core.data import open_dataset
    from ssda_core.data.kitti import format_detection_rows, lidar_to_camera, project_to_image

    ds = open_dataset(dataset)
    if ds.kind != "kitti":
        raise ConfigError(f"{dataset}: detect writes the KITTI results layout and reads KITTI-layout folders; this is a "
                          f"{ds.kind} dataset (not supported yet)")
    sequences = ds.sequences(split)
    missing = [s.name for s in sequences if not s.has_points]
    if missing:
        raise ConfigError(f"{dataset}: sequence {missing[0]} has no point clouds (training/velodyne/{missing[0]}/*.bin); "
                          f"detect needs the sweeps")
    out = Path(out) if out is not None else Path(dataset) / "detections" / SOURCE
    boxes_by_class: Counter = Counter()
    spent = Counter()
    frames = dropped = 0
    start = time.perf_counter()
    with output_folder(out, overwrite, "detect") as tmp:
        for seq in sequences:
            found = []
            for i in range(len(seq)):
                path = seq.velodyne_dir / f"{i:06d}.bin"
                try:
                    points = seq[i].points
                except MissingDataError:
                    raise MissingDataError(path, f"sweep {i} of sequence {seq.name} is missing") from None
                if points is None or len(points) == 0:
                    raise DataFormatError(path, "empty sweep (no points)")
                result = detect_points(points, config)
                spent.update(result.seconds)
                dropped += result.dropped
                b = result.boxes
                found.append(Boxes(b.params, b.class_names, scores=b.scores, frames=np.full(len(b), i), num_points=b.num_points))
                frames += 1
                if on_frame is not None:
                    on_frame()
            det = Boxes.concatenate(found) if found else Boxes.empty()
            for c in CLASS_PRIORS:
                d = det.of_class(c)
                (tmp / c).mkdir(exist_ok=True)
                bbox = project_to_image(d.params, seq.calibration, seq.image_size)
                (tmp / c / f"{seq.name}.txt").write_text(
                    format_detection_rows(d.frames, d.class_names, bbox, d.scores, lidar_to_camera(d.params, seq.calibration)))
                boxes_by_class[c] += len(d)
    seconds = time.perf_counter() - start
    return {"out": str(out), "source": SOURCE, "sequences": len(sequences), "frames": frames,
            "boxes": {c: boxes_by_class[c] for c in CLASS_PRIORS}, "dropped_clusters": dropped,
            "sweeps_per_second": frames / seconds if seconds > 0 else float("inf"),
            "ms_per_sweep": {k: 1000 * v / max(frames, 1) for k, v in sorted(spent.items())}}
