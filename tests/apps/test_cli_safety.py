"""Nothing a user owns is lost, nothing loaded runs code, every mistake is one line (issue 28).

Each probe runs the real command line on real files in a temporary tree with decoys around the
dataset; the decoys are hashed before and after. Most run ``apps.cli.main`` in this process
(``cli_in_process``: the same code as the console script without its start-up), the signal and
console-script ones in a subprocess.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, cli_in_process, one_line, run_cli, tree_digest

from ssda_core.sim.world import SimConfig, write_dataset


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A small simulated dataset and pseudo-labels made from it, copied into each test's tree."""
    root = tmp_path_factory.mktemp("template")
    write_dataset(root / "parent" / "data", 3, SimConfig(frames=8, actors=6), seed=1)
    code, _, err = cli_in_process("pseudo-label", root / "parent/data", "--detections", "simulated", "--split", "0,1,2",
                                  "--out", root / "pl")
    assert code == 0, err
    return root


@pytest.fixture
def tree(template, tmp_path):
    """The template's dataset among decoys: a sibling, a working folder and a HOME of their own."""
    root = tmp_path / "tree"
    shutil.copytree(template, root, symlinks=True)
    (root / "parent/sibling").mkdir()
    (root / "parent/sibling/notes.md").write_text("mine\n")
    (root / "parent/thesis.md").write_text("chapter 1\n")
    (root / "work").mkdir()
    (root / "work/draft.tex").write_text("thesis\n")
    (root / "home").mkdir()
    (root / "home/.bashrc").write_text("# mine\n")
    return root


def run(tree: Path, *args) -> tuple[int, str, str]:
    return cli_in_process(*args, cwd=tree / "work", home=tree / "home")


# ---------------------------------------------------------------- --out never destroys

DATA = "../parent/data"


@pytest.mark.parametrize("out, said", [
    (DATA, "is an input of this command"),
    ("../parent", "holds an input"),
    (DATA + "/training", "is inside an input"),
    (".", "is the working folder"),
    ("..", "holds"),
    ("~", "is your home folder"),
])
def test_track_overwrite_never_deletes_an_input_or_a_working_folder(tree, out, said):
    before = tree_digest(tree)
    code, _, err = run(tree, "track", DATA, "--detections", "simulated", "--out", tree / "home" if out == "~" else out,
                       "--overwrite")
    one_line(code, err, said)
    assert tree_digest(tree) == before


@pytest.mark.parametrize("target", ["../parent/data", "../parent/sibling", "../nowhere", "../empty"])
def test_a_symbolic_link_as_out_is_one_line(tree, target):
    (tree / "empty").mkdir(exist_ok=True)
    (tree / "work/link").symlink_to(target)
    before = tree_digest(tree)
    code, _, err = run(tree, "track", DATA, "--detections", "simulated", "--out", "link", "--overwrite")
    one_line(code, err, "is a symbolic link")
    assert tree_digest(tree) == before


def test_overwrite_refuses_a_folder_ssda_did_not_make(tree):
    before = tree_digest(tree)
    code, _, err = run(tree, "track", DATA, "--detections", "simulated", "--out", "../parent/sibling", "--overwrite")
    one_line(code, err, "was not made by ssda")
    code, _, err = run(tree, "simulate", "--out", "../parent/sibling", "--overwrite", "--sequences", "1", "--frames", "2")
    one_line(code, err, "was not made by ssda")
    # A dataset that simulate made is not track's to replace either.
    code, _, err = run(tree, "track", DATA, "--detections", "simulated", "--out", "../pl", "--overwrite")
    one_line(code, err, "made by ssda-viz pseudo-label, not track")
    assert tree_digest(tree) == before


def test_overwrite_replaces_the_commands_own_output_whole(tree):
    args = ("track", DATA, "--detections", "simulated", "--out", "trk")
    assert run(tree, *args)[0] == 0
    (tree / "work/trk/stale.txt").write_text("from an earlier run\n")
    one_line(*run(tree, *args)[::2], "exists and is not empty (use --overwrite")
    assert run(tree, *args, "--overwrite")[0] == 0
    assert not (tree / "work/trk/stale.txt").exists() and (tree / "work/trk/Car/0000.txt").is_file()
    assert not list((tree / "work").glob("*.partial-*")) and not list((tree / "work").glob(".trk.old-*"))


