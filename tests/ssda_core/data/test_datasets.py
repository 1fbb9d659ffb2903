import json

import numpy as np
import pytest

from ssda_core.data.datasets import open_dataset
from ssda_core.data.geometry import points_in_boxes
from ssda_core.errors import ConfigError


def test_all_kitti_labels_parse_with_published_counts(kitti_dataset):
    frames = sum(s.num_frames for s in kitti_dataset.sequences())
    tracks = sum(len(np.unique(s.gt.track_ids)) for s in kitti_dataset.sequences())
    assert len(kitti_dataset.sequence_ids) == 21
    assert frames == 8008 and tracks == 917
    assert kitti_dataset.sequence(19).num_frames == 1059
    assert len(np.unique(kitti_dataset.sequence(20).gt.track_ids)) == 134


def test_pointrcnn_detection_counts(kitti_dataset):
    counts = {}
    for s in kitti_dataset.sequences():
        names, n = np.unique(s.detections("pointrcnn").class_names, return_counts=True)
        for a, b in zip(names, n):
            counts[str(a)] = counts.get(str(a), 0) + int(b)
    assert counts == {"Car": 48553, "Pedestrian": 23462, "Cyclist": 8456}


def test_splits(kitti_dataset):
    assert kitti_dataset.split_ids("val") == (1, 6, 8, 10, 12, 13, 14, 15, 16, 18, 19)
    assert kitti_dataset.split_ids("train") == (0, 2, 3, 4, 5, 7, 9, 11, 17, 20)
    assert kitti_dataset.split_ids("sot-test") == (19, 20)
    assert kitti_dataset.split_ids("3, 5") == (3, 5)
    with pytest.raises(ConfigError, match="unknown split 'nope'"):
        kitti_dataset.split_ids("nope")
    with pytest.raises(ConfigError, match=r"not in the dataset: \[99\]"):
        kitti_dataset.split_ids("1,99")


def test_frames_are_lazy_and_carry_dontcare(kitti_dataset):
    seq = kitti_dataset.sequence(1)
    frame = seq[0]
    assert frame.points is None and frame.timestamp == 0.0
    assert len(frame.dontcare) > 0 and frame.gt is not None
    assert set(frame.detections) == {"pointrcnn"}
    assert np.all(frame.gt.frames == 0) and np.all(frame.detections["pointrcnn"].frames == 0)
    with pytest.raises(IndexError):
        seq[seq.num_frames]


def test_av2_points_in_box_counts_match_annotations(av2_root):
    ds = open_dataset(av2_root)
    seq = ds.sequence(0)
    assert seq.num_frames == 156 and len(np.unique(seq.gt.track_ids)) == 114
    assert len(seq.gt) == 11364
    checked = 0
    for index in sorted(seq.lidar_files):
        frame = seq[index]
        assert len(frame.gt) == 81 and frame.points.shape[1] == 4
        counts = points_in_boxes(frame.points, frame.gt.params).sum(1)
        # Tolerance 0: the annotations count exactly the points inside the closed cuboid.
        assert np.array_equal(counts, frame.gt.num_points)
        checked += len(counts)
    assert checked == 162


def test_kitti_velodyne_frames_load_lazily(tmp_path, kitti_root):
    import shutil

    root = tmp_path / "ds"
    (root / "training/label_02").mkdir(parents=True)
    (root / "training/calib").mkdir(parents=True)
    shutil.copy(kitti_root / "training/label_02/0012.txt", root / "training/label_02/0012.txt")
    shutil.copy(kitti_root / "training/calib/0012.txt", root / "training/calib/0012.txt")
    velo = root / "training/velodyne/0012"
    velo.mkdir(parents=True)
    for i in range(3):
        np.full((5, 4), i, dtype=np.float32).tofile(velo / f"{i:06d}.bin")
    seq = open_dataset(root).sequence(12)
    assert seq.has_points
    assert seq[2].points[0, 0] == 2.0


