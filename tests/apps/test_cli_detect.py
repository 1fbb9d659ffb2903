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
    r = run_cli("detect", av2_root, "--out", "/tmp/never-written")
    assert r.returncode == 2 and "not supported yet" in r.stderr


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