def test_demo_takes_no_folder_as_its_own_by_a_file_name(tree):
    """A folder holding a summary.json (and a user's thesis/) used to be replaced without
    --overwrite; only a folder the demo marked is its own now."""
    folder = tree / "work/results"
    (folder / "thesis").mkdir(parents=True)
    (folder / "thesis/ch1.tex").write_text("mine\n")
    (folder / "summary.json").write_text("{}\n")
    (folder / "demo.rrd").write_text("not a recording\n")
    before = tree_digest(tree)
    for flags in ((), ("--overwrite",)):
        code, _, err = run(tree, "demo", "--out", "results", *flags)
        one_line(code, err, "was not made by ssda")
    code, _, err = run(tree, "experiment", "paper", "--out", "..", "--profile", "smoke")
    one_line(code, err, "holds")
    assert tree_digest(tree) == before


def test_sequence_render_never_replaces_the_dataset(tree):
    before = tree_digest(tree)
    code, _, err = run(tree, "sequence", DATA, "--render", DATA, "--overwrite", "--out", "s.rrd")
    one_line(code, err, "is an input of this command")
    assert tree_digest(tree) == before


@pytest.mark.parametrize("command", [
    ["fit-covariance", DATA, "--detections", "simulated", "--out"],
    ["report", DATA, "--detections", "simulated", "--split", "0", "--out"],
    ["sequence", DATA, "--out"],
    ["fit-association", DATA, "--detections", "simulated", "--split", "0", "--out"],
])
def test_single_file_outputs_are_never_an_input_or_a_folder(tree, command):
    before = tree_digest(tree)
    one_line(*run(tree, *command, DATA + "/seqmap.val")[::2], "is inside an input")
    one_line(*run(tree, *command, DATA + "/splits.json")[::2], "is inside an input")
    one_line(*run(tree, *command, "../parent/sibling")[::2], "is a folder")
    assert tree_digest(tree) == before


def test_train_never_writes_its_checkpoint_into_the_pseudo_labels(tree):
    before = tree_digest(tree)
    one_line(*run(tree, "train", "../pl", "--out", "../pl/model.pt")[::2], "is inside an input")
    assert tree_digest(tree) == before


# ---------------------------------------------------------------- usage errors

@pytest.mark.parametrize("args, needle", [
    (["bogus"], "No such command 'bogus'"),
    (["info", "--bogus"], "No such option: --bogus"),
    (["info"], "Missing argument"),
    (["simulate", "--out", "x", "--sequences", "abc"], "Invalid value for '--sequences'"),
    (["train", "x", "--out", "m.pt", "--batch-size", "1e8"], "Invalid value for '--batch-size'"),
])
def test_usage_errors_are_one_line_and_exit_2(tree, args, needle):
    one_line(*run(tree, *args)[::2], needle, "--help")


def test_the_console_script_set_up_installed_prints_one_line():
    script = Path(sys.executable).parent / "ssda-viz"
    if not script.exists():
        pytest.skip("no ssda-viz console script beside this interpreter (run make setup)")
    r = subprocess.run([str(script), "bogus"], capture_output=True, text=True, timeout=120)
    one_line(r.returncode, r.stderr, "No such command 'bogus'")


# ---------------------------------------------------------------- limits before work

@pytest.mark.parametrize("args, needle", [
    (["simulate", "--out", "s", "--seed", "-1"], "--seed must be 0.."),
    (["simulate", "--out", "s", "--frames", "1000000000"], "--frames must be 1..100,000"),
    (["simulate", "--out", "s", "--sequences", "100000"], "--sequences must be 1..9,999"),
    (["simulate", "--out", "s", "--actors", "100000000"], "--actors must be 0..10,000"),
    (["train", "../pl", "--out", "m.pt", "--lr", "nan"], "--lr must be a finite number"),
    (["train", "../pl", "--out", "m.pt", "--lr", "inf"], "--lr must be a finite number"),
    (["train", "../pl", "--out", "m.pt", "--lr", "-1"], "--lr must be a finite number"),
    (["train", "../pl", "--out", "m.pt", "--batch-size", "100000000"], "--batch-size must be 1..65,536"),
])
def test_impossible_numbers_are_refused_before_any_work(tree, args, needle):
    before = tree_digest(tree)
    one_line(*run(tree, *args)[::2], needle)
    assert tree_digest(tree) == before


