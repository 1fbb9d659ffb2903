"""The KITTI 3D MOT evaluator: the published table from the shared reference results, and
each rule on hand-made sequences."""

import numpy as np
import pytest

from ssda_core.data.kitti import KittiObjects
from ssda_core.errors import DataFormatError, MissingDataError
from ssda_core.evaluation.kitti_mot import (
    METRIC_NAMES,
    TRACK_SCORE_GRID,
    EvalConfig,
    evaluate_class,
    evaluate_results,
    exact_track_mean_scores,
)

# ../shared/data/README.md, scored with 3D IoU 0.25 on the val split.
PUBLISHED = {
    "ab3dmot-2021": {
        "Car": (93.28, 45.43, 77.41, 86.24, 78.43, 0, 15, 365, 788),
        "Pedestrian": (74.39, 29.77, 53.90, 69.50, 67.77, 1, 74, 276, 2708),
        "Cyclist": (72.94, 37.95, 63.03, 79.82, 76.55, 0, 4, 55, 217),
    },
    "ab3dmot-2023-no-ego": {
        "Car": (93.16, 45.41, 77.36, 86.05, 78.45, 0, 14, 368, 801),
        "Pedestrian": (80.77, 32.32, 61.80, 70.69, 66.70, 57, 129, 846, 1966),
        "Cyclist": (91.92, 46.52, 81.72, 83.75, 76.05, 1, 3, 128, 90),
    },
}
COLUMNS = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG", "FP", "FN")


@pytest.mark.slow
@pytest.mark.parametrize("output", sorted(PUBLISHED))
def test_reference_results_give_the_published_table(kitti_dataset, kitti_root, output):
    table = evaluate_results(kitti_dataset, kitti_root / "reference-results" / output, "val")
    for cls, expected in PUBLISHED[output].items():
        got = tuple(round(table[cls][c], 2) for c in COLUMNS)
        assert got == pytest.approx(expected, abs=1e-9), (output, cls, got)


# --- hand-made sequences -------------------------------------------------------------------

def objs(rows, score=True):
    """rows: (frame, id, type, trunc, occ, x1, y1, x2, y2, x, z, score)."""
    n = len(rows)
    frames = np.array([r[0] for r in rows], np.int64)
    cam = np.array([[r[9], 1.5, r[10], 0.0, 1.5, 1.6, 4.0] for r in rows]).reshape(-1, 7)
    return KittiObjects(
        frames=frames,
        track_ids=np.array([r[1] for r in rows], np.int64),
        types=np.array([r[2] for r in rows], dtype=str),
        truncation=np.array([r[3] for r in rows], float),
        occlusion=np.array([r[4] for r in rows], np.int64),
        alpha=np.zeros(n),
        bbox2d=np.array([r[5:9] for r in rows], float).reshape(-1, 4),
        cam_boxes=cam,
        scores=np.array([r[11] if score else np.nan for r in rows], float),
    )


BIG = (100, 100, 200, 200)  # a 2D box taller than 25 px


def gt_row(f, i, x, typ="Car", trunc=0, occ=0, bbox=BIG):
    return (f, i, typ, trunc, occ, *bbox, x, 20.0, 0)


def trk_row(f, i, x, score=1.0, typ="Car", bbox=BIG):
    return (f, i, typ, 0, 0, *bbox, x, 20.0, score)


def run(gt_rows, trk_rows, frames=4, cls="Car"):
    return evaluate_class({0: objs(gt_rows, False)}, {0: objs(trk_rows)}, {0: frames}, cls)


def test_perfect_tracking():
    gt = [gt_row(f, 1, 0.0) for f in range(50)] + [gt_row(f, 2, 5.0) for f in range(50)]
    trk = [trk_row(f, 7, 0.0) for f in range(50)] + [trk_row(f, 8, 5.0) for f in range(50)]
    m = run(gt, trk, frames=50)
    assert (m["MOTA"], m["FP"], m["FN"], m["IDS"], m["MOTP"]) == (100.0, 0, 0, 0, pytest.approx(100.0))
    assert m["sAMOTA"] == pytest.approx(100.0)


def test_few_true_positives_cannot_reach_every_recall_step():
    # The protocol takes at most one threshold per true positive: 8 TPs reach 7 of the 40
    # steps (the first, at recall 0, is dropped), so perfect tracking scores sAMOTA 7/40.
    gt = [gt_row(f, 1, 0.0) for f in range(4)] + [gt_row(f, 2, 5.0) for f in range(4)]
    trk = [trk_row(f, 7, 0.0) for f in range(4)] + [trk_row(f, 8, 5.0) for f in range(4)]
    m = run(gt, trk)
    assert m["MOTA"] == 100.0 and m["sAMOTA"] == pytest.approx(100.0 * 7 / 40)


