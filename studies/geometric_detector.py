"""The label-free detector's stages chosen by measurement, then its quality scored once (issue 33).

    PYTHONPATH=. .venv/bin/python studies/geometric_detector.py choose   # on the simulated val split
    PYTHONPATH=. .venv/bin/python studies/geometric_detector.py develop --sources DIR   # real labelled sweeps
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

``develop`` scores the detector on real labelled sweeps that are not the ones ``score`` uses:
the sample data of four public repositories (DEV_SOURCES, at the commits named there; clone
each into DIR under its repository name): KITTI object frames 000001, 000002 (kitti_object_vis),
000134 (PointPillars) and 000008 (mmdetection3d, labels and calibration in its info pickle), the
nuScenes v1.0-mini key frame of mmdetection3d's demo and the Argoverse 2 log adcf7d18 of
av2-api's tests (another log than the shared sample's), beside the simulated val sweeps, at the
defaults and without the overhang retry, without gap bridging and bridging two cells. The pickles are read by an unpickler that builds numpy scalars
and dtypes and nothing else.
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


# Public repositories whose sample data are real labelled sweeps: (repository, commit, what).
DEV_SOURCES = {
    "kitti_object_vis": ("kuixu/kitti_object_vis", "12ce0a2348f6e1405c502bf32e51d76d3a970396", "KITTI object 000001-2"),
    "PointPillars": ("zhulf0804/PointPillars", "620e6b0d07e4cb37b7b0114f26b934e8be92a0ba", "KITTI object 000134"),
    "mmdetection3d": ("open-mmlab/mmdetection3d", "fe25f7a51d36e3702f961e198894580d83c4387b",
                      "KITTI object 000008, a nuScenes v1.0-mini key frame"),
    "av2-api": ("argoverse/av2-api", "b7321d1f71f6ce0ecdd151f4f2b648338c191edd", "AV2 log adcf7d18, one sweep"),
}
KITTI_IGNORE = {"Car": ("Van", "Truck", "Tram", "Misc"), "Pedestrian": ("Person_sitting",)}
NUSCENES_CLASSES = ("car", "truck", "trailer", "bus", "construction_vehicle", "bicycle", "motorcycle", "pedestrian",
                    "traffic_cone", "barrier")  # mmdetection3d's label order
NUSCENES_NAMES = {"car": "Car", "pedestrian": "Pedestrian", "bicycle": "Cyclist", "motorcycle": "Cyclist"}
NUSCENES_IGNORE = {"Car": ("truck", "trailer", "bus", "construction_vehicle")}
KITTI_OBJECT_NAMES = ("Pedestrian", "Cyclist", "Car", "Van", "Truck", "Person_sitting", "Tram", "Misc")


def _numpy_only_pickle(path: Path):
    """A pickle's content, building numpy scalars and dtypes and nothing else (never code)."""
    import codecs
    import pickle

    from numpy.core.multiarray import scalar

    allowed = {("_codecs", "encode"): codecs.encode, ("numpy", "dtype"): np.dtype,
               ("numpy.core.multiarray", "scalar"): scalar, ("numpy._core.multiarray", "scalar"): scalar}

    class Unpickler(pickle.Unpickler):
        def find_class(self, module, name):
            if (module, name) not in allowed:
                raise pickle.UnpicklingError(f"{path}: refuses {module}.{name}")
            return allowed[(module, name)]

    with open(path, "rb") as f:
        return Unpickler(f).load()


def _with_points(boxes: Boxes, points: np.ndarray) -> Boxes:
    from ssda_core.data.geometry import points_in_boxes_index

    counts = [len(i) for i in points_in_boxes_index(points[:, :3], boxes.params)]
    return Boxes(boxes.params, boxes.class_names, num_points=np.array(counts, dtype=np.int64))


def _kitti_object(points: np.ndarray, label_rows: list[list[str]], calib) -> Boxes:
    """KITTI object label rows (type ... h w l x y z ry) as LiDAR boxes, DontCare left out."""
    from ssda_core.data.kitti import camera_to_lidar

    rows = [r for r in label_rows if r and r[0] != "DontCare"]
    cam = np.array([[*map(float, r[11:14]), float(r[14]), *map(float, r[8:11])] for r in rows]).reshape(-1, 7)
    return _with_points(Boxes(camera_to_lidar(cam, calib), [r[0] for r in rows]), points)