def _results(tree: Path, row: str) -> Path:
    """A results folder for sequence 0000 whose Car file has one row changed."""
    out = tree / "work/res"
    code, _, err = run(tree, "track", DATA, "--detections", "simulated", "--split", "0", "--classes", "Car", "--out", out)
    assert code == 0, err
    path = out / "Car/0000.txt"
    lines = path.read_text().splitlines()
    lines[0] = row.format(*lines[0].split(" ", 2))
    path.write_text("\n".join(lines) + "\n")
    return out


@pytest.mark.parametrize("row, needle", [
    ("2.5 {1} {2}", "frame and track id must be integers"),
    ("{0} 3.5 {2}", "frame and track id must be integers"),
    ("{0} -4 {2}", "negative track id -4"),
    ("{0} 1e20 {2}", "past the limit of 2^53"),
    ("500 {1} {2}", "past the sequence's 8 frames"),
])
def test_results_rows_out_of_bounds_are_one_line(tree, row, needle):
    res = _results(tree, row)
    one_line(*run(tree, "sequence", DATA, "--seq", "0", "--results", res, "--classes", "Car", "--out", "r.rrd")[::2],
             "res/Car/0000.txt", needle)


def test_a_huge_results_file_is_refused_before_it_is_read(tree):
    res = _results(tree, "{0} {1} {2}")
    with open(res / "Car/0000.txt", "r+b") as f:
        f.truncate(300 * 2**20)  # sparse: 300 MiB by stat, no disk used
    one_line(*run(tree, "sequence", DATA, "--seq", "0", "--results", res, "--classes", "Car", "--out", "r.rrd")[::2],
             "res/Car/0000.txt", "300 MiB, over the 256 MiB", "refused unread")


def test_a_folder_named_like_a_label_file_is_no_sequence(tree):
    (tree / "parent/data/training/label_02/0099.txt").mkdir()
    code, out, err = run(tree, "info", DATA, "--json")
    assert code == 0, err
    assert json.loads(out)["sequence_ids"] == [0, 1, 2]


def test_bad_shards_are_named_by_their_own_file(tree):
    pl = tree / "pl"
    (pl / "0000.crops.npy").write_bytes(b"not numpy")
    one_line(*run(tree, "train", "../pl", "--out", "m.pt")[::2], "0000.crops.npy", "unreadable crops")
    np.save(pl / "0000.crops.npy", np.zeros((3, 150, 3), np.float16))  # a row count the meta does not have
    one_line(*run(tree, "train", "../pl", "--out", "m.pt")[::2], "0000.meta.npz", "one row per crop")
    np.save(pl / "0000.crops.npy", np.zeros((3, 150), np.float16))
    one_line(*run(tree, "train", "../pl", "--out", "m.pt")[::2], "0000.crops.npy", "expected (rows, points, 3)")


def test_json_nested_100000_deep_is_one_line(tree):
    deep = "[" * 100_000 + "]" * 100_000
    (tree / "parent/data/splits.json").write_text(deep)
    one_line(*run(tree, "info", DATA)[::2], "splits.json", "nested deeper")
    (tree / "parent/data/splits.json").unlink()
    (tree / "work/assoc.json").write_text(deep)
    one_line(*run(tree, "track", "../parent/data", "--detections", "simulated", "--out", "t", "--association",
                  "assoc.json")[::2], "assoc.json", "nested deeper")


# ---------------------------------------------------------------- checkpoints never run code

