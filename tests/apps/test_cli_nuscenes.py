"""The commands on a nuScenes-format dataset: the simulated world written by simulate --format
nuscenes, tracked, scored by the devkit's own evaluation, recorded, reported, pseudo-labelled, and
an embedding trained on it and scored by single-object association."""

import json

import pytest
from conftest import cli, run_cli


def _devkit_or_skip():
    from ssda_core.errors import SsdaError
    from ssda_core.evaluation.nuscenes_eval import devkit_python

    try:
        devkit_python()
    except SsdaError as e:
        pytest.skip(str(e))


@pytest.mark.slow
def test_simulate_track_and_score_with_the_devkit(tmp_path):
    _devkit_or_skip()
    sim = tmp_path / "sim"
    r = cli("simulate", "--format", "nuscenes", "--out", sim, "--sequences", 3, "--frames", 30, "--actors", 12, "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(cli("info", sim, "--json").stdout)
    assert info["kind"] == "nuscenes" and info["frames"] == 18  # 6 key frames (2 Hz) of 30 sweeps, 3 scenes
    assert set(info["classes"]) <= {"car", "truck", "pedestrian", "bicycle"} and "car" in info["classes"]
    assert info["splits"]["mini_val"] == [2]

    r = cli("fit-covariance", sim, "--detections", "simulated", "--split", "mini_train", "--out", tmp_path / "cov.json")
    assert r.returncode == 0, r.stderr
    fitted = json.loads((tmp_path / "cov.json").read_text())
    assert fitted["source"]["frame_period_s"] == pytest.approx(0.5)
    assert set(fitted["classes"]) == {"car", "truck", "bus", "trailer", "motorcycle", "bicycle", "pedestrian"}

    out = tmp_path / "tracks"
    r = cli("track", sim, "--detections", "simulated", "--out", out, "--covariance", tmp_path / "cov.json", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["track_boxes"]["car"] > 0
    results = json.loads((out / "tracking_results.json").read_text())
    assert len(results["results"]) == 18 and results["meta"]["use_lidar"] is True
    box = next(b for boxes in results["results"].values() for b in boxes)
    assert set(box) == {"sample_token", "translation", "size", "rotation", "velocity", "tracking_id", "tracking_name", "tracking_score"}

    r = cli("eval", "mot", sim, "--results", out, "--split", "mini_val", "--json")
    assert r.returncode == 0, r.stderr
    table = json.loads(r.stdout)
    assert 0.0 <= table["car"]["amota"] <= 1.0 and table["car"]["gt"] > 0
    assert table["bus"]["amota"] is None  # no bus in the split: the devkit's NaN, said as null
    assert "AMOTA" in cli("eval", "mot", sim, "--results", out / "tracking_results.json", "--split", "mini_val").stdout

    # The debugger and the embedding pipeline take the same folder.
    r = cli("sequence", sim, "--seq", "scene-0103", "--out", tmp_path / "s.rrd")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "s.rrd").stat().st_size > 0
    r = cli("pseudo-label", sim, "--detections", "simulated", "--split", "mini_train", "--out", tmp_path / "pl", "--json")
    assert r.returncode == 0, r.stderr
    r = cli("pseudo-label", sim, "--detections", "simulated", "--split", "mini_train", "--out", tmp_path / "pl3", "--sweeps", 3)
    assert r.returncode == 0, r.stderr
    from ssda_core.embedding.pseudo_labels import load_pseudo_labels

    (one, one_shards), (three, three_shards) = load_pseudo_labels(tmp_path / "pl"), load_pseudo_labels(tmp_path / "pl3")
    assert one["sweeps"] == 1 and three["sweeps"] == 3
    assert sum(s["n_raw"].sum() for s in three_shards) > 1.5 * sum(s["n_raw"].sum() for s in one_shards)  # 3 sweeps' points in each box
    r = cli("train", tmp_path / "pl", "--out", tmp_path / "m.pt", "--epochs", 1, "--batch-size", 8, "--batches-per-epoch", 2)
    assert r.returncode == 0, r.stderr
    r = cli("eval", "sot", sim, "--checkpoint", tmp_path / "m.pt", "--split", "mini_val", "--json")
    assert r.returncode == 0, r.stderr
    sot = json.loads(r.stdout)
    assert sot["choices"] > 10 and 0.0 <= sot["accuracy"] <= 100.0
    r = cli("report", sim, "--detections", "simulated", "--split", "all", "--out", tmp_path / "r.html", "--json")
    assert r.returncode == 0, r.stderr
    judged = json.loads(r.stdout)
    assert set(judged) <= {"car", "truck", "bus", "trailer", "motorcycle", "bicycle", "pedestrian", "all"}
    assert judged["all"]["n_correct"] > 0 and (tmp_path / "r.html").stat().st_size > 0


def test_formats_and_protocols_that_do_not_fit_are_one_line(tmp_path, kitti_root):
    r = cli("simulate", "--format", "nuscenes", "--out", tmp_path / "x", "--sequences", 11)
    assert r.returncode == 2 and "at most 10 scenes" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()
    r = cli("track", kitti_root, "--detections", "pointrcnn", "--out", tmp_path / "t", "--format", "nuscenes", "--split", "1")
    assert r.returncode == 2 and "written as kitti" in r.stderr
    r = cli("eval", "mot", kitti_root, "--results", tmp_path, "--protocol", "nuscenes")
    assert r.returncode == 2 and "needs a nuscenes dataset" in r.stderr
    r = cli("pseudo-label", kitti_root, "--detections", "pointrcnn", "--out", tmp_path / "p", "--sweeps", 2)
    assert r.returncode == 2 and "--sweeps 2" in r.stderr and "one sweep each" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "p").exists()
    r = cli("track", kitti_root, "--detections", "pointrcnn", "--out", tmp_path / "t", "--classes", "truck")
    assert r.returncode == 2 and "this dataset's classes: Car, Pedestrian, Cyclist" in r.stderr


