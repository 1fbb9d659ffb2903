"""The nuScenes layout: the simulated world written by simulate --format nuscenes, read back by
ssda's reader (on the devkit, installed beside numpy 2 without its pins) and by the devkit in its
own pinned environment (numpy 1), which must agree; the devkit's own tests of the parts the reader
uses pass under ssda's interpreter."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from ssda_core.data.datasets import open_dataset
from ssda_core.data.nuscenes import NUSCENES_CLASSES, NuScenesDataset, tracking_results
from ssda_core.errors import SsdaError
from ssda_core.sim.nuscenes_format import LIDAR_AHEAD, write_nuscenes_dataset
from ssda_core.sim.world import LidarConfig, SimConfig, SimulatedSequence

CONFIG = SimConfig(frames=15, actors=14, lidar=LidarConfig(beams=16, azimuth_steps=512))
SEED = 3


@pytest.fixture(scope="session")
def nuscenes_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("nuscenes") / "sim"
    write_nuscenes_dataset(root, 3, CONFIG, SEED)
    return root


def devkit(script: str, *args) -> dict:
    """Run ``script`` in the devkit's own environment; its stdout is JSON."""
    from ssda_core.evaluation.nuscenes_eval import DEVKIT_ENV, run_devkit

    try:
        proc = run_devkit(["-c", script, *map(str, args)], timeout=300)
    except SsdaError:
        pytest.skip(f"the nuScenes devkit's environment is missing ({DEVKIT_ENV}): make setup creates it")
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def test_reads_back_what_the_simulator_wrote(nuscenes_root):
    ds = open_dataset(nuscenes_root)
    assert isinstance(ds, NuScenesDataset) and ds.version == "v1.0-mini" and ds.classes == NUSCENES_CLASSES
    assert [s.name for s in ds.sequences()] == ["scene-0061", "scene-0553", "scene-0103"]  # the test scene: mini_val's
    assert ds.splits["mini_val"] == ds.splits["test"] == (2,)
    scene = ds.sequence("scene-0553")
    assert scene.sequence_id == 1 and len(scene) == 3  # key frames 0, 5, 10 of 15 (2 Hz)
    assert np.allclose(scene.timestamps, [0.0, 0.5, 1.0])
    sim = SimulatedSequence(CONFIG, SEED, 1)
    shift = np.array([LIDAR_AHEAD, 0.0, CONFIG.lidar.sensor_height, 0, 0, 0, 0])  # sensor frame -> ego frame
    names = {"Car": "car", "Van": "car", "Truck": "truck", "Pedestrian": "pedestrian", "Cyclist": "bicycle"}
    total = 0
    for k, i in enumerate((0, 5, 10)):
        want, frame = sim.simulate(i), scene[k]
        got = frame.gt
        assert list(got.class_names) == [names[c] for c in want.gt.class_names]
        d = got.params - (want.gt.params + shift)
        d[:, 3] = (d[:, 3] + math.pi) % (2 * math.pi) - math.pi
        assert np.abs(d).max(initial=0) < 1e-6
        assert np.array_equal(got.num_points, want.gt.num_points)
        pts = frame.points
        assert pts.shape == want.points.shape and np.abs(pts[:, :3] - (want.points[:, :3] + shift[:3])).max() < 1e-4
        dets = frame.detections["simulated"]
        assert len(dets) == len(want.detections)
        assert np.all((dets.scores > 0) & (dets.scores < 1))  # the raw scores through a logistic
        total += len(got)
    assert total > 10
    # Track ids follow instances across key frames.
    assert len(np.unique(scene.gt.track_ids)) < len(scene.gt)


def test_the_devkits_own_tests_pass_beside_numpy_2(nuscenes_root, tmp_path):
    """The devkit's tests of what the reader uses (``NuScenes`` opening a folder, here this one;
    boxes, quaternions, geometry, map masks) under ssda's interpreter and numpy 2. One,
    test_load_pointclouds, needs the real v1.0-mini's sample tokens and is left out."""
    import nuscenes

    assert int(np.__version__.split(".")[0]) >= 2 and nuscenes.__file__.startswith(sys.prefix)
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-rA", "--pyargs", "nuscenes.tests.test_nuscenes",
         "nuscenes.utils.tests", "-k", "not test_load_pointclouds"],
        cwd=tmp_path, env={**os.environ, "NUSCENES": str(nuscenes_root), "PYTEST_ADDOPTS": ""},
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:]
    passed = [ln for ln in proc.stdout.splitlines() if ln.startswith("PASSED")]
    assert len(passed) >= 7 and any("TestNuScenes::test_load" in ln for ln in passed), proc.stdout[-3000:]


