"""The shared writers: atomic, and with the permissions of the umask."""

import os
import stat

import pytest

from ssda_core.io import write_text_atomic
from ssda_core.sim.world import SimConfig, write_dataset


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def test_outputs_get_the_umask_permissions_not_0600(tmp_path, umask_022):
    """mkstemp / mkdtemp make 0600 / 0700 and a rename keeps them: every output was private."""
    path = tmp_path / "a.json"
    write_text_atomic(path, "{}\n")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    out = write_dataset(tmp_path / "sim", 1, SimConfig(frames=1, actors=2))
    assert stat.S_IMODE(out.stat().st_mode) == 0o755
    assert stat.S_IMODE((out / "splits.json").stat().st_mode) == 0o644


# ---------------------------------------------------------------- the output policy

import json  # noqa: E402
from pathlib import Path  # noqa: E402

from conftest import tree_digest  # noqa: E402

from ssda_core.errors import ConfigError, DataFormatError, MissingDataError  # noqa: E402
from ssda_core.io import (  # noqa: E402
    MARKER,
    OutputChangedError,
    check_input_file,
    check_output_file,
    check_output_path,
    file_in_root,
    made_by,
    output_folder,
    read_json,
    read_text,
)


@pytest.fixture
def tree(tmp_path, monkeypatch):
    """A dataset folder with a sibling and decoys around it; the working folder and HOME inside
    the tree too, so that nothing outside it is ever at stake."""
    root = tmp_path / "tree"
    for d in ("parent/data/training", "parent/sibling", "work", "home", "empty"):
        (root / d).mkdir(parents=True)
    (root / "parent/data/training/0000.txt").write_text("label\n")
    (root / "parent/sibling/notes.md").write_text("mine\n")
    (root / "work/draft.tex").write_text("thesis\n")
    (root / "home/.bashrc").write_text("# mine\n")
    monkeypatch.chdir(root / "work")
    monkeypatch.setenv("HOME", str(root / "home"))
    return root


@pytest.mark.parametrize("where, said", [
    ("/", "is the file system's root"),
    (".", "is the working folder"),
    ("..", "holds (your home|the working) folder"),
    ("../work/sub/..", "is the working folder"),
    ("~", "is your home folder"),
    ("../home/..", "holds your home folder"),
])
def test_protected_places_are_refused(tree, where, said):
    with pytest.raises(ConfigError, match=said):
        check_output_path(Path(where).expanduser())


@pytest.mark.parametrize("where, said", [
    ("parent/data", "is an input"),
    ("parent/data/training", "is inside an input"),
    ("parent", "holds an input"),
])
def test_an_input_inside_or_above_is_refused_whatever_the_flags(tree, where, said):
    before = tree_digest(tree)
    with pytest.raises(ConfigError, match=said):
        with output_folder(tree / where, overwrite=True, command="track", inputs=[tree / "parent/data"]):
            raise AssertionError("must not start")
    assert tree_digest(tree) == before


def test_symbolic_links_as_out_are_refused(tree):
    (tree / "to_data").symlink_to(tree / "parent/data")
    (tree / "to_empty").symlink_to(tree / "empty")
    (tree / "dangling").symlink_to(tree / "nowhere")
    before = tree_digest(tree)
    for link in ("to_data", "to_empty", "dangling"):
        with pytest.raises(ConfigError, match="is a symbolic link"):
            with output_folder(tree / link, overwrite=True, command="track"):
                pass
    assert tree_digest(tree) == before