def test_splits_json_and_bad_splits_json(tmp_path, kitti_root):
    import json
    import shutil

    from ssda_core.errors import DataFormatError

    root = tmp_path / "ds"
    for sub in ("training/label_02", "training/calib"):
        (root / sub).mkdir(parents=True)
        for s in ("0012", "0013"):
            shutil.copy(kitti_root / sub / f"{s}.txt", root / sub / f"{s}.txt")
    (root / "splits.json").write_text(json.dumps({"train": [12], "test": [13]}))
    ds = open_dataset(root)
    assert ds.split_ids("train") == (12,) and ds.split_ids("test") == (13,)
    (root / "splits.json").write_text(json.dumps({"train": [12, 99]}))
    with pytest.raises(DataFormatError, match=r"splits.json: split 'train' names sequences not in the dataset: \[99\]"):
        open_dataset(root).split_ids("train")


def test_kittis_own_splits_only_for_kitti_tracking(tmp_path, kitti_root):
    """Issue 32: a KITTI-layout folder of 22 sequences (a detector's output over other scenes,
    say) got KITTI's val by its numbers (11 of 150 scenes). Now only KITTI tracking's own 21
    sequences 0000-0020 get val / train / sot-test; any other folder has `all` (and what its
    seqmap.val or splits.json names), and asking for val says so in one line."""
    import shutil

    root = tmp_path / "ds"
    for sub in ("training/label_02", "training/calib"):
        (root / sub).mkdir(parents=True)
        for s in range(22):
            shutil.copy(kitti_root / sub / f"{s % 21:04d}.txt", root / sub / f"{s:04d}.txt")
    ds = open_dataset(root)
    assert len(ds.sequence_ids) == 22 and set(ds.splits) == {"all"}
    with pytest.raises(ConfigError, match="unknown split 'val'; known: all"):
        ds.split_ids("val")
    (root / "seqmap.val").write_text("0003 empty 000000 000010\n0021 empty 000000 000010\n")
    ds = open_dataset(root)
    assert ds.split_ids("val") == (3, 21) and len(ds.split_ids("train")) == 20 and "sot-test" not in ds.splits
    (root / "training/label_02/0021.txt").unlink()
    (root / "training/calib/0021.txt").unlink()
    (root / "seqmap.val").unlink()
    assert open_dataset(root).split_ids("val") == (1, 6, 8, 10, 12, 13, 14, 15, 16, 18, 19)  # KITTI tracking itself


def test_oxts_poses_round_trip(tmp_path):
    from ssda_core.data.kitti import pose_to_oxts_row, read_oxts_poses

    poses = []
    for i in range(5):
        yaw = 0.1 * i
        p = np.eye(4)
        p[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
        p[:3, 3] = [3.0 * i, 0.5 * i, 0.0]
        poses.append(p)
    path = tmp_path / "0000.txt"
    path.write_text("".join(pose_to_oxts_row(p) for p in poses))
    back = read_oxts_poses(path)
    assert np.allclose(back, np.array(poses), atol=1e-3)


def test_detection_folders_of_other_classes_are_listed_not_read(tmp_path):
    """A detector's output with more classes than KITTI's (a nuScenes detector's Bus, Truck)
    written in the KITTI layout: `info` and `track` read the known classes' folders and list the
    others, instead of stopping at the first unknown class code."""
    from conftest import run_cli

    from ssda_core.sim.world import SimConfig, write_dataset

    data = write_dataset(tmp_path / "sim", 1, SimConfig(frames=3, actors=6))
    for other in ("Bus", "Truck"):
        (data / "detections" / "simulated" / other).mkdir()
        (data / "detections" / "simulated" / other / "0000.txt").write_text("0,5,0,0,10,10,0.9,3,2.5,10,5,1,20,0,0\n")
    r = run_cli("info", data, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["other_class_folders"] == {"simulated": ["Bus", "Truck"]}
    r = run_cli("info", data)
    assert "also folders of classes ssda does not know (not read): Bus, Truck" in r.stdout
    r = run_cli("track", data, "--detections", "simulated", "--classes", "Car", "--out", tmp_path / "trk")
    assert r.returncode == 0, r.stderr