def test_the_devkit_opens_it_and_agrees_on_every_box(nuscenes_root):
    """Every annotation, in the ego frame of its key frame's LIDAR_TOP sweep, by the devkit's own
    Box and transforms in its pinned environment (numpy 1); and one sweep's points through its
    calibrated sensor: the devkit beside numpy 2, which the reader runs on, gives the same."""
    script = """
import json, sys
import numpy as np
from nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from pyquaternion import Quaternion
nusc = NuScenes(version="v1.0-mini", dataroot=sys.argv[1], verbose=False)
boxes = {}
for ann in nusc.sample_annotation:
    sample = nusc.get("sample", ann["sample_token"])
    sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    pose = nusc.get("ego_pose", sd["ego_pose_token"])
    box = nusc.get_box(ann["token"])
    box.translate(-np.array(pose["translation"]))
    box.rotate(Quaternion(pose["rotation"]).inverse)
    w, l, h = box.wlh
    boxes.setdefault(ann["sample_token"], []).append([*box.center, box.orientation.yaw_pitch_roll[0], l, w, h])
sample = nusc.sample[1]
sd = nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
pc = LidarPointCloud.from_file(nusc.get_sample_data_path(sd["token"]))
cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
pc.rotate(Quaternion(cs["rotation"]).rotation_matrix)
pc.translate(np.array(cs["translation"]))
print(json.dumps({"boxes": boxes, "sample": sample["token"], "points": pc.points[:3, :50].T.tolist(),
                  "n_points": pc.points.shape[1], "samples": len(nusc.sample)}))
"""
    out = devkit(script, nuscenes_root)
    ds = NuScenesDataset(nuscenes_root)
    checked = 0
    for scene in ds.sequences():
        for k, token in enumerate(scene.sample_tokens):
            ours = scene.gt.select(scene.gt.frames == k).params
            theirs = np.array(out["boxes"].get(token, []), dtype=float).reshape(-1, 7)
            assert ours.shape == theirs.shape
            d = ours - theirs
            d[:, 3] = (d[:, 3] + math.pi) % (2 * math.pi) - math.pi
            assert np.abs(d).max(initial=0) < 1e-6
            checked += len(ours)
            if token == out["sample"]:
                pts = scene[k].points
                assert len(pts) == out["n_points"]
                assert np.abs(pts[:50, :3] - np.array(out["points"])).max() < 1e-4
    assert checked == sum(len(v) for v in out["boxes"].values()) > 10
    assert out["samples"] == sum(len(s) for s in ds.sequences())