def test_known_fp_fn_ids():
    gt = [gt_row(f, 1, 0.0) for f in range(4)]
    # Frames 0-1 track 7, frame 2 missed, frame 3 track 9 (an ID switch after a gap is a frag,
    # not an IDS; a direct change is an IDS), plus one false positive far away in frame 1.
    trk = [trk_row(0, 7, 0.0), trk_row(1, 7, 0.0), trk_row(1, 5, 30.0), trk_row(2, 9, 0.0), trk_row(3, 9, 0.0)]
    m = run(gt, trk)
    assert (m["FP"], m["FN"], m["IDS"]) == (1, 0, 1)
    assert m["MOTA"] == pytest.approx(100 * (1 - 2 / 4))


def test_iou_gate():
    gt = [gt_row(0, 1, 0.0)]
    # ry = 0: the 4 m length lies along camera x. Shifted 3.2 m: IoU = 0.8 / 7.2 < 0.25 -> FN + FP.
    m = run(gt, [trk_row(0, 3, 3.2)], frames=1)
    assert (m["FP"], m["FN"]) == (1, 1)
    # Shifted 2.0 m: IoU = 2 / 6 >= 0.25 -> TP.
    m = run(gt, [trk_row(0, 3, 2.0)], frames=1)
    assert (m["FP"], m["FN"]) == (0, 0)


def test_truncated_and_occluded_truth_is_ignored():
    gt = [gt_row(0, 1, 0.0, trunc=1), gt_row(0, 2, 10.0, occ=3), gt_row(0, 3, 20.0)]
    # The tracker finds the truncated one (an ignored TP: neither TP nor FP) and the normal one.
    m = run(gt, [trk_row(0, 5, 0.0), trk_row(0, 6, 20.0)], frames=1)
    assert (m["FP"], m["FN"]) == (0, 0)
    assert m["MOTA"] == pytest.approx(100.0)


def test_van_is_neighbour_class_for_car():
    gt = [gt_row(0, 1, 0.0, typ="Van"), gt_row(0, 2, 10.0)]
    m = run(gt, [trk_row(0, 6, 10.0)], frames=1)  # the van is not found: no FN
    assert (m["FP"], m["FN"]) == (0, 0)
    m = run(gt, [trk_row(0, 5, 0.0), trk_row(0, 6, 10.0)], frames=1)  # found: no FP either
    assert (m["FP"], m["FN"]) == (0, 0)


def test_small_2d_box_is_not_a_false_positive():
    gt = [gt_row(0, 1, 0.0)]
    small = (100, 100, 150, 125)  # 25 px tall: excused
    m = run(gt, [trk_row(0, 5, 0.0), trk_row(0, 6, 40.0, bbox=small)], frames=1)
    assert m["FP"] == 0
    tall = (100, 100, 150, 126)
    m = run(gt, [trk_row(0, 5, 0.0), trk_row(0, 6, 40.0, bbox=tall)], frames=1)
    assert m["FP"] == 1


def test_dontcare_region_excuses_unmatched_boxes():
    gt = [gt_row(0, 1, 0.0), (0, -1, "DontCare", -1, -1, 300, 100, 400, 200, 0.0, 0.0, 0)]
    inside = (310, 110, 390, 190)
    m = run(gt, [trk_row(0, 5, 0.0), trk_row(0, 6, 40.0, bbox=inside)], frames=1)
    assert m["FP"] == 0
    half_out = (350, 100, 460, 200)  # 50/110 of it inside: not excused
    m = run(gt, [trk_row(0, 5, 0.0), trk_row(0, 6, 40.0, bbox=half_out)], frames=1)
    assert m["FP"] == 1


def test_low_score_tracks_are_dropped_at_thresholds():
    # Two objects; the second is tracked by a low-score track plus a low-score false positive.
    gt = [gt_row(f, 1, 0.0) for f in range(50)] + [gt_row(f, 2, 5.0) for f in range(50)]
    trk = [trk_row(f, 7, 0.0, 5.0) for f in range(50)] + [trk_row(f, 8, 5.0, 1.0) for f in range(50)]
    trk += [trk_row(f, 9, 40.0, 0.5) for f in range(50)]
    m = run(gt, trk, frames=50)
    # Best MOTA keeps track 8 (recall 1) and drops FP track 9 (its mean 0.5 < 1.0).
    assert (m["FP"], m["FN"]) == (0, 0)
    # sAMOTA: 40 recall steps all reached with sMOTA 1.
    assert m["sAMOTA"] == pytest.approx(100.0)