def test_overwrite_replaces_only_the_same_commands_own_folder(tree):
    out = tree / "trk"
    with output_folder(out, command="track") as tmp:
        (tmp / "a.txt").write_text("1")
    assert made_by(out) == "track" and json.loads((out / MARKER).read_text())["command"] == "track"
    with pytest.raises(ConfigError, match="exists and is not empty"):
        with output_folder(out, command="track"):
            pass
    with pytest.raises(ConfigError, match="made by ssda-viz track, not simulate"):
        with output_folder(out, overwrite=True, command="simulate"):
            pass
    with output_folder(out, overwrite=True, command="track") as tmp:
        (tmp / "b.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [MARKER, "b.txt"]
    # A folder without the marker is never replaced; a marker-named file alone is no marker.
    (tree / "parent/sibling" / "summary.json").write_text("{}")
    before = tree_digest(tree)
    with pytest.raises(ConfigError, match="was not made by ssda"):
        with output_folder(tree / "parent/sibling", overwrite=True, command="demo", replace_own=True):
            pass
    (tree / "parent/sibling" / MARKER).write_text("not json")
    with pytest.raises(ConfigError, match="was not made by ssda"):
        with output_folder(tree / "parent/sibling", overwrite=True, command="demo", replace_own=True):
            pass
    (tree / "parent/sibling" / MARKER).unlink()
    assert tree_digest(tree) == before
    # An empty folder is taken; a file is not a folder.
    with output_folder(tree / "empty", command="track") as tmp:
        (tmp / "c.txt").write_text("3")
    assert (tree / "empty/c.txt").read_text() == "3"
    with pytest.raises(ConfigError, match="is not a folder"):
        with output_folder(tree / "work/draft.tex", overwrite=True, command="track"):
            pass


def test_a_file_written_into_out_during_the_run_is_never_deleted(tree):
    out = tree / "trk"
    with pytest.raises(OutputChangedError, match="kept in") as e:
        with output_folder(out, command="track") as tmp:
            (tmp / "result.txt").write_text("run")
            out.mkdir()
            (out / "users.txt").write_text("written meanwhile")
    assert (out / "users.txt").read_text() == "written meanwhile"
    kept = Path(str(e.value).rsplit("kept in ", 1)[1])
    assert (kept / "result.txt").read_text() == "run"
    # The same with an earlier output of the command's own that changed under the run.
    own = tree / "own"
    with output_folder(own, command="track") as tmp:
        (tmp / "old.txt").write_text("old")
    with pytest.raises(OutputChangedError):
        with output_folder(own, overwrite=True, command="track") as tmp:
            (own / "added.txt").write_text("meanwhile")
    assert (own / "old.txt").read_text() == "old" and (own / "added.txt").exists()


def test_two_runs_to_one_out_lose_nothing(tree):
    out = tree / "trk"
    first = output_folder(out, command="track")
    second = output_folder(out, command="track")
    a, b = first.__enter__(), second.__enter__()
    (a / "r.txt").write_text("first")
    (b / "r.txt").write_text("second")
    first.__exit__(None, None, None)
    with pytest.raises(OutputChangedError):
        second.__exit__(None, None, None)
    assert (out / "r.txt").read_text() == "first" and (b / "r.txt").read_text() == "second"


def test_an_error_removes_only_the_partial_folder(tree):
    before = tree_digest(tree)
    with pytest.raises(RuntimeError):
        with output_folder(tree / "trk", command="track"):
            raise RuntimeError("boom")
    assert tree_digest(tree) == before


def test_single_file_outputs(tree):
    with pytest.raises(ConfigError, match="is a folder"):
        check_output_file(tree / "empty")
    with pytest.raises(ConfigError, match="is inside an input"):
        check_output_file(tree / "parent/data/seqmap.val", [tree / "parent/data"])
    with pytest.raises(ConfigError, match="is an input"):
        check_output_file(tree / "work/draft.tex", [tree / "work/draft.tex"])
    assert check_output_file(tree / "work/new.json", [tree / "parent/data"]) == tree / "work/new.json"


def test_input_files_are_checked_before_they_are_opened(tree):
    fifo = tree / "sweep.bin"
    os.mkfifo(fifo)
    with pytest.raises(DataFormatError, match="not a regular file"):
        read_text(fifo)  # would block forever if opened
    with pytest.raises(DataFormatError, match="is a folder"):
        check_input_file(tree / "empty")
    with pytest.raises(MissingDataError, match="not found"):
        check_input_file(tree / "nothing")
    big = tree / "big.txt"
    with open(big, "wb") as f:
        f.truncate(3 * 2**20)  # sparse: no disk used
    with pytest.raises(DataFormatError, match="3 MiB, over the 1 MiB"):
        read_text(big, max_bytes=2**20)


def test_deep_json_is_one_error(tree):
    path = tree / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DataFormatError, match="nested deeper"):
        read_json(path)


@pytest.mark.parametrize("name, said", [("../../etc/passwd", "leads outside"), ("/etc/passwd", "is absolute"),
                                        ("samples/../../x.bin", "leads outside"), ("", "non-empty string")])
def test_a_tables_file_name_never_leads_outside_the_dataset(tree, name, said):
    with pytest.raises(DataFormatError, match=said):
        file_in_root(tree / "parent/data", name, "sample_data.json", "tok")
    assert file_in_root(tree / "parent/data", "training/0000.txt", "x", "t").is_file()
