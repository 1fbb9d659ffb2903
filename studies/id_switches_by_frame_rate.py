"""Does motion alone leave ID switches for appearance to fix? Motion-only tracking of the
simulated detections (Car, the shipped settings, process noise scaled to the period) on the
simulated world at 10 Hz (100 frames a sequence) and as 2 Hz key frames of 5 aggregated sweeps
(200 simulated frames: 40 key frames, `experiment paper --setting 2hz`), and of PointRCNN on
KITTI val: CLEAR MOT ID switches (3D IoU 0.25, the KITTI evaluation) per 100 Car truth tracks.

    .venv/bin/python studies/id_switches_by_frame_rate.py [WORK_DIR] [SEQUENCES]   (about 10 minutes)
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

from ssda_core.data import open_dataset
from ssda_core.evaluation.kitti_mot import evaluate_results
from ssda_core.pipelines.track import track_dataset
from ssda_core.sim.world import SimConfig, write_dataset

ROOT = Path(__file__).resolve().parents[1]


def measure(ds, source: str, split: str | None, label: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        track_dataset(ds, source, Path(tmp) / "r", split, ("Car",))
        m = evaluate_results(ds, Path(tmp) / "r", split, ("Car",))["Car"]
    n = sum(len(np.unique(s.gt.track_ids[s.gt.class_names == "Car"])) for s in ds.sequences(split))
    print(f"{label}: IDS {m['IDS']:.0f} over {n} Car truth tracks = {100 * m['IDS'] / n:.2f} per 100; AMOTA {m['AMOTA']:.2f}")


def main() -> None:
    work = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp())
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 12
    if not (work / "w10").exists():
        write_dataset(work / "w10", n, SimConfig(frames=100), seed=0)
    if not (work / "w2").exists():
        write_dataset(work / "w2", n, SimConfig(frames=200), seed=0, key_every=5, sweeps=5)
    measure(open_dataset(work / "w10"), "simulated", None, "simulator, 10 Hz")
    measure(open_dataset(work / "w2"), "simulated", None, "simulator, 2 Hz key frames")
    measure(open_dataset(ROOT.parent / "shared" / "data" / "kitti-tracking"), "pointrcnn", "val", "KITTI val, PointRCNN")


if __name__ == "__main__":
    main()