class _Payload:
    """Pickles as a call that creates a file: what a crafted checkpoint does on a plain load."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return (Path.touch, (self.path,))


def test_a_crafted_checkpoint_runs_nothing(tree):
    import torch

    from ssda_core.embedding.model import PointNetEmbedding

    flag = tree / "work/RAN"
    torch.save({"architecture": "ssda-pointnet-v1", "model": PointNetEmbedding().state_dict(), "x": _Payload(flag)},
               tree / "work/evil.pt")
    torch.load(tree / "work/evil.pt", weights_only=False)  # the payload is live: a plain load runs it
    assert flag.exists()
    flag.unlink()
    for args in (["eval", "sot", DATA, "--checkpoint", "evil.pt", "--split", "0"],
                 ["fit-association", DATA, "--detections", "simulated", "--checkpoint", "evil.pt", "--out", "a.json"],
                 ["sequence", DATA, "--checkpoint", "evil.pt", "--out", "s.rrd"]):
        one_line(*run(tree, *args)[::2], "evil.pt", "refused, and nothing of it run")
        assert not flag.exists(), args


def test_a_real_checkpoint_still_loads_and_resumes(tree):
    args = ("train", "../pl", "--out", "m.pt", "--epochs", "1", "--batches-per-epoch", "1", "--batch-size", "4")
    code, _, err = run(tree, *args)
    assert code == 0, err
    code, _, err = run(tree, *args[:4], "--epochs", "2", *args[6:], "--resume", "--json")
    assert code == 0, err


# ---------------------------------------------------------------- Ray addresses

# In a subprocess: this test process may already be connected to the test run's Ray.

def test_a_ray_address_where_nothing_listens_is_one_line(tree):
    t0 = time.monotonic()
    r = run_cli("track", DATA, "--detections", "simulated", "--out", "t", "--engine", "ray", "--address", "127.0.0.1:1",
                cwd=tree / "work")
    one_line(r.returncode, r.stderr, "--address 127.0.0.1:1", "no Ray cluster there")
    assert time.monotonic() - t0 < 60
    assert not (tree / "work/t").exists()


def test_a_relative_dataset_path_reaches_the_ray_tasks(tree, ray_local):
    """A task runs in its worker's folder: the dataset is passed to it by its absolute path."""
    from ssda_core.data.datasets import open_dataset
    from ssda_core.engine import Engine, SequenceRef, sequence_jobs
    from ssda_core.tracking.covariance import fit_covariances

    ray = Engine("ray", workers=2)
    old = os.getcwd()
    os.chdir(tree / "work")
    try:
        refs = sequence_jobs(open_dataset(DATA), None, ray)
        assert all(isinstance(r, SequenceRef) and Path(r.root) == (tree / "parent/data").resolve() for r in refs)
        remote = fit_covariances(refs, "simulated", ("Car",), engine=ray)  # the tasks open the dataset
    finally:
        os.chdir(old)
    assert remote[0].to_json() == fit_covariances(open_dataset(tree / "parent/data").sequences(None), "simulated",
                                                  ("Car",))[0].to_json()


def test_a_ray_client_address_without_the_client_extra_is_one_line(tree):
    import socket

    pytest.importorskip("ray")
    try:
        import ray.util.client.worker  # noqa: F401 - present with ray[client]
        pytest.skip("Ray's client extra is installed here")
    except ImportError:
        pass
    with socket.create_server(("127.0.0.1", 0)) as server:  # something answers; it is no Ray client server
        port = server.getsockname()[1]
        r = run_cli("track", DATA, "--detections", "simulated", "--out", "t", "--engine", "ray", "--address",
                    f"ray://127.0.0.1:{port}", cwd=tree / "work")
        one_line(r.returncode, r.stderr, "needs Ray's client")


# ---------------------------------------------------------------- signals and a full disk

def _start_simulate(tmp_path: Path, out: Path) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", "from apps.cli import main; main()", "simulate", "--out", str(out),
                          "--sequences", "5"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                         start_new_session=True)
    deadline = time.time() + 60
    while not list(tmp_path.glob(f"{out.name}.partial-*")) and time.time() < deadline and p.poll() is None:
        time.sleep(0.1)
    time.sleep(0.5)
    return p


