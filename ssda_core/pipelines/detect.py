"""``ssda-viz detect``: the label-free geometric detector (:mod:`ssda_core.detection`) over a
dataset's sweeps, written as a detection source every later command reads (issue 33)."""

from __future__ import annotations

import json
import os
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ssda_core.data.base import frame_period
from ssda_core.data.boxes import Boxes
from ssda_core.detection import CLASS_PRIORS, GeometricConfig, detect_points
from ssda_core.errors import ConfigError, DataFormatError, MissingDataError
from ssda_core.io import check_output_path, output_folder

__all__ = ["detect_dataset", "sweeps_to_detect"]

SOURCE = "geometric"
MADE_BY = "ssda-viz detect"  # in what it writes: what a later run may replace
IMAGE_SIZE = (1242, 375)  # KITTI's, for the 2D boxes of a dataset with no camera


def _inputs_beside(out: Path, root: Path) -> tuple[Path, ...]:
    """The inputs ``out`` is checked against: none where ``out`` is a detection source of the
    dataset's own (``DATASET/detections/NAME``, the one place inside a dataset detect writes),
    else the dataset, so that an ``--out`` anywhere else inside it (or above it) is refused."""
    if Path(os.path.realpath(out)).parent == Path(os.path.realpath(Path(root) / "detections")):
        return ()
    try:
        check_output_path(out, (root,))
    except ConfigError as e:
        raise ConfigError(f"{e} (inside a dataset detect writes only DATASET/detections/NAME)") from None
    return (Path(root),)


def _frames(kind: str, seq) -> list[int]:
    """The frames of a sequence detect reads: an AV2 log's annotated timestamps with a sweep
    (renumbered from 0 in the dataset made), every frame of any other."""
    return sorted(seq.lidar_files) if kind == "av2" else list(range(len(seq)))


def sweeps_to_detect(dataset: str | Path, split: str | None = None, frame_rate: float | None = None) -> int:
    """How many sweeps :func:`detect_dataset` reads (a progress bar's total).

    Args:
        dataset: any dataset :func:`detect_dataset` reads.
        split: the sequences counted (all when None).
        frame_rate: a raw folder's frames a second (as for :func:`detect_dataset`).

    Returns:
        The sweep count: every frame of every sequence, an AV2 log's frames with a sweep only.

    Example:
        >>> import tempfile
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> sweeps_to_detect(write_dataset(tempfile.mkdtemp() + "/world", 2, SimConfig(frames=3, actors=2)))
        6
    """
    from ssda_core.data import open_dataset

    ds = open_dataset(dataset, frame_rate=frame_rate)
    return sum(len(_frames(ds.kind, s)) for s in ds.sequences(split))