def dev_sweeps(sources: Path) -> list[tuple[str, np.ndarray, Boxes, object, dict]]:
    """(data, points, truth, region, ignore) of each development sweep found under ``sources``."""
    from ssda_core.data.kitti import Calibration, read_calibration, read_velodyne

    out = []
    front = lambda b: in_front(b, fov_deg=80.0)  # noqa: E731  KITTI labels what the front camera sees
    vis = sources / "kitti_object_vis" / "data" / "object" / "training"
    for frame in ("000001", "000002"):
        if (vis / "velodyne" / f"{frame}.bin").is_file():
            pts = read_velodyne(vis / "velodyne" / f"{frame}.bin")
            rows = [line.split() for line in (vis / "label_2" / f"{frame}.txt").read_text().splitlines()]
            out.append(("KITTI object", pts, _kitti_object(pts, rows, read_calibration(vis / "calib" / f"{frame}.txt")),
                        front, KITTI_IGNORE))
    demo = sources / "PointPillars" / "pointpillars" / "dataset" / "demo_data" / "val"
    if (demo / "000134.bin").is_file():
        pts = read_velodyne(demo / "000134.bin")
        rows = [line.split() for line in (demo / "000134_gt.txt").read_text().splitlines()]
        out.append(("KITTI object", pts, _kitti_object(pts, rows, read_calibration(demo / "000134.txt")), front, KITTI_IGNORE))
    mm = sources / "mmdetection3d" / "demo" / "data"
    if (mm / "kitti" / "000008.pkl").is_file():
        info = _numpy_only_pickle(mm / "kitti" / "000008.pkl")["data_list"][0]
        pts = read_velodyne(mm / "kitti" / "000008.bin")
        calib = Calibration(np.array(info["images"]["CAM2"]["cam2img"])[:3], np.array(info["images"]["R0_rect"])[:3, :3],
                            np.array(info["lidar_points"]["Tr_velo_to_cam"]), np.eye(4))
        rows = [[KITTI_OBJECT_NAMES[i["bbox_label_3d"]] if i["bbox_label_3d"] >= 0 else "DontCare", "0", "0", "0",
                 "0", "0", "0", "0", *(str(v) for v in (i["bbox_3d"][4], i["bbox_3d"][5], i["bbox_3d"][3])),
                 *(str(v) for v in i["bbox_3d"][:3]), str(i["bbox_3d"][6])] for i in info["instances"]]
        out.append(("KITTI object", pts, _kitti_object(pts, rows, calib), front, KITTI_IGNORE))
    nus = sorted(mm.glob("nuscenes/*.pkl"))
    if nus:
        info = _numpy_only_pickle(nus[0])["data_list"][0]
        pts = np.fromfile(mm / "nuscenes" / info["lidar_points"]["lidar_path"], dtype=np.float32).reshape(-1, 5)[:, :4]
        # mmdetection3d's nuScenes boxes: LiDAR frame, (x, y, z of the centre, l, w, h, yaw).
        params = np.array([[*i["bbox_3d"][:3], i["bbox_3d"][6], *i["bbox_3d"][3:6]] for i in info["instances"]]).reshape(-1, 7)
        names = [NUSCENES_NAMES.get(NUSCENES_CLASSES[i["bbox_label_3d"]], NUSCENES_CLASSES[i["bbox_label_3d"]])
                 if i["bbox_label_3d"] >= 0 else "other" for i in info["instances"]]
        out.append(("nuScenes", pts, _with_points(Boxes(params, names), pts), within, NUSCENES_IGNORE))
    log = sources / "av2-api" / "tests" / "unit" / "test_data" / "sensor_dataset_logs" / "adcf7d18-0510-35b0-a2fa-b4cea13a6d76"
    if log.is_dir():
        seq = Av2Dataset(log).sequences()[0]
        for index in sorted(seq.lidar_files):
            frame = seq[index]
            out.append(("AV2 log adcf7d18", frame.points, frame.gt, within, AV2_IGNORE))
    return out


