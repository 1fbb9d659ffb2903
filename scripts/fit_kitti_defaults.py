"""Make ssda_core/defaults/covariance_kitti_pointrcnn.json: covariances fitted on KITTI `train` with
PointRCNN, then per-class settings chosen by sAMOTA on `train` (never `val`).

Each class is tracked and scored on its own (the trackers of the classes never interact).
Car chooses min_hits / max_age on GRID. Pedestrian and Cyclist, the classes below AB3DMOT's
2023 code, also choose the gate, longer lives and a score that confirms a track before
min_hits, whether to report coasting tracks' predicted boxes, and greedy or Hungarian
matching (EXTENDED_GRID): their few training tracks (1,035 and 379 matched detections) make
the fitted covariances the least certain, and on `train` their true detections score far
above the false ones (printed first: the share scoring >= 2 of the detections that match a
truth box by 3D IoU >= 0.25 and of those that match none), so a confident detection may need
no waiting. Car, already above both references, is not re-selected on the wider grid.

The results are written with track-mean scores (the default of ``track_dataset``), so the
evaluation's re-averaging quirk (see ``ssda_core.evaluation.kitti_mot``) adds no noise to the selection.

    .venv/bin/python scripts/fit_kitti_defaults.py [../shared/data/kitti-tracking]   (about 40 minutes)
"""

from __future__ import annotations

import itertools
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from ssda_core.data.datasets import open_dataset
from ssda_core.evaluation.judgement import assign_to_truth
from ssda_core.evaluation.kitti_mot import evaluate_results
from ssda_core.pipelines.track import track_dataset
from ssda_core.tracking.covariance import fit_covariances
from ssda_core.tracking.tracker import TrackerConfig

ROOT = Path(__file__).resolve().parents[1]

GRID = {"min_hits": (1, 2, 3), "max_age": (2, 3, 4), "gate": (11.0,), "confirm_score": (None,), "report_coasting": (False,),
        "matching": ("greedy",)}
EXTENDED_GRID = {"min_hits": (1, 2, 3), "max_age": (2, 3, 4, 6), "gate": (11.0, 16.0, 24.0), "confirm_score": (None, 2.0, 4.0),
                 "report_coasting": (False, True), "matching": ("greedy", "hungarian")}
EXTENDED_CLASSES = ("Pedestrian", "Cyclist")


def print_score_separation(ds, threshold: float = 2.0) -> None:
    scores = {c: ([], []) for c in EXTENDED_CLASSES}  # class -> (true, false) detection scores
    for seq in ds.sequences("train"):
        for f in range(seq.num_frames):
            frame = seq[f]
            for c, (true, false) in scores.items():
                d = frame.detections["pointrcnn"].select(frame.detections["pointrcnn"].class_names == c)
                truth = assign_to_truth(d, frame.gt)
                true.extend(d.scores[truth >= 0])
                false.extend(d.scores[truth < 0])
    for c, (true, false) in scores.items():
        print(f"{c} on train: {100 * np.mean(np.array(true) >= threshold):.0f} % of {len(true)} true detections score >= {threshold:g}, "
              f"{100 * np.mean(np.array(false) >= threshold):.0f} % of {len(false)} false ones", flush=True)


def main() -> None:
    data = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT.parent / "shared" / "data" / "kitti-tracking"
    ds = open_dataset(data)
    fitted, counts = fit_covariances(ds.sequences("train"), "pointrcnn")
    print_score_separation(ds)
    best: dict[str, tuple[float, dict]] = {}
    for cls in fitted.classes:
        grid = EXTENDED_GRID if cls in EXTENDED_CLASSES else GRID
        for values in itertools.product(*grid.values()):
            setting = dict(zip(grid, values))
            if setting["confirm_score"] is not None and setting["min_hits"] == 1:
                continue  # min_hits 1 confirms every track at once: the score changes nothing
            cfg = fitted.with_overrides(**setting)
            with tempfile.TemporaryDirectory() as tmp:
                track_dataset(ds, "pointrcnn", tmp, "train", classes=(cls,), config=cfg, overwrite=True)
                m = evaluate_results(ds, tmp, "train", classes=(cls,))[cls]
            if cls not in best or m["sAMOTA"] > best[cls][0]:
                best[cls] = (m["sAMOTA"], setting)
            print(cls, setting, round(m["sAMOTA"], 2), flush=True)
    chosen = TrackerConfig({c: replace(v, **best[c][1]) for c, v in fitted.classes.items()})
    payload = {
        "source": {"dataset": "KITTI tracking training labels, PointRCNN detections", "fit_split": "train",
                   "counts": counts, "selection": {c: {"train_sAMOTA": round(b[0], 2), **b[1]} for c, b in best.items()},
                   "grid": GRID, "extended_grid": {"classes": EXTENDED_CLASSES, **EXTENDED_GRID}, "command": "scripts/fit_kitti_defaults.py"},
        "classes": chosen.to_json(),
    }
    out = ROOT / "ssda_core" / "defaults" / "covariance_kitti_pointrcnn.json"
    out.write_text(json.dumps(payload, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