def test_reaveraging_can_drop_the_track_that_defines_a_threshold():
    # One object tracked perfectly for 40 frames at score 0.7. Forty copies of 0.7 sum to a mean
    # just below 0.7, and every pass re-averages the previous pass's mean: at each threshold (the
    # track's own first-pass mean) the track has drifted below it and is dropped. The published
    # evaluation does this; it is kept (module doc), so perfect tracking scores sAMOTA 0 here.
    gt = [gt_row(f, 1, 0.0) for f in range(40)]
    trk = [trk_row(f, 7, 0.0, 0.7) for f in range(40)]
    assert run(gt, trk, frames=40)["sAMOTA"] == pytest.approx(0.0, abs=1e-9)
    # Each mean taken once: 39 of the 40 recall steps reached (the first is dropped), all sMOTA 1.
    exact = evaluate_class({0: objs(gt, False)}, {0: objs(trk)}, {0: 40}, "Car", EvalConfig(reaverage=False))
    assert exact["sAMOTA"] == pytest.approx(97.5)
    # Written with exact_track_mean_scores the same output scores that under the published rules too.
    written = objs(trk)
    written.scores[:] = exact_track_mean_scores(written.track_ids, written.scores)
    assert evaluate_class({0: objs(gt, False)}, {0: written}, {0: 40}, "Car")["sAMOTA"] == pytest.approx(97.5)


def test_track_mean_scores_survive_every_reaveraging():
    rng = np.random.default_rng(3)
    ids = rng.integers(0, 60, 5000)
    scores = rng.uniform(-1.0, 16.0, len(ids))
    out = exact_track_mean_scores(ids, scores)
    for k in np.unique(ids):
        rows = out[ids == k]
        assert np.all(rows == rows[0])  # one score per track
        assert abs(rows[0] - scores[ids == k].mean()) <= TRACK_SCORE_GRID / 2 + 1e-12
        value = rows[0]
        for _ in range(5):  # the evaluation's passes: sequential sum of n copies / n
            value = np.cumsum(np.full(len(rows), value))[-1] / float(len(rows))
        assert value == rows[0]
    with pytest.raises(ValueError, match="finite"):
        exact_track_mean_scores(np.array([1, 1]), np.array([1.0, np.nan]))


def test_independent_count_at_one_threshold():
    """Cross-check FP / FN at the no-threshold pass against a brute-force count by distance."""
    rng = np.random.default_rng(5)
    gt, trk = [], []
    for f in range(30):
        for i in range(3):
            x = 8.0 * i + 0.05 * f
            gt.append(gt_row(f, i, x))
            if rng.random() < 0.8:
                trk.append(trk_row(f, 10 + i, x + rng.normal(0, 0.1), 2.0))
        if rng.random() < 0.3:
            trk.append(trk_row(f, 50 + f, 100.0 + f, 2.0))
    m = run(gt, trk, frames=30)
    n_fp = sum(1 for r in trk if r[9] >= 100)
    n_fn = len(gt) - sum(1 for r in trk if r[9] < 100)
    assert (m["FP"], m["FN"], m["IDS"]) == (n_fp, n_fn, 0)


def test_duplicate_track_id_in_frame_is_an_error():
    with pytest.raises(DataFormatError, match="occurs twice in frame 0"):
        run([gt_row(0, 1, 0.0)], [trk_row(0, 5, 0.0), trk_row(0, 5, 3.0)], frames=1)


def test_missing_sequence_is_named(kitti_dataset, tmp_path):
    (tmp_path / "Car").mkdir()
    (tmp_path / "Car" / "0001.txt").write_text("")
    with pytest.raises(MissingDataError, match="missing sequence 0006"):
        evaluate_results(kitti_dataset, tmp_path, "val", ("Car",))


def test_higher_iou_threshold_is_stricter(kitti_dataset, kitti_root):
    out = kitti_root / "reference-results" / "ab3dmot-2021"
    loose = evaluate_results(kitti_dataset, out, "1,6", ("Car",))["Car"]
    strict = evaluate_results(kitti_dataset, out, "1,6", ("Car",), EvalConfig(min_iou=0.7))["Car"]
    assert strict["MOTA"] < loose["MOTA"]


