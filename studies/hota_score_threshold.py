"""Does HOTA want ssda's low-score tracks dropped? HOTA counts every reported box (no recall
thresholds, unlike sAMOTA / AMOTA), so a tracker that reports its low-score tracks pays in
detection precision. This tracks KITTI with PointRCNN and the shipped settings, drops the boxes
whose score (the track's mean detection score) is below a threshold, and scores HOTA with
TrackEval: the threshold is chosen on `train` (10 sequences) per class, then `val` is scored
once with the chosen one and with none.

    .venv/bin/python studies/hota_score_threshold.py [KITTI_ROOT]   (about 2 minutes)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from ssda_core.data.datasets import open_dataset
from ssda_core.data.kitti import format_object_rows, read_objects
from ssda_core.evaluation.hota import evaluate_hota
from ssda_core.pipelines.track import track_dataset

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("Car", "Pedestrian")
THRESHOLDS = (-np.inf, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)  # PointRCNN's raw scores: about -0.9 to 16


def _filtered(results: Path, out: Path, threshold: float) -> Path:
    for cls in CLASSES:
        (out / cls).mkdir(parents=True, exist_ok=True)
        for path in sorted((results / cls).glob("*.txt")):
            rows = read_objects(path, with_score=True)
            (out / cls / path.name).write_text(format_object_rows(rows.select(rows.scores >= threshold), with_score=True))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("kitti_root", nargs="?", type=Path, default=ROOT.parent / "shared" / "data" / "kitti-tracking")
    args = parser.parse_args()
    ds = open_dataset(args.kitti_root)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        chosen = {}
        track_dataset(ds, "pointrcnn", tmp / "train", "train", CLASSES)
        print("train: HOTA (%) by the lowest track-mean score kept")
        print("| threshold | " + " | ".join(CLASSES) + " |\n|---|---|---|")
        table = {}
        for k, t in enumerate(THRESHOLDS):
            table[t] = evaluate_hota(ds, _filtered(tmp / "train", tmp / f"train-{k}", t), "train", CLASSES)
            print(f"| {t:g} | " + " | ".join(f"{100 * table[t][c]['HOTA']:.2f}" for c in CLASSES) + " |", flush=True)
        for cls in CLASSES:
            chosen[cls] = max(THRESHOLDS, key=lambda t: table[t][cls]["HOTA"])
        print("chosen on train: " + ", ".join(f"{c} {chosen[c]:g}" for c in CLASSES))
        track_dataset(ds, "pointrcnn", tmp / "val", "val", CLASSES)
        none = evaluate_hota(ds, tmp / "val", "val", CLASSES)
        print("\nval, scored once: | class | threshold | HOTA | DetA | AssA | HOTA with no threshold |")
        for cls in CLASSES:
            kept = evaluate_hota(ds, _filtered(tmp / "val", tmp / f"val-{cls}", chosen[cls]), "val", (cls,))[cls]
            print(f"| {cls} | {chosen[cls]:g} | {100 * kept['HOTA']:.2f} | {100 * kept['DetA']:.2f} | "
                  f"{100 * kept['AssA']:.2f} | {100 * none[cls]['HOTA']:.2f} |")


if __name__ == "__main__":
    main()
