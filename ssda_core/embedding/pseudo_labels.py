"""Pseudo-labels for the embedding: tracks of detections with their association confidences
and aligned crops, streamed to disk one shard per sequence.

A shard is ``SSSS.crops.npy`` (N, n_points, 3) float16 aligned crops (memory-mapped when
training) and ``SSSS.meta.npz``: ``track`` (N,) track ids, ``frame`` (N,), ``class_name`` (N,),
``ac`` (N,) the AC of the association that joined this detection to its track (1 for the
track's first detection), ``n_raw`` (N,) raw points inside the enlarged box, ``boxes`` (N, 7)
the box each crop is aligned to, ``truth`` (N,) the truth object of each detection where labels exist (-1 otherwise; for
analysis only, never for training), ``score`` (N,) the detector's score (1 for truth boxes).

``min_score`` keeps only the detections the detector scores at least that high, before
tracking: the operating point of the detector, known without labels.

``crop_box`` says which box a crop is cut from and aligned to: ``"rts"`` the detections' boxes
smoothed along their whole track by the tracker's own Kalman filter, forwards then backwards
(Rauch-Tung-Striebel, :func:`rts_smooth_track_boxes`; flips undone), ``"track"`` the tracker's
box after the update (the detection merged with the track's prediction; a new track's box is
its detection; a detection flipped by 180 degrees stays flipped, as the tracker turns the
track to the measurement's heading before the update), ``"detection"`` the detector's box,
``"smoothed"`` the detections' boxes fitted by a line over 3 frames either side
(:func:`smooth_track_boxes`), and ``"auto"`` (the default) ``"rts"`` for a detector's boxes
and ``"detection"`` for truth boxes, which are exact. With ``associations="gt"`` there is no
tracker and every kind is the detection. On the simulated val split, for the self-supervised
embedding: "track" beat "detection" on each of three seeds, by 0.3-1.2 points
(``studies/investigate_crop_box.py``); "smoothed" did not beat "track" over six seeds
(``studies/investigate_smoothing.py``); "rts" did, by 1.6 points (higher on four of six seeds;
``studies/investigate_rts.py``). Smoothing the truth boxes of the weakly supervised regime
only moved them off the truth (1.1 points lower, within the spread).

Rows for the frames a track coasted through, their boxes interpolated, were tried and
removed: on the simulated val split they lowered the self-supervised accuracy
(``studies/investigate_gap_filling.py``, docs/investigations.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ssda_core.data.base import frame_detections
from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.data.geometry import crop_and_align, fold_angle_half_pi, wrap_angle
from ssda_core.errors import ConfigError, DataFormatError, MissingDataError
from ssda_core.evaluation.judgement import assign_to_truth
from ssda_core.io import (
    atomic_path,
    check_input_file,
    output_folder,
    read_json,
    save_array,
    write_text_atomic,
)
from ssda_core.sim.world import DETECTION_SOURCE, boxes_covered, near_box_world, whole_points
from ssda_core.tracking.stream import track_frames
from ssda_core.tracking.tracker import (
    OBS_DIM,
    STATE_DIM,
    TrackerConfig,
    transition_matrix,
)

CROP_BOXES = ("auto", "rts", "track", "detection", "smoothed")
SMOOTH_HALF_WINDOW = 3  # frames either side


def check_options(associations: str, crop_box: str) -> None:
    """Raise ConfigError for an unknown ``associations`` or ``crop_box``."""
    if associations not in ("tracker", "gt"):
        raise ConfigError(f"associations must be tracker or gt, got {associations!r}", field="associations")
    if crop_box not in CROP_BOXES:
        raise ConfigError(f"crop_box must be one of {', '.join(CROP_BOXES)}, got {crop_box!r}", field="crop_box")


def resolve_crop_box(crop_box: str, source: str) -> str:
    """``"auto"``: ``"rts"`` for a detector's boxes, ``"detection"`` for truth boxes (``source``
    "gt"), which are exact and only lose by smoothing; any other kind as it is."""
    if crop_box != "auto":
        return crop_box
    return "detection" if source == "gt" else "rts"


def smooth_track_boxes(track: np.ndarray, frame: np.ndarray, boxes: np.ndarray, half_window: int = SMOOTH_HALF_WINDOW) -> np.ndarray:
    """Offline box estimates along each track: centre and heading fitted by a straight line in
    time to the track's boxes within ``half_window`` frames (the mean where fewer than 3), the
    size the median of the track's sizes. The heading is continuous along the track (each yaw
    folded to within 90 degrees of the one before) and points the way most of its boxes do, so
    a box flipped by 180 degrees takes its track's direction.

    track (N,), frame (N,), boxes (N, 7) -> (N, 7).
    """
    out = boxes.astype(np.float64).copy()
    for t in np.unique(track):
        rows = np.nonzero(track == t)[0]
        rows = rows[np.argsort(frame[rows], kind="stable")]
        times, b = frame[rows].astype(np.float64), boxes[rows]
        values = np.c_[b[:, :3], _continuous_heading(b[:, 3])]
        for i, r in enumerate(rows):
            near = np.abs(times - times[i]) <= half_window
            if near.sum() >= 3:
                design = np.c_[np.ones(near.sum()), times[near] - times[i]]
                fit = np.linalg.lstsq(design, values[near], rcond=None)[0][0]
            else:
                fit = values[near].mean(0)
            out[r, :3], out[r, 3] = fit[:3], wrap_angle(fit[3])
        out[rows, 4:7] = np.median(b[:, 4:7], axis=0)
    return out


def _continuous_heading(yaw: np.ndarray) -> np.ndarray:
    """A track's yaws (in time order) as one continuous heading: each folded to within 90
    degrees of the one before, pointing the way most of them do."""
    heading = yaw[0] + np.concatenate([[0.0], np.cumsum(fold_angle_half_pi(np.diff(yaw)))])
    if (np.abs(wrap_angle(yaw - heading)) > np.pi / 2).mean() > 0.5:
        heading = heading + np.pi  # the first box was one of the flipped ones
    return heading


def rts_smooth_track_boxes(track: np.ndarray, frame: np.ndarray, class_name: np.ndarray, boxes: np.ndarray,
                           timestamps: np.ndarray, config: TrackerConfig) -> np.ndarray:
    """Offline box estimates along each track: the tracker's own constant-velocity Kalman
    filter (its class's P0, Q, R) run over the track's boxes, frames without one predicted
    only, then smoothed backwards (Rauch-Tung-Striebel, filterpy's ``rts_smoother``): each
    estimate uses the whole track, past and future. The heading is continuous along the track
    and points the way most of its boxes do (flips undone).

    track (N,), frame (N,), class_name (N,), boxes (N, 7), timestamps (frames,) -> (N, 7).
    """
    from filterpy.kalman import KalmanFilter

    out = boxes.astype(np.float64).copy()
    for t in np.unique(track):
        rows = np.nonzero(track == t)[0]
        rows = rows[np.argsort(frame[rows], kind="stable")]
        if len(rows) < 2:
            continue
        c = config.for_class(str(class_name[rows[0]]))
        z = boxes[rows].astype(np.float64)
        z[:, 3] = _continuous_heading(z[:, 3])
        span = np.arange(frame[rows[0]], frame[rows[-1]] + 1)
        by_frame = dict(zip(frame[rows].tolist(), z))
        kf = KalmanFilter(dim_x=STATE_DIM, dim_z=OBS_DIM)
        kf.H = np.eye(OBS_DIM, STATE_DIM)
        kf.R = np.diag(c.R)
        kf.P = np.diag(c.P0)
        kf.x = np.r_[z[0], np.zeros(STATE_DIM - OBS_DIM)].reshape(-1, 1)
        Fs = [np.eye(STATE_DIM)] + [transition_matrix(max(float(timestamps[b] - timestamps[a]), 1e-3)) for a, b in zip(span[:-1], span[1:])]
        Qs = [np.zeros((STATE_DIM, STATE_DIM))] + [np.diag(c.Q)] * (len(span) - 1)
        zs = [by_frame[f].reshape(-1, 1) if f in by_frame else None for f in span.tolist()]  # (7, 1) columns
        means, covariances, _, _ = kf.batch_filter(zs, Fs=Fs, Qs=Qs)
        smoothed = kf.rts_smoother(means, covariances, Fs=Fs, Qs=Qs)[0][:, :OBS_DIM, 0]
        at = frame[rows] - span[0]
        out[rows] = smoothed[at]
        out[rows, 3] = wrap_angle(smoothed[at, 3])
    return out


def _frame_detections(frame, source: str, classes, min_score: float | None) -> Boxes:
    dets = frame_detections(frame, source, classes)
    return dets if min_score is None else dets.select(dets.scores >= min_score)


def track_rows(sequence, source: str, associations: str, classes=CLASSES, config: TrackerConfig | None = None,
               min_score: float | None = None, updated_boxes: bool = False) -> tuple[dict[str, np.ndarray], dict]:
    """The first pass of :func:`pseudo_label_sequence`: a row per detection joined to a track
    (``track``, ``frame``, ``class_name``, ``ac``, ``boxes``, ``truth``, ``score``; no crops), and the sequence's frames by index. ``updated_boxes``: each
    matched row's box is the tracker's after the update."""
    tracked = associations == "tracker"
    cols = {k: [] for k in ("track", "frame", "class_name", "ac", "boxes", "truth", "score")}
    if tracked:
        steps = ((s.frame, s.detections, s.output) for s in track_frames(sequence, source, config, classes, min_score))
    else:  # the oracle: no tracker, the truth's ids
        steps = ((frame, _frame_detections(frame, source, classes, min_score), None)
                 for frame in map(sequence.__getitem__, range(sequence.num_frames)))
    # Pass 1, the tracks; pass 2, the crops (smoothing needs each track whole first). The frames are kept between the passes: a dataset on disk loads a frame's points
    # only when it is cropped (an in-memory simulated sequence already holds them).
    frames = {}
    for f, (frame, dets, out) in enumerate(steps):
        frames[f] = frame
        truth = assign_to_truth(dets, frame.gt) if source != "gt" else dets.track_ids.copy()
        track = np.full(len(dets), -1, np.int64)
        ac = np.ones(len(dets))
        boxes = dets.params.copy()
        if tracked:
            for rec in out.records:
                for (row, col), conf in zip(rec.matches, rec.confidence):
                    j = rec.detection_indices[col]
                    track[j], ac[j] = rec.track_ids[row], conf
                    if updated_boxes:
                        boxes[j] = rec.updated[row]
                for tid, col in zip(rec.born, rec.born_detections):
                    track[rec.detection_indices[col]] = tid
        else:
            track = truth.copy()  # the oracle: truth ids; detections without truth are dropped
        keep = np.nonzero(track >= 0)[0]
        for key, values in (("track", track), ("class_name", dets.class_names), ("ac", ac), ("boxes", boxes),
                            ("truth", truth), ("score", dets.scores)):
            cols[key].extend(values[keep])
        cols["frame"].extend([f] * len(keep))
    rows = {
        "track": np.array(cols["track"], np.int64),
        "frame": np.array(cols["frame"], np.int64),
        "class_name": np.array(cols["class_name"], dtype=str),
        "ac": np.array(cols["ac"], np.float64),
        "boxes": np.array(cols["boxes"], np.float64).reshape(-1, 7),
        "truth": np.array(cols["truth"], np.int64),
        "score": np.array(cols["score"], np.float64),
    }
    return rows, frames


def pseudo_label_sequence(sequence, source: str, associations: str, classes=CLASSES, config: TrackerConfig | None = None,
                          n_points: int = 150, margin: float = 1.1, seed: int = 0, min_score: float | None = None,
                          crop_box: str = "auto") -> dict[str, np.ndarray]:
    """Rows of one sequence's shard (see the module doc)."""
    check_options(associations, crop_box)
    crop_box = resolve_crop_box(crop_box, source)
    rng = np.random.default_rng([seed, getattr(sequence, "sequence_id", 0)])
    tracked = associations == "tracker"
    config = config or TrackerConfig.default()
    rows, frames = track_rows(sequence, source, associations, classes, config, min_score, crop_box == "track")
    if crop_box == "smoothed" and tracked:
        rows["boxes"] = smooth_track_boxes(rows["track"], rows["frame"], rows["boxes"])
    if crop_box == "rts" and tracked:
        rows["boxes"] = rts_smooth_track_boxes(rows["track"], rows["frame"], rows["class_name"], rows["boxes"],
                                               np.asarray(sequence.timestamps, np.float64), config)
    crops, n_raw = np.zeros((len(rows["track"]), n_points, 3), np.float16), np.zeros(len(rows["track"]), np.int64)
    root = getattr(sequence, "root", None)
    near_boxes = root is not None and near_box_world(root) is not None
    for f in np.unique(rows["frame"]):
        frame = frames.pop(int(f))  # let each frame's points go once cropped
        points = frame.points
        if points is None:
            raise MissingDataError(f"sequence {sequence.name} frame {f}", "no point cloud (pseudo-labels need crops)")
        of_frame = np.nonzero(rows["frame"] == f)[0]
        if near_boxes and not _crops_whole(frame, rows["boxes"][of_frame], margin):
            points = whole_points(root, sequence.sequence_id, int(f))
        for i in of_frame:
            crop = crop_and_align(points[:, :3], rows["boxes"][i], n_points=n_points, margin=margin, rng=rng)
            crops[i], n_raw[i] = crop.points, crop.n_raw
    return {"crops": crops, "n_raw": n_raw, **rows}


def _crops_whole(frame, boxes: np.ndarray, margin: float) -> bool:
    """Whether a near-box world's frame holds every point of these crops (a smoothed track box
    can stray from the label and simulated detection boxes whose surroundings the world kept;
    another source's boxes, added later, were not there when it was written)."""
    stored = [frame.gt.params] if frame.gt is not None else []
    if DETECTION_SOURCE in frame.detections:
        stored.append(frame.detections[DETECTION_SOURCE].params)
    return bool(boxes_covered(np.concatenate(stored) if stored else np.zeros((0, 7)), boxes, margin).all())


def write_pseudo_labels(dataset, source: str, associations: str, out_dir: str | Path, split: str | None = None,
                        classes=CLASSES, config: TrackerConfig | None = None, min_points: int = 20, on_sequence=None,
                        min_score: float | None = None, crop_box: str = "auto", overwrite: bool = False,
                        engine=None, nodes: list | None = None) -> dict:
    """``ssda-viz pseudo-label``: track each sequence of a split and write its pseudo-labels, one
    shard per sequence (rows and aligned crops: the module doc) and ``pseudo.json`` (counts,
    dropped crops).

    Built under ``OUT.partial-*`` and renamed at the end (:func:`ssda_core.io.output_folder`: a
    non-empty ``OUT`` is refused unless ``overwrite`` and replaced only if ``pseudo-label`` made
    it; one at, inside or above the dataset is refused; a failed or interrupted run leaves
    nothing). The shards are byte-identical whatever the engine.

    Args:
        dataset: a :class:`~ssda_core.data.base.Dataset` with points.
        source: the detection source, or "gt" (the oracle regime's detections).
        associations: "tracker" (the self regime) or "gt" (truth associations: weakly supervised).
        out_dir: the folder written.
        split: the split labelled (train); None for all.
        classes: the classes labelled.
        config: the tracker's settings (the shipped defaults when None).
        min_points: a crop with fewer raw points is kept in the shard but not used in training.
        on_sequence: called once per sequence done (a progress bar).
        min_score: detections scored below it are dropped before tracking.
        crop_box: which box a crop is cut from (:data:`CROP_BOXES`; "auto": the RTS-smoothed
            track box for a detector's boxes, the detection for truth boxes).
        overwrite: replace ``out_dir`` if ``pseudo-label`` wrote it.
        engine: where the sequences are labelled (:mod:`ssda_core.engine`; this process by default).
        nodes: gets the Ray node id each sequence ran on, in order ("local" in this process;
            not in the summary, which is the same whatever the engine).

    Returns:
        The summary written to ``pseudo.json``.

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> folder = tempfile.mkdtemp()
        >>> dataset = open_dataset(write_dataset(folder + "/world", 1, SimConfig(frames=4, actors=4)))
        >>> summary = write_pseudo_labels(dataset, "simulated", "tracker", folder + "/pseudo")
        >>> summary["associations"], summary["detections"] == summary["shards"][0]["detections"]
        ('tracker', True)
        >>> summary, shards = load_pseudo_labels(folder + "/pseudo")
        >>> shards[0]["crops"].shape[1:], len(shards[0]["track"]) == summary["detections"]
        ((150, 3), True)
    """
    check_options(associations, crop_box)  # before anything is written
    with output_folder(out_dir, overwrite, "pseudo-label", [getattr(dataset, "root", None)]) as out_dir:
        return _write_shards(dataset, source, associations, out_dir, split, classes, config, min_points, on_sequence,
                             min_score, crop_box, engine, nodes)


def _label_one(item, source, associations, classes, config, min_score, crop_box):
    """One sequence's pseudo-labels (in this process or a Ray task)."""
    from ssda_core.engine import resolve_sequence

    seq = resolve_sequence(item)
    return seq.name, pseudo_label_sequence(seq, source, associations, classes, config, min_score=min_score, crop_box=crop_box)


def _write_shards(dataset, source, associations, out_dir: Path, split, classes, config, min_points, on_sequence,
                  min_score, crop_box, engine=None, nodes=None) -> dict:
    from ssda_core.engine import LOCAL, map_sequences, sequence_jobs

    engine = engine or LOCAL
    summary = {"source": source, "associations": associations, "sweeps": getattr(dataset, "sweeps", 1), "min_points": min_points, "min_score": min_score,
               "crop_box": resolve_crop_box(crop_box, source), "classes": list(classes), "shards": []}
    jobs = [(item, source, associations, classes, config, min_score, crop_box)
            for item in sequence_jobs(dataset, split, engine)]
    for name, rows in map_sequences(_label_one, jobs, engine, (lambda i: on_sequence()) if on_sequence else None, nodes):
        with atomic_path(out_dir / f"{name}.crops.npy", suffix=".npy") as tmp:
            save_array(tmp, rows.pop("crops"))
        with atomic_path(out_dir / f"{name}.meta.npz", suffix=".npz") as tmp:
            np.savez(tmp, **rows)
        usable = rows["n_raw"] >= min_points
        summary["shards"].append({"sequence": name, "detections": int(len(usable)), "usable": int(usable.sum()),
                                  "dropped": int((~usable).sum()), "tracks": int(len(np.unique(rows["track"])))})
    summary["detections"] = sum(s["detections"] for s in summary["shards"])
    summary["dropped"] = sum(s["dropped"] for s in summary["shards"])
    write_text_atomic(out_dir / "pseudo.json", json.dumps(summary, indent=1) + "\n")
    return summary


SHARD_ROWS = ("track", "frame", "class_name", "ac", "n_raw")  # what training reads of every row


def _read_shard(folder: Path, name: str) -> dict:
    """One shard's rows and memory-mapped crops, each file checked on its own (no pickles: numpy
    refuses them) and the two checked against each other: one row per crop, crops (N, P, 3)."""
    meta_path, crops_path = folder / f"{name}.meta.npz", folder / f"{name}.crops.npy"
    try:
        with np.load(check_input_file(meta_path, "shard")) as z:
            meta = dict(z)
    except (OSError, ValueError, EOFError) as e:
        raise DataFormatError(meta_path, f"unreadable shard ({type(e).__name__})") from None
    try:
        crops = np.load(check_input_file(crops_path, "shard's crops"), mmap_mode="r")
    except (OSError, ValueError, EOFError) as e:
        raise DataFormatError(crops_path, f"unreadable crops ({type(e).__name__})") from None
    missing = [k for k in SHARD_ROWS if k not in meta]
    if missing:
        raise DataFormatError(meta_path, f"missing arrays: {', '.join(missing)}")
    if crops.ndim != 3 or crops.shape[2] != 3 or crops.shape[1] < 1:
        raise DataFormatError(crops_path, f"crops of shape {crops.shape}, expected (rows, points, 3)")
    for k in SHARD_ROWS:
        if meta[k].ndim != 1 or len(meta[k]) != len(crops):
            raise DataFormatError(meta_path, f"array {k!r} of shape {meta[k].shape}, expected ({len(crops)},): one row per "
                                  f"crop of {crops_path.name}")
    return {**meta, "crops": crops, "sequence": name}


def load_pseudo_labels(folder: str | Path) -> tuple[dict, list[dict]]:
    """Read a pseudo-label folder, each file checked (no pickles: loading never runs code from it).

    Args:
        folder: what :func:`write_pseudo_labels` wrote.

    Returns:
        The summary (``pseudo.json``) and one dict per shard: its rows (the module doc), ``crops``
        (N, P, 3) memory-mapped, and ``sequence``.

    Raises:
        MissingDataError: no ``pseudo.json``.
        DataFormatError: a file unreadable, malformed or inconsistent with its partner, or no
            detections at all.

    Example:
        >>> import tempfile
        >>> load_pseudo_labels(tempfile.mkdtemp())
        Traceback (most recent call last):
        ...
        ssda_core.errors.MissingDataError: ...pseudo.json: no pseudo-labels here (pseudo.json missing; run ssda-viz pseudo-label)
    """
    folder = Path(folder)
    summary = read_json(folder / "pseudo.json", "no pseudo-labels here (pseudo.json missing; run ssda-viz pseudo-label)")
    entries = summary.get("shards") if isinstance(summary, dict) else None
    if not isinstance(entries, list):
        raise DataFormatError(folder / "pseudo.json", "expected an object with a list 'shards'")
    shards = []
    for k, entry in enumerate(entries):
        name = entry.get("sequence") if isinstance(entry, dict) else None
        if not isinstance(name, str) or not name or "/" in name or "\\" in name or name in (".", ".."):
            raise DataFormatError(folder / "pseudo.json", f"shards[{k}]: 'sequence' must be a sequence name, got {name!r}")
        shards.append(_read_shard(folder, name))
    if not shards or sum(len(s["track"]) for s in shards) == 0:
        raise DataFormatError(folder, "the pseudo-label folder holds no detections")
    return summary, shards
