"""The label-free detector's stages chosen by measurement, then its quality scored once (issue 33).

    PYTHONPATH=. .venv/bin/python studies/geometric_detector.py choose   # on the simulated val split
    PYTHONPATH=. .venv/bin/python studies/geometric_detector.py score    # on the test split and AV2, once

``choose`` runs every combination of ground (grid / plane), gap bridging (0-2 cells) and box fit
(closeness / area) on the simulated world's val sequences (6 and 7 of a 10-sequence world, every
5th frame of 100), then compares the clustering methods on 5 of those sweeps: Car recall and
precision at 3D IoU 0.25 within 40 m and each stage's time. ``score`` runs the shipped defaults
(GeometricConfig()) once on the test sequences (8 and 9) and on the two annotated Argoverse 2
sweeps, beside the simulated PointRCNN-like detector on the same test sweeps. Truth is the
sweep's labelled region: the simulator labels the front 90 degrees to 70 m, so detections are
scored there only; AV2's cuboids cover all around, scored to 70 m. Each stores its results file
under docs/results/, from which ``ssda-viz experiment tables`` generates the docs' tables.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from ssda_core.data.av2 import Av2Dataset
from ssda_core.data.boxes import Boxes
from ssda_core.detection import GeometricConfig, detect_points
from ssda_core.evaluation.detection import detection_quality
from ssda_core.sim import SimConfig, SimulatedSequence

CLASSES = ("Car", "Pedestrian", "Cyclist")
SIM_IGNORE = {"Car": ("Van", "Truck")}
AV2_IGNORE = {"Car": ("LARGE_VEHICLE", "BUS", "BOX_TRUCK", "TRUCK", "TRUCK_CAB", "VEHICULAR_TRAILER", "SCHOOL_BUS",
                      "ARTICULATED_BUS", "MESSAGE_BOARD_TRAILER", "RAILED_VEHICLE"),
              "Pedestrian": ("STROLLER", "WHEELCHAIR", "OFFICIAL_SIGNALER"),
              "Cyclist": ("BICYCLE", "MOTORCYCLE", "WHEELED_RIDER", "WHEELED_DEVICE")}
SPLITS = {"val": (6, 7), "test": (8, 9)}
AV2_ROOT = Path(os.environ.get("SSDA_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")) / "av2-sample"


def in_front(boxes: Boxes, fov_deg: float = 90.0, max_range: float = 70.0) -> Boxes:
    azimuth = np.degrees(np.abs(np.arctan2(boxes.params[:, 1], boxes.params[:, 0])))
    return boxes.select((azimuth <= fov_deg / 2) & (np.hypot(boxes.params[:, 0], boxes.params[:, 1]) <= max_range))


def within(boxes: Boxes, max_range: float = 70.0) -> Boxes:
    return boxes.select(np.hypot(boxes.params[:, 0], boxes.params[:, 1]) <= max_range)


def sim_sweeps(split: str):
    """(points, truth, simulated detections) of every 5th frame of the split's sequences."""
    out = []
    for sid in SPLITS[split]:
        seq = SimulatedSequence(SimConfig(), seed=0, sequence_id=sid)
        for i in range(0, 100, 5):
            f = seq.simulate(i)
            out.append((f.points, in_front(f.gt), in_front(f.detections)))
    return out


def av2_sweeps():
    seq = Av2Dataset(AV2_ROOT).sequences()[0]
    out = []
    for index in sorted(seq.lidar_files):
        frame = seq[index]
        out.append((frame.points, within(frame.gt), None))
    return out


def run(sweeps, config: GeometricConfig, region):
    pairs, seconds, dropped = [], {"ground": 0.0, "cluster": 0.0, "fit": 0.0}, 0
    for points, truth, _ in sweeps:
        found = detect_points(points, config)
        for k, v in found.seconds.items():
            seconds[k] += v
        dropped += found.dropped
        pairs.append((region(found.boxes), truth))
    per_sweep = {k: 1000 * v / len(sweeps) for k, v in seconds.items()}
    return pairs, per_sweep, dropped


