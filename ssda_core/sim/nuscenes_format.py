"""The simulated world written as a nuScenes dataset that the official devkit opens.

Every simulated frame (10 Hz) is a LIDAR_TOP sweep; every ``key_every``-th one (5: 2 Hz, as
nuScenes) is a key-frame sample with its annotations; the simulated detector's boxes of the key
frames go to ``detections/simulated.json`` in the detection results format. The sensor is
mounted as nuScenes' LIDAR_TOP is (x right, y forward: rotated -90 degrees about z, ahead of
and above the ego origin), so that a reader's sensor-to-ego step is exercised.

Scenes take the names of the devkit's ``mini_train`` / ``mini_val`` splits (version
``v1.0-mini``), so that the devkit's own tracking evaluation runs on them: at most 10 scenes,
the ``test`` sequences (see :func:`~ssda_core.sim.world.split_ids`) named as ``mini_val``.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from ssda_core.check import check_seed
from ssda_core.data.boxes import Boxes
from ssda_core.data.nuscenes import RESULTS_META, TABLES, boxes_to_records, yaw_quaternion
from ssda_core.errors import ConfigError
from ssda_core.io import output_folder
from ssda_core.sim.world import DETECTION_SOURCE, SimConfig, SimulatedSequence, split_ids

VERSION = "v1.0-mini"
# The devkit's mini splits (nuscenes.utils.splits): scene names its evaluation looks for.
MINI_TRAIN = ("scene-0061", "scene-0553", "scene-0655", "scene-0757", "scene-0796", "scene-1077", "scene-1094", "scene-1100")
MINI_VAL = ("scene-0103", "scene-0916")
MAX_SCENES = len(MINI_TRAIN) + len(MINI_VAL)

# Simulated class -> nuScenes category (nuScenes counts vans as cars).
SIM_CATEGORY = {"Car": "vehicle.car", "Van": "vehicle.car", "Truck": "vehicle.truck",
                "Pedestrian": "human.pedestrian.adult", "Cyclist": "vehicle.bicycle"}
SIM_DETECTION_NAME = {"Car": "car", "Pedestrian": "pedestrian", "Cyclist": "bicycle"}
CATEGORY_DESCRIPTION = {"vehicle.car": "Vehicle designed primarily for personal use.",
                        "vehicle.truck": "Vehicles primarily designed to haul cargo.",
                        "human.pedestrian.adult": "Adult subcategory.",
                        "vehicle.bicycle": "Human or electric powered 2-wheeled vehicle."}
ATTRIBUTES = {"vehicle.car": "vehicle.moving", "vehicle.truck": "vehicle.moving",
              "human.pedestrian.adult": "pedestrian.moving", "vehicle.bicycle": "cycle.with_rider"}
LIDAR_AHEAD = 0.94  # metres from the ego origin (on the ground) forward to the sensor
SENSOR_ROTATION = yaw_quaternion(-math.pi / 2)
START_US = 1_532_402_927_000_000  # an epoch in 2018, as the real logs; microseconds


def _token(*parts) -> str:
    return hashlib.md5("/".join(str(p) for p in parts).encode()).hexdigest()


def scene_names(n: int) -> list[str]:
    """Names for n scenes: the test sequences get mini_val's, the others mini_train's."""
    if not 1 <= n <= MAX_SCENES:
        raise ConfigError(f"format nuscenes writes at most {MAX_SCENES} scenes (named as the devkit's mini splits, "
                          f"so that its evaluation runs on them), got sequences {n}", field="format", also=("sequences",))
    test = split_ids(n)["test"] if n >= 3 else []
    train_names, val_names = iter(MINI_TRAIN), iter(MINI_VAL)
    return [next(val_names) if i in test else next(train_names) for i in range(n)]


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


def write_nuscenes_dataset(out, sequences: int, config: SimConfig = SimConfig(), seed: int = 0, overwrite: bool = False,
                           on_frame=None, key_every: int = 5):
    """Simulate ``sequences`` scenes and write them in the nuScenes layout under ``out`` (built
    under ``OUT.partial-*``, renamed at the end). The same seed gives byte-identical files.

    Detection scores are the simulated detector's raw scores through a logistic, in (0, 1) as
    the results format expects."""
    if key_every < 1:
        raise ConfigError(f"key_every must be at least 1, got {key_every}")
    names = scene_names(sequences)
    check_seed(seed)
    out = Path(out)
    h = config.lidar.sensor_height
    ego_from_sim = np.eye(4)  # the simulator's sensor frame (x forward) -> the ego frame
    ego_from_sim[:3, 3] = (LIDAR_AHEAD, 0.0, h)
    sim_from_ego = np.linalg.inv(ego_from_sim)
    c = math.cos(-math.pi / 2)
    s = math.sin(-math.pi / 2)
    sensor_from_sim = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])  # R_cs^T: sim axes -> LIDAR_TOP axes
    t: dict[str, list[dict]] = {name: [] for name in TABLES}
    categories = {}
    for name in sorted(set(SIM_CATEGORY.values())):
        categories[name] = _token("category", name)
        t["category"].append({"token": categories[name], "name": name, "description": CATEGORY_DESCRIPTION[name]})
    attributes = {}
    for name in sorted(set(ATTRIBUTES.values())):
        attributes[name] = _token("attribute", name)
        t["attribute"].append({"token": attributes[name], "name": name, "description": ""})
    t["visibility"] = [{"token": str(k), "level": lvl, "description": ""}
                       for k, lvl in ((1, "v0-40"), (2, "v40-60"), (3, "v60-80"), (4, "v80-100"))]
    sensor = _token("sensor", "LIDAR_TOP")
    t["sensor"].append({"token": sensor, "channel": "LIDAR_TOP", "modality": "lidar"})
    map_token = _token("map", seed)
    t["map"].append({"token": map_token, "log_tokens": [], "category": "semantic_prior", "filename": ""})
    detections: dict[str, list[dict]] = {}

    with output_folder(out, overwrite, "simulate") as tmp:
        for folder in ("samples/LIDAR_TOP", "sweeps/LIDAR_TOP", VERSION, "detections"):
            (tmp / folder).mkdir(parents=True)
        for sid, scene_name in enumerate(names):
            seq = SimulatedSequence(config, seed, sid)
            log = _token("log", seed, sid)
            t["log"].append({"token": log, "logfile": f"ssda-sim-{seed}-{sid}", "vehicle": "sim", "date_captured": "2018-07-24",
                             "location": "singapore-onenorth"})
            t["map"][0]["log_tokens"].append(log)
            calib = _token("calibrated_sensor", seed, sid)
            t["calibrated_sensor"].append({"token": calib, "sensor_token": sensor, "translation": [LIDAR_AHEAD, 0.0, h],
                                           "rotation": SENSOR_ROTATION, "camera_intrinsic": []})
            keys = list(range(0, config.frames, key_every))
            sample_tokens = [_token("sample", seed, sid, i) for i in keys]
            scene_token = _token("scene", seed, sid)
            scene_start = START_US + sid * 3_600_000_000
            instances: dict[int, dict] = {}
            last_ann: dict[int, dict] = {}
            prev_sd = ""
            sd_rows = []
            for i in range(config.frames):
                f = seq.simulate(i)
                stamp = scene_start + int(round(f.timestamp * 1e6))
                key = i % key_every == 0
                k = i // key_every
                sample = sample_tokens[k] if key else sample_tokens[min(k + 1, len(keys) - 1)]
                world_from_ego = f.ego_pose @ sim_from_ego
                pose_token = _token("ego_pose", seed, sid, i)
                t["ego_pose"].append({"token": pose_token, "timestamp": stamp,
                                      "rotation": _rotation_quaternion(world_from_ego[:3, :3]),
                                      "translation": [float(v) for v in world_from_ego[:3, 3]]})
                folder = "samples" if key else "sweeps"
                filename = f"{folder}/LIDAR_TOP/{scene_name}__LIDAR_TOP__{stamp}.pcd.bin"
                pts = np.zeros((len(f.points), 5), np.float32)
                pts[:, :3] = f.points[:, :3] @ sensor_from_sim.T.astype(np.float32)
                pts[:, 3] = f.points[:, 3]
                (tmp / filename).write_bytes(pts.tobytes())  # not tofile: a full disk is then ENOSPC
                sd_token = _token("sample_data", seed, sid, i)
                sd_rows.append({"token": sd_token, "sample_token": sample, "ego_pose_token": pose_token,
                                "calibrated_sensor_token": calib, "timestamp": stamp, "fileformat": "pcd",
                                "is_key_frame": key, "height": 0, "width": 0, "filename": filename,
                                "prev": prev_sd, "next": ""})
                if sd_rows[:-1]:
                    sd_rows[-2]["next"] = sd_token
                prev_sd = sd_token
                if key:
                    t["sample"].append({"token": sample, "timestamp": stamp, "prev": sample_tokens[k - 1] if k else "",
                                        "next": sample_tokens[k + 1] if k + 1 < len(keys) else "", "scene_token": scene_token})
                    _annotate(t, f.gt, f.ego_pose, sample, seed, sid, i, instances, last_ann, categories, attributes)
                    dets = f.detections.select(np.isin(f.detections.class_names, list(SIM_DETECTION_NAME)))
                    recs = boxes_to_records(dets.params, f.ego_pose)
                    for r, name, score in zip(recs, dets.class_names, sigmoid(dets.scores)):
                        r.update({"sample_token": sample, "velocity": [0.0, 0.0], "detection_name": SIM_DETECTION_NAME[str(name)],
                                  "detection_score": float(score), "attribute_name": ""})
                    detections[sample] = [{k2: r[k2] for k2 in ("sample_token", "translation", "size", "rotation", "velocity",
                                                                "detection_name", "detection_score", "attribute_name")} for r in recs]
                if on_frame is not None:
                    on_frame()
            t["sample_data"] += sd_rows
            t["instance"] += list(instances.values())
            t["scene"].append({"token": scene_token, "log_token": log, "nbr_samples": len(keys),
                               "first_sample_token": sample_tokens[0], "last_sample_token": sample_tokens[-1],
                               "name": scene_name, "description": f"ssda simulate, seed {seed}, sequence {sid}"})
        for name in TABLES:
            (tmp / VERSION / f"{name}.json").write_text(json.dumps(t[name], indent=0) + "\n")
        (tmp / "detections" / f"{DETECTION_SOURCE}.json").write_text(json.dumps({"meta": RESULTS_META, "results": detections}) + "\n")
        ours = split_ids(sequences)
        splits = {k: [names[i] for i in v] for k, v in ours.items()}
        splits["mini_train"] = [n for n in names if n in MINI_TRAIN]
        splits["mini_val"] = [n for n in names if n in MINI_VAL]
        (tmp / "splits.json").write_text(json.dumps(splits, indent=1) + "\n")
        sim_meta = {"generator": "ssda simulate --format nuscenes", "seed": seed, "sequences": sequences, "frames": config.frames,
                    "key_every": key_every, "actors": config.actors, "classes": list(config.classes), "version": VERSION}
        (tmp / "simulation.json").write_text(json.dumps(sim_meta, indent=1) + "\n")
    return out


def _rotation_quaternion(r: np.ndarray) -> list[float]:
    """[w, x, y, z] of a rotation about z (the simulator's ego only turns about z)."""
    return yaw_quaternion(math.atan2(r[1, 0], r[0, 0]))


def _annotate(t, gt: Boxes, world_from_sim, sample, seed, sid, i, instances, last_ann, categories, attributes) -> None:
    keep = np.isin(gt.class_names, list(SIM_CATEGORY))
    gt = gt.select(keep)
    recs = boxes_to_records(gt.params, world_from_sim)
    for r, tid, name, npts in zip(recs, gt.track_ids, gt.class_names, gt.num_points):
        category = SIM_CATEGORY[str(name)]
        tid = int(tid)
        token = _token("sample_annotation", seed, sid, i, tid)
        inst = instances.get(tid)
        if inst is None:
            inst = instances[tid] = {"token": _token("instance", seed, sid, tid), "category_token": categories[category],
                                     "nbr_annotations": 0, "first_annotation_token": token, "last_annotation_token": token}
        inst["nbr_annotations"] += 1
        inst["last_annotation_token"] = token
        prev = last_ann.get(tid)
        ann = {"token": token, "sample_token": sample, "instance_token": inst["token"], "visibility_token": "4",
               "attribute_tokens": [attributes[ATTRIBUTES[category]]], "translation": r["translation"], "size": r["size"],
               "rotation": r["rotation"], "prev": prev["token"] if prev else "", "next": "",
               "num_lidar_pts": max(int(npts), 0), "num_radar_pts": 0}
        if prev is not None:
            prev["next"] = token
        last_ann[tid] = ann
        t["sample_annotation"].append(ann)
