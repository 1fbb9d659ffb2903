"""Make ssda_core/defaults/detector_pointrcnn.json: the simulated detector's error model, measured
from PointRCNN against the labels of KITTI tracking `train`, and the persistence of its false
positives, fitted by simulation to KITTI's association statistics.

1. Rates, errors, scores and false positives per frame: measured directly
   (:func:`ssda_core.sim.detector_model.fit_detector_model`).
2. The association statistics of KITTI train with PointRCNN
   (:func:`ssda_core.evaluation.hardness.association_hardness`): the targets.
3. ``fp_persistent_share`` x ``fp_persistent_frames`` on a grid: the simulated world
   (``--sequences`` sequences of seed 0, a fitting world no experiment uses) tracked the same
   way; the point whose false-positive-only track lengths (mean and share longer than 5) and
   Car false-positive persistence are closest to KITTI's (sum of squared relative errors).
4. The pedestrian group size (``SimConfig.pedestrian_group_mean``) on a grid, on
   5 x ``--sequences`` sequences with a coarse LiDAR: printed for the code's
   default, closest to KITTI's share of pedestrians with another within 2 m.

    .venv/bin/python scripts/fit_detector_model.py [../shared/data/kitti-tracking] [--sequences 8]   (about 8 minutes)
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from ssda_core.data.datasets import open_dataset
from ssda_core.evaluation.hardness import association_hardness
from ssda_core.io import write_text_atomic
from ssda_core.sim.detector_model import DetectorModel, fit_detector_model
from ssda_core.sim.world import LidarConfig, SimConfig, SimulatedSequence

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("Car", "Pedestrian", "Cyclist")
SHARES = (0.3, 0.4, 0.5, 0.6)
FRAMES = (3.0, 4.0, 5.0)
GROUP_MEANS = (0.45, 0.55, 0.65, 0.75)


def with_persistence(model: DetectorModel, share: float, frames: float) -> DetectorModel:
    return DetectorModel({c: replace(m, fp_persistent_share=share, fp_persistent_frames=frames) for c, m in model.classes.items()})


def simulated(model: DetectorModel, sequences: int) -> dict:
    seqs = [SimulatedSequence(SimConfig(frames=100), seed=0, sequence_id=i, detector=model) for i in range(sequences)]
    return association_hardness(seqs, "simulated", CLASSES).numbers()


def pedestrians_within_2m(group_mean: float, sequences: int, seed: int = 0, frames: int = 100) -> float:
    """The share of labelled pedestrians with another within 2 m, over many sequences (a
    sequence holds about 4 pedestrians: a few sequences cannot measure groups), with a coarse
    LiDAR (8 x 256 rays): which boxes are labelled does not depend on the points."""
    config = SimConfig(frames=frames, pedestrian_group_mean=group_mean, lidar=LidarConfig(beams=8, azimuth_steps=256))
    seqs = [SimulatedSequence(config, seed=seed, sequence_id=i) for i in range(sequences)]
    return association_hardness(seqs, "simulated", ("Pedestrian",)).numbers()["classes"]["Pedestrian"]["neighbour_under_2m"]


def fp_error(sim: dict, kitti: dict) -> float:
    pairs = [(sim["fp_track_length_mean"], kitti["fp_track_length_mean"]),
             (sim["fp_tracks_longer_than_5"], kitti["fp_tracks_longer_than_5"]),
             (sim["classes"]["Car"]["fp_persistence"], kitti["classes"]["Car"]["fp_persistence"])]
    return sum(((a - b) / b) ** 2 for a, b in pairs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("kitti", nargs="?", default=str(ROOT.parent / "shared" / "data" / "kitti-tracking"))
    parser.add_argument("--sequences", type=int, default=8, help="simulated sequences per grid point")
    args = parser.parse_args()
    kitti = open_dataset(args.kitti)
    model, counts = fit_detector_model(kitti.sequences("train"), "pointrcnn")
    target = association_hardness(kitti.sequences("train"), "pointrcnn", CLASSES).numbers()
    print(f"KITTI train: FP-only tracks mean {target['fp_track_length_mean']:.2f}, longer than 5 "
          f"{target['fp_tracks_longer_than_5']:.3f}; Car FP persistence {target['classes']['Car']['fp_persistence']:.3f}", flush=True)
    grid = {}
    for share in SHARES:
        for frames in FRAMES:
            sim = simulated(with_persistence(model, share, frames), args.sequences)
            grid[(share, frames)] = (fp_error(sim, target), sim)
            print(f"  share {share:.1f}, {frames:.0f} frames: mean {sim['fp_track_length_mean']:.2f}, longer than 5 "
                  f"{sim['fp_tracks_longer_than_5']:.3f}, Car persistence {sim['classes']['Car']['fp_persistence']:.3f}, "
                  f"error {grid[(share, frames)][0]:.4f}", flush=True)
    share, frames = min(grid, key=lambda k: grid[k][0])
    model = with_persistence(model, share, frames)
    groups = {}
    for mean in GROUP_MEANS:
        groups[mean] = pedestrians_within_2m(mean, 5 * args.sequences)
        print(f"  pedestrian groups 1 + Poisson({mean}): {groups[mean]:.3f} within 2 m "
              f"(KITTI {target['classes']['Pedestrian']['neighbour_under_2m']:.3f})", flush=True)
    best_group = min(groups, key=lambda m: abs(groups[m] - target["classes"]["Pedestrian"]["neighbour_under_2m"]))
    payload = {"source": {"dataset": "KITTI tracking training labels", "detections": "pointrcnn", "split": "train",
                          "counts": counts, "command": "scripts/fit_detector_model.py",
                          "association_targets": target, "association_fitted": grid[(share, frames)][1],
                          "pedestrian_group_mean": best_group},
               "classes": model.to_json()}
    write_text_atomic(ROOT / "ssda_core" / "defaults" / "detector_pointrcnn.json", json.dumps(payload, indent=1) + "\n")
    print(f"chosen: fp_persistent_share {share}, fp_persistent_frames {frames}; SimConfig.pedestrian_group_mean {best_group}"
          + ("" if best_group == SimConfig.pedestrian_group_mean else " (NOT the code's default: update SimConfig)"))


if __name__ == "__main__":
    main()
