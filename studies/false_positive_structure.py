"""How hard is association in real data, and in the built-in world? The statistics that decide
what confidence weighting can do (:mod:`ssda_core.evaluation.hardness`), measured the same way on
KITTI `train` (PointRCNN) and on the simulator (its `train` split):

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

from ssda_core.data.datasets import open_dataset
from ssda_core.evaluation.hardness import AssociationHardness, association_hardness
from ssda_core.sim.world import SimConfig, write_dataset

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("Car", "Pedestrian", "Cyclist")


def summarise(name: str, stats: AssociationHardness) -> None:
    print(f"\n== {name}")
    for cls in CLASSES:
        p = stats.persistent.get(cls, [])
        nn = np.array(stats.neighbour_m.get(cls, []))
        gaps = np.array(stats.gaps.get(cls, []))
        nn_text = (f"median {np.median(nn):.1f} m, 10th pct {np.percentile(nn, 10):.1f} m, under 2 m {100 * np.mean(nn < 2):.1f} %"
                   if len(nn) else "-")
        gap_text = f"{len(gaps)} gaps, median {np.median(gaps):.0f}, 90th pct {np.percentile(gaps, 90):.0f} frames" if len(gaps) else "no gaps"
        print(f"{cls:10s} FP persistence {100 * np.mean(p) if p else float('nan'):5.1f} % of {len(p)} FP-ended tracks; "
              f"truth NN distance {nn_text}; occlusion gaps {gap_text}")
    lengths = np.array(stats.fp_track_lengths)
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
    summarise("KITTI train, PointRCNN", association_hardness(kitti.sequences("train"), "pointrcnn", CLASSES))
    with tempfile.TemporaryDirectory() as tmp:
        data = write_dataset(Path(tmp) / "sim", args.sim_sequences, SimConfig(frames=100), seed=0)
        sim = open_dataset(data)
        stats = association_hardness(sim.sequences("train"), "simulated", CLASSES)
        summarise(f"simulator train split ({len(sim.split_ids('train'))} sequences x 100 frames), simulated detector", stats)


if __name__ == "__main__":
    sys.exit(main())
