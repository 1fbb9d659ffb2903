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

``crop_box`` says which box a crop is cut from and aligned to: ``"track"`` (the default) the
tracker's box after the update (its Kalman estimate: the detection merged with the track's
prediction, in the track's heading, so a detection flipped by 180 degrees is cut in the same
orientation as the rest of its track), ``"detection"`` the detector's box. A new track's box
is its detection; with ``--associations gt`` there is no tracker and both are the detection.
"track" was chosen on the simulated val split (``scripts/investigate_crop_box.py``): the
self-supervised embedding gained 0.3-1.2 points on each of three seeds.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .boxes import CLASSES, Boxes
from .errors import ConfigError, DataFormatError, MissingDataError
from .geometry import crop_and_align, iou3d_matrix
from .io import atomic_path, read_json, write_text_atomic
from .tracking import Tracker, TrackerConfig, greedy_match

CROP_BOXES = ("detection", "track")


def check_options(associations: str, crop_box: str) -> None:
    """Raise ConfigError for an unknown ``associations`` or ``crop_box``."""
    if associations not in ("tracker", "gt"):
        raise ConfigError(f"--associations must be tracker or gt, got {associations!r}")
    if crop_box not in CROP_BOXES:
        raise ConfigError(f"--crop-box must be one of {', '.join(CROP_BOXES)}, got {crop_box!r}")


def assign_to_truth(dets: Boxes, gt: Boxes | None, min_iou: float = 0.25) -> np.ndarray:
    """Truth id of each detection (-1: none): greedy on 3D IoU >= ``min_iou`` within a class."""
    out = np.full(len(dets), -1, np.int64)
    if gt is None or len(gt) == 0 or len(dets) == 0:
        return out
    same = dets.class_names[:, None] == gt.class_names[None, :]
    iou = np.where(same, iou3d_matrix(dets.params, gt.params), 0.0)
    r, c = greedy_match(-iou, -min_iou + 1e-12)
    out[r] = gt.track_ids[c]
    return out


def frame_detections(frame, source: str, classes=CLASSES) -> Boxes:
    """A frame's detections of ``source`` (of ``classes``); "gt": its truth boxes, score 1."""
    if source == "gt":
        if frame.gt is None:
            raise ConfigError("--detections gt needs ground truth, and this dataset has none")
        g = frame.gt.select(np.isin(frame.gt.class_names, classes))
        return Boxes(g.params, g.class_names, scores=np.ones(len(g)), track_ids=g.track_ids, frames=g.frames)
    d = frame.detections[source]
    return d.select(np.isin(d.class_names, classes))


def pseudo_label_sequence(sequence, source: str, associations: str, classes=CLASSES, config: TrackerConfig | None = None,
                          n_points: int = 150, margin: float = 1.1, seed: int = 0, min_score: float | None = None,
                          crop_box: str = "track") -> dict[str, np.ndarray]:
    """Rows of one sequence's shard (see the module doc)."""
    check_options(associations, crop_box)
    rng = np.random.default_rng([seed, getattr(sequence, "sequence_id", 0)])
    tracker = Tracker(config, classes) if associations == "tracker" else None
    cols = {k: [] for k in ("track", "frame", "class_name", "ac", "n_raw", "boxes", "truth", "score", "crops")}
    timestamps = sequence.timestamps
    for f in range(sequence.num_frames):
        frame = sequence[f]
        dets = frame_detections(frame, source, classes)
        if min_score is not None:
            dets = dets.select(dets.scores >= min_score)
        truth = assign_to_truth(dets, frame.gt) if source != "gt" else dets.track_ids.copy()
        track = np.full(len(dets), -1, np.int64)
        ac = np.ones(len(dets))
        boxes = dets.params.copy()
        if tracker is not None:
            out = tracker.step(f, float(timestamps[f]), dets)
            for rec in out.records:
                for (row, col), conf in zip(rec.matches, rec.confidence):
                    j = rec.detection_indices[col]
                    track[j], ac[j] = rec.track_ids[row], conf
                    if crop_box == "track":
                        boxes[j] = rec.updated[row]
                for tid, col in zip(rec.born, rec.born_detections):
                    track[rec.detection_indices[col]] = tid
        else:
            track = truth.copy()  # the oracle: truth ids; detections without truth are dropped
        keep = track >= 0
        if not keep.any():
            continue
        points = frame.points
        if points is None:
            raise MissingDataError(f"sequence {sequence.name} frame {f}", "no point cloud (pseudo-labels need crops)")
        for j in np.nonzero(keep)[0]:
            crop = crop_and_align(points[:, :3], boxes[j], n_points=n_points, margin=margin, rng=rng)
            cols["crops"].append(crop.points.astype(np.float16))
            cols["n_raw"].append(crop.n_raw)
            cols["track"].append(track[j])
            cols["frame"].append(f)
            cols["class_name"].append(dets.class_names[j])
            cols["ac"].append(ac[j])
            cols["boxes"].append(boxes[j])
            cols["truth"].append(truth[j])
            cols["score"].append(dets.scores[j])
    n = len(cols["track"])
    return {
        "crops": np.stack(cols["crops"]) if n else np.zeros((0, n_points, 3), np.float16),
        "track": np.array(cols["track"], np.int64),
        "frame": np.array(cols["frame"], np.int64),
        "class_name": np.array(cols["class_name"], dtype=str),
        "ac": np.array(cols["ac"], np.float64),
        "n_raw": np.array(cols["n_raw"], np.int64),
        "boxes": np.array(cols["boxes"], np.float64).reshape(-1, 7),
        "truth": np.array(cols["truth"], np.int64),
        "score": np.array(cols["score"], np.float64),
    }


