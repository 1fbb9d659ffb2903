import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import cli


def test_help_lists_commands():
    r = cli("--help")
    assert r.returncode == 0
    assert "info" in r.stdout


def test_info_json_on_kitti(kitti_root):
    r = cli("info", kitti_root, "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["sequences"] == 21 and data["frames"] == 8008 and data["track_ids"] == 917
    assert data["detections"]["pointrcnn"] == {"Car": 48553, "Cyclist": 8456, "Pedestrian": 23462}
    assert data["has_points"] is False
    # The class set apart from the other label types, which are counted, not dropped.
    assert set(data["classes"]) == {"Car", "Pedestrian", "Cyclist"} and data["classes"]["Car"]["boxes"] == 27300
    assert data["other_categories"]["Van"] == {"boxes": 3301, "track_ids": 57} and "DontCare" not in data["other_categories"]


def test_info_counts_av2_categories_outside_the_class_set(av2_root):
    r = cli("info", av2_root, "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert set(data["classes"]) == {"Car", "Pedestrian"}  # the sample has no BICYCLIST / MOTORCYCLIST
    assert data["other_categories"]["BOLLARD"] == {"boxes": 676, "track_ids": 7}
    boxes = sum(c["boxes"] for c in data["classes"].values()) + sum(c["boxes"] for c in data["other_categories"].values())
    assert boxes == 11364  # every cuboid of annotations.feather, in one list or the other
    text = cli("info", av2_root).stdout
    assert "outside the class set" in text and "BOLLARD" in text


def _copy_seq(kitti_root, tmp_path, seq="0012"):
    root = tmp_path / "ds"
    for sub in ("training/label_02", "training/calib"):
        (root / sub).mkdir(parents=True)
        shutil.copy(kitti_root / sub / f"{seq}.txt", root / sub / f"{seq}.txt")
    det = root / "detections/pointrcnn/Car"
    det.mkdir(parents=True)
    shutil.copy(kitti_root / "detections/pointrcnn/Car" / f"{seq}.txt", det / f"{seq}.txt")
    return root


def _corrupt_detection(root, row: int, column: int, value: str) -> None:
    """Overwrite one field of the copied Car detection file of sequence 0012."""
    path = root / "detections/pointrcnn/Car/0012.txt"
    lines = path.read_text().splitlines()
    fields = lines[row].split(",")
    fields[column] = value
    lines[row] = ",".join(fields)
    path.write_text("\n".join(lines) + "\n")


def _assert_one_line_error(r, *needles):
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_bad_label_line_exits_2(kitti_root, tmp_path):
    root = _copy_seq(kitti_root, tmp_path)
    path = root / "training/label_02/0012.txt"
    lines = path.read_text().splitlines()
    lines[4] = lines[4].rsplit(" ", 1)[0]
    path.write_text("\n".join(lines) + "\n")
    _assert_one_line_error(cli("info", root), "0012.txt:5", "16 columns, expected 17")


def test_bad_detection_value_exits_2(kitti_root, tmp_path):
    root = _copy_seq(kitti_root, tmp_path)
    _corrupt_detection(root, row=2, column=7, value="nan")
    _assert_one_line_error(cli("info", root), "0012.txt:3", "NaN")


def test_missing_calibration_exits_2(kitti_root, tmp_path):
    root = _copy_seq(kitti_root, tmp_path)
    (root / "training/calib/0012.txt").unlink()
    _assert_one_line_error(cli("info", root), "calib/0012.txt", "calibration file not found")


def test_truncated_bin_exits_2(kitti_root, tmp_path):
    import numpy as np

    from ssda_core.data.datasets import open_dataset
    from ssda_core.errors import DataFormatError

    root = _copy_seq(kitti_root, tmp_path)
    velo = root / "training/velodyne/0012"
    velo.mkdir(parents=True)
    np.zeros(4 * 10, np.float32).tofile(velo / "000000.bin")
    (velo / "000000.bin").write_bytes((velo / "000000.bin").read_bytes()[:-3])
    try:
        _ = open_dataset(root).sequence(12)[0].points
    except DataFormatError as e:
        assert "000000.bin" in str(e) and "truncated" in str(e)
    else:
        raise AssertionError("truncated .bin was accepted")


def test_unknown_split_exits_2(kitti_root):
    _assert_one_line_error(cli("info", kitti_root, "--split", "nope"), "unknown split 'nope'")


def test_missing_dataset_exits_2(tmp_path):
    _assert_one_line_error(cli("info", tmp_path / "nothing"), "dataset folder not found")


def test_track_then_eval_on_one_sequence(kitti_root, tmp_path):
    from ssda_core.data.kitti import read_objects
    from ssda_core.tracking.records import load_records

    out = tmp_path / "out"
    r = cli("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--out", out, "--records")
    assert r.returncode == 0, r.stderr
    rows = read_objects(out / "Car" / "0001.txt", with_score=True)
    assert len(rows) > 100 and set(rows.types) == {"Car"}
    assert (rows.bbox2d[:, 3] > rows.bbox2d[:, 1]).all() and (rows.bbox2d >= 0).all()  # real 2D boxes
    # Default --scores track-mean: one score per track, the mean of its detections' scores.
    per_track = {k: set(rows.scores[rows.track_ids == k]) for k in set(rows.track_ids)}
    assert all(len(v) == 1 for v in per_track.values()) and len({v.pop() for v in per_track.values()}) > 10
    line = (out / "Car" / "0001.txt").read_text().splitlines()[0]
    assert len(line.split()) == 18
    records = load_records(out / "records" / "0001.npz")
    rec = next(r for r in records if r.class_name == "Car" and len(r.matches))
    assert rec.mahalanobis.shape == (len(rec.track_ids), len(rec.detection_indices))
    assert len(rec.confidence) == len(rec.matches) and ((rec.confidence > 0) & (rec.confidence <= 1)).all()
    r = cli("eval", "mot", kitti_root, "--results", out, "--split", "1", "--classes", "car", "--json")
    assert r.returncode == 0, r.stderr
    car = json.loads(r.stdout)["Car"]
    assert car["sAMOTA"] > 80 and set(car) >= {"sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG", "FP", "FN"}
    # --scores detection: each box its own detection's score (same tracks, same boxes); scored
    # with --exact-means it gives what the track-mean output gives under the published rules.
    raw = tmp_path / "raw"
    assert cli("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--out", raw, "--scores", "detection").returncode == 0
    raw_rows = read_objects(raw / "Car" / "0001.txt", with_score=True)
    assert np.array_equal(raw_rows.track_ids, rows.track_ids) and np.array_equal(raw_rows.cam_boxes, rows.cam_boxes)
    assert max(len(set(raw_rows.scores[raw_rows.track_ids == k])) for k in per_track) > 1
    r = cli("eval", "mot", kitti_root, "--results", raw, "--split", "1", "--classes", "car", "--json", "--exact-means")
    assert json.loads(r.stdout)["Car"]["sAMOTA"] == pytest.approx(car["sAMOTA"], abs=0.01)
    _assert_one_line_error(cli("track", kitti_root, "--detections", "pointrcnn", "--out", tmp_path / "o", "--scores", "max"), "--scores")


def test_track_min_score_drops_whole_low_score_tracks(kitti_root, tmp_path):
    from ssda_core.data.kitti import read_objects

    args = ("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--classes", "Car,Pedestrian")
    assert cli(*args, "--out", tmp_path / "all").returncode == 0
    r = cli(*args, "--out", tmp_path / "kept", "--min-score", "car=3")
    assert r.returncode == 0, r.stderr
    every = read_objects(tmp_path / "all" / "Car" / "0001.txt", with_score=True)
    kept = read_objects(tmp_path / "kept" / "Car" / "0001.txt", with_score=True)
    assert (every.scores < 3).any() and len(kept) == (every.scores >= 3).sum()
    assert set(kept.track_ids) == set(every.track_ids[every.scores >= 3])  # whole tracks: one score each
    # A class not named keeps every box.
    assert (tmp_path / "kept" / "Pedestrian" / "0001.txt").read_text() == (tmp_path / "all" / "Pedestrian" / "0001.txt").read_text()
    for bad, says in (("car=x", "Car's threshold must be a finite number"), ("truck=3", "Class=number pairs"), ("nan", "got 'nan'")):
        _assert_one_line_error(cli(*args, "--out", tmp_path / "o", "--min-score", bad), says)


def test_track_nan_detection_exits_2(kitti_root, tmp_path):
    root = _copy_seq(kitti_root, tmp_path)
    _corrupt_detection(root, row=6, column=10, value="nan")
    _assert_one_line_error(cli("track", root, "--detections", "pointrcnn", "--out", tmp_path / "o"), "0012.txt:7", "NaN")


def test_track_unknown_class_and_source_exit_2(kitti_root, tmp_path):
    root = _copy_seq(kitti_root, tmp_path)
    _assert_one_line_error(cli("track", root, "--detections", "pointrcnn", "--classes", "truck", "--out", tmp_path / "o"), "unknown class 'truck'")
    _assert_one_line_error(cli("track", root, "--detections", "nope", "--out", tmp_path / "o"), "no detection source 'nope'")


def test_eval_missing_sequence_exits_2(kitti_root, tmp_path):
    (tmp_path / "res" / "Car").mkdir(parents=True)
    (tmp_path / "res" / "Car" / "0001.txt").write_text("")
    _assert_one_line_error(cli("eval", "mot", kitti_root, "--results", tmp_path / "res", "--classes", "Car"), "missing sequence 0006")


def test_an_error_naming_several_settings_names_each_flag(kitti_root, tmp_path):
    # The library's message names settings (min_iou, exact_means, metrics); the CLI writes flags.
    r = cli("eval", "mot", kitti_root, "--results", tmp_path, "--metrics", "hota", "--exact-means")
    assert r.returncode == 2 and r.stderr.strip() == ("error: --min-iou and --exact-means are options of --metrics clear "
                                                      "(HOTA averages its own 19 thresholds)"), r.stderr


def test_precision_is_chosen_on_every_embedding_command(tmp_path):
    """Issue 31: `--precision fp32` forces float32 on any machine (a run repeats exactly where
    auto would pick bfloat16); every command that embeds takes it; a bad one is one line."""
    assert cli("simulate", "--out", tmp_path / "w", "--sequences", "1", "--frames", "6", "--actors", "5").returncode == 0
    assert cli("pseudo-label", tmp_path / "w", "--detections", "simulated", "--split", "all", "--min-points", "5",
                   "--out", tmp_path / "p").returncode == 0
    r = cli("train", tmp_path / "p", "--out", tmp_path / "m.pt", "--epochs", "1", "--batch-size", "8",
                "--batches-per-epoch", "1", "--precision", "fp32", "--json")
    assert r.returncode == 0, r.stderr
    assert "fp32 (forced)" in json.loads(r.stdout)["compute"]
    for command in (["train"], ["eval", "sot"], ["experiment", "paper"], ["fit-association"], ["sequence"], ["track"], ["demo"]):
        assert "--precision" in cli(*command, "--help").stdout, command
    r = cli("train", tmp_path / "p", "--out", tmp_path / "n.pt", "--precision", "fp64")
    assert r.returncode == 2 and "Invalid value for '--precision'" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_every_command_has_help():
    for cmd in (["info"], ["track"], ["eval", "mot"], ["fit-covariance"], ["demo"]):
        r = cli(*cmd, "--help")
        assert r.returncode == 0 and "--help" in r.stdout, cmd


def test_fit_covariance_writes_a_loadable_config(kitti_root, tmp_path):
    from ssda_core.tracking.tracker import TrackerConfig

    out = tmp_path / "cov.json"
    r = cli("fit-covariance", kitti_root, "--detections", "pointrcnn", "--split", "0,2", "--out", out, "--classes", "Car")
    assert r.returncode == 0, r.stderr
    cfg = TrackerConfig.load(out)
    car = cfg.for_class("Car")
    # Detections are noisier along the viewing direction (x) than across it (y) for cars.
    assert car.R[0] > car.R[1] > 0
    data = json.loads(out.read_text())
    assert data["source"]["counts"]["Car"]["matched_detections"] > 500


@pytest.mark.slow
def test_demo_runs_the_pipeline_on_the_built_in_world(tmp_path):
    r = cli("demo", "--out", tmp_path / "d", "--sequences", "3", "--frames", "10", "--render-every", "5", "--setting", "2hz")
    assert r.returncode == 0, r.stderr
    assert "SOT accuracy" in r.stdout and "| Car |" in r.stdout and "rerun " in r.stdout
    # It says what it found: each effect with its interval, in words.
    assert "Trained minus random-init:" in r.stdout and "Appearance minus motion-only AMOTA:" in r.stdout
    assert any(w in r.stdout for w in ("no measurable difference", ": better", ": worse", "not measurable here"))
    numbers = json.loads((tmp_path / "d" / "summary.json").read_text())
    # The paper's 2 Hz key frames: one test sequence here, so no tracking interval to read.
    assert numbers["frame_rate_hz"] == 2.0 and "at 2 Hz, where motion alone makes" in r.stdout
    assert json.loads((tmp_path / "d" / "data" / "dataset.json").read_text())["frame_period_s"] == 0.5
    assert "AMOTA: " in r.stdout and "not decidable from one test group" in r.stdout.split("AMOTA: ")[1].splitlines()[0]
    e = numbers["trained_minus_random_init"]
    assert e["ci_low"] <= e["effect"] <= e["ci_high"] and numbers["open"].split()[0].endswith("rerun")
    for name in ("summary.md", "mot.json", "demo.rrd", "report.html", "embedding.pt", "association_appearance.json",
                 "data/splits.json", "tracks_appearance/Car/0002.txt", "renders/0002_contact_sheet.png"):
        assert (tmp_path / "d" / name).is_file(), name
    # The recording tracks Cars with the appearance model the demo trained.

    from ssda_core.tracking.records import load_records

    recorded = _recorded_car_matches(tmp_path / "d" / "demo.rrd")
    tracked = {int(rec.frame): sorted(map(tuple, rec.matches.tolist()))
               for rec in load_records(tmp_path / "d" / "tracks_appearance" / "records" / "0002.npz")}
    assert recorded == tracked  # the same matches as the demo's appearance arm
    # Built aside and renamed: what it names is where it is, nothing partial is left.
    assert numbers["recording"] == str(tmp_path / "d" / "demo.rrd") and sorted(p.name for p in tmp_path.iterdir()) == ["d"]
    assert json.loads((tmp_path / "d" / ".ssda-output.json").read_text())["command"] == "demo"
    # A folder that is not an earlier demo is refused, --overwrite or not, and left as it was.
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    for flags in ((), ("--overwrite",)):
        r = cli("demo", "--out", tmp_path / "mine", "--sequences", "3", "--frames", "10", *flags)
        assert r.returncode == 2 and "was not made by ssda" in r.stderr
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"


@pytest.mark.slow
def test_the_readme_tour_runs_and_every_step_speaks_json(tmp_path):
    """The README's one-command-at-a-time tour on a tiny world, each step with --json."""
    sim, pl, ckpt = tmp_path / "sim", tmp_path / "pl", tmp_path / "self.pt"

    def step(*args):
        r = cli(*map(str, args), "--json")
        assert r.returncode == 0, (args, r.stderr)
        return json.loads(r.stdout)

    assert step("simulate", "--out", sim, "--sequences", "4", "--frames", "12")["sequences"] == 4
    assert step("pseudo-label", sim, "--detections", "simulated", "--out", pl)["detections"] > 0
    assert step("train", pl, "--out", ckpt, "--epochs", "1", "--batch-size", "8", "--batches-per-epoch", "2", "--lr", "1e-3")["epochs"] == 1
    assert 0 <= step("eval", "sot", sim, "--checkpoint", ckpt, "--split", "test", "--classes", "Car")["accuracy"] <= 100
    fit = step("fit-association", sim, "--detections", "simulated", "--split", "val", "--checkpoint", ckpt, "--out", tmp_path / "a.json")
    assert fit["features"] == ["m", "a", "d", "log m", "log a", "log d"]
    trk = step("track", sim, "--detections", "simulated", "--split", "test", "--association", tmp_path / "a.json",
               "--checkpoint", ckpt, "--out", tmp_path / "trk")
    assert trk["sequences"] == 1 and sum(trk["track_boxes"].values()) > 0
    assert "Car" in step("eval", "mot", sim, "--results", tmp_path / "trk", "--split", "test")
    # With renders: Open3D's renderer prints on stdout from native code, which must not reach --json.
    rec = step("sequence", sim, "--seq", "3", "--checkpoint", ckpt, "--out", tmp_path / "s.rrd", "--point-stride", "8",
               "--render", tmp_path / "renders", "--render-every", "6")
    assert rec["frames"] == 12 and Path(rec["path"]).is_file() and rec["open"].endswith(str(tmp_path / "s.rrd"))
    assert len(rec["renders"]) == 2


def test_ctrl_c_exits_130_and_leaves_nothing_at_out(tmp_path):
    """SIGINT while simulate writes: exit code 130, one line on stderr, no folder at --out and
    no partial folder left (typer hands Ctrl-C back as a return value; it used to exit 0)."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "sim"
    # SIGINT as a terminal delivers it, even where this test runs with it ignored (a background
    # job of a non-interactive shell passes SIG_IGN on, and Python then never raises Ctrl-C).
    p = subprocess.Popen([sys.executable, "-c", "from apps.cli import main; main()", "simulate", "--out", str(out),
                          "--sequences", "5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while not list(tmp_path.glob("sim.partial-*")) and time.time() < deadline and p.poll() is None:
        time.sleep(0.1)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "interrupted"
    assert not out.exists() and not list(tmp_path.glob("sim.partial-*"))


@pytest.mark.parametrize("args, needle", [
    (["--seq", "abc"], "no sequence 'abc'"),
    (["--seq", "1.5"], "no sequence '1.5'"),
    (["--seq", "scene-0003"], "KITTI sequence ids are numbers"),
    (["--seq", "0", "--frames", "10:5"], "empty range"),
])
def test_bad_sequence_and_frame_range_are_one_line(kitti_root, tmp_path, args, needle):
    r = cli("sequence", kitti_root, "--detections", "pointrcnn", *args, "--out", tmp_path / "x.rrd")
    assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_track_refuses_a_non_empty_out_and_overwrite_replaces_only_its_own_whole(kitti_root, tmp_path):
    """`track --out` an existing folder used to merge into it, keeping stale files; then
    --overwrite deleted whatever it named. It replaces only a folder track made."""
    out = tmp_path / "trk"
    out.mkdir()
    (out / "stale.txt").write_text("from an earlier run\n")
    args = ("track", kitti_root, "--detections", "pointrcnn", "--split", "0", "--classes", "Car", "--out", out)
    r = cli(*args)
    assert r.returncode == 2 and "not made by ssda" in r.stderr
    r = cli(*args, "--overwrite")
    assert r.returncode == 2 and "not made by ssda" in r.stderr
    assert (out / "stale.txt").is_file()
    (out / "stale.txt").unlink()
    assert cli(*args).returncode == 0  # an empty folder is taken
    (out / "stale.txt").write_text("from an earlier run\n")
    r = cli(*args)
    assert r.returncode == 2 and "exists and is not empty (use --overwrite" in r.stderr
    r = cli(*args, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert not (out / "stale.txt").exists() and (out / "Car" / "0000.txt").is_file()
    assert not list(tmp_path.glob("trk.partial-*"))


def test_a_failed_pseudo_label_leaves_nothing_at_out(tmp_path):
    """A run that stops on bad input (here: truth boxes asked of a dataset without labels for
    the split's sequences) leaves no --out and no partial folder."""
    from ssda_core.sim.world import SimConfig, write_dataset

    data = write_dataset(tmp_path / "sim", 3, SimConfig(frames=3, actors=3))
    (data / "training" / "label_02" / "0000.txt").unlink()
    r = cli("pseudo-label", data, "--detections", "gt", "--associations", "gt", "--split", "0", "--out", tmp_path / "pl")
    assert r.returncode == 2, r.stderr
    assert not (tmp_path / "pl").exists() and not list(tmp_path.glob("pl.partial-*"))


def test_sequence_without_truth_says_nothing_was_judged(tmp_path):
    """A detector's output alone: not "0 association errors" but that nothing was judged."""
    from ssda_core.sim.world import SimConfig, write_dataset

    data = write_dataset(tmp_path / "sim", 1, SimConfig(frames=3, actors=3))
    (data / "training" / "label_02" / "0000.txt").unlink()
    r = cli("sequence", data, "--detections", "simulated", "--out", tmp_path / "s.rrd", "--point-stride", "16")
    assert r.returncode == 0, r.stderr
    assert "no ground truth: associations not judged" in r.stdout and "association errors" not in r.stdout
    # The recording says so itself, in its log.
    from rerun.chunk import RrdReader

    from ssda_viz.debugger import NO_TRUTH

    texts = [t for c in RrdReader(tmp_path / "s.rrd").store().stream().filter(content="/log/errors", components="TextLog:text")
             for v in c.to_record_batch().column("TextLog:text").to_pylist() for t in v]
    assert NO_TRUTH in texts
    r = cli("sequence", data, "--detections", "simulated", "--out", tmp_path / "s.rrd", "--point-stride", "16", "--json")
    got = json.loads(r.stdout)
    assert got["judged"] is False and got["association_errors"] is None and got["points"] is True


def test_a_default_split_the_dataset_lacks_means_all_its_sequences(av2_root):
    """The split rule's default (val for scoring) on the AV2 sample, which has only "all": all
    its sequences, said on stderr; a named split it lacks is still an error."""
    args = ("eval", "sot", av2_root, "--checkpoint", "random-choice", "--frames", "116:118")
    r = cli(*args, "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["choices"] > 0 and "no 'val' split; using all its sequences" in r.stderr
    r = cli(*args, "--split", "val")
    assert r.returncode == 2 and "unknown split 'val'" in r.stderr


def test_sequence_tracks_with_the_options_of_track(tmp_path):
    """`sequence` takes track's tracker options: with --association it records the matches
    `track --association` makes on the same sequence; --classes leaves the others out."""

    from ssda_core.tracking.records import load_records

    sim = tmp_path / "sim"
    assert cli("simulate", "--out", sim, "--sequences", "4", "--frames", "15").returncode == 0
    r = cli("fit-association", sim, "--detections", "simulated", "--split", "val", "--out", tmp_path / "a.json")
    assert r.returncode == 0, r.stderr
    r = cli("track", sim, "--detections", "simulated", "--split", "3", "--classes", "Car", "--association",
                tmp_path / "a.json", "--matching", "hungarian", "--out", tmp_path / "trk", "--records")
    assert r.returncode == 0, r.stderr
    r = cli("sequence", sim, "--seq", "3", "--classes", "Car", "--association", tmp_path / "a.json", "--matching",
                "hungarian", "--point-stride", "16", "--out", tmp_path / "s.rrd", "--json")
    assert r.returncode == 0, r.stderr
    recorded = _recorded_car_matches(tmp_path / "s.rrd")
    tracked = {int(rec.frame): sorted(map(tuple, rec.matches.tolist())) for rec in load_records(tmp_path / "trk" / "records" / "0003.npz")
               if rec.class_name == "Car"}
    assert recorded == tracked and sum(len(v) for v in tracked.values()) > 10
    r = cli("sequence", sim, "--seq", "3", "--matching", "best", "--out", tmp_path / "x.rrd")
    assert r.returncode == 2 and "Invalid value for '--matching': 'best' is not one of 'greedy', 'hungarian'" in r.stderr


def test_sequence_records_any_trackers_results_judged(tmp_path, kitti_root):
    """`sequence --results DIR` records a peer's results folder (AB3DMOT's, shared) against the
    truth: every step of a track from one frame's box to the next is judged, so the kinds add up
    to the results' boxes minus their tracks; the per-track entities hold its boxes."""
    from rerun.chunk import RrdReader

    from ssda_core.data.kitti import read_objects

    ref = kitti_root / "reference-results" / "ab3dmot-2021"
    if not ref.is_dir():
        pytest.skip("the shared AB3DMOT reference results are absent")
    r = cli("sequence", kitti_root, "--seq", "1", "--results", ref, "--classes", "Car", "--out", tmp_path / "ab.rrd",
                "--frames", "0:120", "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    rows = read_objects(ref / "Car" / "0001.txt", with_score=True)
    rows = rows.select(rows.frames < 120)
    steps = len(rows) - len(np.unique(rows.track_ids))
    assert got["judged"] and sum(v for k, v in got["judgement"].items() if k != "missed") == steps > 100
    assert got["judgement"]["correct"] > got["judgement"]["truth_to_fp"]
    store = RrdReader(tmp_path / "ab.rrd").store()
    tid = int(rows.track_ids[0])
    boxes = [c for c in store.stream().filter(content=f"/world/track/{tid}", components="Boxes3D:centers")]
    drawn = sum(1 for c in boxes for v in c.to_record_batch().column("Boxes3D:centers").to_pylist() if v)
    assert drawn == int((rows.track_ids == tid).sum())  # (and emptied the frame after it ends)
    r = cli("sequence", kitti_root, "--seq", "1", "--results", ref, "--association", tmp_path / "a.json")
    assert r.returncode == 2 and "--results records a results folder" in r.stderr
    r = cli("sequence", kitti_root, "--seq", "1", "--results", tmp_path / "none")
    assert r.returncode == 2 and "results folder not found" in r.stderr


def test_sequence_compares_two_trackers(tmp_path, kitti_root):
    """`--results A --compare B`: both recorded and judged; a folder against itself differs
    nowhere, ssda against AB3DMOT (shared) in some frames, each listed once in log/compare."""
    from rerun.chunk import RrdReader

    ref = kitti_root / "reference-results" / "ab3dmot-2021"
    if not ref.is_dir():
        pytest.skip("the shared AB3DMOT reference results are absent")
    r = cli("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--classes", "Car", "--out", tmp_path / "ssda")
    assert r.returncode == 0, r.stderr
    args = ("sequence", kitti_root, "--seq", "1", "--classes", "Car", "--frames", "0:150", "--json")
    same = json.loads(cli(*args, "--results", ref, "--compare", ref, "--out", tmp_path / "s.rrd").stdout)
    assert same["compare"]["differing_frames"] == [] and same["compare"]["judgement"] == same["judgement"]
    r = cli(*args, "--results", tmp_path / "ssda", "--compare", ref, "--out", tmp_path / "c.rrd")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    frames = got["compare"]["differing_frames"]
    assert frames and frames == sorted(set(frames))
    store = RrdReader(tmp_path / "c.rrd").store()
    lines = [(f, t[0]) for c in store.stream().filter(content="/log/compare", components="TextLog:text")
             for f, t in zip(c.to_record_batch().column("frame").to_pylist(), c.to_record_batch().column("TextLog:text").to_pylist())]
    assert sorted(f for f, t in lines if t.startswith("frame ")) == frames
    # Each difference names the kind, both sides' counts and their tracks by class ("Car 53").
    assert all(" A " in t and ", B " in t and "Car " in t for f, t in lines if t.startswith("frame "))
    assert any("false positive carried on" in t for f, t in lines)  # not only association errors are compared
    # B's tracks are one entity each, as A's are.
    b_tracks = {p for p in store.schema().entity_paths() if p.startswith("/world/compare/")}
    assert len(b_tracks) > 5
    # Both sides' counts are printed.
    printed = cli(*args[:-1], "--results", tmp_path / "ssda", "--compare", ref, "--out", tmp_path / "c2.rrd").stdout
    assert f"B = {ref}: " in printed and f"A = {tmp_path / 'ssda'}: " in printed and "association errors (ID switch" in printed
    r = cli("sequence", kitti_root, "--seq", "1", "--compare", ref)
    assert r.returncode == 2 and "--compare DIR2 needs --results DIR" in r.stderr


def _recorded_car_matches(path) -> dict[int, list[tuple[int, int]]]:
    """frame -> the (track row, detection column) pairs a recording's Car matrices mark as
    matched; the recording holds Cars only."""
    from rerun.chunk import RrdReader

    store = RrdReader(path).store()
    paths = set(store.schema().entity_paths())
    assert "/association/Car/matrices" in paths and not any("Pedestrian" in p for p in paths)
    out = {}
    for chunk in store.stream().filter(content="/association/Car/matrices", components="Tensor:data"):
        batch = chunk.to_record_batch()
        for f, v in zip(batch.column("frame").to_pylist(), batch.column("Tensor:data").to_pylist()):
            _, t, d = (x["size"] if isinstance(x, dict) else x for x in v[0]["shape"])
            out[f] = sorted(map(tuple, np.argwhere(np.asarray(v[0]["buffer"], np.float32).reshape(4, t, d)[2] > 0).tolist()))
    return out


def test_the_cli_choices_are_the_librarys():
    """The flags' choices (typer checks them) name exactly what the library takes."""
    from typing import get_args

    from apps import options
    from ssda_core.embedding.compute import DEVICES
    from ssda_core.embedding.pseudo_labels import CROP_BOXES
    from ssda_core.engine import ENGINES
    from ssda_core.pipelines.paper import PROFILES
    from ssda_core.pipelines.track import RESULTS_FORMATS, SCORE_MODES

    assert get_args(options.CropBox) == CROP_BOXES and get_args(options.Device) == DEVICES
    assert get_args(options.EngineKind) == ENGINES and get_args(options.Profile) == tuple(PROFILES)
    assert get_args(options.ScoreMode) == SCORE_MODES and get_args(options.ResultsFormat) == RESULTS_FORMATS
    from ssda_core.embedding.compute import PRECISIONS
    from ssda_viz.recording import COORDINATES

    assert get_args(options.Coordinates) == COORDINATES and get_args(options.Precision) == PRECISIONS
    from ssda_core.evaluation.postprocess import SCORE_FILTERS

    assert get_args(options.ScoreFilter) == SCORE_FILTERS
    from ssda_core.pipelines.paper import SETTINGS

    assert get_args(options.WorldSetting) == tuple(SETTINGS)


def test_the_cli_is_thin():
    """apps/cli.py parses, calls one library function per command and prints (issue 29: at most
    500 lines); the tracker is made and stepped only in the one frame stream."""
    import re

    root = Path(__file__).resolve().parents[2]
    for module in ("cli.py", "experiment.py"):  # the experiment command group has a module of its own
        assert len((root / "apps" / module).read_text().splitlines()) <= 500, module
    makers = [p.relative_to(root).as_posix() for pkg in ("ssda_core", "ssda_viz", "apps") for p in (root / pkg).rglob("*.py")
              if re.search(r"\bTracker\(|\.step\(\s*f\b", p.read_text())]
    assert makers == ["ssda_core/tracking/stream.py"], makers


def test_every_name_the_cli_uses_is_defined():
    """apps/cli.py takes its shared options by ``from apps.options import *`` (ruff cannot check
    those names): each name it reads is a builtin, its own, imported by name, or in
    apps.options.__all__ (a parser missing from it failed only when its command ran)."""
    import ast
    import builtins

    import apps.options

    root = Path(__file__).resolve().parents[2]
    tree = ast.parse((root / "apps" / "cli.py").read_text())
    known = set(dir(builtins)) | set(apps.options.__all__)
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            known.add(node.name)
        if isinstance(node, (ast.FunctionDef, ast.Lambda)):
            known.update(a.arg for a in node.args.args + node.args.kwonlyargs)
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            known.update((a.asname or a.name).split(".")[0] for a in node.names)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            known.add(node.id)
        elif isinstance(node, ast.comprehension):
            known.update(n.id for n in ast.walk(node.target) if isinstance(n, ast.Name))
    used = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    assert not used - known, sorted(used - known)
