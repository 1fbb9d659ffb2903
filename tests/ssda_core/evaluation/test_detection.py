import numpy as np

from ssda_core.data.boxes import Boxes
from ssda_core.evaluation import detection_quality


def _boxes(rows, names, **kw):
    return Boxes(np.array(rows, dtype=float).reshape(-1, 7), names, **kw)


def test_greedy_by_score_one_truth_each_and_ranges():
    truth = _boxes([[10, 0, 0, 0, 4, 2, 1.5], [25, 0, 0, 0, 4, 2, 1.5], [45, 0, 0, 0, 4, 2, 1.5]], ["Car"] * 3,
                   num_points=[100, 20, 5])
    # Two detections on the first car: the higher-scored takes it, the other is a false positive.
    found = _boxes([[10.3, 0, 0, 0, 4, 2, 1.5], [10.0, 0, 0, 0, 4, 2, 1.5], [25, 0, 0.9, 0, 4, 2, 1.5]], ["Car"] * 3,
                   scores=[0.2, 0.9, 0.5])
    q = detection_quality([(found, truth)], ("Car",))["Car"]
    near = q["3d@0.25"]["0-20"]
    assert (near["truth"], near["found"], near["detections"], near["correct"]) == (1, 1, 2, 1)
    # The 0.9 m lift leaves 3D IoU 0.25 < 0.4 < 0.5 and bird's-eye IoU 1.
    assert q["3d@0.25"]["20-40"]["found"] == 1 and q["3d@0.5"]["20-40"]["found"] == 0 and q["bev@0.3"]["20-40"]["found"] == 1
    assert q["3d@0.25"]["40+"] == {"truth": 1, "found": 0, "detections": 0, "correct": 0, "recall": 0.0,
                                   "precision": q["3d@0.25"]["40+"]["precision"]}
    assert np.isnan(q["3d@0.25"]["40+"]["precision"])
    assert q["3d@0.25"]["0-40"]["truth"] == 2 and q["3d@0.25"]["all"]["truth"] == 3


def test_unseen_truth_is_not_counted_and_ignored_classes_are_neither_way():
    truth = _boxes([[10, 0, 0, 0, 4, 2, 1.5], [20, 5, 0, 0, 6, 2.2, 2.5], [30, 0, 0, 0, 4, 2, 1.5]],
                   ["Car", "Van", "Car"], num_points=[50, 80, 0])
    found = _boxes([[10, 0, 0, 0, 4, 2, 1.5], [20, 5, 0, 0, 6, 2.2, 2.5], [0, 30, 0, 0, 4, 2, 1.5]], ["Car"] * 3,
                   scores=[0.9, 0.8, 0.7])
    plain = detection_quality([(found, truth)], ("Car",))["Car"]["3d@0.25"]["all"]
    kind = detection_quality([(found, truth)], ("Car",), {"Car": ("Van",)})["Car"]["3d@0.25"]["all"]
    assert plain["truth"] == 1 and plain["detections"] == 3 and plain["correct"] == 1
    assert kind["truth"] == 1 and kind["detections"] == 2 and kind["correct"] == 1  # the van's box counts neither way