def write_pseudo_labels(dataset, source: str, associations: str, out_dir: str | Path, split: str | None = None,
                        classes=CLASSES, config: TrackerConfig | None = None, min_points: int = 20, on_sequence=None,
                        min_score: float | None = None, crop_box: str = "track") -> dict:
    """Write one shard per sequence and ``pseudo.json`` (counts, dropped crops)."""
    check_options(associations, crop_box)  # before anything is written
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {"source": source, "associations": associations, "min_points": min_points, "min_score": min_score,
               "crop_box": crop_box, "classes": list(classes), "shards": []}
    for seq in dataset.sequences(split) if hasattr(dataset, "sequences") else dataset:
        rows = pseudo_label_sequence(seq, source, associations, classes, config, min_score=min_score, crop_box=crop_box)
        with atomic_path(out_dir / f"{seq.name}.crops.npy", suffix=".npy") as tmp:
            np.save(tmp, rows.pop("crops"))
        with atomic_path(out_dir / f"{seq.name}.meta.npz", suffix=".npz") as tmp:
            np.savez(tmp, **rows)
        usable = rows["n_raw"] >= min_points
        summary["shards"].append({"sequence": seq.name, "detections": int(len(usable)), "usable": int(usable.sum()),
                                  "dropped": int((~usable).sum()), "tracks": int(len(np.unique(rows["track"])))})
        if on_sequence is not None:
            on_sequence()
    summary["detections"] = sum(s["detections"] for s in summary["shards"])
    summary["dropped"] = sum(s["dropped"] for s in summary["shards"])
    write_text_atomic(out_dir / "pseudo.json", json.dumps(summary, indent=1) + "\n")
    return summary


def load_pseudo_labels(folder: str | Path) -> tuple[dict, list[dict]]:
    """(summary, shards); each shard's ``crops`` is memory-mapped."""
    folder = Path(folder)
    summary = read_json(folder / "pseudo.json", "no pseudo-labels here (pseudo.json missing; run ssda-viz pseudo-label)")
    shards = []
    for entry in summary.get("shards", []):
        name = entry["sequence"]
        try:
            meta = dict(np.load(folder / f"{name}.meta.npz"))
            meta["crops"] = np.load(folder / f"{name}.crops.npy", mmap_mode="r")
        except (OSError, ValueError) as e:
            raise DataFormatError(folder / f"{name}.meta.npz", f"unreadable shard ({type(e).__name__})") from None
        meta["sequence"] = name
        shards.append(meta)
    if not shards or sum(len(s["track"]) for s in shards) == 0:
        raise DataFormatError(folder, "the pseudo-label folder holds no detections")
    return summary, shards
