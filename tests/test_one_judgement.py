"""One judgement under every surface (issue 29): on KITTI val with PointRCNN, ``report --json``,
``sequence --json``, the recordings' own logged judgements, the window's and the experiment's
pseudo-label table count every kind alike; a window of frames is judged as the full run judges it."""

import json
from collections import Counter

import pytest
from conftest import cli_in_process
from rerun.chunk import RrdReader

from ssda_core.evaluation.judgement import COUNTED, KIND_NAMES, KINDS, MISSED, FrameJudge
from ssda_core.tracking.stream import track_frames
from ssda_viz import recording as R

pytestmark = pytest.mark.slow


def _texts(store, entity: str) -> list[tuple[int, str]]:
    out = []
    for chunk in store.stream().filter(content=f"/{entity}", components="TextLog:text"):
        batch = chunk.to_record_batch()
        for frame, texts in zip(batch.column("frame").to_pylist(), batch.column("TextLog:text").to_pylist()):
            out.extend((frame, t) for t in texts)
    return sorted(out)


def _recorded_counts(path) -> Counter:
    """The kinds a recording holds: each association's judgement under track/<id>/judgement, and
    the missed matches' lines in the error log."""
    store = RrdReader(path).store()
    counts = Counter()
    for p in store.schema().entity_paths():
        if p.startswith(f"/{R.PATH_TRACK_SERIES}/") and p.endswith("/judgement"):
            counts.update(t for _, t in _texts(store, p[1:]))
    counts[MISSED] = sum(KIND_NAMES[MISSED] in t for _, t in _texts(store, R.PATH_MISSED_LOG))
    return counts


VAL = ("0001", "0006", "0008", "0010", "0012", "0013", "0014", "0015", "0016", "0018", "0019")  # seqmap.val


def test_val_is_the_seqmap(kitti_dataset):
    assert tuple(s.name for s in kitti_dataset.sequences("val")) == VAL


@pytest.mark.parametrize("name", VAL)
def test_every_surface_counts_kitti_val_alike(tmp_path, kitti_root, kitti_dataset, name):
    """One sequence of KITTI val per test (they spread over the suite's workers); equal on each
    sequence, the surfaces are equal on the split."""
    from ssda_core.embedding.pseudo_labels import track_rows
    from ssda_core.pipelines.paper import pseudo_label_errors
    from ssda_viz.window import collect

    seq_id = str(int(name))
    code, out, err = cli_in_process("report", kitti_root, "--detections", "pointrcnn", "--split", seq_id, "--json",
                                    "--out", tmp_path / "report.html")
    assert code == 0, err
    got = json.loads(out)["all"]
    report = {**got["kinds"], MISSED: got["missed"]}

    rrd = tmp_path / f"{name}.rrd"
    code, out, err = cli_in_process("sequence", kitti_root, "--seq", name, "--detections", "pointrcnn", "--out", rrd, "--json")
    assert code == 0, err
    sequence_json = json.loads(out)["judgement"]
    recorded = _recorded_counts(rrd)
    s = kitti_dataset.sequence(name)
    window = Counter()
    for v in collect(s, "pointrcnn")[0]:
        window.update(v.judged.counts())
    table = pseudo_label_errors([track_rows(s, "pointrcnn", "tracker")[0]])["counts"]

    assert report["correct"] > 0 and report["fp_to_fp"] > 0
    assert sequence_json == report
    assert {k: recorded[k] for k in COUNTED} == report
    assert {k: window[k] for k in COUNTED} == report
    assert table == {k: report[k] for k in KINDS}


def test_the_split_has_every_kind(kitti_root, tmp_path):
    """Across val every kind occurs, so the per-sequence equalities above test each of them."""
    code, out, err = cli_in_process("report", kitti_root, "--detections", "pointrcnn", "--split", "val", "--json",
                                    "--out", tmp_path / "report.html")
    assert code == 0, err
    got = json.loads(out)["all"]
    assert all(got["kinds"][k] > 0 for k in KINDS) and got["missed"] > 0


def test_a_window_of_frames_is_judged_as_the_full_run(tmp_path, kitti_root, kitti_dataset):
    """``sequence --frames 20:30`` on sequence 19 tracks from frame 0: its counts and its error
    log are the full run's in frames 20-29 (restarting the tracker at 20 found 1 error of 6)."""
    judge, lines, counts = FrameJudge(), [], Counter()
    for step in track_frames(kitti_dataset.sequence("0019"), "pointrcnn"):
        if step.index >= 30:
            break
        j = judge.judge(step)
        if step.index >= 20:
            counts.update(j.counts())
            lines += [(step.index, j.describe(i)) for i in range(len(j)) if j.kind[i] != "correct"]
    assert sum(1 for _, t in lines if "false positive carried on" not in t) >= 2

    rrd = tmp_path / "w.rrd"
    code, out, err = cli_in_process("sequence", kitti_root, "--seq", "0019", "--detections", "pointrcnn",
                                    "--frames", "20:30", "--out", rrd, "--json")
    assert code == 0, err
    got = json.loads(out)
    assert got["frames"] == 10
    assert got["judgement"] == {k: counts[k] for k in COUNTED}
    store = RrdReader(rrd).store()
    logged = [(f, t) for path in (R.PATH_ERROR_LOG, R.PATH_MISSED_LOG, R.PATH_CARRIED_LOG)
              for f, t in _texts(store, path) if t.startswith("frame ")]
    assert sorted(logged) == sorted(lines)
