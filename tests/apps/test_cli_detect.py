"""``ssda-viz detect``: the label-free detector as a user runs it, and its bad input."""

import json
import os
import shutil
import subprocess

import numpy as np
import pytest
from conftest import SHARED_DATA, cli, cli_in_process, one_line, tree_digest


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("detect") / "world"
    r = cli("simulate", "--out", root, "--sequences", "3", "--frames", "4", "--seed", "3")
    assert r.returncode == 0, r.stderr
    return root


def test_detect_writes_a_source_that_info_and_track_read(world, tmp_path):
    ds = tmp_path / "ds"
    shutil.copytree(world, ds)
    r = cli("detect", ds, "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["frames"] == 12 and summary["sequences"] == 3 and summary["boxes"]["Car"] > 0
    assert set(summary["ms_per_sweep"]) == {"ground", "cluster", "fit"}
    car = (ds / "detections/geometric/Car/0000.txt").read_text().splitlines()
    scores = np.array([float(line.split(",")[6]) for line in car])
    assert len(car) > 0 and np.all((scores > 0) & (scores < 1))
    info = json.loads(cli("info", ds, "--json").stdout)
    assert "geometric" in info["detections"] and info["detections"]["geometric"]["Car"] == summary["boxes"]["Car"]
    t = cli("track", ds, "--detections", "geometric", "--split", "train", "--out", tmp_path / "tracks", "--json")
    assert t.returncode == 0, t.stderr
    assert json.loads(t.stdout)["track_boxes"]["Car"] > 0
    again = cli("detect", ds)
    assert again.returncode == 2 and "exists and is not empty" in again.stderr
    assert cli("detect", ds, "--overwrite").returncode == 0


@pytest.mark.parametrize("damage, says", [
    (lambda p: p.write_bytes(p.read_bytes()[:-6]), "is not a whole number of points of 4 float32"),
    (lambda p: p.write_bytes(np.r_[np.frombuffer(p.read_bytes(), np.float32)[:-4], [np.nan] * 4].astype(np.float32).tobytes()),
     "NaN"),
    (lambda p: p.write_bytes(b""), "empty sweep"),
])
def test_a_bad_sweep_is_one_line_naming_it_and_nothing_is_written(world, tmp_path, damage, says):
    ds = tmp_path / "ds"
    shutil.copytree(world, ds)
    sweep = ds / "training/velodyne/0001/000002.bin"
    damage(sweep)
    r = cli("detect", ds)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(sweep) in lines[0] and says in lines[0], r.stderr
    assert not (ds / "detections/geometric").exists()
    assert not [p for p in (ds / "detections").iterdir() if p.name.startswith("geometric")]


def test_a_dataset_without_sweeps_or_of_another_layout_is_refused(kitti_root, av2_root):
    r = cli("detect", kitti_root, "--out", "/tmp/never-written")
    assert r.returncode == 2 and "no point clouds" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = cli("detect", av2_root)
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
    info = json.loads(cli("info", raw_drive, "--json").stdout)
    assert info["kind"] == "raw" and info["sequences"] == 1 and info["frames"] == 3 and info["has_points"] is True
    assert info["splits"] == {"all": [0]}
    refused = cli("detect", raw_drive)
    assert refused.returncode == 2 and "--out" in refused.stderr and len(refused.stderr.strip().splitlines()) == 1
    out = tmp_path / "ds"
    r = cli("detect", raw_drive, "--out", out, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["boxes"]["Car"] > 0
    sweep = np.fromfile(out / "training/velodyne/0000/000002.bin", np.float32)
    assert np.array_equal(sweep, np.fromfile(sorted((raw_drive / "2011_09_26/velodyne_points").glob("*.bin"))[2], np.float32))
    t = cli("track", out, "--detections", "geometric", "--out", tmp_path / "tracks", "--json")
    assert t.returncode == 0, t.stderr
    assert json.loads(t.stdout)["track_boxes"]["Car"] > 0


def test_pcd_sweeps_are_read_and_mixed_formats_are_refused(raw_drive, tmp_path):
    import open3d as o3d

    folder = tmp_path / "pcd" / "drive"
    folder.mkdir(parents=True)
    for i, p in enumerate(sorted((raw_drive / "2011_09_26/velodyne_points").glob("*.bin"))):
        xyz = np.fromfile(p, np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
        o3d.io.write_point_cloud(str(folder / f"{i:06d}.pcd"), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)))
    r = cli("detect", tmp_path / "pcd", "--out", tmp_path / "from-pcd", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["frames"] == 3
    shutil.copy(sorted((raw_drive / "2011_09_26/velodyne_points").glob("*.bin"))[0], folder / "000009.bin")
    mixed = cli("detect", tmp_path / "pcd", "--out", tmp_path / "mixed")
    assert mixed.returncode == 2 and "mixed sweep formats" in mixed.stderr and str(folder) in mixed.stderr
    assert len(mixed.stderr.strip().splitlines()) == 1 and not (tmp_path / "mixed").exists()


def test_a_bad_raw_sweep_isone_line(raw_drive, tmp_path):
    sweep = sorted((raw_drive / "2011_09_26/velodyne_points").glob("*.bin"))[1]
    sweep.write_bytes(sweep.read_bytes()[:-3])
    r = cli("detect", raw_drive, "--out", tmp_path / "ds")
    assert r.returncode == 2 and str(sweep) in r.stderr and "is not a whole number of points of 4 float32" in r.stderr
    assert not (tmp_path / "ds").exists()


def test_a_raw_folder_s_frame_rate_goes_into_the_dataset_made(raw_drive, tmp_path):
    r = cli("detect", raw_drive, "--out", tmp_path / "ds", "--frame-rate", "5")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "ds" / "dataset.json").read_text())["frame_period_s"] == 0.2
    info = json.loads(cli("info", tmp_path / "ds", "--json").stdout)
    assert info["kind"] == "kitti" and info["frames"] == 3


