import json

import numpy as np
from conftest import cli


def _unit_scores_world(tmp_path):
    """A simulated world whose detector scores in 0-1 (a sigmoid of PointRCNN-like raw scores)."""
    from ssda_core.sim.world import SimConfig, write_dataset

    data = write_dataset(tmp_path / "sim", 2, SimConfig(frames=12, actors=14))
    for path in (data / "detections" / "simulated").rglob("*.txt"):
        rows = [r.split(",") for r in path.read_text().splitlines()]
        for r in rows:
            r[6] = f"{1 / (1 + np.exp(-float(r[6]))):.4f}"
        path.write_text("".join(",".join(r) + "\n" for r in rows))
    return data


def test_a_confirmation_threshold_is_given_in_the_sources_units_or_as_a_quantile(tmp_path):
    """Issue 32: the shipped Pedestrian confirm_score (4.0, PointRCNN's raw units) is reached by
    no detection scoring in 0-1, and track says so; as confirm_quantile it is resolved over the
    run's detections, reported, and tracks as that raw threshold would."""
    from ssda_core.data import open_dataset
    from ssda_core.tracking import TrackerConfig

    data = _unit_scores_world(tmp_path)
    r = cli("track", data, "--detections", "simulated", "--out", tmp_path / "default", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["score_thresholds"] == {"Pedestrian": {"confirm_score": 4.0, "from": "config", "reached_by": 0.0}}
    r = cli("track", data, "--detections", "simulated", "--out", tmp_path / "default2")
    assert "note: no Pedestrian detection reaches its confirm_score 4" in r.stdout, r.stdout

    default = TrackerConfig.default().to_json()
    default["Pedestrian"].update(confirm_score=None, confirm_quantile=0.8)
    (tmp_path / "q.json").write_text(json.dumps(default))
    r = cli("track", data, "--detections", "simulated", "--covariance", tmp_path / "q.json", "--out", tmp_path / "q", "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)["score_thresholds"]["Pedestrian"]
    ds = open_dataset(data)
    scores = np.concatenate([s.detections("simulated").of_class("Pedestrian").scores for s in ds.sequences()])
    assert got["from"] == "quantile 0.8" and got["confirm_score"] == round(float(np.quantile(scores, 0.8)), 6)
    assert abs(got["reached_by"] - 0.2) < 0.05
    default["Pedestrian"].update(confirm_score=float(np.quantile(scores, 0.8)), confirm_quantile=None)
    (tmp_path / "raw.json").write_text(json.dumps(default))
    r = cli("track", data, "--detections", "simulated", "--covariance", tmp_path / "raw.json", "--out", tmp_path / "raw")
    assert r.returncode == 0, r.stderr
    for seq in ("0000", "0001"):
        assert (tmp_path / "q" / "Pedestrian" / f"{seq}.txt").read_text() == (tmp_path / "raw" / "Pedestrian" / f"{seq}.txt").read_text()
    assert (tmp_path / "q" / "Pedestrian" / "0000.txt").read_text() != (tmp_path / "default" / "Pedestrian" / "0000.txt").read_text()

    default["Pedestrian"].update(confirm_quantile=0.5)
    (tmp_path / "both.json").write_text(json.dumps(default))
    r = cli("track", data, "--detections", "simulated", "--covariance", tmp_path / "both.json", "--out", tmp_path / "both")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not both" in r.stderr, r.stderr