def detect_dataset(dataset: str | Path, out: str | Path | None = None, split: str | None = None,
                   config: GeometricConfig = GeometricConfig(), overwrite: bool = False, on_frame=None,
                   frame_rate: float | None = None) -> dict:
    """Detect objects in every sweep of a dataset and write them as detection source
    ``geometric`` (``<Class>/SSSS.txt``, 15 columns, the KITTI results layout), so that
    ``track --detections geometric`` and the other commands read them.

    Args:
        dataset: a KITTI-layout folder with point clouds (``training/velodyne``), such as what
            ``simulate`` writes, a nuScenes dataset (its key frames' LIDAR_TOP sweeps; written as
            a detection results JSON, by default ``DATAROOT/detections/geometric.json``), a folder
            of raw sweeps (:mod:`ssda_core.data.raw`: KITTI raw, ``.pcd``, AV2 ``sensors/lidar``)
            or an annotated AV2 log (:mod:`ssda_core.data.av2`: its frames with a sweep; the
            annotations are not carried).
        out: where to write. For a KITTI-layout folder ``DATASET/detections/geometric`` when
            None; a raw folder or an AV2 log needs it and becomes a KITTI-layout dataset there
            (the sweeps as ``training/velodyne/SSSS/FFFFFF.bin``, an identity calibration, ``dataset.json`` with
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
        ConfigError: a dataset of another layout, one without point clouds, a raw folder or
            AV2 log without ``out``.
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
    if ds.kind == "nuscenes":
        return _detect_nuscenes(ds, out, split, config, overwrite, on_frame)
    if ds.kind not in ("kitti", "raw", "av2"):
        raise ConfigError(f"{dataset}: detect reads KITTI-layout folders, AV2 logs and folders of raw sweeps; this is a "
                          f"{ds.kind} dataset (not supported yet)")
    # A raw folder or an AV2 log becomes a KITTI-layout dataset at out: its sweeps, an identity
    # calibration (AV2's points are in the ego frame, the library's LiDAR frame) and the boxes.
    raw = ds.kind in ("raw", "av2")
    if raw and out is None:
        raise ConfigError(f"out: is needed for {'an AV2 log' if ds.kind == 'av2' else 'a folder of raw sweeps'} ({dataset}): "
                          "detect writes a KITTI-layout dataset there (the sweeps, an identity calibration and the "
                          "detections), which every other command reads", field="out")
    from ssda_core.sim import with_whole_sweeps

    # A world that keeps only the points near its boxes is detected in its whole sweeps.
    sequences = [with_whole_sweeps(s, dataset) for s in ds.sequences(split)] if ds.kind == "kitti" else ds.sequences(split)
    missing = [s.name for s in sequences if not s.has_points]
    if missing:
        raise ConfigError(f"{dataset}: sequence {missing[0]} has no point clouds (training/velodyne/{missing[0]}/*.bin); "
                          f"detect needs the sweeps")
    out = Path(out) if out is not None else Path(dataset) / "detections" / SOURCE
    tally = _Tally(config, on_frame)
    with output_folder(out, overwrite, "detect", inputs=(Path(dataset),) if raw else _inputs_beside(out, dataset)) as tmp:
        # A raw folder becomes a dataset: its sweeps in the KITTI layout beside the detections.
        det_root = tmp / "detections" / SOURCE if raw else tmp
        det_root.mkdir(parents=True, exist_ok=True)
        for seq in sequences:
            found = []
            calibration = Calibration.identity() if raw else seq.calibration
            if raw:
                _ = seq.ego_poses  # a raw drive's bad oxts row or calibration is refused before any sweep is detected
                velodyne = tmp / "training" / "velodyne" / seq.name
                velodyne.mkdir(parents=True)
            for k, i in enumerate(_frames(ds.kind, seq)):
                path = (seq.lidar_files[i] if ds.kind == "av2" else seq.files[i]) if raw else seq.velodyne_dir / f"{i:06d}.bin"
                try:
                    points = seq[i].points
                except MissingDataError:
                    raise MissingDataError(path, f"sweep {i} of sequence {seq.name} is missing") from None
                if points is None or len(points) == 0:
                    raise DataFormatError(path, "empty sweep (no points)")
                if raw:
                    (velodyne / f"{k:06d}.bin").write_bytes(np.ascontiguousarray(points, dtype=np.float32).tobytes())
                found.append(tally.detect(points, k))
            det = Boxes.concatenate(found) if found else Boxes.empty()
            for c in CLASS_PRIORS:
                d = det.of_class(c)
                (det_root / c).mkdir(exist_ok=True)
                bbox = project_to_image(d.params, calibration, getattr(seq, "image_size", IMAGE_SIZE))
                (det_root / c / f"{seq.name}.txt").write_text(
                    format_detection_rows(d.frames, d.class_names, bbox, d.scores, lidar_to_camera(d.params, calibration)))
            if raw:
                # A raw drive's poses go with it: its oxts rows as the KITTI tracking layout's
                # oxts file and its IMU -> LiDAR calibration, which the KITTI reader turns back
                # into the same world-from-LiDAR poses.
                rows = getattr(seq, "oxts_rows", None)
                if rows is not None:
                    (tmp / "training" / "oxts").mkdir(parents=True, exist_ok=True)
                    (tmp / "training" / "oxts" / f"{seq.name}.txt").write_text("".join(row + "\n" for row in rows))
                    calibration = replace(calibration, Tr_imu_to_velo=seq.imu_to_velo)
                (tmp / "training" / "calib").mkdir(parents=True, exist_ok=True)
                (tmp / "training" / "calib" / f"{seq.name}.txt").write_text(calibration.to_text())
        if raw:
            period = ds.frame_period if ds.kind == "raw" else frame_period(
                [SimpleNamespace(timestamps=np.asarray(s.timestamps)[sorted(s.lidar_files)]) for s in sequences])
            sweeps_from = {s.name: str(s.folder if ds.kind == "raw" else s.root / "sensors" / "lidar") for s in sequences}
            (tmp / "dataset.json").write_text(json.dumps({"frame_period_s": period, "made_by": MADE_BY,
                                                          "sweeps_from": sweeps_from}, indent=1) + "\n")
    return tally.summary(out, SOURCE, len(sequences))


class _Tally:
    """One detect run's sweeps: each detected (:meth:`detect`), and what the summary counts of
    them (boxes by class, clusters of no class dropped, seconds by stage)."""

    def __init__(self, config: GeometricConfig, on_frame):
        self.config, self.on_frame = config, on_frame
        self.frames = self.dropped = 0
        self.boxes, self.spent = Counter(), Counter()
        self.start = time.perf_counter()

    def detect(self, points: np.ndarray, frame: int) -> Boxes:
        """One sweep's boxes, numbered as frame ``frame``."""
        result = detect_points(points, self.config)
        b = result.boxes
        self.spent.update(result.seconds)
        self.dropped += result.dropped
        self.boxes.update(str(c) for c in b.class_names)
        self.frames += 1
        if self.on_frame is not None:
            self.on_frame()
        return Boxes(b.params, b.class_names, scores=b.scores, frames=np.full(len(b), frame), num_points=b.num_points)

    def summary(self, out: Path, source: str, sequences: int) -> dict:
        seconds = time.perf_counter() - self.start
        return {"out": str(out), "source": source, "sequences": sequences, "frames": self.frames,
                "boxes": {c: self.boxes[c] for c in CLASS_PRIORS}, "dropped_clusters": self.dropped,
                "sweeps_per_second": self.frames / seconds if seconds > 0 else float("inf"),
                "ms_per_sweep": {k: 1000 * v / max(self.frames, 1) for k, v in sorted(self.spent.items())}}