def _provenance(command: str, start: float) -> dict:
    import platform
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout.strip())
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.machine())
    return {"command": command, "commit": commit, "uncommitted_changes": dirty, "cpu": cpu, "cores": os.cpu_count(),
            "python": platform.python_version(), "numpy": np.__version__, "wall_seconds": round(time.perf_counter() - start, 1),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def choose(out: Path) -> None:
    t = time.perf_counter()
    results = {"kind": "detection-stages", "split": "val", "stages": [], "clustering": []}
    sweeps = sim_sweeps("val")
    print(f"simulated {len(sweeps)} val sweeps in {time.perf_counter() - t:.0f} s; "
          f"{np.mean([len(p) for p, _, _ in sweeps]):.0f} points a sweep", flush=True)
    print("\nStages, with grid clustering:\n")
    print("| ground | bridge | box | Car recall 3D@0.25 0-40 m | precision | ms ground | ms cluster | ms fit |")
    print("|---|---|---|---|---|---|---|---|")
    for ground, bridge, box in itertools.product(("grid", "plane"), (0, 1, 2), ("closeness", "area")):
        cfg = GeometricConfig(ground=ground, cluster_bridge=bridge, box=box)
        pairs, ms, _ = run(sweeps, cfg, in_front)
        q = detection_quality(pairs, ("Car",), SIM_IGNORE)["Car"]["3d@0.25"]["0-40"]
        results["stages"].append({"ground": ground, "bridge": bridge, "box": box, "car_0_40": q, "ms": ms})
        print(f"| {ground} | {bridge} | {box} | {100 * q['recall']:.1f} % ({q['found']}/{q['truth']}) | "
              f"{100 * q['precision']:.1f} % | {ms['ground']:.1f} | {ms['cluster']:.1f} | {ms['fit']:.1f} |", flush=True)
    results["sweeps"] = len(sweeps)
    results["clustering"] = compare_clustering(sweeps[::8])
    results["clustering_sweeps"] = len(sweeps[::8])
    results["provenance"] = _provenance("python studies/geometric_detector.py choose", t)
    out.write_text(json.dumps(results, indent=1) + "\n")


def compare_clustering(sweeps) -> list[dict]:
    """The clustering stage alone, on a few sweeps (DBSCAN takes seconds a sweep): the same ground
    and box stages around each, eps matched to the grid's reach (0.3 m cells, one bridged)."""
    from sklearn.cluster import DBSCAN, HDBSCAN

    from ssda_core.detection.geometric import _boxes, _clusters, _ground

    cfg = GeometricConfig()
    eps = (1.5 + 2 * cfg.cluster_bridge) * cfg.cluster_cell

    def sklearn_dbscan(obj):
        return DBSCAN(eps=eps, min_samples=3).fit_predict(obj[:, :2])

    def sklearn_hdbscan(obj):
        # Without cluster_selection_epsilon: with it, scikit-learn 1.9.1's HDBSCAN raised
        # "TypeError: only 0-dimensional arrays can be converted to Python scalars" here.
        return HDBSCAN(min_cluster_size=cfg.min_points).fit_predict(obj[:, :2])

    methods = {"grid (scipy.ndimage.label)": lambda obj: _clusters(obj, cfg),
               "open3d DBSCAN": lambda obj: _clusters(obj, GeometricConfig(clustering="dbscan")),
               "scikit-learn DBSCAN": sklearn_dbscan, "scikit-learn HDBSCAN": sklearn_hdbscan}
    print(f"\nClustering, on {len(sweeps)} of the sweeps:\n")
    print("| clustering | Car recall 3D@0.25 0-40 m | precision | ms cluster a sweep |")
    print("|---|---|---|---|")
    rows = []
    for name, method in methods.items():
        pairs, spent = [], 0.0
        for points, truth, _ in sweeps:
            xyz = points[:, :3].astype(np.float64)
            xyz = xyz[np.hypot(xyz[:, 0], xyz[:, 1]) <= cfg.max_range]
            height, ground_at = _ground(xyz, cfg, 0)
            above = (height > cfg.ground_margin) & (height < cfg.max_height)
            t = time.perf_counter()
            labels = np.asarray(method(xyz[above]), dtype=np.int64)
            spent += time.perf_counter() - t
            boxes, _ = _boxes(xyz[above], height[above], ground_at[above], labels, cfg, np.random.default_rng(0))
            pairs.append((in_front(boxes), truth))
        q = detection_quality(pairs, ("Car",), SIM_IGNORE)["Car"]["3d@0.25"]["0-40"]
        rows.append({"name": name, "car_0_40": q, "ms": 1000 * spent / len(sweeps)})
        print(f"| {name} | {100 * q['recall']:.1f} % ({q['found']}/{q['truth']}) | {100 * q['precision']:.1f} % | "
              f"{1000 * spent / len(sweeps):.0f} |", flush=True)
    return rows


def score(out: Path) -> None:
    start = time.perf_counter()
    cfg = GeometricConfig()
    results = {"kind": "detection-quality", "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}, "runs": []}
    sweeps = sim_sweeps("test")
    pairs, ms, dropped = run(sweeps, cfg, in_front)
    results["runs"].append({"data": "sim test", "detector": "geometric", "sweeps": len(sweeps), "ms_per_sweep": ms,
                            "dropped_clusters": dropped, "quality": detection_quality(pairs, CLASSES, SIM_IGNORE)})
    results["runs"].append({"data": "sim test", "detector": "simulated", "sweeps": len(sweeps),
                            "quality": detection_quality([(d, t) for _, t, d in sweeps], CLASSES, SIM_IGNORE)})
    if AV2_ROOT.is_dir():
        av2 = av2_sweeps()
        pairs, ms, dropped = run(av2, cfg, within)
        results["runs"].append({"data": "AV2", "detector": "geometric", "sweeps": len(av2), "ms_per_sweep": ms,
                                "dropped_clusters": dropped, "quality": detection_quality(pairs, CLASSES, AV2_IGNORE)})
    results["provenance"] = _provenance("python studies/geometric_detector.py score", start)
    out.write_text(json.dumps(results, indent=1) + "\n")
    from ssda_core.pipelines.published import detection_sections

    print(detection_sections(results)["detection-quality"])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("what", choices=("choose", "score"))
    parser.add_argument("--out", type=Path, default=None,
                        help="results file (default docs/results/detection-stages.json or detection-quality.json)")
    args = parser.parse_args(argv)
    out = args.out or Path("docs/results") / f"detection-{'stages' if args.what == 'choose' else 'quality'}.json"
    choose(out) if args.what == "choose" else score(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
