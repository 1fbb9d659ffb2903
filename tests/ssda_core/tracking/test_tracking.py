import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.tracking.stream import track_sequence
from ssda_core.tracking.tracker import (
    ClassTracker,
    ClassTrackerConfig,
    Tracker,
    TrackerConfig,
    association_confidence,
    cumulative_confidence,
    greedy_match,
    hungarian_match,
    transition_matrix,
)

CFG = ClassTrackerConfig(P0=(1.0,) * 7 + (10.0,) * 4, Q=(0.1,) * 11, R=(0.2,) * 7, gate=11.0, min_hits=3, max_age=2)


def box(x, y=0.0, yaw=0.0):
    return [x, y, -1.0, yaw, 4.0, 1.8, 1.5]


def test_greedy_order_and_gate_exact():
    cost = np.array([[1.0, 2.0], [1.5, 10.0]])
    r, c = greedy_match(cost, gate=11)
    assert list(zip(r.tolist(), c.tolist())) == [(0, 0), (1, 1)]
    r, c = greedy_match(cost, gate=5)
    assert list(zip(r.tolist(), c.tolist())) == [(0, 0)]
    # The Hungarian optimum differs: (0,1)+(1,0) = 3.5 < 1 + 10.
    r, c = hungarian_match(cost, gate=11)
    assert sorted(zip(r.tolist(), c.tolist())) == [(0, 1), (1, 0)]
    # Infinite costs (a learned association outside the Mahalanobis gate) with an infinite
    # gate: a row with no allowed pair stays unmatched instead of making scipy refuse the matrix.
    inf = np.inf
    r, c = hungarian_match(np.array([[inf, inf], [0.3, inf], [0.2, 0.9]]), gate=inf)
    assert sorted(zip(r.tolist(), c.tolist())) == [(1, 0), (2, 1)]
    r, c = hungarian_match(np.full((2, 2), inf), gate=inf)
    assert len(r) == 0


def _greedy_reference(cost, gate):
    """Greedy matching written plainly: visit pairs in ascending (cost, row, column)."""
    pairs = sorted((cost[i, j], i, j) for i in range(cost.shape[0]) for j in range(cost.shape[1]) if cost[i, j] < gate)
    rows, cols = set(), set()
    out = []
    for _, i, j in pairs:
        if i not in rows and j not in cols:
            rows.add(i)
            cols.add(j)
            out.append((i, j))
    return out


def _confidence_reference(m, i, j, eps=1e-4):
    competitors = [m[i, k] for k in range(m.shape[1]) if k != j] + [m[k, j] for k in range(m.shape[0]) if k != i]
    return 1.0 - np.exp(-min(competitors, default=np.inf) / (m[i, j] + eps))


def test_compiled_matching_and_confidence_equal_plain_references():
    """The numba kernels against plain Python on random matrices with many ties, empty
    and single rows / columns, and an infinite (blocked) entry."""
    rng = np.random.default_rng(7)
    for trial in range(300):
        shape = (int(rng.integers(0, 7)), int(rng.integers(0, 7)))
        cost = rng.integers(0, 6, shape).astype(float)  # small integers: ties everywhere
        if cost.size and trial % 5 == 0:
            cost.flat[0] = np.inf
        gate = float(rng.integers(1, 7))
        r, c = greedy_match(cost, gate)
        assert list(zip(r.tolist(), c.tolist())) == _greedy_reference(cost, gate), (cost, gate)
        finite = np.where(np.isfinite(cost), cost, 50.0)
        ac = association_confidence(finite, r, c)
        np.testing.assert_allclose(ac, [_confidence_reference(finite, i, j) for i, j in zip(r, c)], rtol=1e-12)


def test_association_confidence_exact_values():
    m = np.array([[1.0, 3.0], [4.0, 2.0]])
    ac = association_confidence(m, np.array([0, 1]), np.array([0, 1]))
    eps = 1e-4
    assert ac[0] == pytest.approx(1 - np.exp(-min(3.0, 4.0) / (1.0 + eps)))
    assert ac[1] == pytest.approx(1 - np.exp(-min(4.0, 3.0) / (2.0 + eps)))
    # No competitor at all: infinite ratio, AC = 1.
    assert association_confidence(np.array([[0.5]]), np.array([0]), np.array([0]))[0] == 1.0
    # Competitor only in the column.
    col = association_confidence(np.array([[1.0], [5.0]]), np.array([0]), np.array([0]))[0]
    assert col == pytest.approx(1 - np.exp(-5.0 / (1.0 + eps)))


