import json

import numpy as np
import pytest
from conftest import cli

from ssda_core.embedding.association import AssociationModel, features, fit_logistic, score_to_unit


def test_features_and_maps():
    m = np.array([[1.0, 4.0]])
    f = features(m, np.array([0.0, 10.0]), None)
    assert f.shape == (1, 2, 4)
    assert f[0, 0, 1] == pytest.approx(0.5) and f[0, 1, 1] == pytest.approx(score_to_unit(10.0))
    assert np.allclose(f[..., 2], np.log(m + 1e-6))
    fa = features(m, np.array([0.0, 10.0]), np.array([[1.0, -1.0]]))
    assert fa.shape == (1, 2, 6) and fa[0, 0, 1] == 1.0 and fa[0, 1, 1] == 0.0


def test_logistic_fit_separates():
    rng = np.random.default_rng(0)
    x = np.r_[rng.normal(1, 0.5, (300, 2)), rng.normal(4, 0.5, (300, 2))]
    y = np.r_[np.ones(300), np.zeros(300)]
    mean, std, w, b = fit_logistic(x, y)
    model = AssociationModel(("a", "b"), mean, std, w, b, False)
    p = model.probability(x)
    assert ((p > 0.5) == (y > 0.5)).mean() > 0.98


def test_fit_association_and_track_with_it(kitti_root, tmp_path):
    out = tmp_path / "assoc.json"
    r = cli("fit-association", kitti_root, "--detections", "pointrcnn", "--split", "0", "--out", out, "--classes", "Car")
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["names"] == ["m", "d", "log m", "log d"] and data["fit"]["pairs"] > 100
    # Closer pairs are likelier the same object: the weight on m is negative.
    assert data["weights"][0] < 0 or data["weights"][2] < 0
    res = tmp_path / "res"
    r = cli("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--classes", "Car", "--association", out, "--out", res)
    assert r.returncode == 0, r.stderr
    r = cli("eval", "mot", kitti_root, "--results", res, "--split", "1", "--classes", "Car", "--json")
    assert json.loads(r.stdout)["Car"]["sAMOTA"] > 80
    appearance = tmp_path / "app.json"
    appearance.write_text(json.dumps({**data, "names": ["m", "a", "d", "log m", "log a", "log d"], "uses_appearance": True}))
    r = cli("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--association", appearance, "--out", res)
    assert r.returncode == 2 and "uses appearance; pass --checkpoint" in r.stderr


def test_an_appearance_model_costs_a_frame_without_detections():
    """A frame with no detection gives the appearance model an empty (tracks, 0) cost matrix
    (it used to build 4 features for a 6-feature model and stop the run)."""
    from ssda_core.data.boxes import Boxes
    from ssda_core.tracking.costs import LearnedAssociation

    model = AssociationModel(("m", "a", "d", "log m", "log a", "log d"), np.zeros(6), np.ones(6), np.ones(6), 0.0, True)
    learned = LearnedAssociation(model, embedder=lambda frame, boxes: np.ones((len(boxes), 8)))
    empty = Boxes(np.zeros((0, 7)), np.array([], dtype=str), scores=np.zeros(0))
    learned.prepare(None, empty)
    assert learned.cost(np.zeros((3, 0)), None, np.array([1, 2, 3]), empty, np.zeros(0, np.int64)).shape == (3, 0)
