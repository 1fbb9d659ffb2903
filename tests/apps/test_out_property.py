"""A property of every command that takes an output: whatever ``--out`` names among the paths
around a dataset (the dataset itself, its parents and children, the working folder, ``..``,
HOME, symbolic links to each, files, folders another command made), nothing outside what the
command created changes, and a refusal is one line with exit code 2.

Each example runs the real command line (``apps.cli.main``, in this process) in a fresh copy of a
small tree whose every file is hashed before and after.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from conftest import cli_in_process, tree_digest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ssda_core.io import MARKER
from ssda_core.sim.world import LidarConfig, SimConfig, write_dataset

DATA = "../parent/data"
TINY = ("--sequences", "1", "--frames", "2", "--actors", "2")
# command -> (arguments before the output, the output option, arguments after, takes --overwrite)
COMMANDS = {
    "simulate": (["simulate"], "--out", list(TINY), True),
    "track": (["track", DATA, "--detections", "simulated"], "--out", [], True),
    "pseudo-label": (["pseudo-label", DATA, "--detections", "simulated", "--split", "0"], "--out", [], True),
    "fit-covariance": (["fit-covariance", DATA, "--detections", "simulated", "--split", "0"], "--out", [], False),
    "fit-association": (["fit-association", DATA, "--detections", "simulated", "--split", "0"], "--out", [], False),
    "report": (["report", DATA, "--detections", "simulated", "--split", "0"], "--out", [], False),
    "sequence": (["sequence", DATA, "--frames", "0:2"], "--out", [], False),
    "sequence --render": (["sequence", DATA, "--frames", "0:1", "--render-every", "1", "--out", "../rec.rrd"], "--render", [],
                          True),
    "train": (["train", "../pl", "--epochs", "1", "--batches-per-epoch", "1", "--batch-size", "4"], "--out", [], False),
    "detect": (["detect", DATA], "--out", [], True),
    "sequence --video": (["sequence", DATA, "--frames", "0:2", "--render-every", "1", "--point-stride", "8", "--out",
                          "../rec.rrd", "--render", "../renders"], "--video", [], False),
    "screenshot": (["screenshot", "../given.rrd", "--frame", "1"], "--out", [], False),
}
# The name an output of that command needs (a place gets it added): --video writes .mp4 only,
# screenshot a picture; without it every example would be the one refusal of the suffix.
SUFFIX = {"sequence --video": ".mp4", "screenshot": ".png"}
# What a command reads, where it is not the dataset and the pseudo-labels (relative to the tree):
# screenshot knows no dataset, so a picture beside the dataset's files is its to write.
INPUTS = {"screenshot": ("given.rrd",)}
# Besides the output, what the command writes (relative to the tree).
ALSO_WRITES = {"sequence --render": ["rec.rrd"], "sequence --video": ["rec.rrd", "renders"]}
# The marker each folder command leaves (what --overwrite may replace).
MADE_BY = {"simulate": "simulate", "track": "track", "pseudo-label": "pseudo-label", "sequence --render": "sequence",
           "detect": "detect"}
# Relative to the working folder, tree/work; "~" is HOME, tree/home.
PLACES = ["new", "new/deeper", DATA, DATA + "/training", DATA + "/training/label_02", DATA + "/splits.json", "../parent",
          "../parent/sibling", "../parent/sibling/notes.md", ".", "..", "../..", "~", "~/sub", "draft.tex", "../pl",
          "../empty", "link_data", "link_parent", "link_sibling", "link_empty", "link_dangling", "link_file", "../trk"]


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    root = tmp_path_factory.mktemp("template")
    # A coarse LiDAR: every example copies and hashes the whole tree, and the property is about
    # paths, not points (16 x 512 rays: a sixteenth of the default sweep's bytes).
    write_dataset(root / "parent/data", 2, SimConfig(frames=6, actors=5, lidar=LidarConfig(beams=16, azimuth_steps=512)),
                  seed=2)
    code, _, err = cli_in_process("pseudo-label", root / "parent/data", "--detections", "simulated", "--split", "0,1",
                                  "--out", root / "pl")
    assert code == 0, err
    code, _, err = cli_in_process("track", root / "parent/data", "--detections", "simulated", "--out", root / "trk")
    assert code == 0, err
    code, _, err = cli_in_process("sequence", root / "parent/data", "--frames", "0:2", "--point-stride", "8",
                                  "--out", root / "given.rrd")
    assert code == 0, err
    for d in ("parent/sibling", "work", "home", "empty"):
        (root / d).mkdir(parents=True, exist_ok=True)
    (root / "parent/sibling/notes.md").write_text("mine\n")
    (root / "parent/sibling/summary.json").write_text("{}\n")
    (root / "work/draft.tex").write_text("thesis\n")
    (root / "home/.bashrc").write_text("# mine\n")
    for name, target in (("link_data", "../parent/data"), ("link_parent", "../parent"), ("link_sibling", "../parent/sibling"),
                         ("link_empty", "../empty"), ("link_dangling", "../nowhere"), ("link_file", "draft.tex")):
        (root / "work" / name).symlink_to(target)
    return root


def _owner(path: Path) -> str | None:
    try:
        return json.loads((path / MARKER).read_text())["command"]
    except (OSError, ValueError, KeyError):
        return None


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
          derandomize=True)
@given(command=st.sampled_from(sorted(COMMANDS)), place=st.sampled_from(PLACES), overwrite=st.booleans())
def test_no_out_changes_what_the_command_did_not_create(template, command, place, overwrite):
    before_args, flag, after_args, takes_overwrite = COMMANDS[command]
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        shutil.copytree(template, tree, symlinks=True)
        work, home = tree / "work", tree / "home"
        out_arg = (str(home / place[2:]) if place.startswith("~") else place) + SUFFIX.get(command, "")
        out = Path(os.path.normpath(work / out_arg))  # the path as given, links not followed
        real = Path(os.path.realpath(work / out_arg))
        existed = out.exists() or out.is_symlink()
        was_empty_folder = out.is_dir() and not out.is_symlink() and not any(out.iterdir())
        owner = _owner(out) if out.is_dir() and not out.is_symlink() else None
        before = tree_digest(tree)
        args = [*before_args, flag, out_arg, *after_args, *(["--overwrite"] if overwrite and takes_overwrite else [])]
        code, _, err = cli_in_process(*args, cwd=work, home=home)

        if code != 0:
            lines = err.strip().splitlines()
            assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (args, code, err)
            assert tree_digest(tree) == before, args
            return
        # It ran: only its output (and, for --render, the recording beside it) may differ, and
        # an existing folder only where it was empty or the same command's own.
        created = [real] + [tree / p for p in ALSO_WRITES.get(command, [])]
        if existed and not was_empty_folder:
            folder_command = command in MADE_BY
            assert not out.is_symlink(), args
            if folder_command:
                assert owner == MADE_BY[command] and overwrite, (args, owner)
            else:
                assert out.is_file(), args  # a single-file output replaced a file, never a folder
        after = tree_digest(tree, skip=created)
        # Folders made to hold the output (--out new/deeper makes new/) are the command's too.
        after = {k: v for k, v in after.items() if k in before or not any((tree / k) in c.parents for c in created)}
        unchanged = {k: v for k, v in before.items() if not any(Path(tree / k) == c or c in (tree / k).parents for c in created)}
        assert after == unchanged, (args, set(after.items()) ^ set(unchanged.items()))
        for c in created:  # never inside (or at) what the command reads
            assert not any(c.is_relative_to(tree / i) for i in INPUTS.get(command, ("parent/data", "pl"))), args