def test_an_av2_log_and_its_bare_sweeps_become_datasets_every_command_reads(av2_root, tmp_path):
    """The annotated AV2 sample (its two frames with a sweep), and its sensors/lidar folder alone
    with the log's pose table beside it (an AV2 LiDAR log without annotations): raw sweeps."""
    r = cli("detect", av2_root, "--out", tmp_path / "from-log", "--json")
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
    info = json.loads(cli("info", bare, "--json").stdout)
    assert info["kind"] == "raw" and info["sequences"] == 1 and info["frames"] == 2
    r = cli("detect", bare, "--out", tmp_path / "from-sweeps", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["boxes"] == summary["boxes"]
    t = cli("track", tmp_path / "from-sweeps", "--detections", "geometric", "--out", tmp_path / "tracks", "--json")
    assert t.returncode == 0, t.stderr
    # A sweep without the x column: one line naming it, exit 2, nothing written.
    import pyarrow as pa
    from pyarrow import feather

    feather.write_feather(pa.table({"y": [0.0], "z": [0.0], "intensity": [0.0]}), bare / "sensors/lidar/315966265460032000.feather")
    bad = cli("detect", bare, "--out", tmp_path / "bad")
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
    r = cli("detect", tmp_path / "synced", "--out", tmp_path / "ds")
    assert r.returncode == 0, r.stderr
    made = open_dataset(tmp_path / "ds").sequence(0)
    assert np.allclose(made.ego_poses, raw.ego_poses, atol=1e-6)
    # A damaged oxts row: one line naming the file, nothing written.
    (drive / "oxts" / "data" / "0000000001.txt").write_text("49.0 8.4 nan 0 0 0\n")
    bad = cli("detect", tmp_path / "synced", "--out", tmp_path / "bad")
    assert bad.returncode == 2 and "0000000001.txt" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()


# ---------------------------------------------------------------- hostile input (issue 49)

@pytest.mark.parametrize("make", ["fifo", "folder", "dangling link"])
def test_anything_named_as_a_sweep_that_is_no_file_is_refused_unread(raw_drive, tmp_path, make):
    """Skipping it would renumber every later frame: the KITTI layout refuses it, so does a raw folder."""
    folder = raw_drive / "2011_09_26/velodyne_points"
    odd = folder / "0000000000z.bin"  # between the first two sweeps
    {"fifo": os.mkfifo, "folder": os.mkdir, "dangling link": lambda p: p.symlink_to(tmp_path / "nowhere.bin")}[make](odd)
    for args in (("info", raw_drive), ("detect", raw_drive, "--out", tmp_path / "ds")):
        one_line(*cli_in_process(*args)[::2], odd)
    assert not (tmp_path / "ds").exists()


def test_a_folder_reached_twice_through_a_link_is_one_sequence(raw_drive):
    (raw_drive / "2011_09_26" / "again").symlink_to("..")  # a loop: 2011_09_26/again/2011_09_26/velodyne_points ...
    code, out, err = cli_in_process("info", raw_drive, "--json")
    assert code == 0, err
    assert json.loads(out)["sequences"] == 1


def _pcd(path, points: int, said: int | None = None, kind: str = "ascii") -> None:
    """A PCD of ``points`` points whose header says ``said``."""
    said = points if said is None else said
    head = (f"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {said}\nHEIGHT 1\n"
            f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {said}\nDATA {kind}\n").encode()
    xyz = np.random.default_rng(0).uniform(-20, 20, (points, 3)).astype(np.float32)
    body = xyz.tobytes() if kind == "binary" else "".join(f"{x} {y} {z}\n" for x, y, z in xyz).encode()
    path.write_bytes(head + body)


@pytest.mark.parametrize("kind", ["ascii", "binary"])
@pytest.mark.parametrize("points, said, needle", [(300, 900, "says POINTS 900 and the data holds 300"),
                                                  (300, 10, "says POINTS 10 and the data holds 300")])
def test_a_pcd_whose_header_disagrees_with_its_data_is_refused(tmp_path, kind, points, said, needle):
    folder = tmp_path / "pcd" / "drive"
    folder.mkdir(parents=True)
    _pcd(folder / "000000.pcd", 300, kind=kind)
    _pcd(folder / "000001.pcd", points, said, kind=kind)
    code, out, err = cli_in_process("detect", tmp_path / "pcd", "--out", tmp_path / "ds")
    one_line(code, err, folder / "000001.pcd", needle)
    assert not (tmp_path / "ds").exists()
    from ssda_core.data.raw import read_pcd

    assert read_pcd(folder / "000000.pcd").shape == (300, 4)  # the whole one reads as it is


@pytest.mark.parametrize("extra", [1, 3, -1])
def test_a_nuscenes_sweep_that_is_not_whole_points_is_refused(tmp_path, extra):
    """A .pcd.bin of 1001 or 1003 bytes (or one cut short) was read with its last bytes dropped."""
    pytest.importorskip("nuscenes")
    from ssda_core.data import open_dataset
    from ssda_core.sim.nuscenes_format import write_nuscenes_dataset
    from ssda_core.sim.world import SimConfig

    root = write_nuscenes_dataset(tmp_path / "nus", 1, SimConfig(frames=5, actors=3), seed=1)
    scene = open_dataset(root).sequence(0)
    sweep = root / scene.tables.lidar_of_sample[scene.sample_tokens[0]]["filename"]
    data = sweep.read_bytes()
    sweep.write_bytes(data + b"\0" * extra if extra > 0 else data[:extra])
    for args in (("detect", root, "--out", tmp_path / "d.json"), ("sequence", root, "--out", tmp_path / "s.rrd")):
        one_line(*cli_in_process(*args)[::2], sweep.name, "is not a whole number of points of 5 float32")
    assert not (tmp_path / "d.json").exists() and not (tmp_path / "s.rrd").exists()


def test_a_calibration_that_is_no_rotation_is_refused(raw_drive, tmp_path):
    from ssda_core.data.kitti import pose_to_oxts_row

    drive = raw_drive / "2011_09_26"
    (drive / "oxts").mkdir()
    for p in sorted((drive / "velodyne_points").glob("*.bin")):
        (drive / "oxts" / f"{p.stem}.txt").write_text(pose_to_oxts_row(np.eye(4)))
    calib = drive / "calib_imu_to_velo.txt"
    calib.write_text("R: 2 0 0 0 1 0 0 0 1\nT: 0 0 0\n")  # scaled: not a rotation
    one_line(*cli_in_process("detect", raw_drive, "--out", tmp_path / "ds")[::2], f"{calib}:1:", "is not a rotation")
    calib.write_text("R: -1 0 0 0 1 0 0 0 1\nT: 0 0 0\n")  # a mirror: orthonormal, det -1
    one_line(*cli_in_process("detect", raw_drive, "--out", tmp_path / "ds")[::2], calib, "det -1")
    assert not (tmp_path / "ds").exists()


def test_the_frame_rate_detect_takes_is_one_every_reader_takes(raw_drive, tmp_path):
    for rate in ("1e-300", "0", "-5", "2000"):
        one_line(*cli_in_process("detect", raw_drive, "--out", tmp_path / "ds", "--frame-rate", rate)[::2],
                  "--frame-rate must be in (1/3600, 1000]")
    assert not (tmp_path / "ds").exists()
    code, _, err = cli_in_process("detect", raw_drive, "--out", tmp_path / "ds", "--frame-rate", "0.001")
    assert code == 0, err
    code, out, err = cli_in_process("info", tmp_path / "ds", "--json")
    assert code == 0, err


@pytest.mark.parametrize("name", ["splits.json", "dataset.json"])
@pytest.mark.parametrize("make", ["fifo", "folder"])
def test_a_dataset_description_that_is_no_file_is_refused(world, tmp_path, name, make):
    ds = tmp_path / "ds"
    shutil.copytree(world, ds)
    (ds / name).unlink(missing_ok=True)
    (os.mkfifo if make == "fifo" else os.mkdir)(ds / name)
    one_line(*cli_in_process("info", ds)[::2], ds / name)


@pytest.mark.parametrize("out", ["training/velodyne/0005", "training", "detections", "."])
def test_detect_never_writes_into_a_dataset_but_as_a_detection_source(world, tmp_path, out):
    ds = tmp_path / "ds"
    shutil.copytree(world, ds)
    before = tree_digest(ds)
    one_line(*cli_in_process("detect", ds, "--out", ds / out)[::2], "inside a dataset detect writes only DATASET/detections/NAME")
    assert tree_digest(ds) == before
    code, _, err = cli_in_process("detect", ds, "--out", ds / "detections" / "mine")
    assert code == 0, err
    assert (ds / "detections/mine/Car/0000.txt").is_file()


def test_detect_on_nuscenes_writes_only_a_results_json_of_its_own(tmp_path):
    pytest.importorskip("nuscenes")
    from ssda_core.sim.nuscenes_format import write_nuscenes_dataset
    from ssda_core.sim.world import SimConfig

    root = write_nuscenes_dataset(tmp_path / "nus", 2, SimConfig(frames=10, actors=3), seed=1)
    before = tree_digest(root)
    for out, overwrite in (("v1.0-mini/new.json", ()), ("v1.0-mini/sample.json", ("--overwrite",)), ("x.json", ())):
        one_line(*cli_in_process("detect", root, "--out", root / out, *overwrite)[::2], "inside a dataset detect writes only")
    assert tree_digest(root) == before
    # detect for some scenes, then all: a results JSON for some scenes never breaks the others.
    code, _, err = cli_in_process("detect", root, "--split", "0")
    assert code == 0, err
    code, out, err = cli_in_process("info", root, "--json")
    assert code == 0, err
    assert json.loads(out)["detection_sequences"]["geometric"] == 1
    one_line(*cli_in_process("track", root, "--detections", "geometric", "--out", tmp_path / "t")[::2],
              "geometric.json", "holds no sample of scene")
    code, _, err = cli_in_process("detect", root, "--overwrite")
    assert code == 0, err
    code, out, err = cli_in_process("info", root, "--json")
    assert json.loads(out)["detection_sequences"]["geometric"] == 2
    # A JSON detect did not write (a list, say) is never replaced, and never a traceback.
    (root / "detections" / "other.json").write_text("[]\n")
    one_line(*cli_in_process("detect", root, "--out", root / "detections" / "other.json", "--overwrite")[::2],
              "was not written by detect")


def test_an_out_through_a_bind_mount_of_the_input_is_refused(raw_drive, tmp_path):
    """The same folder under another name: compared by device and inode, not by path."""
    alias = tmp_path / "alias"
    alias.mkdir()
    r = subprocess.run(["mount", "--bind", str(raw_drive), str(alias)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot bind-mount here: {r.stderr.strip()}")
    try:
        before = tree_digest(raw_drive)
        one_line(*cli_in_process("detect", raw_drive, "--out", alias / "x")[::2], "is inside an input of this command")
        assert tree_digest(raw_drive) == before and not (raw_drive / "x").exists()
    finally:
        subprocess.run(["umount", "-l", str(alias)], check=False)
