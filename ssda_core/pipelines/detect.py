"""``ssda-viz detect``: the label-free geometric detector (:mod:`ssda_core.detection`) over a
dataset's sweeps, written as a detection source every later command reads (issue 33)."""

from __future__ import annotations

import json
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
IMAGE_SIZE = (1242, 375)  # KITTI's, for the 2D boxes of a dataset with no camera


def detect_dataset(dataset: str | Path, out: str | Path | None = None, split: str | None = None,
                   config: GeometricConfig = GeometricConfig(), overwrite: bool = False, on_frame=None,
                   frame_rate: float | None = None) -> dict:
    """Detect objects in every sweep of a dataset and write them as detection source
    ``geometric`` (``<Class>/SSSS.txt``, 15 columns, the KITTI results layout), so that
    ``track --detections geometric`` and the other commands read them.

    Args:
        dataset: a KITTI-layout folder with point clouds (``training/velodyne``), such as what
            ``simulate`` writes, or a folder of raw sweeps (:mod:`ssda_core.data.raw`).
        out: where to write. For a KITTI-layout folder ``DATASET/detections/geometric`` when
            None; a raw folder needs it and becomes a KITTI-layout dataset there (the sweeps as
            ``training/velodyne/SSSS/FFFFFF.bin``, an identity calibration, ``dataset.json`` with
            the frame period and the sweep folders, ``detections/geometric/``). Built under a
            partial folder and renamed; an earlier ``detect`` output there is replaced with
            ``overwrite``.
        split: the sequences detected (all when None).
        config: the detector's settings.
        overwrite: replace an earlier ``detect`` output at ``out``.
        on_frame: called after each sweep (progress).
        frame_rate: frames a second of a raw folder (default 10), written to the dataset made.

    Returns:
        A summary: ``out``, ``sequences``, ``frames``, ``boxes`` by class, ``dropped_clusters``,
        ``sweeps_per_second`` and ``ms_per_sweep`` by stage.

    Raises:
        ConfigError: a dataset of another layout, one without point clouds, a raw folder
            without ``out``.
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
    from ssda_core.data.kitti import (
        Calibration,
        format_detection_rows,
        lidar_to_camera,
        project_to_image,
    )

    ds = open_dataset(dataset, frame_rate=frame_rate)
    if ds.kind not in ("kitti", "raw"):
        raise ConfigError(f"{dataset}: detect reads KITTI-layout folders and folders of raw sweeps; this is a "
                          f"{ds.kind} dataset (not supported yet)")
    raw = ds.kind == "raw"
    if raw and out is None:
        raise ConfigError(f"out: is needed for a folder of raw sweeps ({dataset}): detect writes a KITTI-layout dataset "
                          "there (the sweeps, an identity calibration and the detections), which every other command reads",
                          field="out")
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
    with output_folder(out, overwrite, "detect", inputs=(dataset,) if raw else ()) as tmp:
        # A raw folder becomes a dataset: its sweeps in the KITTI layout beside the detections.
        det_root = tmp / "detections" / SOURCE if raw else tmp
        det_root.mkdir(parents=True, exist_ok=True)
        for seq in sequences:
            found = []
            calibration = Calibration.identity() if raw else seq.calibration
            if raw:
                velodyne = tmp / "training" / "velodyne" / seq.name
                velodyne.mkdir(parents=True)
            for i in range(len(seq)):
                path = seq.files[i] if raw else seq.velodyne_dir / f"{i:06d}.bin"
                try:
                    points = seq[i].points
                except MissingDataError:
                    raise MissingDataError(path, f"sweep {i} of sequence {seq.name} is missing") from None
                if points is None or len(points) == 0:
                    raise DataFormatError(path, "empty sweep (no points)")
                if raw:
                    (velodyne / f"{i:06d}.bin").write_bytes(np.ascontiguousarray(points, dtype=np.float32).tobytes())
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
                (det_root / c).mkdir(exist_ok=True)
                bbox = project_to_image(d.params, calibration, getattr(seq, "image_size", IMAGE_SIZE))
                (det_root / c / f"{seq.name}.txt").write_text(
                    format_detection_rows(d.frames, d.class_names, bbox, d.scores, lidar_to_camera(d.params, calibration)))
                boxes_by_class[c] += len(d)
            if raw:
                (tmp / "training" / "calib").mkdir(parents=True, exist_ok=True)
                (tmp / "training" / "calib" / f"{seq.name}.txt").write_text(calibration.to_text())
        if raw:
            (tmp / "dataset.json").write_text(json.dumps({"frame_period_s": ds.frame_period, "made_by": "ssda-viz detect",
                                                          "sweeps_from": {s.name: str(s.folder) for s in sequences}}, indent=1) + "\n")
    seconds = time.perf_counter() - start
    return {"out": str(out), "source": SOURCE, "sequences": len(sequences), "frames": frames,
            "boxes": {c: boxes_by_class[c] for c in CLASS_PRIORS}, "dropped_clusters": dropped,
            "sweeps_per_second": frames / seconds if seconds > 0 else float("inf"),
            "ms_per_sweep": {k: 1000 * v / max(frames, 1) for k, v in sorted(spent.items())}}
