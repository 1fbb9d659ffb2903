"""``ssda-viz detect``: the label-free detector as a user runs it, and its bad input."""

import json
import shutil

import numpy as np
import pytest
from conftest import run_cli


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