@pytest.mark.slow
def test_tracker_on_val_beats_published_ab3dmot(kitti_dataset, tmp_path):
    """The shipped tracker settings (chosen on train) on PointRCNN val: the issue's bars. (Its
    speed is bench/bench_tracker.py's, not a test's: the machines are noisy.)"""
    from ssda_core.pipelines.track import track_dataset

    track_dataset(kitti_dataset, "pointrcnn", tmp_path, "val")
    table = evaluate_results(kitti_dataset, tmp_path, "val")
    assert table["Car"]["sAMOTA"] >= 93.28 and table["Car"]["MOTA"] >= 86.24
    assert table["Pedestrian"]["sAMOTA"] >= 74.39
    assert table["Cyclist"]["sAMOTA"] >= 72.94
    # AB3DMOT's 2023 code as published (93.16 / 80.77 / 91.92); measured at submission:
    # Car 94.72 / 87.39, Pedestrian 80.81, Cyclist 95.16.
    assert table["Car"]["sAMOTA"] >= 93.16 and table["Pedestrian"]["sAMOTA"] >= 80.77 and table["Cyclist"]["sAMOTA"] >= 91.92
    assert table["Car"]["sAMOTA"] == pytest.approx(94.72, abs=0.01)
    assert table["Pedestrian"]["sAMOTA"] == pytest.approx(80.81, abs=0.01)


def test_a_class_with_truth_but_no_tracker_box_scores_zero_not_nothing():
    """It used to be left out of the table without a word; a tracker that found nothing scores
    zero with every truth box a miss. A class absent from both stays absent."""
    gt = [gt_row(f, 1, 0.0) for f in range(10)] + [gt_row(f, 2, 5.0) for f in range(10)]
    m = run(gt, [], frames=10)
    assert m["sAMOTA"] == m["AMOTA"] == m["MOTA"] == 0.0 and m["FN"] == 20 and m["FP"] == 0 and m["ML"] == 100.0
    assert set(m) == set(METRIC_NAMES)
    assert run([], [], frames=10) is None


# --- AMOTA pooled from each sequence's error curve -----------------------------------------

def test_threshold_positions_are_the_devkits_picks():
    """The vectorised pick of the 40 recall thresholds is the devkit's walk, position for
    position and recall for recall (the same float arithmetic), on 2,000 random pools."""
    from ssda_core.evaluation.kitti_mot import _threshold_positions, _thresholds

    rng = np.random.default_rng(0)
    for _ in range(2000):
        n = int(rng.integers(1, 300))
        num_gt = int(rng.integers(n, 3 * n + 2))
        scores = rng.random(n)
        thresholds, recalls = _thresholds(list(scores), num_gt)
        picks, picked_recalls = _threshold_positions(n, num_gt)
        assert np.sort(scores)[::-1][picks[1:]].tolist() == thresholds and picked_recalls[1:].tolist() == recalls, (n, num_gt)


def test_pooled_curves_give_the_evaluations_amota_for_any_multiset_of_sequences(tmp_path):
    """Each sequence's error curve, pooled with whole-number weights, is the evaluation of the
    pool itself (the sequences repeated as often): what lets a bootstrap resample sequences and
    pool them again. On simulated tracking of 4 sequences, to 1e-9."""
    from ssda_core.data import open_dataset
    from ssda_core.evaluation.kitti_mot import read_objects, result_curves, results_path
    from ssda_core.pipelines import track_dataset
    from ssda_core.sim import SimConfig, write_dataset

    ds = open_dataset(write_dataset(tmp_path / "world", 4, SimConfig(frames=30, actors=20)))
    track_dataset(ds, "simulated", tmp_path / "res")
    seqs = ds.sequences(None)
    pooled = result_curves(ds, tmp_path / "res", None)
    for weights in ([1, 1, 1, 1], [2, 0, 1, 1], [0, 3, 0, 1], [0, 0, 1, 0]):
        labels, results, frames, k = {}, {}, {}, 0
        for seq, w in zip(seqs, weights):
            for _ in range(w):
                labels[k], frames[k] = seq.labels, seq.num_frames
                results[k] = read_objects(results_path(tmp_path / "res", "Car", seq.name), with_score=True)
                k += 1
        want = evaluate_class(labels, results, frames, "Car")
        got = pooled.amota(np.array(weights))
        assert got["AMOTA"] == pytest.approx(want["AMOTA"], abs=1e-9) and got["sAMOTA"] == pytest.approx(want["sAMOTA"], abs=1e-9)
    assert np.isnan(pooled.amota(np.zeros(4, int))["AMOTA"])
