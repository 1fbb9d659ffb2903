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


def test_a_kitti_layout_folder_tracks_every_class_it_has_over_split_all(tmp_path):
    """Issue 32: a detector's output with 7 classes (a nuScenes detector's, in the KITTI layout,
    no seqmap or splits.json): every class folder is a class, all 7 are tracked over split
    `all` (the only split: another is refused in one line), a class outside KITTI's three takes
    its size group's settings, and `info` and `track` say which each got. KITTI tracking itself
    keeps its three and lists the other folders."""
    from conftest import cli

    from ssda_core.data import open_dataset
    from ssda_core.sim.world import SimConfig, write_dataset

    data = write_dataset(tmp_path / "sim", 1, SimConfig(frames=8, actors=12))
    (data / "splits.json").unlink()
    det = data / "detections" / "simulated"
    for other, like in (("Bus", "Car"), ("Truck", "Car"), ("Trailer", "Car"), ("Motorcycle", "Cyclist")):
        (det / other).mkdir()
        rows = (det / like / "0000.txt").read_text().splitlines() or ["0,2,0,0,10,10,0.9,1.5,1.6,3.9,5,1,20,0,0"]
        # No class code of their own in the 15-column format: the folder names the class.
        (det / other / "0000.txt").write_text("".join(r.split(",", 2)[0] + ",0," + r.split(",", 2)[2] + "\n" for r in rows))
    ds = open_dataset(data)
    assert ds.classes == ("Car", "Pedestrian", "Cyclist", "Bus", "Motorcycle", "Trailer", "Truck")
    assert list(ds.splits) == ["all"] and ds.other_class_folders() == {}
    r = cli("info", data, "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert set(info["detections"]["simulated"]) == set(ds.classes)
    assert info["tracker_settings"] == {"Car": "its own", "Pedestrian": "its own", "Cyclist": "its own",
                                        "Bus": "Car's (truck-like: no truck-like fit shipped)", "Motorcycle": "Cyclist's (two-wheeler)",
                                        "Trailer": "Car's (truck-like: no truck-like fit shipped)",
                                        "Truck": "Car's (truck-like: no truck-like fit shipped)"}
    r = cli("track", data, "--detections", "simulated", "--out", tmp_path / "trk", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out["track_boxes"]) == set(ds.classes) and out["tracker_settings"] == info["tracker_settings"]
    assert out["track_boxes"]["Truck"] == out["track_boxes"]["Car"] > 0  # the same boxes, the same settings
    assert all((tmp_path / "trk" / c / "0000.txt").is_file() for c in ds.classes)
    r = cli("track", data, "--detections", "simulated", "--split", "val", "--out", tmp_path / "t2")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "unknown split 'val'" in r.stderr, r.stderr
    # Its frame rate given (a detector's 2 Hz output): the tracker steps 0.5 s, five steps' noise.
    assert out["frame_period_s"] == 0.1
    r = cli("track", data, "--detections", "simulated", "--classes", "Car", "--frame-rate", "2", "--out", tmp_path / "t3", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["frame_period_s"] == 0.5, r.stderr
    assert (tmp_path / "t3" / "Car" / "0000.txt").read_text() != (tmp_path / "trk" / "Car" / "0000.txt").read_text()
    r = cli("track", data, "--detections", "simulated", "--frame-rate", "0", "--out", tmp_path / "t4")
    assert r.returncode == 2 and r.stderr.startswith("error: --frame-rate must be in (1/3600, 1000]"), r.stderr


def test_kitti_tracking_itself_keeps_its_three_classes(kitti_root):
    from ssda_core.data import open_dataset

    ds = open_dataset(kitti_root)
    assert ds.classes == ("Car", "Pedestrian", "Cyclist") and ds.frame_period == 0.1


@pytest.mark.parametrize("scale", [3.0, 1e300])
def test_av2_headings_do_not_depend_on_the_quaternions_length(av2_root, tmp_path, scale):
    """A file's quaternions scaled (unnormalised, or near float64's end) give the same boxes; one
    of all zeros is no rotation: one error naming the row."""
    import shutil

    import pyarrow as pa
    from pyarrow import feather

    from ssda_core.errors import DataFormatError

    root = tmp_path / "log"
    shutil.copytree(av2_root, root)
    table = feather.read_table(av2_root / "annotations.feather")

    def rewrite(q):
        t = table
        for name, values in q.items():
            t = t.set_column(t.column_names.index(name), name, pa.array(values))
        (root / "annotations.feather").chmod(0o644)
        feather.write_feather(t, root / "annotations.feather")

    q = {c: table.column(c).to_numpy() for c in ("qw", "qx", "qy", "qz")}
    rewrite({c: v * scale for c, v in q.items()})
    expected = open_dataset(av2_root).sequence(0).gt.params
    assert np.allclose(open_dataset(root).sequence(0).gt.params, expected, atol=1e-9)
    rewrite({c: np.where(np.arange(len(v)) == 7, 0.0, v) for c, v in q.items()})
    with pytest.raises(DataFormatError, match=r"annotations.feather: row 7: quaternion \(0, 0, 0, 0\) is no rotation"):
        open_dataset(root).sequence(0)