def develop(sources: Path, out: Path) -> None:
    start = time.perf_counter()
    sweeps = dev_sweeps(sources)
    if not sweeps:
        sys.exit(f"{sources}: none of the development sweeps found (clone {', '.join(DEV_SOURCES)} into it)")
    sim = sim_sweeps("val")
    results = {"kind": "detection-development", "sources": {k: {"repository": r, "commit": c, "what": w}
                                                            for k, (r, c, w) in DEV_SOURCES.items()}, "rows": []}
    print("| detector | data | sweeps | Car recall 3D@0.25 0-40 m | precision |\n|---|---|---|---|---|")
    variants = {"default": GeometricConfig(), "no overhang retry": GeometricConfig(overhang_height=0.0),
                "no gap bridging": GeometricConfig(cluster_bridge=0), "bridging 2 cells": GeometricConfig(cluster_bridge=2)}
    found = {}  # variant -> each development sweep's boxes, in its scored region
    for variant, cfg in variants.items():
        found[variant] = [region(detect_points(points, cfg).boxes) for _, points, _, region, _ in sweeps]
        groups: dict[str, list] = {}
        for (data, _, truth, region, ignore), boxes in zip(sweeps, found[variant]):
            groups.setdefault(data, []).append(((boxes, region(truth)), ignore))
        pairs, _, _ = run(sim, cfg, in_front)
        groups["simulated val"] = [(pair, SIM_IGNORE) for pair in pairs]
        for data, items in groups.items():
            q = detection_quality([pair for pair, _ in items], ("Car",), items[0][1])["Car"]["3d@0.25"]["0-40"]
            results["rows"].append({"detector": variant, "data": data, "sweeps": len(items), "car_0_40": q})
            print(f"| {variant} | {data} | {len(items)} | {100 * q['recall']:.1f} % ({q['found']}/{q['truth']}) | "
                  f"{100 * q['precision']:.1f} % |", flush=True)
    results["misses"] = {variant: explain_misses(sweeps, found[variant], variants[variant])
                         for variant in ("no overhang retry", "default")}
    results["false_cars"] = false_cars(sweeps, found["default"])
    results["sensor_clusters"] = sensor_clusters(sweeps)
    print("\nsweeps with a cluster whose box covers the sensor (dropped as the ego vehicle):", results["sensor_clusters"])
    results["provenance"] = _provenance("python studies/geometric_detector.py develop --sources DIR", start)
    out.write_text(json.dumps(results, indent=1) + "\n")


def _above_ground(points: np.ndarray, cfg: GeometricConfig):
    """The detector's points above the ground (its first stage), their height and their ground."""
    from ssda_core.detection.geometric import _ground

    xyz = points[:, :3].astype(np.float64)
    xyz = xyz[np.hypot(xyz[:, 0], xyz[:, 1]) <= cfg.max_range]
    height, ground_at = _ground(xyz, cfg, 0)
    above = (height > cfg.ground_margin) & (height < cfg.max_height)
    return xyz[above], height[above], ground_at[above]


def _cluster_stage(points: np.ndarray, cfg: GeometricConfig):
    """The detector's points above the ground, their height, their ground and cluster labels."""
    from ssda_core.detection.geometric import _clusters

    obj, height, ground_at = _above_ground(points, cfg)
    return obj, height, ground_at, _clusters(obj, cfg)


def explain_misses(sweeps, found: list, cfg: GeometricConfig) -> list[dict]:
    """Each Car within 40 m with points that no detection overlaps in bird's-eye view: the
    cluster holding most of its points (size, height) and how much of that cluster stands
    outside the car's footprint 2 m or more above the ground (a crown, a sign). ``found``: each
    sweep's boxes from ``cfg``, in its scored region."""
    from ssda_core.data.geometry import points_in_boxes_index
    from ssda_core.evaluation.detection import iou_matrix

    print(f"\nCars within 40 m with no box, {cfg}:")
    rows = []
    for (data, points, truth, region, _), boxes in zip(sweeps, found):
        truth = region(truth)
        cars = truth.select((truth.class_names == "Car") & (truth.num_points > 0)
                            & (np.hypot(truth.params[:, 0], truth.params[:, 1]) <= 40))
        if not len(cars):
            continue
        overlap = iou_matrix(boxes.params, cars.params, "bev") if len(boxes) else np.zeros((0, len(cars)))
        obj, height, _, labels = _cluster_stage(points, cfg)
        for j in np.flatnonzero(~(overlap > 0).any(0)):
            footprint = cars.params[j].copy()
            footprint[6] = 100.0  # the car's bird's-eye footprint, any height
            inside = np.zeros(len(obj), bool)
            inside[points_in_boxes_index(obj, cars.params[j:j + 1])[0]] = True
            row = {"data": data, "range_m": round(float(np.hypot(*cars.params[j, :2])), 1),
                   "truth_points": int(cars.num_points[j]), "height_m": round(float(cars.params[j, 6]), 2)}
            held = labels[inside & (labels >= 0)]
            if len(held):
                cluster = labels == np.bincount(held).argmax()
                xy = obj[cluster, :2]
                in_footprint = np.zeros(len(obj), bool)
                in_footprint[points_in_boxes_index(obj, footprint[None])[0]] = True
                row.update(cluster_points=int(cluster.sum()),
                           cluster_extent_m=round(float(np.hypot(*(xy.max(0) - xy.min(0)))), 1),
                           cluster_top_m=round(float(height[cluster].max()), 2),
                           outside_footprint_above_2m=int((cluster & ~in_footprint & (height >= 2.0)).sum()))
            rows.append(row)
            print("  " + ", ".join(f"{k} {v}" for k, v in row.items()))
    return rows


