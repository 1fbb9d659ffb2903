"""End-to-end jobs over datasets, used by the CLI: tracking to KITTI results files, or to a nuScenes
tracking results JSON."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.data.kitti import (
    KittiObjects,
    format_object_rows,
    lidar_to_camera,
    observation_angle,
    project_to_image,
)
from ssda_core.engine import LOCAL, Engine, map_sequences, resolve_sequence, sequence_jobs
from ssda_core.errors import ConfigError
from ssda_core.evaluation.kitti_mot import exact_track_mean_scores
from ssda_core.io import output_folder, write_text_atomic
from ssda_core.tracking.records import write_record_arrays
from ssda_core.tracking.stream import (
    collect_sequence,
    detection_table,
    track_frames,
    track_sequence,
)
from ssda_core.tracking.tracker import TrackerConfig, resolve_score_thresholds

ScoreMode = Literal["track-mean", "detection"]
SCORE_MODES: tuple[str, ...] = get_args(ScoreMode)
ResultsFormat = Literal["kitti", "nuscenes"]
RESULTS_FORMATS: tuple[str, ...] = get_args(ResultsFormat)
NUSCENES_RESULTS = "tracking_results.json"  # the file a nuScenes-format track run writes under OUT


def native_format(dataset) -> ResultsFormat:
    """The results format a dataset's tracks are written and scored in: nuScenes for a nuScenes
    dataset (it needs the sample tokens and ego poses), KITTI for the others."""
    return "nuscenes" if getattr(dataset, "kind", "kitti") == "nuscenes" else "kitti"


def tracks_to_kitti(tracks: Boxes, sequence) -> KittiObjects:
    """Reported tracks -> KITTI results rows (camera frame, bottom centre). The 2D box is the
    matched detection's (as AB3DMOT writes it); where a detection has none, the projection of
    the 3D box clipped to the image."""
    cam = lidar_to_camera(tracks.params, sequence.calibration)
    bbox = tracks.bbox2d.copy()
    missing = ~np.all(np.isfinite(bbox), axis=1)
    if missing.any():
        bbox[missing] = project_to_image(tracks.params[missing], sequence.calibration, sequence.image_size)
    return KittiObjects(
        frames=tracks.frames,
        track_ids=tracks.track_ids,
        types=tracks.class_names,
        truncation=np.zeros(len(tracks)),
        occlusion=np.zeros(len(tracks), np.int64),
        alpha=observation_angle(cam),
        bbox2d=bbox,
        cam_boxes=cam,
        scores=np.nan_to_num(tracks.scores, nan=1.0),
    )


def _track_one(item, source, config, classes, association_model, embedder, scores, min_score, on_frame,
               fmt="kitti", keep_records: bool = True) -> tuple[str, dict[str, str] | Boxes, dict | None]:
    """One sequence's work (in this process or a Ray task): its results text per class (KITTI)
    or its reported boxes with their written scores (nuScenes), and its association records'
    arrays (None unless ``keep_records``: on dense data they outweigh the results)."""
    from ssda_core.tracking.costs import LearnedAssociation

    seq = resolve_sequence(item)
    if association_model is None:  # the Mahalanobis distance: the whole sequence in one compiled loop
        out = track_sequence(seq, source, config, classes, records=keep_records)
        for _ in range(seq.num_frames if on_frame is not None else 0):
            on_frame()
    else:
        steps = track_frames(seq, source, config, classes, association=LearnedAssociation(association_model, embedder))
        out = collect_sequence(steps, keep_records, on_frame)
    tracks, records = out.tracks, out.records
    if fmt == "nuscenes":
        return seq.name, _scored_tracks(tracks, classes, scores, min_score), records
    rows = tracks_to_kitti(tracks, seq) if len(tracks) else None
    texts = {}
    for c in classes:
        if rows is None:
            texts[c] = ""
            continue
        rows_c = rows.select(rows.types == c)
        if scores == "track-mean":
            rows_c.scores[:] = exact_track_mean_scores(rows_c.track_ids, rows_c.scores)
        if min_score and c in min_score:
            rows_c = rows_c.select(rows_c.scores >= min_score[c])
        texts[c] = format_object_rows(rows_c, with_score=True)
    return seq.name, texts, records


def _scored_tracks(tracks: Boxes, classes, scores: str, min_score: dict[str, float] | None) -> Boxes:
    """The reported boxes of ``classes`` with the scores the results carry (as for KITTI files)."""
    parts = []
    for c in classes:
        b = tracks.select(tracks.class_names == c)
        s = np.nan_to_num(b.scores, nan=1.0)
        if scores == "track-mean":
            s = exact_track_mean_scores(b.track_ids, s)
        b = Boxes(b.params, b.class_names, scores=s, track_ids=b.track_ids, frames=b.frames)
        if min_score and c in min_score:
            b = b.select(b.scores >= min_score[c])
        parts.append(b)
    return Boxes.concatenate(parts)


def score_thresholds(dataset, source: str, split: str | None, config: TrackerConfig | None, classes=CLASSES):
    """The tracker's score thresholds on this run's detections: ``confirm_quantile`` resolved
    over every sequence of the split, and for each class the share of its detections that
    reaches its ``confirm_score`` (:func:`ssda_core.tracking.tracker.resolve_score_thresholds`).

    Args:
        dataset: a :class:`~ssda_core.data.base.Dataset`.
        source: its detection source, or "gt".
        split: the split to be tracked (None: all).
        config: the tracker's settings (the shipped defaults when None).
        classes: the classes to be tracked.

    Returns:
        (the resolved :class:`TrackerConfig` of ``classes``, class -> threshold report).

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> dataset = open_dataset(write_dataset(tempfile.mkdtemp() + "/world", 1, SimConfig(frames=4, actors=6)))
        >>> config, report = score_thresholds(dataset, "simulated", None, None, ("Car", "Pedestrian"))
        >>> sorted(config.classes), list(report), report["Pedestrian"]["from"]
        (['Car', 'Pedestrian'], ['Pedestrian'], 'config')
    """
    config = config or TrackerConfig.default()
    config = TrackerConfig({c: config.for_class(c) for c in classes})
    if not any(c.confirm_score is not None or c.confirm_quantile is not None for c in config.classes.values()):
        return config, {}
    parts = {c: [] for c in classes}
    for seq in dataset.sequences(split):
        dets = detection_table(seq, source, classes)
        for c in classes:
            parts[c].append(dets.scores[dets.class_names == c])
    return resolve_score_thresholds(config, {c: np.concatenate(p) if p else np.zeros(0) for c, p in parts.items()})


def threshold_note(report: dict[str, dict]) -> str:
    """What :func:`score_thresholds`' report warns of, in words ("" for nothing): the classes
    whose confirm_score no detection of the run reaches.

    Args:
        report: class -> threshold report (``score_thresholds``' second value).

    Returns:
        One line, or "".

    Example:
        >>> threshold_note({"Pedestrian": {"confirm_score": 4.0, "from": "config", "reached_by": 0.0}})
        "no Pedestrian detection reaches its confirm_score 4 (state it in the source's units or as confirm_quantile)"
    """
    return "; ".join(f"no {c} detection reaches its confirm_score {t['confirm_score']:g} (state it in the source's units or as "
                     "confirm_quantile)" for c, t in report.items() if not t["reached_by"])


def track_dataset(
    dataset,
    source: str,
    out_dir: str | Path,
    split: str | None = None,
    classes=CLASSES,
    config: TrackerConfig | None = None,
    on_frame: Callable[[], None] | None = None,
    association_model=None,
    embedder=None,
    scores: ScoreMode = "track-mean",
    overwrite: bool = False,
    min_score: dict[str, float] | None = None,
    engine: Engine = LOCAL,
    fmt: ResultsFormat | None = None,
    inputs=(),
    records: bool = False,
    nodes: list | None = None,
) -> dict[str, int]:
    """``ssda-viz track``: track every sequence of a split and write the results, each file
    atomically: ``OUT/<Class>/SSSS.txt`` (18-column KITTI results), or for a nuScenes dataset
    ``OUT/tracking_results.json``; with ``records`` also ``OUT/records/SSSS.npz`` (association
    records).

    The folder is built under ``OUT.partial-*`` and renamed at the end
    (:func:`ssda_core.io.output_folder`): a non-empty ``OUT`` is refused unless ``overwrite``
    (and then replaced only if ``track`` made it), as is an ``OUT`` at, inside or above the
    dataset or any other of ``inputs``; an interrupted run leaves nothing.

    Args:
        dataset: a :class:`~ssda_core.data.base.Dataset`.
        source: its detection source, or "gt".
        out_dir: the results folder.
        split: the split tracked; None for all.
        classes: the classes tracked.
        config: the tracker's settings (the shipped defaults when None).
        on_frame: called once per frame tracked.
        association_model: a fitted association model (``fit-association``): tracking on its
            score instead of the Mahalanobis distance.
        embedder: the model's appearance embedder, when it uses appearance.
        scores: "track-mean" writes every box with its track's mean detection score in the
            sequence (``ssda_core.evaluation.kitti_mot.exact_track_mean_scores``: what the
            evaluation uses, made immune to its re-averaging); "detection" writes each box's
            matched detection score (as AB3DMOT does).
        overwrite: replace ``out_dir`` if ``track`` wrote it.
        min_score: class -> the lowest written score kept in its results file (with track-mean
            scores, whole tracks are dropped); the records keep every association.
        engine: where the sequences are tracked (:mod:`ssda_core.engine`); the files are the same.
        fmt: "kitti" or "nuscenes" (every key frame of the split in one JSON); the dataset's by default.
        inputs: other folders ``out_dir`` must not be at, inside or above.
        records: also write every frame's association records (its matrices, matches and
            confidences: on dense data larger and slower to write than the results, issue 32).
        nodes: gets the Ray node id each sequence ran on, in order ("local" in this process).

    Returns:
        The number of reported boxes per class.

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> folder = tempfile.mkdtemp()
        >>> dataset = open_dataset(write_dataset(folder + "/world", 1, SimConfig(frames=6, actors=6)))
        >>> counts = track_dataset(dataset, "simulated", folder + "/results", records=True)
        >>> sorted(counts), sorted(p.name for p in Path(folder, "results").iterdir())
        (['Car', 'Cyclist', 'Pedestrian'], ['.ssda-output.json', 'Car', 'Cyclist', 'Pedestrian', 'records'])
    """
    if scores not in SCORE_MODES:
        raise ValueError(f"scores must be one of {', '.join(SCORE_MODES)}, got {scores!r}")
    native = native_format(dataset)
    fmt = fmt or native
    if fmt not in RESULTS_FORMATS:
        raise ValueError(f"fmt must be one of {', '.join(RESULTS_FORMATS)}, got {fmt!r}")
    if fmt != native:
        raise ConfigError(f"format {fmt}: a {dataset.kind} dataset's results are written as {native} (the format needs "
                          "the dataset's " + ("calibration" if fmt == "kitti" else "sample tokens and ego poses") + ")", field="format")
    if config is not None and any(c.confirm_quantile is not None for c in config.classes.values()):
        config, _ = score_thresholds(dataset, source, split, config, classes)
    jobs = [(item, source, config, classes, association_model, embedder, scores, min_score,
             on_frame if engine.kind == "local" else None, fmt, records) for item in sequence_jobs(dataset, split, engine)]
    frames = [item.num_frames for item in dataset.sequences(split)] if on_frame is not None and engine.kind != "local" else None

    def advance(i: int) -> None:  # per frame in this process; a whole sequence's frames when a task ends
        if frames is not None:
            for _ in range(frames[i]):
                on_frame()

    with output_folder(out_dir, overwrite, "track", (getattr(dataset, "root", None), *inputs)) as out_dir:
        totals = dict.fromkeys(classes, 0)
        reported: dict[str, Boxes] = {}
        for name, result, recs in map_sequences(_track_one, jobs, engine, advance, nodes):
            if fmt == "nuscenes":
                reported[name] = result
                for c in classes:
                    totals[c] += int(np.sum(result.class_names == c))
            else:
                for c in classes:
                    totals[c] += result[c].count("\n")
                    write_text_atomic(out_dir / c / f"{name}.txt", result[c])
            if records:
                write_record_arrays(out_dir / "records" / f"{name}.npz", recs)
        if fmt == "nuscenes":
            import json

            from ssda_core.data.nuscenes import tracking_results

            results = tracking_results(dataset.sequences(split), reported)
            write_text_atomic(out_dir / NUSCENES_RESULTS, json.dumps(results) + "\n")
    return totals