def test_cumulative_confidence_is_product_between_frames():
    acs = np.array([1.0, 0.9, 0.5, 0.8])
    assert cumulative_confidence(acs, 0, 1) == pytest.approx(0.9)
    assert cumulative_confidence(acs, 0, 3) == pytest.approx(0.9 * 0.5 * 0.8)
    assert cumulative_confidence(acs, 1, 3) == pytest.approx(0.5 * 0.8)
    with pytest.raises(ValueError):
        cumulative_confidence(acs, 2, 2)


def test_kalman_step_equals_filterpy():
    rng = np.random.default_rng(0)
    tr = ClassTracker("Car", CFG)
    z0 = np.array(box(10.0, 2.0, 0.3))
    tr.step(0, 0.0, z0[None])
    kf = KalmanFilter(dim_x=11, dim_z=7)
    kf.F = transition_matrix(0.1)
    kf.H = np.eye(7, 11)
    kf.P = np.diag(CFG.P0)
    kf.Q = np.diag(CFG.Q)
    kf.R = np.diag(CFG.R)
    kf.x = np.r_[z0, np.zeros(4)].reshape(11, 1)
    for f in range(1, 6):
        z = z0 + np.r_[f * 0.8, f * 0.1, 0, 0.01 * f, 0, 0, 0] + rng.normal(0, 0.05, 7)
        tr.step(f, f * 0.1, z[None])
        kf.predict()
        kf.update(z.reshape(7, 1))
        assert np.allclose(tr.tracks.x[0], kf.x.ravel(), atol=1e-9)
        assert np.allclose(tr.tracks.P[0], kf.P, atol=1e-9)


def test_a_10_hz_config_on_2_hz_frames_adds_five_steps_of_process_noise(tmp_path):
    """Issue 31 / 32: Q is per step of the config's frame period; at 0.5 s a 0.1 s config adds
    5 Q per frame (filterpy with F(0.5) and Q * 5 agrees), the same numbers as a config fitted
    at 0.5 s with Q * 5 itself; a config file that states its period in ``source`` gives it to
    classes written before they carried one."""
    import json
    from dataclasses import replace

    rng = np.random.default_rng(1)
    tr = ClassTracker("Car", CFG)
    fitted_at_2hz = ClassTracker("Car", replace(CFG, Q=tuple(5 * q for q in CFG.Q), frame_period=0.5))
    z0 = np.array(box(10.0, 2.0, 0.3))
    kf = KalmanFilter(dim_x=11, dim_z=7)
    kf.F, kf.H = transition_matrix(0.5), np.eye(7, 11)
    kf.P, kf.Q, kf.R = np.diag(CFG.P0), 5 * np.diag(CFG.Q), np.diag(CFG.R)
    kf.x = np.r_[z0, np.zeros(4)].reshape(11, 1)
    for t in (tr, fitted_at_2hz):
        t.step(0, 0.0, z0[None])
    for f in range(1, 6):
        z = z0 + np.r_[f * 4.0, f * 0.5, 0, 0.05 * f, 0, 0, 0] + rng.normal(0, 0.05, 7)
        rec, _ = tr.step(f, f * 0.5, z[None])
        other, _ = fitted_at_2hz.step(f, f * 0.5, z[None])
        kf.predict()
        kf.update(z.reshape(7, 1))
        assert np.allclose(tr.tracks.x[0], kf.x.ravel(), atol=1e-9) and np.allclose(tr.tracks.P[0], kf.P, atol=1e-9)
        assert np.allclose(rec.mahalanobis, other.mahalanobis, atol=1e-12)
    old = {"source": {"frame_period_s": 0.5}, "classes": {"Car": {k: v for k, v in TrackerConfig({"Car": CFG}).to_json()["Car"].items()
                                                                  if k != "frame_period"}}}
    (tmp_path / "c.json").write_text(json.dumps(old))
    assert TrackerConfig.load(tmp_path / "c.json").classes["Car"].frame_period == 0.5
    assert TrackerConfig.default().classes["Car"].frame_period == 0.1
    with pytest.raises(Exception, match="frame_period must be a positive number"):
        replace(CFG, frame_period=0)


def test_real_time_step_drives_prediction():
    tr = ClassTracker("Car", CFG)
    tr.step(0, 0.0, np.array([box(0.0)]))
    tr.tracks.x[0, 7] = 10.0  # 10 m/s forward
    rec, _ = tr.step(1, 0.5, np.zeros((0, 7)))
    assert rec.predicted[0, 0] == pytest.approx(5.0)


