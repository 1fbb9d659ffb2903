"""HOTA through TrackEval's KITTI 2D box evaluation: known answers on the real labels and on a
hand-made sequence, the shared reference results, and the CLI's errors."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from ssda_core.data.datasets import open_dataset
from ssda_core.data.kitti import format_object_rows, read_objects
from ssda_core.errors import ConfigError
from ssda_core.evaluation.hota import evaluate_hota
from tests.conftest import cli

pytest.importorskip("trackeval")


def _truth_as_results(dataset, out, classes=("Car", "Pedestrian")):
    for seq in dataset.sequences("val"):
        for cls in classes:
            rows = seq.labels.select(np.array([t == cls for t in seq.labels.types]))
            rows = type(rows)(**{**rows.__dict__, "scores": np.ones(len(rows))})
            (out / cls).mkdir(parents=True, exist_ok=True)
            (out / cls / f"{seq.name}.txt").write_text(format_object_rows(rows, with_score=True))


def test_the_truth_as_results_scores_one(kitti_dataset, tmp_path):
    _truth_as_results(kitti_dataset, tmp_path)
    table = evaluate_hota(kitti_dataset, tmp_path, "val")
    for cls in ("Car", "Pedestrian"):
        for metric in ("HOTA", "DetA", "AssA", "LocA"):
            assert table[cls][metric] == pytest.approx(1.0, abs=1e-9), (cls, metric)


def test_one_identity_switch_halves_association(kitti_root, tmp_path):
    """One car seen for 20 frames, reported as one track for 10 frames and another for 10:
    every detection is right (DetA 1), each half associates half the truth track (AssA 0.5),
    HOTA = sqrt(DetA x AssA)."""
    data = tmp_path / "data" / "training"
    (data / "label_02").mkdir(parents=True)
    (data / "calib").mkdir()
    shutil.copy(kitti_root / "training/calib/0000.txt", data / "calib/0000.txt")
    line = "{f} {i} Car 0 0 -1.5 300.0 150.0 420.0 240.0 1.5 1.6 4.0 1.0 1.6 15.0 0.0"
    (data / "label_02/0000.txt").write_text("".join(line.format(f=f, i=0) + "\n" for f in range(20)))
    ds = open_dataset(tmp_path / "data")
    results = tmp_path / "results" / "Car"
    results.mkdir(parents=True)
    (results / "0000.txt").write_text("".join(line.format(f=f, i=1 + f // 10) + " 1.0\n" for f in range(20)))
    m = evaluate_hota(ds, tmp_path / "results", None, ("Car",))["Car"]
    assert m["DetA"] == pytest.approx(1.0) and m["AssA"] == pytest.approx(0.5)
    assert m["HOTA"] == pytest.approx(np.sqrt(0.5))
    # A second id for the same object is counted, not merged: the rows as read back.
    assert set(read_objects(results / "0000.txt", with_score=True).track_ids) == {1, 2}


def test_reference_results(kitti_dataset, kitti_root):
    """AB3DMOT's own output (2021) on PointRCNN val, as docs/evaluation.md lists it."""
    table = evaluate_hota(kitti_dataset, kitti_root / "reference-results" / "ab3dmot-2021", "val")
    got = {cls: round(100 * table[cls]["HOTA"], 2) for cls in table}
    assert got == {"Car": 69.55, "Pedestrian": 41.35}


def test_cyclist_is_refused_with_one_line(kitti_dataset, kitti_root):
    with pytest.raises(ConfigError, match="Car and Pedestrian only"):
        evaluate_hota(kitti_dataset, kitti_root / "reference-results" / "ab3dmot-2021", "val", ("Car", "Cyclist"))
    r = cli("eval", "mot", kitti_root, "--results", kitti_root / "reference-results/ab3dmot-2021",
                "--metrics", "hota", "--classes", "cyclist")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Car and Pedestrian only" in r.stderr, r.stderr


def test_clear_only_options_are_refused_with_hota(kitti_root):
    r = cli("eval", "mot", kitti_root, "--results", kitti_root / "reference-results/ab3dmot-2021",
                "--metrics", "hota", "--min-iou", "0.5")
    assert r.returncode == 2 and "options of --metrics clear" in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_cli_json(kitti_root):
    r = cli("eval", "mot", kitti_root, "--results", kitti_root / "reference-results/ab3dmot-2021",
                "--metrics", "hota", "--classes", "car", "--json")
    assert r.returncode == 0, r.stderr
    table = json.loads(r.stdout)
    assert list(table) == ["Car"] and 0.6 < table["Car"]["HOTA"] < 0.8 and set(table["Car"]) >= {"DetA", "AssA"}


def test_one_filter_for_every_trackers_output_reproduces_the_stored_table(kitti_root):
    """Issue 31 (HOTA like for like): `eval mot --min-score --score-filter box` filters any
    tracker's output before scoring; on AB3DMOT's it gives the row of the stored results file
    that docs/evaluation.md and the README are generated from, and the offline track-mean
    filter gives that row too."""
    import json

    stored = json.loads((Path(__file__).resolve().parents[3] / "docs" / "results" / "hota-kitti-val.json").read_text())
    for by in ("box", "track-mean"):
        chosen = stored["chosen"][by]
        r = cli("eval", "mot", kitti_root, "--results", kitti_root / "reference-results/ab3dmot-2021", "--metrics", "hota",
                    "--min-score", ",".join(f"{c}={t:g}" for c, t in chosen.items()), "--score-filter", by, "--json")
        assert r.returncode == 0, r.stderr
        got = json.loads(r.stdout)
        for cls in ("Car", "Pedestrian"):
            assert round(100 * got[cls]["HOTA"], 2) == round(100 * stored["val"]["AB3DMOT 2021"][by][cls]["HOTA"], 2), (by, cls)
