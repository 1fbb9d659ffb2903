"""Does HOTA want low-score boxes dropped, and how do trackers compare when every output goes
through the same filter? HOTA counts every reported box (no recall thresholds, unlike sAMOTA /
AMOTA), so a tracker that reports its low-score boxes pays in detection precision.

Two filters (:mod:`ssda_core.evaluation.postprocess`): ``box`` keeps a box when its own
detection score reaches the threshold (online: nothing after its frame is used), ``track-mean``
keeps a track when its mean score does (offline: the mean includes the track's future boxes).
ssda tracks KITTI with PointRCNN and the shipped settings, writing each box's own detection
score (``--scores detection``, as AB3DMOT writes); each filter's threshold is chosen on `train`
(10 sequences) per class from ssda's output (the only tracker with a train output here), then
`val` is scored once: ssda and both shared AB3DMOT outputs, each unfiltered and through each
filter at the same threshold. Writes docs/results/hota-kitti-val.json (the tables in
docs/evaluation.md and the README are generated from it: ``ssda-viz experiment tables``).

    .venv/bin/python studies/hota_score_threshold.py [KITTI_ROOT]   (66 s on a 2-core EPYC)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from ssda_core.data.datasets import open_dataset
from ssda_core.evaluation.hota import evaluate_hota
from ssda_core.evaluation.postprocess import SCORE_FILTERS, filter_results
from ssda_core.pipelines.track import track_dataset

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("Car", "Pedestrian")
THRESHOLDS = (-np.inf, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)  # PointRCNN's raw scores: about -0.9 to 16


TRACKERS = {"ssda": None, "AB3DMOT 2021": "ab3dmot-2021", "AB3DMOT 2023, ego motion off": "ab3dmot-2023-no-ego"}


def main() -> None:
    import json
    import shlex
    import sys
    import time

    from ssda_core.pipelines.published import run_started

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("kitti_root", nargs="?", type=Path, default=ROOT.parent / "shared" / "data" / "kitti-tracking")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "hota-kitti-val.json")
    args = parser.parse_args()
    started = time.perf_counter()
    begun = {**run_started(), "command_line": shlex.join(["python", "studies/hota_score_threshold.py", *sys.argv[1:]])}
    ds = open_dataset(args.kitti_root)
    results = {"kind": "hota-filters", "classes": list(CLASSES), "thresholds_tried": [None if np.isinf(t) else t for t in THRESHOLDS],
               "train": {}, "chosen": {}, "val": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        track_dataset(ds, "pointrcnn", tmp / "train", "train", CLASSES, scores="detection")
        for by in SCORE_FILTERS:
            print(f"train: HOTA (%) by the lowest {by} score kept")
            table = {}
            for k, t in enumerate(THRESHOLDS):
                table[t] = evaluate_hota(ds, filter_results(tmp / "train", tmp / f"train-{by}-{k}", dict.fromkeys(CLASSES, t), by),
                                         "train", CLASSES)
                print(f"| {t:g} | " + " | ".join(f"{100 * table[t][c]['HOTA']:.2f}" for c in CLASSES) + " |", flush=True)
            results["train"][by] = {f"{t:g}": {c: table[t][c]["HOTA"] for c in CLASSES} for t in THRESHOLDS}
            results["chosen"][by] = {c: float(max(THRESHOLDS, key=lambda t: table[t][c]["HOTA"])) for c in CLASSES}
            print(f"chosen on train ({by}): {results['chosen'][by]}")
        track_dataset(ds, "pointrcnn", tmp / "val", "val", CLASSES, scores="detection")
        for name, folder in TRACKERS.items():
            res = tmp / "val" if folder is None else args.kitti_root / "reference-results" / folder
            row = {"none": evaluate_hota(ds, res, "val", CLASSES)}
            for by in SCORE_FILTERS:
                row[by] = evaluate_hota(ds, filter_results(res, tmp / f"val-{name}-{by}", results["chosen"][by], by), "val", CLASSES)
            results["val"][name] = {k: {c: {m: float(v[c][m]) for m in ("HOTA", "DetA", "AssA")} for c in CLASSES} for k, v in row.items()}
            print(name, {k: {c: round(100 * v[c]["HOTA"], 2) for c in CLASSES} for k, v in row.items()}, flush=True)
    results["provenance"] = {**begun, "command": "python studies/hota_score_threshold.py",
                             "wall_seconds": round(time.perf_counter() - started, 1),
                             "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
