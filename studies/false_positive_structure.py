"""How hard is association in real data, and in the built-in world? The statistics that decide
what confidence weighting can do, measured the same way on KITTI `train` (PointRCNN) and on the
simulator (its `train` split):

1. false-positive persistence: of the tracks whose last detection was a false positive (no
   truth box of its class at 3D IoU >= 0.25), the share that has another false positive inside
   the gate (Mahalanobis < the class's gate) in the next frame;
2. the lengths of the tracker's false-positive-only tracks (every detection a false positive);
3. same-class nearest-neighbour distances between truth objects in a frame (metres, centres);
4. the lengths of occlusion gaps in truth tracks (frames missing between two appearances).

    .venv/bin/python studies/false_positive_structure.py [KITTI_ROOT] [--sim-sequences 15]   (about 2 minutes)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from ssda_core.data.base import frame_detections
from ssda_core.data.datasets import open_dataset
from ssda_core.evaluation.judgement import assign_to_truth
from ssda_core.sim.world import SimConfig, write_dataset
from ssda_core.tracking.tracker import Tracker, TrackerConfig

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("Car", "Pedestrian", "Cyclist")


def sequence_statistics(seq, source: str, stats: dict) -> None:
    tracker = Tracker(TrackerConfig.default(), CLASSES)
    gates = {c: tracker.config.for_class(c).gate for c in CLASSES}
    track_dets: dict[int, list[bool]] = {}  # track id -> is each of its detections a false positive
    last_fp: dict[int, bool] = {}  # track id -> was its last detection a false positive
    seen: dict[tuple[str, int], list[int]] = {}  # truth object -> frames
    timestamps = seq.timestamps
    for f in range(seq.num_frames):
        frame = seq[f]
        dets = frame_detections(frame, source, CLASSES)
        truth = assign_to_truth(dets, frame.gt)
        fp = truth < 0
        out = tracker.step(f, float(timestamps[f]), dets)
        for r in out.records:
            cls = r.class_name
            cols_fp = fp[r.detection_indices] if len(r.detection_indices) else np.zeros(0, bool)
            for row, tid in enumerate(r.track_ids):
                if last_fp.get(int(tid)):
                    close = (r.mahalanobis[row] < gates[cls]) & cols_fp
                    stats.setdefault(f"persist/{cls}", []).append(bool(close.any()))
            for row, col in r.matches:
                tid, j = int(r.track_ids[row]), int(r.detection_indices[col])
                track_dets.setdefault(tid, []).append(bool(fp[j]))
                last_fp[tid] = bool(fp[j])
            for tid, col in zip(r.born, r.born_detections):
                j = int(r.detection_indices[col])
                track_dets.setdefault(int(tid), []).append(bool(fp[j]))
                last_fp[int(tid)] = bool(fp[j])
        if frame.gt is not None and len(frame.gt):
            for cls in CLASSES:
                g = frame.gt.select(frame.gt.class_names == cls)
                for tid in g.track_ids:
                    seen.setdefault((cls, int(tid)), []).append(f)
                if len(g) >= 2:
                    d = np.linalg.norm(g.params[:, None, :2] - g.params[None, :, :2], axis=2)
                    np.fill_diagonal(d, np.inf)
                    stats.setdefault(f"nn/{cls}", []).extend(d.min(axis=1).tolist())
    for dets in track_dets.values():
        if all(dets):
            stats.setdefault("fp_track_length", []).append(len(dets))
    for (cls, _), frames in seen.items():
        gaps = np.diff(sorted(frames)) - 1
        stats.setdefault(f"gap/{cls}", []).extend(gaps[gaps > 0].tolist())


def summarise(name: str, stats: dict) -> None:
    print(f"\n== {name}")
    for cls in CLASSES:
        p = stats.get(f"persist/{cls}", [])
        nn = np.array(stats.get(f"nn/{cls}", []))
        gaps = np.array(stats.get(f"gap/{cls}", []))
        nn_text = (f"median {np.median(nn):.1f} m, 10th pct {np.percentile(nn, 10):.1f} m, under 2 m {100 * np.mean(nn < 2):.1f} %"
                   if len(nn) else "-")
        gap_text = f"{len(gaps)} gaps, median {np.median(gaps):.0f}, 90th pct {np.percentile(gaps, 90):.0f} frames" if len(gaps) else "no gaps"
        print(f"{cls:10s} FP persistence {100 * np.mean(p) if p else float('nan'):5.1f} % of {len(p)} FP-ended tracks; "
              f"truth NN distance {nn_text}; occlusion gaps {gap_text}")
    lengths = np.array(stats.get("fp_track_length", []))
    if len(lengths):
        hist = {k: int((lengths == k).sum()) for k in (1, 2, 3, 4, 5)}
        print(f"false-positive-only tracks: {len(lengths)}, lengths 1-5: {hist}, longer: {int((lengths > 5).sum())}, "
              f"mean {lengths.mean():.2f}, 90th pct {np.percentile(lengths, 90):.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("kitti", nargs="?", default=str(ROOT.parent / "shared" / "data" / "kitti-tracking"))
    parser.add_argument("--sim-sequences", type=int, default=15)
    args = parser.parse_args()
    kitti = open_dataset(args.kitti)
    stats: dict = {}
    for seq in kitti.sequences("train"):
        sequence_statistics(seq, "pointrcnn", stats)
    summarise("KITTI train, PointRCNN", stats)
    with tempfile.TemporaryDirectory() as tmp:
        data = write_dataset(Path(tmp) / "sim", args.sim_sequences, SimConfig(frames=100), seed=0)
        sim = open_dataset(data)
        stats = {}
        for seq in sim.sequences("train"):
            sequence_statistics(seq, "simulated", stats)
        summarise(f"simulator train split ({len(sim.split_ids('train'))} sequences x 100 frames), simulated detector", stats)


if __name__ == "__main__":
    sys.exit(main())