def test_without_the_devkit_a_nuscenes_folder_is_one_line_saying_how_to_get_it(tmp_path):
    """The devkit absent (its import blocked in the child process, the only way to have it
    absent beside an installed one): reading nuScenes says what to install, exit 2."""
    import subprocess
    import sys

    from conftest import ROOT

    sim = tmp_path / "nus"
    assert run_cli("simulate", "--format", "nuscenes", "--out", sim, "--sequences", 1, "--frames", 10).returncode == 0
    code = "import sys; sys.modules['nuscenes'] = None\nfrom apps.cli import main; main()"
    r = subprocess.run([sys.executable, "-c", code, "info", str(sim)], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "needs the nuScenes devkit" in r.stderr and "--no-deps nuscenes-devkit==1.2.0" in r.stderr


def test_detect_writes_a_results_json_the_reader_offers_as_a_source(tmp_path):
    pytest.importorskip("nuscenes", reason="the nuScenes devkit (ssda reads nuScenes through it) is not installed")
    sim = tmp_path / "sim"
    r = cli("simulate", "--format", "nuscenes", "--out", sim, "--sequences", 2, "--frames", 10, "--actors", 8)
    assert r.returncode == 0, r.stderr
    r = cli("detect", sim, "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["frames"] == 4 and summary["out"] == str(sim / "detections" / "geometric.json")
    results = json.loads((sim / "detections" / "geometric.json").read_text())
    assert results["meta"]["use_lidar"] is True and results["meta"]["made_by"] == "ssda-viz detect"
    assert len(results["results"]) == 4  # every key frame, empty or not
    boxes = [b for bs in results["results"].values() for b in bs]
    assert sum(summary["boxes"].values()) == len(boxes) > 0
    assert {b["detection_name"] for b in boxes} <= {"car", "pedestrian", "bicycle"}
    assert set(boxes[0]) == {"sample_token", "translation", "size", "rotation", "velocity", "detection_name",
                             "detection_score", "attribute_name"}
    info = json.loads(cli("info", sim, "--json").stdout)
    assert sum(info["detections"]["geometric"].values()) == len(boxes)
    # The boxes come back through the reader in the ego frame they were found in.
    from ssda_core.data import open_dataset
    from ssda_core.detection import detect_points

    scene = open_dataset(sim).sequences()[0]
    back = scene.detections("geometric")
    direct = detect_points(scene[0].points).boxes
    first = back.select(back.frames == 0)
    assert len(first) == len(direct)
    assert abs(sorted(first.params[:, 0])[0] - sorted(direct.params[:, 0])[0]) < 1e-3
    t = cli("track", sim, "--detections", "geometric", "--out", tmp_path / "tracks", "--json")
    assert t.returncode == 0, t.stderr
    # Again without --overwrite: refused; a JSON that detect did not write is never replaced.
    again = cli("detect", sim)
    assert again.returncode == 2 and "--overwrite" in again.stderr and len(again.stderr.strip().splitlines()) == 1
    assert cli("detect", sim, "--overwrite").returncode == 0
    theirs = sim / "detections" / "simulated.json"
    before = theirs.read_bytes()
    r = cli("detect", sim, "--out", theirs, "--overwrite")
    assert r.returncode == 2 and "not written by detect" in r.stderr and theirs.read_bytes() == before