def _detect_nuscenes(ds, out, split, config, overwrite, on_frame) -> dict:
    """nuScenes: every key frame's LIDAR_TOP sweep (ego frame) detected, written as a detection
    results JSON (default ``DATAROOT/detections/geometric.json``, which the reader offers as
    detection source ``geometric``)."""
    from ssda_core.data.nuscenes import detection_results
    from ssda_core.io import check_output_file, read_json, write_text_atomic

    out = Path(out) if out is not None else ds.root / "detections" / f"{SOURCE}.json"
    if out.suffix != ".json":
        raise ConfigError(f"out: {out}: a nuScenes dataset's detections are a results JSON; give a .json file", field="out")
    check_output_file(out, _inputs_beside(out, ds.root))
    if out.exists():
        if not overwrite:
            raise ConfigError(f"{out}: exists (use overwrite to replace it, if detect wrote it)", also=("overwrite",))
        earlier = read_json(out) if out.stat().st_size < 2**30 else None
        meta = earlier.get("meta") if isinstance(earlier, dict) else None
        if not isinstance(meta, dict) or meta.get("made_by") != MADE_BY:
            raise ConfigError(f"{out}: exists and was not written by detect (its meta has no made_by {MADE_BY!r}); "
                              "nothing is replaced")
    sequences = ds.sequences(split)
    found, tally = {}, _Tally(config, on_frame)
    for seq in sequences:
        per = []
        for i in range(len(seq)):
            points = seq[i].points
            if points is None or len(points) == 0:
                raise DataFormatError(ds.root, f"scene {seq.name}, key frame {i}: no LiDAR points")
            per.append(tally.detect(points, i))
        found[seq.name] = Boxes.concatenate(per) if per else Boxes.empty()
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, json.dumps(detection_results(sequences, found, made_by=MADE_BY)) + "\n")
    return tally.summary(out, out.stem, len(sequences))