@pytest.mark.parametrize("sig, code, name", [(signal.SIGTERM, 143, "SIGTERM"), (signal.SIGHUP, 129, "SIGHUP")])
def test_sigterm_and_sighup_clean_up_like_ctrl_c(tmp_path, sig, code, name):
    out = tmp_path / "sim"
    p = _start_simulate(tmp_path, out)
    assert list(tmp_path.glob("sim.partial-*")), "the run never started writing"
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert err.strip().splitlines()[-1] == f"terminated ({name})"
    assert not out.exists() and not list(tmp_path.glob("sim.partial-*"))


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs (needs root and a kernel that lets it mount; skipped elsewhere)."""
    where = tmp_path / "disk"
    where.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(where)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {r.stderr.decode().strip()}")
    yield where
    subprocess.run(["umount", "-l", str(where)], check=False)


def test_a_full_disk_is_one_line_and_leaves_nothing(small_disk, tree):
    (small_disk / "mine.txt").write_text("kept\n")
    r = subprocess.run([sys.executable, "-c", "from apps.cli import main; main()", "simulate", "--out",
                        str(small_disk / "sim"), "--sequences", "2", "--frames", "20"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    # Its 80 MB of sweeps cannot fit in 2 MiB: refused before the first frame, from their size.
    line = one_line(r.returncode, r.stderr, "the simulated world needs about 80 MB and the disk has 2.1 MB free",
                    exit_code=1)
    assert str(small_disk / "sim") in line and "nothing half-written was kept" in line
    assert sorted(p.name for p in small_disk.iterdir()) == ["mine.txt"]
    # Where the disk fills part-way (track checks no size first): the same one line, nothing left.
    r = subprocess.run([sys.executable, "-c", "from apps.cli import main; main()", "track", str(tree / "parent/data"),
                        "--detections", "simulated", "--out", str(small_disk / "t")],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    if r.returncode == 0:  # the results fitted: fill the disk and try again
        shutil.rmtree(small_disk / "t")
        try:
            with open(small_disk / "filler", "wb") as f:
                f.write(b"\0" * (2 * 2**20))
        except OSError:  # full: as meant
            pass
        r = subprocess.run([sys.executable, "-c", "from apps.cli import main; main()", "track",
                            str(tree / "parent/data"), "--detections", "simulated", "--out", str(small_disk / "t")],
                           capture_output=True, text=True, cwd=ROOT, timeout=300)
    one_line(r.returncode, r.stderr, "No space left on device", small_disk / "t", exit_code=1)  # the output named
    assert not (small_disk / "t").exists() and not list(small_disk.glob("t.partial-*"))


# ---------------------------------------------------------------- nuScenes tables

@pytest.fixture(scope="module")
def nuscenes_template(tmp_path_factory):
    pytest.importorskip("nuscenes")
    from ssda_core.sim.nuscenes_format import write_nuscenes_dataset

    root = tmp_path_factory.mktemp("nus")
    write_nuscenes_dataset(root / "data", 1, SimConfig(frames=10, actors=4), seed=3)
    return root / "data"


@pytest.fixture
def nus(nuscenes_template, tmp_path):
    data = tmp_path / "nus"
    shutil.copytree(nuscenes_template, data)
    (tmp_path / "outside.bin").write_bytes(np.zeros(5 * 10, np.float32).tobytes())
    return data


def _table(data: Path, name: str):
    return data / "v1.0-mini" / f"{name}.json", json.loads((data / "v1.0-mini" / f"{name}.json").read_text())


def _first_lidar_record(data: Path):
    path, rows = _table(data, "sample_data")
    return path, rows, next(k for k, r in enumerate(rows) if r["is_key_frame"] and r["filename"].endswith(".bin"))


def _pseudo_label(data: Path, tmp: Path):
    return cli_in_process("pseudo-label", data, "--detections", "simulated", "--split", "all", "--out", tmp / "pl")


@pytest.mark.parametrize("name, needle", [("../outside.bin", "leads outside the dataset root"),
                                          ("/etc/sweep.pcd.bin", "is absolute")])
def test_a_table_never_makes_ssda_read_outside_the_dataset(nus, tmp_path, name, needle):
    path, rows, k = _first_lidar_record(nus)
    rows[k]["filename"] = name
    path.write_text(json.dumps(rows))
    one_line(*_pseudo_label(nus, tmp_path)[::2], "sample_data.json", rows[k]["token"], needle)
    assert not (tmp_path / "pl").exists()


def test_a_fifo_as_a_sweep_is_refused_before_it_is_opened(nus, tmp_path):
    path, rows, k = _first_lidar_record(nus)
    sweep = nus / rows[k]["filename"]
    sweep.unlink()
    os.mkfifo(sweep)  # opening it to read would block forever
    one_line(*_pseudo_label(nus, tmp_path)[::2], rows[k]["filename"], "not a regular file")


@pytest.mark.parametrize("table", ["sample", "sample_annotation"])
def test_duplicate_tokens_are_refused(nus, tmp_path, table):
    path, rows = _table(nus, table)
    rows.append(dict(rows[0]))
    path.write_text(json.dumps(rows))
    one_line(*cli_in_process("info", nus)[::2], f"{table}.json", f"record {len(rows) - 1}", "also record 0's")


def test_a_scene_table_nested_100000_deep_is_one_line(nus):
    (nus / "v1.0-mini/scene.json").write_text("[" * 100_000 + "]" * 100_000)
    one_line(*cli_in_process("info", nus)[::2], "scene.json", "nested deeper")


# ---------------------------------------------------------------- the new surfaces (issue 49)

def _fill(disk: Path, leave: int) -> None:
    """Fill ``disk`` until about ``leave`` bytes are free."""
    free = shutil.disk_usage(disk).free
    if free > leave:
        with open(disk / "filler", "wb") as f:
            f.write(b"\0" * (free - leave))


def test_a_recording_that_does_not_fit_is_one_line_and_kept_nowhere(small_disk, tree):
    """Rerun's file sink only logs a failed write: the recording (cut at 2 MiB, exit 0 before)
    is checked whole, and the run says so in one line, exit 1."""
    r = run_cli("sequence", tree / "parent/data", "--frames", "0:6", "--out", small_disk / "x.rrd")
    line = one_line(r.returncode, r.stderr, small_disk / "x.rrd", "No space left on device", exit_code=1)
    assert "not a whole Rerun recording" in line
    assert sorted(p.name for p in small_disk.iterdir()) == []


def test_a_video_that_does_not_fit_is_one_line_and_kept_nowhere(small_disk, tree):
    _fill(small_disk, 64 * 1024)  # the renders (elsewhere) fit; the video does not
    r = run_cli("sequence", tree / "parent/data", "--frames", "0:6", "--point-stride", "8", "--out", tree / "x.rrd",
                "--render", tree / "renders", "--render-every", "1", "--video", small_disk / "v.mp4")
    one_line(r.returncode, r.stderr, small_disk / "v.mp4", "No space left on device", exit_code=1)
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]
    assert not (tree / "renders").exists() and not list(tree.glob("renders.partial-*"))


def test_two_runs_writing_one_video_never_mix(tree):
    """Each run's partial video has a name of its own: both finish, and the video is whole."""
    import imageio_ffmpeg

    args = [sys.executable, "-c", "from apps.cli import main; main()", "sequence", str(tree / "parent/data"), "--frames",
            "0:4", "--point-stride", "8", "--render-every", "1", "--video", str(tree / "cv/v.mp4")]
    runs = [subprocess.Popen([*args, "--out", str(tree / f"r{k}.rrd"), "--render", str(tree / f"renders{k}")], cwd=ROOT,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for k in range(2)]
    for p in runs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert imageio_ffmpeg.count_frames_and_secs(str(tree / "cv/v.mp4"))[0] == 4
    assert sorted(p.name for p in (tree / "cv").iterdir()) == ["v.mp4"]


@pytest.fixture(scope="module")
def recording(template):
    path = template / "rec.rrd"
    code, _, err = cli_in_process("sequence", template / "parent/data", "--frames", "0:4", "--point-stride", "8",
                                  "--out", path)
    assert code == 0, err
    return path


@pytest.mark.parametrize("damage, needle", [
    (lambda p, whole: p.write_text("a text file, not a recording\n"), "not a whole Rerun recording"),
    (lambda p, whole: p.write_bytes(b""), "not a whole Rerun recording"),
    (lambda p, whole: p.write_bytes(whole[: len(whole) // 2]), "not a whole Rerun recording"),
    (lambda p, whole: p.write_bytes(whole[:-1]), "not a whole Rerun recording"),
    (lambda p, whole: p.write_bytes(bytes(len(whole))), "not a whole Rerun recording"),
    (lambda p, whole: os.mkfifo(p), "not a regular file"),
    (lambda p, whole: p.mkdir(), "is a folder"),
])
def test_screenshot_of_what_is_no_whole_recording_is_one_line(recording, tmp_path, damage, needle):
    given = tmp_path / "given.rrd"
    damage(given, recording.read_bytes())
    code, _, err = cli_in_process("screenshot", given, "--out", tmp_path / "s.png")
    one_line(code, err, given, needle)
    assert not (tmp_path / "s.png").exists()


@pytest.mark.parametrize("frame", ["500", "-3", "4"])
def test_screenshot_of_a_frame_the_recording_does_not_hold_is_refused(recording, tmp_path, frame):
    code, _, err = cli_in_process("screenshot", recording, "--frame", frame, "--out", tmp_path / "s.png")
    one_line(code, err, f"--frame {frame} is out of bounds", "holds frames 0..3")
    assert not (tmp_path / "s.png").exists()


def test_screenshot_writes_its_picture_or_one_line_and_leaves_no_scratch(recording, small_disk, tmp_path):
    import tempfile

    scratch = set(Path(tempfile.gettempdir()).glob("rerun-data-*"))
    r = run_cli("screenshot", recording, "--frame", "2", "--out", tmp_path / "s.png")
    assert r.returncode == 0, r.stderr
    from PIL import Image

    assert np.asarray(Image.open(tmp_path / "s.png").convert("RGB")).std() > 5
    assert set(Path(tempfile.gettempdir()).glob("rerun-data-*")) <= scratch  # the viewer's scratch went with it
    _fill(small_disk, 4096)
    r = run_cli("screenshot", recording, "--frame", "2", "--out", small_disk / "s.png")
    one_line(r.returncode, r.stderr, small_disk / "s.png", "No space left on device", exit_code=1)
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def test_a_ray_address_that_is_no_address_is_one_line(tree):
    code, _, err = run(tree, "track", DATA, "--detections", "simulated", "--out", "t", "--engine", "ray", "--address",
                       "notanaddress")
    one_line(code, err, "--address notanaddress: expected HOST:PORT, ray://HOST:PORT or auto")
    assert not (tree / "work/t").exists()


@pytest.fixture
def silent_listener():
    """A port that accepts connections and never answers."""
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    held, stop = [], threading.Event()

    def accept():
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except OSError:
                pass

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    yield server.getsockname()[1]
    stop.set()
    thread.join()
    for c in held:
        c.close()
    server.close()


def test_a_silent_ray_address_is_cut_off_and_sigterm_is_143(tree, silent_listener):
    from ssda_core.engine import check_reachable
    from ssda_core.errors import ConfigError

    t0 = time.monotonic()
    with pytest.raises(ConfigError, match="nothing answered within 2 s"):
        check_reachable(f"127.0.0.1:{silent_listener}", timeout=2.0)  # the command's is 30 s: the same code
    assert time.monotonic() - t0 < 5
    p = subprocess.Popen([sys.executable, "-c", "from apps.cli import main; main()", "track", str(tree / "parent/data"),
                          "--detections", "simulated", "--out", str(tree / "t"), "--engine", "ray", "--address",
                          f"127.0.0.1:{silent_listener}"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(6)
    assert p.poll() is None, p.communicate()  # still waiting on the silent port
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143 and err.strip().splitlines()[-1] == "terminated (SIGTERM)", err
    assert time.monotonic() - t0 < 10 and not (tree / "t").exists()


def test_view_with_a_display_nothing_answers_is_one_line(tree):
    r = run_cli("view", tree / "parent/data", "--frames", "0:2", "--screenshot", tree / "v.png",
                env={**os.environ, "DISPLAY": ":77"})
    one_line(r.returncode, r.stderr, "no X server answers at DISPLAY=:77")
    assert not (tree / "v.png").exists()