def test_yaw_flip_is_corrected_before_update():
    tr = ClassTracker("Car", CFG)
    tr.step(0, 0.0, np.array([box(0.0, yaw=0.1)]))
    rec, _ = tr.step(1, 0.1, np.array([box(0.0, yaw=0.1 + np.pi - 2 * np.pi)]))
    # Folded yaw difference is ~0: matched, and the track now points the detection's way.
    assert len(rec.matches) == 1
    assert rec.mahalanobis[0, 0] < 1.0
    assert np.cos(tr.tracks.x[0, 3] - (0.1 + np.pi)) > 0.99


def test_birth_confirmation_and_death():
    tr = ClassTracker("Car", CFG)
    reported = []
    for f in range(6):
        dets = np.array([box(0.0 + 0.1 * f)]) if f < 4 else np.zeros((0, 7))
        if f == 3:
            dets = np.array([box(0.3), box(30.0)])  # a second object appears in frame 3
        rec, (ids, cols, boxes, scores) = tr.step(f, 0.1 * f, dets)
        reported.append(ids.tolist())
    # Frames 0-2 are the first min_hits frames: reported at once. Frame 3: track 0 has 4 hits,
    # the newcomer (id 1) has 1 hit and the first frames are over: not reported.
    assert reported[:4] == [[0], [0], [0], [0]]
    # Frames 4, 5: no detections. Nothing is reported; after max_age=2 misses track 0 dies.
    assert reported[4] == [] and reported[5] == []
    assert len(tr.tracks.ids) == 0


def test_confident_detection_confirms_before_min_hits():
    """With confirm_score, a young track is reported in the frames whose detection scores at
    least that, and waits for min_hits in the others; without it, it always waits."""
    from dataclasses import replace

    confident = ClassTracker("Car", replace(CFG, confirm_score=4.0))
    plain = ClassTracker("Car", CFG)
    got = {"confident": [], "plain": []}
    for f in range(7):
        # An old track at x = 0; from frame 3 a newcomer at x = 30 scoring 5, 1, 5, 5.
        dets = np.array([box(0.0)] + ([box(30.0)] if f >= 3 else []))
        scores = np.array([9.0] + ([[5.0, 1.0, 5.0, 5.0][f - 3]] if f >= 3 else []))
        for name, tr in (("confident", confident), ("plain", plain)):
            _, (ids, cols, boxes, reported_scores) = tr.step(f, 0.1 * f, dets, det_scores=scores)
            got[name].append(ids.tolist())
    # Frame 3: the newcomer (id 1) scores 5 >= 4: reported at birth; frame 4 scores 1 with 2
    # hits: waits; frame 5 on: 3 hits (min_hits) anyway.
    assert got["confident"][3:] == [[0, 1], [0], [0, 1], [0, 1]]
    assert got["plain"][3:] == [[0], [0], [0, 1], [0, 1]]
    from ssda_core.errors import ConfigError

    with pytest.raises(ConfigError, match="confirm_score"):
        replace(CFG, confirm_score="high")


def test_gate_blocks_far_match_and_births_new_track():
    tr = ClassTracker("Car", CFG)
    tr.step(0, 0.0, np.array([box(0.0)]))
    rec, _ = tr.step(1, 0.1, np.array([box(40.0)]))
    assert len(rec.matches) == 0 and rec.mahalanobis[0, 0] > 11
    assert rec.born.tolist() == [1]


def test_default_config_has_three_classes_and_round_trips(tmp_path):
    cfg = TrackerConfig.default()
    assert set(cfg.classes) == {"Car", "Pedestrian", "Cyclist"}
    import json

    path = tmp_path / "c.json"
    path.write_text(json.dumps({"classes": cfg.to_json()}))
    assert TrackerConfig.load(path) == cfg


def test_an_association_cost_is_what_the_tracker_matches_on():
    """The extension point: the registered Mahalanobis cost tracks exactly as the default; a
    user's cost that puts every pair past the gate leaves no match at all."""
    from ssda_core.sim.world import SimConfig, SimulatedSequence
    from ssda_core.tracking import AssociationCost, cost_by_name, track_frames

    class Apart(AssociationCost):
        name = "apart"  # not registered: a cost need not be to be used

        def cost(self, mahalanobis, predicted, track_ids, detections, columns):
            return np.full_like(mahalanobis, np.inf)

    class Shifted(AssociationCost):
        name = "shifted"

        def cost(self, mahalanobis, predicted, track_ids, detections, columns):
            return mahalanobis + 1e6  # past the gate's value, but the gate is on the distance

    seq = SimulatedSequence(SimConfig(frames=8, actors=6), seed=3)
    plain = [s.output for s in track_frames(seq, "gt")]
    named = [s.output for s in track_frames(seq, "gt", association=cost_by_name("mahalanobis"))]
    apart = [s.output for s in track_frames(seq, "gt", association=Apart())]
    shifted = [s.output for s in track_frames(seq, "gt", association=Shifted())]
    matches = lambda outs: sum(len(r.matches) for o in outs for r in o.records)  # noqa: E731
    assert matches(plain) > 10 and matches(named) == matches(plain) and matches(apart) == 0
    assert matches(shifted) == matches(plain)
    assert all(np.array_equal(a.tracks.params, b.tracks.params) for a, b in zip(plain, named))


