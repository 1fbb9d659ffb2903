import hashlib
import json

import numpy as np
import pytest
from conftest import cli, run_cli

from ssda_core.data.geometry import fold_angle_half_pi, iou3d_matrix
from ssda_core.errors import ConfigError
from ssda_core.sim.detector_model import DetectorModel
from ssda_core.sim.world import (
    LidarConfig,
    SimConfig,
    SimulatedSequence,
    random_shape,
    twin_of,
    world_bytes,
    write_dataset,
)
from ssda_core.tracking.tracker import greedy_match


def _digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_same_seed_gives_identical_bytes_and_loader_reads_it(tmp_path):
    cfg = SimConfig(frames=4, actors=8)
    a = write_dataset(tmp_path / "a", 2, cfg, seed=7)
    b = write_dataset(tmp_path / "b", 2, cfg, seed=7)
    c = write_dataset(tmp_path / "c", 2, cfg, seed=8)
    assert _digest(a) == _digest(b) != _digest(c)
    r = cli("info", a, "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["sequences"] == 2 and info["frames"] == 8 and info["has_points"]
    assert "simulated" in info["detections"] and info["track_ids"] > 0
    assert set(info["splits"]) >= {"train", "val", "test"}
    # The loader gets the labels back, with each box's number of points.
    from ssda_core.data.datasets import open_dataset

    seq_mem = SimulatedSequence(cfg, seed=7, sequence_id=1)
    seq_disk = open_dataset(a).sequence(1)
    assert np.array_equal(seq_disk.gt.num_points, seq_mem.gt.num_points)
    assert np.array_equal(seq_disk.gt.track_ids, seq_mem.gt.track_ids)
    assert np.allclose(seq_disk.gt.params[:, :3], seq_mem.gt.params[:, :3], atol=1e-5)


def test_sequences_simulated_side_by_side_are_the_same_bytes(tmp_path):
    """Two worker processes (forced; a world this small is simulated in one by default) write
    the files one process writes, near-box key frames included, and report every frame."""
    from ssda_core.sim.world import simulation_workers

    cfg = SimConfig(frames=10, actors=8)
    assert simulation_workers(3, cfg.frames) == 1
    frames = []
    kw = dict(key_every=5, sweeps=5, points="near-boxes")
    one = write_dataset(tmp_path / "one", 3, cfg, seed=4, workers=1, **kw)
    two = write_dataset(tmp_path / "two", 3, cfg, seed=4, workers=2, on_frame=lambda: frames.append(1), **kw)
    assert _digest(one) == _digest(two) and len(frames) == 3 * cfg.frames
    with pytest.raises(ConfigError, match="workers"):
        write_dataset(tmp_path / "none", 1, cfg, workers=0)


def test_points_near_boxes_keeps_what_the_exact_test_keeps():
    """The grid's prefilter drops nothing the exact cylinder test keeps: random sweeps, boxes of
    every size and heading, points put exactly on and just inside and outside the cylinders."""
    from ssda_core.sim.world import NEAR_BOX_PAD, NEAR_BOX_SCALE, points_near_boxes

    rng = np.random.default_rng(5)
    for _ in range(30):
        m = int(rng.integers(1, 60))
        boxes = np.c_[rng.uniform(-60, 60, (m, 2)), np.zeros(m), rng.uniform(-np.pi, np.pi, m),
                      rng.uniform(0.3, 12, m), rng.uniform(0.3, 4, m), rng.uniform(1, 4, m)]
        radius = NEAR_BOX_SCALE * 0.5 * np.hypot(boxes[:, 4], boxes[:, 5]) + NEAR_BOX_PAD
        angle = rng.uniform(0, 2 * np.pi, (len(boxes), 20))
        edge = radius[:, None] * rng.choice([1.0, 1 - 1e-7, 1 + 1e-7], (len(boxes), 20))
        ring = np.stack([boxes[:, :1] + edge * np.cos(angle), boxes[:, 1:2] + edge * np.sin(angle)], -1).reshape(-1, 2)
        xy = np.concatenate([rng.uniform(-80, 80, (20_000, 2)), ring])
        points = np.c_[xy, rng.uniform(-3, 3, (len(xy), 1)), rng.uniform(0, 1, (len(xy), 1))].astype(np.float32)
        p = points[:, :2].astype(np.float64)
        exact = (np.hypot(p[:, None, 0] - boxes[None, :, 0], p[:, None, 1] - boxes[None, :, 1]) <= radius[None]).any(1)
        assert np.array_equal(points_near_boxes(points, boxes), points[exact])


def test_key_frame_worlds_are_2_hz_with_sweeps_aggregated(tmp_path):
    """Issue 31's paper setting: every 5th simulated frame written, its points the last 3 sweeps
    moved into its sensor frame, its labels and detections the key frame's; dataset.json says
    0.5 s and every reader times frames by it (the tracker's and fit-covariance's period)."""
    from ssda_core.data import open_dataset
    from ssda_core.data.base import frame_period

    config = SimConfig(frames=11, actors=6)
    out = write_dataset(tmp_path / "w", 1, config, key_every=5, sweeps=3)
    assert json.loads((out / "dataset.json").read_text()) == {"frame_period_s": 0.5}
    ds = open_dataset(out)
    seq = ds.sequences()[0]
    assert seq.num_frames == 3 and list(seq.timestamps) == [0.0, 0.5, 1.0] and frame_period(ds.sequences()) == 0.5
    sim = SimulatedSequence(config, 0, 0)
    frames = [sim.simulate(i) for i in range(11)]
    key = seq[1]
    assert key.timestamp == 0.5
    assert len(key.points) == sum(len(frames[i].points) for i in (3, 4, 5))
    np.testing.assert_allclose(key.gt.params, frames[5].gt.params, atol=1e-3)
    # The key frame's own sweep is last and unmoved; an earlier one is moved by the ego motion.
    np.testing.assert_allclose(key.points[-len(frames[5].points):, :3], frames[5].points[:, :3], atol=1e-4)
    older = key.points[:len(frames[3].points), :3]
    assert not np.allclose(older, frames[3].points[:, :3], atol=1e-2)
    to_key = np.linalg.inv(frames[5].ego_pose) @ frames[3].ego_pose
    np.testing.assert_allclose(older, frames[3].points[:, :3] @ to_key[:3, :3].T + to_key[:3, 3], atol=1e-3)
    plain = write_dataset(tmp_path / "p", 1, SimConfig(frames=3, actors=2))
    assert not (plain / "dataset.json").exists() and open_dataset(plain).frame_period == 0.1
    (plain / "dataset.json").write_text('{"frame_period_s": -1}')
    from ssda_core.errors import DataFormatError

    with pytest.raises(DataFormatError, match="dataset.json.*frame_period_s must be a number of seconds in"):
        open_dataset(plain)


def test_frames_are_sensible():
    seq = SimulatedSequence(SimConfig(frames=3, actors=20), seed=1)
    f = seq.simulate(2)
    # 64 x 2048 rays, ~5 % dropout, a few rays to the sky.
    assert 90_000 < len(f.points) < 131_072 and f.points.dtype == np.float32
    ground = f.points[:, 2] < -1.6
    assert ground.mean() > 0.3 and np.all((f.points[:, 3] >= 0) & (f.points[:, 3] <= 1))
    assert len(f.gt) > 0 and np.all(f.gt.num_points >= 0)
    visible = f.gt.num_points > 20
    assert visible.any()
    # Boxes stand on the ground 1.73 m below the sensor.
    assert np.allclose(f.gt.params[:, 2] - f.gt.params[:, 6] / 2, -1.73, atol=0.02)
    # Same frame twice: the same points.
    assert np.array_equal(seq.simulate(2).points, f.points)


def test_one_frame_sequence_simulates(tmp_path):
    """A single frame has no motion to take headings from: the actors keep their lane's."""
    seq = SimulatedSequence(SimConfig(frames=1, actors=20), seed=0)
    f = seq[0]
    assert len(f.points) > 90_000 and len(f.gt) > 0 and np.all(np.isfinite(f.gt.params))
    r = cli("simulate", "--out", tmp_path / "one", "--sequences", "1", "--frames", "1", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["out"] == str(tmp_path / "one") and (tmp_path / "one" / "splits.json").is_file()
    # The positional folder of earlier releases still works for one release, with a deprecation line.
    r = cli("simulate", tmp_path / "two", "--sequences", "1", "--frames", "1")
    assert r.returncode == 0 and "deprecated" in r.stderr and (tmp_path / "two" / "splits.json").is_file()
    r = cli("simulate", tmp_path / "three", "--out", tmp_path / "four", "--frames", "1")
    assert r.returncode == 2 and "--out DIR" in r.stderr


def test_every_actor_has_its_own_shape_and_twins_are_close():
    rng = np.random.default_rng(0)
    cars = [random_shape(rng, "Car") for _ in range(5)]
    assert len({c.params for c in cars}) == 5
    twin = twin_of(cars[0], rng)
    assert twin.params != cars[0].params
    assert np.allclose(twin.size, cars[0].size, rtol=0.05)
    sizes = {lab: random_shape(rng, lab).size for lab in ("Van", "Truck", "Pedestrian", "Cyclist")}
    assert sizes["Truck"][0] > sizes["Van"][0] > 4 and sizes["Pedestrian"][0] < 1 and 1.5 < sizes["Cyclist"][0] < 2.2


def test_detector_statistics_match_its_model():
    """Measured miss rate, centre / yaw error and false positives against the configured model."""
    model = DetectorModel.default()
    seq = SimulatedSequence(SimConfig(frames=60, actors=25, classes=("Car",)), seed=3)
    gt_all, det_all = seq.gt, seq.detections()
    car = model.classes["Car"]
    errors, expected_hits, hits, fps = [], 0.0, 0, 0
    for f in range(seq.num_frames):
        g = gt_all.select((gt_all.frames == f) & (gt_all.class_names == "Car"))
        d = det_all.select(det_all.frames == f)
        eligible = (g.occlusion <= 2) & (g.num_points >= 3)
        iou = iou3d_matrix(g.params, d.params)
        rows, cols = greedy_match(-iou, -0.1)
        fps += len(d) - len(cols)
        expected_hits += car.rate(g.occlusion[eligible], np.hypot(g.params[eligible, 0], g.params[eligible, 1])).sum()
        hits += int(eligible[rows].sum())
        e = d.params[cols] - g.params[rows]
        e[:, 3] = fold_angle_half_pi(e[:, 3])
        errors.append(e)
    err = np.concatenate(errors)

    assert len(err) > 200  # enough pairs for the spreads below to be meaningful
    # Detection count within 5 % of the model's expectation.
    assert hits == pytest.approx(expected_hits, rel=0.05)
    # Centre and yaw error spreads within 20 % of the configured ones.
    assert err[:, :2].std(0) == pytest.approx(np.asarray(car.error_std[:2]), rel=0.2)
    assert err[:, 3].std() == pytest.approx(car.error_std[3], rel=0.2)
    # False positives per frame: the model's mean within 4 standard errors. The persistent ones
    # come in runs (births Poisson, lifetimes geometric with mean m): the count over the frames
    # is compound Poisson, its variance lam * ((1 - share) + share * (2 - 1/m) * m) per frame.
    lam, share, m = car.fp_per_frame, car.fp_persistent_share, car.fp_persistent_frames
    spread = (1 - share) + share * (2 - 1 / m) * m
    assert abs(fps / seq.num_frames - lam) < 4 * np.sqrt(lam * spread / seq.num_frames)


@pytest.mark.slow
def test_association_is_as_hard_as_on_kitti():
    """The statistics the world and the detector are fitted to (scripts/fit_detector_model.py,
    on seed 0), measured on other sequences (seed 1) against KITTI train's with PointRCNN: the
    length of false-positive-only tracks, how often a false positive persists, how close
    pedestrians walk. The simulator without persistent false positives and pedestrian groups
    fails it (longer than 5: 2.5 % against 6.0 %; pedestrians within 2 m: 2 % against 63 %; cars
    within 2 m of another: 9-20 %)."""
    from importlib import resources

    from ssda_core.evaluation.hardness import association_hardness

    targets = json.loads(resources.files("ssda_core").joinpath("defaults/detector_pointrcnn.json").read_text())
    kitti = targets["source"]["association_targets"]
    seqs = [SimulatedSequence(SimConfig(frames=100), seed=1, sequence_id=i) for i in range(6)]
    sim = association_hardness(seqs, "simulated", ("Car", "Pedestrian", "Cyclist")).numbers()
    assert sim["fp_tracks"] > 1000
    # Measured here: 2.26 and 5.5 % (Car persistence 30.2 %). The fit's residual (2.27 on its
    # own world) and the spread between sequences (0.2) set the bounds; the simulator before
    # the fit gave 1.90-2.03 and 1.7-2.5 %.
    assert sim["fp_track_length_mean"] == pytest.approx(kitti["fp_track_length_mean"], abs=0.3)
    assert sim["fp_tracks_longer_than_5"] == pytest.approx(kitti["fp_tracks_longer_than_5"], abs=0.025)
    assert sim["classes"]["Car"]["fp_persistence"] == pytest.approx(kitti["classes"]["Car"]["fp_persistence"], abs=0.06)
    # Vehicles never overlap: on KITTI no two cars' centres are within 2 m.
    assert sim["classes"]["Car"]["neighbour_under_2m"] == 0.0
    # Pedestrians: a sequence holds about 4, so many sequences, with a coarse LiDAR (which
    # boxes are labelled does not depend on the points). Measured here: 0.688 against 0.634.
    coarse = SimConfig(frames=60, lidar=LidarConfig(beams=8, azimuth_steps=256))
    walkers = association_hardness([SimulatedSequence(coarse, seed=1, sequence_id=i) for i in range(30)], "simulated",
                                   ("Pedestrian",)).numbers()["classes"]["Pedestrian"]
    assert walkers["neighbour_under_2m"] == pytest.approx(kitti["classes"]["Pedestrian"]["neighbour_under_2m"], abs=0.12)


def test_interrupted_run_leaves_nothing_under_the_final_name(tmp_path):
    calls = []

    def boom():
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_dataset(tmp_path / "ds", 1, SimConfig(frames=5, actors=4), on_frame=boom)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("key_every, sweeps", [(1, 1), (5, 5)])
def test_world_bytes_is_what_the_sweeps_take(tmp_path, key_every, sweeps):
    config = SimConfig(frames=20, actors=8)
    out = write_dataset(tmp_path / "w", 2, config, key_every=key_every, sweeps=sweeps)
    written = sum(p.stat().st_size for p in (out / "training" / "velodyne").rglob("*.bin"))
    # An upper bound within a few percent (the rays that hit nothing: the sky above a far street).
    assert 0.9 < written / world_bytes(2, config, key_every, sweeps) <= 1.0


def test_a_world_larger_than_the_disk_is_refused_before_it_starts(tmp_path):
    """9,999 sequences of 100,000 frames: about 2 million GB, more than any disk this runs on.
    (Were the check gone the run would start writing: the timeout stops it, in tmp_path.)"""
    r = run_cli("simulate", "--out", tmp_path / "out", "--sequences", "9999", "--frames", "100000", timeout=60)
    assert r.returncode == 1, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and str(tmp_path / "out") in r.stderr
    assert "the simulated world needs about" in r.stderr and "GB free" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_impossible_parameters():
    with pytest.raises(ConfigError, match="^frames must be 1..100,000, got 0"):
        SimConfig(frames=0)
    with pytest.raises(ConfigError, match="^actors must be 0..10,000, got -1"):
        SimConfig(actors=-1)
    with pytest.raises(ConfigError, match="unknown class 'Tram'"):
        SimConfig(classes=("Car", "Tram"))


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--frames", "0"], "--frames must be 1..100,000, got 0"),
        (["--sequences", "-2"], "--sequences must be 1..9,999, got -2"),
        (["--actors", "-1"], "--actors must be 0..10,000, got -1"),
        (["--classes", "car,tram"], "unknown class 'tram'"),
    ],
)
def test_simulate_bad_parameters_exit_2(tmp_path, args, needle):
    r = cli("simulate", "--out", tmp_path / "out", *args)
    assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_simulate_refuses_non_empty_out_and_overwrites_only_its_own(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    args = ("simulate", "--out", out, "--sequences", "1", "--frames", "2", "--actors", "3")
    for flags in ((), ("--overwrite",)):
        r = cli(*args, *flags)
        assert r.returncode == 2 and "is not empty and was not made by ssda" in r.stderr
    assert (out / "keep.txt").read_text() == "mine"
    out = tmp_path / "sim"
    assert cli("simulate", "--out", out, "--sequences", "1", "--frames", "2", "--actors", "3").returncode == 0
    (out / "stale.txt").write_text("left there")
    r = cli("simulate", "--out", out, "--sequences", "1", "--frames", "2", "--actors", "3")
    assert r.returncode == 2 and "exists and is not empty (use --overwrite" in r.stderr
    r = cli("simulate", "--out", out, "--sequences", "1", "--frames", "2", "--actors", "3", "--overwrite")
    assert r.returncode == 0, r.stderr
    assert not (out / "stale.txt").exists() and (out / "training" / "velodyne" / "0000" / "000001.bin").is_file()


@pytest.mark.parametrize("key_every, sweeps", [(1, 1), (5, 5)])
def test_a_near_boxes_world_gives_every_crop_the_method_takes_from_whole_sweeps(tmp_path, key_every, sweeps):
    """What ``experiment`` writes (points="near-boxes") against whole sweeps of the same seed,
    read back through the dataset reader: the crops of every label and detection box (margin
    1.1: pseudo-labels, tracking) and of truth boxes with SOT's box noise (5 draws each) are the
    same points in the same order, and the check says so of each; a box beyond the kept points
    is told apart; the frame simulated again is the whole world's, byte for byte; the world
    takes a fraction of the disk, within the free-space check's bound, and says what it holds."""
    from ssda_core.data import open_dataset
    from ssda_core.data.geometry import points_in_boxes_index
    from ssda_core.embedding.sot import perturb
    from ssda_core.sim.world import NEAR_BOX_SHARE, boxes_covered, whole_points

    config = SimConfig(frames=4 * key_every, actors=30)
    whole = open_dataset(write_dataset(tmp_path / "all", 2, config, key_every=key_every, sweeps=sweeps))
    near_root = write_dataset(tmp_path / "near", 2, config, key_every=key_every, sweeps=sweeps, points="near-boxes")
    near = open_dataset(near_root)
    rng = np.random.default_rng(0)
    crops = 0
    for a, b in zip(whole.sequences(None), near.sequences(None)):
        for i in range(a.num_frames):
            fa, fb = a[i], b[i]
            stored = np.concatenate([fb.gt.params, fb.detections["simulated"].params])
            boxes = np.concatenate([stored, *(perturb(fa.gt.params, rng) for _ in range(5))])
            assert boxes_covered(stored, boxes, 1.1).all()
            pa, pb = fa.points, fb.points
            for ia, ib in zip(points_in_boxes_index(pa, boxes, 1.1), points_in_boxes_index(pb, boxes, 1.1)):
                assert np.array_equal(pa[ia], pb[ib])
                crops += len(ia) > 0
            far = stored[:1] + np.array([[500.0, 0, 0, 0, 0, 0, 0]])  # beyond every box
            assert not boxes_covered(stored, far, 1.1).any()
            assert len(pb) < len(pa)
        assert np.array_equal(whole_points(near_root, b.sequence_id, b.num_frames - 1), a[a.num_frames - 1].points)
    assert crops > 200
    size = {k: sum(p.stat().st_size for p in (tmp_path / k / "training" / "velodyne").rglob("*.bin")) for k in ("all", "near")}
    assert size["near"] < NEAR_BOX_SHARE * size["all"]
    assert "near-boxes" in json.loads((near_root / "simulation.json").read_text())["points"]
