"""Levers tried on KITTI `train` for the Pedestrian and Cyclist sAMOTA, and not kept.

All on the `train` split with PointRCNN detections, the shipped settings otherwise, results
written with track-mean scores (never `val`):

1. A learned track score: a logistic regression over each track's mean, maximum and spread
   of detection scores and its log length, predicting which of its boxes match a truth box
   (the evaluation's full pass), fitted on five `train` sequences and scored on the other
   five, both ways, against the tracks' plain mean scores on the same folds.
2. Detections below a score dropped before tracking (0, 1, 2).
3. min_hits beyond the selection grid (4, 5).

    .venv/bin/python studies/investigate_kitti_track_scores.py [../shared/data/kitti-tracking]   (about 3 minutes)
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from ssda_core.data.datasets import open_dataset
from ssda_core.data.kitti import read_objects
from ssda_core.evaluation import kitti_mot as mot_eval
from ssda_core.pipelines.track import track_dataset
from ssda_core.tracking.tracker import TrackerConfig

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("Car", "Pedestrian", "Cyclist")


def track_features(results, labels, cls: str, num_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row: its track's (mean, log length, max, std) of scores, and whether the row matches truth."""
    if not len(results):
        return np.zeros((0, 4)), np.zeros(0)
    cfg = mot_eval.EvalConfig(reaverage=False)
    seq = mot_eval._prepare_sequence(labels, results, cls.lower(), num_frames, cfg, Path("results"))
    mot_eval._clear_mot([seq], -1e4, cfg)  # marks the rows matched to truth (seq.valid)
    _, inverse, counts = np.unique(results.track_ids, return_inverse=True, return_counts=True)
    mean = np.bincount(inverse, results.scores) / counts
    top = np.full(len(counts), -np.inf)
    np.maximum.at(top, inverse, results.scores)
    spread = np.sqrt(np.maximum(np.bincount(inverse, results.scores**2) / counts - mean**2, 0.0))
    return np.c_[mean, np.log(counts), top, spread][inverse], seq.valid.astype(float)


def fit_logistic(x: np.ndarray, y: np.ndarray):
    mu, sd = x.mean(0), x.std(0) + 1e-9

    def design(v):
        return np.c_[(v - mu) / sd, np.ones(len(v))]

    z = design(x)
    w = minimize(lambda w: np.mean(np.logaddexp(0, z @ w) - y * (z @ w)) + 1e-3 * w[:-1] @ w[:-1],
                 np.zeros(z.shape[1]), method="L-BFGS-B").x
    return lambda v: design(v) @ w


def learned_track_score(ds, results_dir: Path) -> None:
    seqs = ds.sequences("train")
    folds = (seqs[::2], seqs[1::2])
    for cls in CLASSES:
        rows = {s.sequence_id: read_objects(mot_eval.results_path(results_dir, cls, s.name), with_score=True) for s in seqs}
        data = {s.sequence_id: track_features(rows[s.sequence_id], s.labels, cls, s.num_frames) for s in seqs}
        scored = {"mean score": [], "learned": []}
        for i, test in enumerate(folds):
            train = folds[1 - i]
            model = fit_logistic(np.concatenate([data[s.sequence_id][0] for s in train]),
                                 np.concatenate([data[s.sequence_id][1] for s in train]))
            for name in scored:
                out = {}
                for s in test:
                    r = rows[s.sequence_id].select(np.arange(len(rows[s.sequence_id])))  # a copy
                    x = data[s.sequence_id][0]
                    if len(r):
                        r.scores[:] = x[:, 0] if name == "mean score" else model(x)
                    out[s.sequence_id] = r
                m = mot_eval.evaluate_class({s.sequence_id: s.labels for s in test}, out,
                                            {s.sequence_id: s.num_frames for s in test}, cls, mot_eval.EvalConfig(reaverage=False))
                scored[name].append(m["sAMOTA"])
        print(f"{cls}: sAMOTA per fold, " + "; ".join(f"{k} {' / '.join(f'{v:.2f}' for v in vals)}" for k, vals in scored.items()), flush=True)


def score_prefilter(data: Path, tmp: Path, min_score: float) -> Path:
    """A copy of the dataset (labels and calibration linked) whose detections below min_score are gone."""
    root = tmp / f"min-score-{min_score:g}"
    root.mkdir()
    (root / "training").symlink_to((data / "training").resolve())
    (root / "seqmap.val").symlink_to((data / "seqmap.val").resolve())
    for f in sorted((data / "detections" / "pointrcnn").glob("*/*.txt")):
        out = root / "detections" / "pointrcnn" / f.parent.name / f.name
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("".join(line for line in f.read_text().splitlines(True) if float(line.split(",")[6]) >= min_score))
    return root


def sAMOTA(ds, cls: str, config: TrackerConfig, tmp: Path, name: str) -> float:
    out = tmp / name
    track_dataset(ds, "pointrcnn", out, "train", classes=(cls,), config=config, overwrite=True)
    return mot_eval.evaluate_results(ds, out, "train", classes=(cls,))[cls]["sAMOTA"]


def main() -> None:
    data = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent / "shared" / "data" / "kitti-tracking"
    ds = open_dataset(data)
    config = TrackerConfig.default()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        track_dataset(ds, "pointrcnn", tmp / "shipped", "train", config=config, overwrite=True)
        print("1. learned track score (2-fold over train sequences)", flush=True)
        learned_track_score(ds, tmp / "shipped")
        prefiltered = {s: open_dataset(score_prefilter(data, tmp, s)) for s in (0.0, 1.0, 2.0)}
        for cls in ("Pedestrian", "Cyclist"):
            base = mot_eval.evaluate_results(ds, tmp / "shipped", "train", classes=(cls,))[cls]["sAMOTA"]
            filtered = {s: sAMOTA(d, cls, config, tmp, f"{cls}-f{s:g}") for s, d in prefiltered.items()}
            hits = {h: sAMOTA(ds, cls, TrackerConfig({**config.classes, cls: replace(config.for_class(cls), min_hits=h)}), tmp, f"{cls}-h{h}")
                    for h in (4, 5)}
            print(f"{cls}: shipped {base:.2f}; detections >= " + ", ".join(f"{s:g}: {v:.2f}" for s, v in filtered.items())
                  + "; min_hits " + ", ".join(f"{h}: {v:.2f}" for h, v in hits.items()), flush=True)


if __name__ == "__main__":
    main()
