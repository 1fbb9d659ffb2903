"""Make ssda_core/defaults/detector_pointrcnn.json: the simulated detector's error model, measured
from PointRCNN against the labels of KITTI tracking `train`.

    .venv/bin/python scripts/fit_detector_model.py [../shared/data/kitti-tracking]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ssda_core.data.datasets import open_dataset
from ssda_core.sim.detector_model import fit_detector_model

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    data = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent / "shared" / "data" / "kitti-tracking"
    model, counts = fit_detector_model(open_dataset(data).sequences("train"), "pointrcnn")
    payload = {"source": {"dataset": "KITTI tracking training labels", "detections": "pointrcnn", "split": "train",
                          "counts": counts, "command": "scripts/fit_detector_model.py"},
               "classes": model.to_json()}
    out = ROOT / "ssda_core" / "defaults" / "detector_pointrcnn.json"
    out.write_text(json.dumps(payload, indent=1) + "\n")
    print(json.dumps(payload, indent=1))


if __name__ == "__main__":
    main()
