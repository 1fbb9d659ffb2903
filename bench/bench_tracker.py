"""Tracker speed on the KITTI val split with PointRCNN detections, per class.

Times the tracking loop alone (detections are loaded and split per frame first), and the same
run with a plain per-pair Python loop for the Mahalanobis matrix as the in-run baseline.

    .venv/bin/python bench/bench_tracker.py [--data ../shared/data/kitti-tracking] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ssda_core.data.datasets import open_dataset
from ssda_core.tracking.tracker import (
    ClassTracker,
    TrackerConfig,
    mahalanobis_matrix,
    mahalanobis_matrix_loop,
)

ROOT = Path(__file__).resolve().parents[1]
# AB3DMOT's tracking loop alone on this machine, frames/s (../shared/notes/kitti-mot-eval.md):
# a fixed reference, not re-measured in the run (the loop baseline below is).
AB3DMOT_FPS = {"Car": 737, "Pedestrian": 940, "Cyclist": 2777}


def frames_of(seq, source, cls):
    det = seq.detections(source).of_class(cls)
    order = np.argsort(det.frames, kind="stable")
    bounds = np.searchsorted(det.frames[order], np.arange(seq.num_frames + 1))
    return [(det.params[order[bounds[f]:bounds[f + 1]]], det.scores[order[bounds[f]:bounds[f + 1]]]) for f in range(seq.num_frames)]


def run(per_seq_frames, cfg, cls, mahalanobis):
    matched = 0
    start = time.perf_counter()
    for frames in per_seq_frames:
        tracker = ClassTracker(cls, cfg)
        tracker.mahalanobis = mahalanobis
        for f, (params, scores) in enumerate(frames):
            record, _ = tracker.step(f, 0.1 * f, params, None, scores)
            matched += len(record.matches)
    return time.perf_counter() - start, matched


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "kitti-tracking"))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    ds = open_dataset(args.data)
    config = TrackerConfig.default()
    print(f"{'class':<11} {'frames':>7} {'dets':>7} {'frames/s':>9} {'dets/s':>9} {'loop frames/s':>13} {'speed-up':>8} {'x AB3DMOT':>9}")
    for cls in ("Car", "Pedestrian", "Cyclist"):
        per_seq = [frames_of(s, "pointrcnn", cls) for s in ds.sequences("val")]
        n_frames = sum(len(f) for f in per_seq)
        n_dets = sum(len(p) for f in per_seq for p, _ in f)
        fast = min(run(per_seq, config.for_class(cls), cls, mahalanobis_matrix)[0] for _ in range(args.repeats))
        slow, _ = run(per_seq, config.for_class(cls), cls, mahalanobis_matrix_loop)
        print(f"{cls:<11} {n_frames:>7} {n_dets:>7} {n_frames / fast:>9.0f} {n_dets / fast:>9.0f} {n_frames / slow:>13.0f} {slow / fast:>7.1f}x "
              f"{n_frames / fast / AB3DMOT_FPS[cls]:>8.1f}x")


if __name__ == "__main__":
    main()