def test_sweeps_aggregate_as_the_devkits_multisweep(nuscenes_root):
    """Seven sweeps asked back from a scene's second key frame (frame 5): the six there are, the
    first key frame's among them, in its ego frame with their time lags, as the devkit's
    LidarPointCloud.from_file_multisweep gives them from the same files."""
    script = """
import json, sys
import numpy as np
from nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from pyquaternion import Quaternion
nusc = NuScenes(version="v1.0-mini", dataroot=sys.argv[1], verbose=False)
scene = nusc.scene[1]
sample = nusc.get("sample", nusc.get("sample", scene["first_sample_token"])["next"])
pc, times = LidarPointCloud.from_file_multisweep(nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps=7)
cs = nusc.get("calibrated_sensor", nusc.get("sample_data", sample["data"]["LIDAR_TOP"])["calibrated_sensor_token"])
pc.rotate(Quaternion(cs["rotation"]).rotation_matrix)
pc.translate(np.array(cs["translation"]))
pick = np.linspace(0, pc.points.shape[1] - 1, 200).astype(int)
print(json.dumps({"n": pc.points.shape[1], "xyz": pc.points[:3, pick].T.tolist(), "lags": times[0, pick].tolist(),
                  "pick": pick.tolist()}))
"""
    out = devkit(script, nuscenes_root)
    scene = NuScenesDataset(nuscenes_root, sweeps=7).sequence(1)
    pts, lags = scene.sweep_points(1)
    assert len(pts) == out["n"] and np.allclose(np.unique(lags), [0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert np.abs(pts[out["pick"], :3] - np.array(out["xyz"])).max() < 1e-3
    assert np.allclose(lags[out["pick"]], out["lags"])
    assert np.array_equal(scene[1].points, pts)  # a frame's points are the aggregate


def test_sweeps_travel_with_the_dataset_to_a_task_and_fit_only_nuscenes(nuscenes_root, kitti_root):
    from ssda_core.engine import Engine, sequence_jobs

    ds = open_dataset(nuscenes_root, sweeps=3)
    assert ds.sweeps == 3
    refs = sequence_jobs(ds, None, Engine("ray", 2))  # what a Ray task gets: it opens the scene again
    assert [r.sweeps for r in refs] == [3, 3, 3]
    again = refs[1].open()
    assert again.dataset.sweeps == 3 and np.array_equal(again[1].points, ds.sequence(1)[1].points)
    assert len(ds.sequence(1)[1].points) > len(open_dataset(nuscenes_root).sequence(1)[1].points)
    with pytest.raises(SsdaError, match="not a nuScenes dataset, and its frames are one sweep each"):
        open_dataset(kitti_root, sweeps=2)


def test_the_devkit_tracking_evaluation_scores_the_truth_one(nuscenes_root, tmp_path):
    from ssda_core.data.boxes import Boxes
    from ssda_core.evaluation.nuscenes_eval import evaluate_nuscenes_tracking, summary_table

    ds = NuScenesDataset(nuscenes_root)
    scenes = ds.sequences("mini_val")
    tracks = {}
    for s in scenes:
        g = s.gt.select(s.gt.num_points > 0)  # the devkit drops truth with no LiDAR point (not the tracks)
        tracks[s.name] = Boxes(g.params, g.class_names, scores=np.ones(len(g)), track_ids=g.track_ids, frames=g.frames)
    path = tmp_path / "truth.json"
    results = tracking_results(scenes, tracks)
    path.write_text(json.dumps(results))
    # Velocities by differences of a track's centres: a moving truth object's speed.
    speeds = [np.hypot(*b["velocity"]) for boxes in results["results"].values() for b in boxes]
    assert all(np.isfinite(speeds)) and max(speeds) > 1.0
    try:
        table = summary_table(evaluate_nuscenes_tracking(ds, path, "mini_val"))
    except SsdaError as e:
        if "environment is missing" in str(e):
            pytest.skip(str(e))
        raise
    assert table["overall"]["amota"] == pytest.approx(1.0) and table["overall"]["ids"] == 0
    assert table["car"]["amota"] == pytest.approx(1.0) and table["car"]["fn"] == 0
    # A key frame of the split with no entry is refused in one line naming it.
    data = json.loads(path.read_text())
    data["results"].pop(scenes[0].sample_tokens[1])
    path.write_text(json.dumps(data))
    with pytest.raises(SsdaError, match=rf"no entry for sample '{scenes[0].sample_tokens[1]}' \(scene scene-0103, in mini_val\)"):
        evaluate_nuscenes_tracking(ds, path, "mini_val")


def _broken(nuscenes_root, tmp_path):
    root = tmp_path / "broken"
    shutil.copytree(nuscenes_root / "v1.0-mini", root / "v1.0-mini")
    (root / "detections").mkdir()
    shutil.copy(nuscenes_root / "detections" / "simulated.json", root / "detections")
    return root


def test_bad_input_names_the_file_and_the_token(nuscenes_root, tmp_path):
    root = _broken(nuscenes_root, tmp_path)
    (root / "v1.0-mini" / "visibility.json").unlink()
    with pytest.raises(SsdaError, match=r"visibility\.json: nuScenes table not found"):
        NuScenesDataset(root)

    root = _broken(nuscenes_root, tmp_path / "q")
    path = root / "v1.0-mini" / "sample_annotation.json"
    anns = json.loads(path.read_text())
    anns[3]["rotation"] = [0.9, 0.0, 0.0, 0.1]
    path.write_text(json.dumps(anns))
    with pytest.raises(SsdaError, match=rf"sample_annotation\.json: {anns[3]['token']}: rotation quaternion is not unit"):
        [s.gt for s in NuScenesDataset(root).sequences()]

    # A record the devkit's NuScenes cannot index (it checks nothing): ssda finds and names it.
    root = _broken(nuscenes_root, tmp_path / "i")
    path = root / "v1.0-mini" / "sample_annotation.json"
    anns = json.loads(path.read_text())
    anns[5]["instance_token"] = "nowhere"
    path.write_text(json.dumps(anns))
    with pytest.raises(SsdaError, match=rf"sample_annotation\.json: {anns[5]['token']}: instance_token 'nowhere' names no instance record"):
        NuScenesDataset(root)

    # A sweep cut short, read by the devkit's multisweep: the file is named.
    root = tmp_path / "s"
    shutil.copytree(nuscenes_root, root)
    scene = NuScenesDataset(root, sweeps=3).sequence(0)
    sweep = root / scene.tables.lidar_of_sample[scene.sample_tokens[1]]["filename"]
    sweep.write_bytes(sweep.read_bytes()[:-8])
    with pytest.raises(SsdaError, match=rf"{sweep.name}: 146712 bytes is not a whole number of points of 5 float32"):
        scene.sweep_points(1)

    root = _broken(nuscenes_root, tmp_path / "r")
    det = root / "detections" / "simulated.json"
    data = json.loads(det.read_text())
    ds = NuScenesDataset(root)
    token = ds.sequence(1).sample_tokens[2]
    data["results"].pop(token)
    det.write_text(json.dumps(data))
    with pytest.raises(SsdaError, match=rf"simulated\.json: results has no entry for sample '{token}'"):
        NuScenesDataset(root).sequence(1).detections("simulated")