def _stepped(tracker, seq, frames, source, classes):
    from ssda_core.data.base import frame_detections
    from ssda_core.tracking.records import record_arrays

    outs = [tracker.step(f, float(seq.timestamps[f]), frame_detections(frames[f], source, classes)) for f in range(seq.num_frames)]
    return Boxes.concatenate([o.tracks for o in outs]), np.concatenate([o.detection_index for o in outs]), record_arrays(
        [r for o in outs for r in o.records])


def _assert_same_run(seq, source, classes, config=None, frames=None):
    frames = frames or list(seq)
    tracks, index, records = _stepped(Tracker(config, classes), seq, frames, source, classes)
    at_once = track_sequence(seq, source, config, classes, records=True)
    for name in ("params", "class_names", "scores", "track_ids", "frames", "bbox2d"):
        a, b = getattr(tracks, name), getattr(at_once.tracks, name)
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (seq.name, name)
    assert np.array_equal(index, at_once.detection_index)
    assert records.keys() == at_once.records.keys()
    for name, a in records.items():
        assert a.shape == at_once.records[name].shape and np.array_equal(a, at_once.records[name]), (seq.name, name)
    return len(tracks)


def test_a_whole_sequence_tracked_at_once_is_every_frame_stepped_bit_for_bit(kitti_dataset):
    # The compiled sequence loop (what `track` writes results from) against the per-frame stream,
    # on real PointRCNN detections, the reported tracks and every record array.
    reported = sum(_assert_same_run(seq, "pointrcnn", kitti_dataset.classes) for seq in kitti_dataset.sequences("val")[:4])
    assert reported > 1000


def test_tracked_at_once_equals_stepping_under_every_setting_and_at_2_hz():
    from ssda_core.sim import SimConfig, SimulatedSequence

    seq = SimulatedSequence(SimConfig(frames=24, actors=12), seed=3)
    base = TrackerConfig.default()
    coasting = base.with_overrides(report_coasting=True, confirm_score=0.5, min_hits=2, frame_period=0.5)
    hungarian = base.with_overrides(matching="hungarian")  # no compiled loop: the stream steps it
    frames = list(seq)  # simulated once
    for config in (base, coasting, hungarian):
        assert _assert_same_run(seq, "simulated", CLASSES, config, frames) > 0
    assert _assert_same_run(seq, "gt", ("Car",), None, frames) > 0
    tracker = Tracker()
    tracker.step(0, 0.0, seq[0].detections["simulated"])
    with pytest.raises(ValueError, match="not stepped"):
        tracker.track_sequence(seq.detections("simulated"), seq.timestamps)
    with pytest.raises(ValueError, match="greedy matching only"):
        Tracker(hungarian).track_sequence(seq.detections("simulated"), seq.timestamps)


def test_records_store_the_association_matrix_only_where_it_is_not_the_mahalanobis_one(tmp_path):
    from dataclasses import replace

    from ssda_core.sim import SimConfig, SimulatedSequence
    from ssda_core.tracking.records import load_records, save_records
    from ssda_core.tracking.stream import track_frames

    records = [r for step in track_frames(SimulatedSequence(SimConfig(frames=5, actors=5)), "simulated") for r in step.output.records]
    learned = [replace(r, association=r.mahalanobis * 0.5 + 1.0) for r in records]
    for name, recs in (("motion", records), ("learned", learned)):
        save_records(tmp_path / f"{name}.npz", recs)
        back = load_records(tmp_path / f"{name}.npz")
        assert all(np.array_equal(a.association, b.association) and np.array_equal(a.mahalanobis, b.mahalanobis)
                   for a, b in zip(recs, back, strict=True))
    assert "association" not in np.load(tmp_path / "motion.npz").files
    assert "association" in np.load(tmp_path / "learned.npz").files
