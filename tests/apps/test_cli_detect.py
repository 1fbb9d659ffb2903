"""``ssda-viz detect``: the label-free detector as a user runs it, and its bad input."""

import json
import shutil

import numpy as np
import pytest
from conftest import SHARED_DATA, run_cli


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("detect") / "world"
    r = run_cli("simulate", "--out", root, "--sequences", "3", "--frames", "4", "--seed", "3")
    assert r.returncode == 0, r.stderr
    return root


def test_detect_writes_a_source_that_info_and_track_read(world, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(world, ds)
    r = run_cli("detect", ds, "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["frames"] == 12 and summary["sequences"] == 3 and summary["boxes"]["Car"] > 0
    assert set(summary["ms_per_sweep"]) == {"ground", "cluster", "fit"}
    car = (ds / "detections/geometric/Car/0000.txt").read_text().splitlines()
    scores = np.array([float(line.split(",")[6]) for line in car])
    assert len(car) > 0 and np.all((scores > 0) & (scores < 1))
    info = json.loads(run_cli("info", ds, "--json").stdout)
    assert "geometric" in info["detections"] and info["detections"]["geometric"]["Car"] == summary["boxes"]["Car"]
    t = run_cli("track", ds, "--detections", "geometric", "--split", "train", "--out", tmp_path / "tracks", "--json")
    assert t.returncode == 0, t.stderr
    assert json.loads(t.stdout)["track_boxes"]["Car"] > 0
    again = run_cli("detect", ds)
    assert again.returncode == 2 and "exists and is not empty" in again.stderr
    assert run_cli("detect", ds, "--overwrite").returncode == 0


@pytest.mark.parametrize("damage, says", [
    (lambda p: p.write_bytes(p.read_bytes()[:-6]), "not a multiple of 16"),
    (lambda p: p.write_bytes(np.r_[np.frombuffer(p.read_bytes(), np.float32)[:-4], [np.nan] * 4].astype(np.float32).tobytes()),
     "NaN"),
    (lambda p: p.write_bytes(b""), "empty sweep"),
])
def test_a_bad_sweep_is_one_line_naming_it_and_nothing_is_written(world, tmp_path, damage, says):
    ds = tmp_path / "ds"
    shutil.copytree(world, ds)
    sweep = ds / "training/velodyne/0001/000002.bin"
    damage(sweep)
    r = run_cli("detect", ds)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(sweep) in lines[0] and says in lines[0], r.stderr
    assert not (ds / "detections/geometric").exists()
    assert not [p for p in (ds / "detections").iterdir() if p.name.startswith("geometric")]


def test_a_dataset_without_sweeps_or_of_another_layout_is_refused(kitti_root, av2_root):
    r = run_cli("detect", kitti_root, "--out", "/tmp/never-written")
    assert r.returncode == 2 and "no point clouds" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = run_cli("detect", av2_root)
    assert r.returncode == 2 and "--out" in r.stderr and "AV2 log" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.fixture
def raw_drive(tmp_path):
    """Three real KITTI raw sweeps (no labels) in a drive folder of their own."""
    source = SHARED_DATA / "kitti-raw-unlabeled" / "2011_09_26" / "velodyne_points"
    if not source.is_dir():
        pytest.skip(f"shared KITTI raw sweeps not found at {source}")
    folder = tmp_path / "raw" / "2011_09_26" / "velodyne_points"
    folder.mkdir(parents=True)
    for p in sorted(source.glob("*.bin"))[:3]:
        shutil.copy(p, folder / p.name)
    return tmp_path / "raw"


def test_raw_sweeps_are_a_dataset_that_detect_turns_into_one_every_command_reads(raw_drive, tmp_path):
    info = json.loads(run_cli("info", raw_drive, "--json").stdout)
    assert info["kind"] == "raw" and info["sequences"] == 1 and info["frames"] == 3 and info["has_points"] is True
    assert info["splits"] == {"all": [0]}
    refused = run_cli("detect", raw_drive)
    assert refused.returncode == 2 and "--out" in refused.stderr and len(refused.stderr.strip().splitlines()) == 1
    out = tmp_path / "ds"
    r = run_cli("detect", raw_drive, "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["boxes"]["Car"] > 0
    sweep = np.fromfile(out / "training/velodyne/0000/000002.bin", np.float32)
    assert np.array_equal(sweep, np.fromfile(sorted((raw_drive / "2011_09_26/velodyne_points").glob("*.bin"))[2], np.float32))
    t = run_cli("track", out, "--detections", "geometric", "--out", tmp_path / "tracks", "--json")
    assert t.returncode == 0, t.stderr
    assert json.loads(t.stdout)["track_boxes"]["Car"] > 0


def test_pcd_sweeps_are_read_and_mixed_formats_are_refused(raw_drive, tmp_path):
    import open3d as o3d

    folder = tmp_path / "pcd" / "drive"
    folder.mkdir(parents=True)
    for i, p in enumerate(sorted((raw_drive / "2011_09_26/velodyne_points").glob("*.bin"))):
        xyz = np.fromfile(p, np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
        o3d.io.write_point_cloud(str(folder / f"{i:06d}.pcd"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)))
    r = run_cli("detect", tmp_path / "pcd", "--out", tmp_path / "from-pcd", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["frames"] == 3
    shutil.copy(sorted((raw_drive / "2011_09_26/velodyne_points").glob("*.bin"))[0], folder / "000009.bin")
    mixed = run_cli("detect", tmp_path / "pcd", "--out", tmp_path / "mixed")
    assert mixed.returncode == 2 and "mixed sweep formats" in mixed.stderr and str(folder) in mixed.stderr
    assert len(mixed.stderr.strip().splitlines()) == 1 and not (tmp_path / "mixed").exists()


def test_a_bad_raw_sweep_is_one_line(raw_drive, tmp_path):
    sweep = sorted((raw_drive / "2011_09_26/velodyne_points").glob("*.bin"))[1]
    sweep.write_bytes(sweep.read_bytes()[:-3])
    r = run_cli("detect", raw_drive, "--out", tmp_path / "ds")
    assert r.returncode == 2 and str(sweep) in r.stderr and "not a multiple of 16" in r.stderr
    assert not (tmp_path / "ds").exists()


def test_a_raw_folder_s_frame_rate_goes_into_the_dataset_made(raw_drive, tmp_path):
    r = run_cli("detect", raw_drive, "--out", tmp_path / "ds", "--frame-rate", "5")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "ds" / "dataset.json").read_text())["frame_period_s"] == 0.2
    info = json.loads(run_cli("info", tmp_path / "ds", "--json").stdout)
    assert info["kind"] == "kitti" and info["frames"] == 3


def test_an_av2_log_and_its_bare_sweeps_become_datasets_every_command_reads(av2_root, tmp_path):
    """The annotated AV2 sample (its two frames with a sweep), and its sensors/lidar folder alone
    with the log's pose table beside it (an AV2 LiDAR log without annotations): raw sweeps."""
    r = run_cli("detect", av2_root, "--out", tmp_path / "from-log", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["frames"] == 2 and summary["boxes"]["Car"] > 0
    made = json.loads((tmp_path / "from-log" / "dataset.json").read_text())
    assert abs(made["frame_period_s"] - 0.1) < 0.01  # AV2's 10 Hz, from the sweeps' timestamps
    from ssda_core.data.av2 import read_av2_lidar

    first = sorted((av2_root / "sensors" / "lidar").glob("*.feather"))[0]
    assert np.array_equal(np.fromfile(tmp_path / "from-log/training/velodyne/0000/000000.bin", np.float32).reshape(-1, 4),
                          read_av2_lidar(first))
    bare = tmp_path / "bare-log"
    shutil.copytree(av2_root / "sensors", bare / "sensors")
    shutil.copy(av2_root / "city_SE3_egovehicle.feather", bare)  # a table, not a sweep: not read as one
    info = json.loads(run_cli("info", bare, "--json").stdout)
    assert info["kind"] == "raw" and info["sequences"] == 1 and info["frames"] == 2
    r = run_cli("detect", bare, "--out", tmp_path / "from-sweeps", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["boxes"] == summary["boxes"]
    t = run_cli("track", tmp_path / "from-sweeps", "--detections", "geometric", "--out", tmp_path / "tracks", "--json")
    assert t.returncode == 0, t.stderr
    # A sweep without the x column: one line naming it, exit 2, nothing written.
    import pyarrow as pa
    from pyarrow import feather

    feather.write_feather(pa.table({"y": [0.0], "z": [0.0], "intensity": [0.0]}), bare / "sensors/lidar/315966265460032000.feather")
    bad = run_cli("detect", bare, "--out", tmp_path / "bad")
    assert bad.returncode == 2 and "missing columns: x" in bad.stderr and "315966265460032000" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad").exists()


def test_a_raw_drive_s_oxts_poses_go_into_the_dataset_made(raw_drive, tmp_path):
    """The synced KITTI raw layout: DRIVE/velodyne_points/data, DRIVE/oxts/data (one row a sweep)
    and the date folder's calib_imu_to_velo.txt; the poses come back from the dataset detect makes."""
    from ssda_core.data import open_dataset
    from ssda_core.data.kitti import pose_to_oxts_row

    date = tmp_path / "synced" / "2011_09_26"
    drive = date / "2011_09_26_drive_0001_sync"
    shutil.copytree(raw_drive / "2011_09_26" / "velodyne_points", drive / "velodyne_points" / "data")
    (drive / "oxts" / "data").mkdir(parents=True)
    moved = [0.0, 1.2, 2.5]  # metres along the IMU's x, turning 0.05 rad a sweep
    for i, (p, x) in enumerate(zip(sorted((drive / "velodyne_points" / "data").glob("*.bin")), moved)):
        pose = np.eye(4)
        c, s = np.cos(0.05 * i), np.sin(0.05 * i)
        pose[:2, :2], pose[0, 3] = [[c, -s], [s, c]], x
        (drive / "oxts" / "data" / f"{p.stem}.txt").write_text(pose_to_oxts_row(pose))
    (date / "calib_imu_to_velo.txt").write_text("calib_time: 25-Dec-2026\nR: 1 0 0 0 1 0 0 0 1\nT: -0.81 0.32 -0.80\n")
    raw = open_dataset(tmp_path / "synced").sequence(0)
    assert raw.ego_poses is not None and raw[2].ego_pose is not None
    # The LiDAR moved as the IMU did (no rotation between them): 2.5 m along x, 0.1 rad of yaw.
    relative = np.linalg.inv(raw.ego_poses[0]) @ raw.ego_poses[2]
    assert np.isclose(np.arctan2(relative[1, 0], relative[0, 0]), 0.1, atol=1e-6)
    r = run_cli("detect", tmp_path / "synced", "--out", tmp_path / "ds")
    assert r.returncode == 0, r.stderr
    made = open_dataset(tmp_path / "ds").sequence(0)
    assert np.allclose(made.ego_poses, raw.ego_poses, atol=1e-6)
    # A damaged oxts row: one line naming the file, nothing written.
    (drive / "oxts" / "data" / "0000000001.txt").write_text("49.0 8.4 nan 0 0 0\n")
    bad = run_cli("detect", tmp_path / "synced", "--out", tmp_path / "bad")
    assert bad.returncode == 2 and "0000000001.txt" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()