def false_cars(sweeps, found: list) -> dict[str, dict[str, int]]:
    """The Car boxes within 40 m (``found``: each sweep's, in its scored region) that match no
    Car at 3D IoU 0.25 (nor an ignored class), by data and by the truth class they overlap most
    in bird's-eye view ("nothing" where none)."""
    from ssda_core.evaluation.detection import iou_matrix

    out: dict[str, dict[str, int]] = {}
    for (data, _, truth, region, ignore), boxes in zip(sweeps, found):
        truth = region(truth)
        cars = boxes.select((boxes.class_names == "Car") & (np.hypot(boxes.params[:, 0], boxes.params[:, 1]) <= 40))
        if not len(cars):
            continue
        iou = iou_matrix(cars.params, truth.params, "3d") if len(truth) else np.zeros((len(cars), 0))
        bev = iou_matrix(cars.params, truth.params, "bev") if len(truth) else np.zeros((len(cars), 0))
        fair = np.isin(truth.class_names, ("Car", *ignore.get("Car", ())))
        for i in range(len(cars)):
            if (iou[i][fair] >= 0.25).any():
                continue
            near = str(truth.class_names[int(bev[i].argmax())]) if bev.shape[1] and bev[i].max() > 0 else "nothing"
            out.setdefault(data, {}).setdefault(near, 0)
            out[data][near] += 1
    print("\nCar boxes within 40 m matching no car, by the truth they overlap most:", out)
    return out


def sensor_clusters(sweeps) -> list[dict]:
    """The clusters whose bird's-eye rectangle covers the sensor, by sweep (the ego vehicle)."""
    from ssda_core.detection.geometric import _groups, _holds_sensor, _rectangle

    cfg, out = GeometricConfig(), []
    angles = np.linspace(0.0, np.pi / 2, cfg.angle_steps, endpoint=False)
    for data, points, _, _, _ in sweeps:
        obj, _, _, labels = _cluster_stage(points, cfg)
        for idx in _groups(labels, cfg.min_points):
            yaw, centre, (length, width) = _rectangle(obj[idx, :2], obj[idx, :2], angles, cfg.box)
            if _holds_sensor(centre, yaw, length, width):
                out.append({"data": data, "points": len(idx), "length_m": round(length, 1), "width_m": round(width, 1)})
    return out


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

    from ssda_core.detection.geometric import _boxes, _clusters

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
            obj, height, ground_at = _above_ground(points, cfg)
            t = time.perf_counter()
            labels = np.asarray(method(obj), dtype=np.int64)
            spent += time.perf_counter() - t
            boxes, _ = _boxes(obj, height, ground_at, labels, cfg, np.random.default_rng(0))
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
    parser.add_argument("what", choices=("choose", "develop", "score"))
    parser.add_argument("--sources", type=Path, default=None,
                        help="develop: the folder holding clones of DEV_SOURCES' repositories (by name)")
    parser.add_argument("--out", type=Path, default=None,
                        help="results file (default docs/results/detection-stages.json or detection-quality.json)")
    args = parser.parse_args(argv)
    name = {"choose": "stages", "develop": "development", "score": "quality"}[args.what]
    out = args.out or Path("docs/results") / f"detection-{name}.json"
    if args.what == "develop":
        if args.sources is None:
            parser.error("develop needs --sources DIR")
        develop(args.sources, out)
    else:
        choose(out) if args.what == "choose" else score(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
