"""Shared fixtures. Real data lives in ../shared/data (override with SSDA_SHARED_DATA)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("SSDA_SHARED_DATA", ROOT.parent / "shared" / "data"))
KITTI = SHARED_DATA / "kitti-tracking"
AV2 = SHARED_DATA / "av2-sample"


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    if not (KITTI / "training" / "label_02").is_dir():
        pytest.skip(f"shared KITTI tracking data not found at {KITTI} (set SSDA_SHARED_DATA)")
    return KITTI


@pytest.fixture(scope="session")
def av2_root() -> Path:
    if not (AV2 / "annotations.feather").is_file():
        pytest.skip(f"shared AV2 sample not found at {AV2} (set SSDA_SHARED_DATA)")
    return AV2


@pytest.fixture(scope="session")
def kitti_dataset(kitti_root):
    from ssda_core.data.datasets import open_dataset

    return open_dataset(kitti_root)


def run_cli(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None,
            timeout: float = 600) -> subprocess.CompletedProcess:
    """Run the real ``ssda-viz`` entry point in a subprocess (``env``: its whole environment)."""
    return subprocess.run(
        [sys.executable, "-c", "from apps.cli import main; main()", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        timeout=timeout,
        env=env,
    )


def cli_in_process(*args: str, cwd: Path | None = None, home: Path | None = None) -> tuple[int, str, str]:
    """Run the real ``ssda-viz`` entry point (``apps.cli.main``) in this process, from ``cwd``
    with HOME at ``home``: (exit code, stdout, stderr). An exception that ``main`` lets out (a
    traceback for a user) propagates. The signal handlers ``main`` installs are put back."""
    import contextlib
    import io
    import signal

    from apps.cli import main

    out, err = io.StringIO(), io.StringIO()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}
    old_cwd, old_argv, old_home = os.getcwd(), sys.argv, os.environ.get("HOME")
    try:
        if cwd is not None:
            os.chdir(cwd)
        if home is not None:
            os.environ["HOME"] = str(home)
        sys.argv = ["ssda-viz", *map(str, args)]
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main()
                code = 0
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        os.chdir(old_cwd)
        sys.argv = old_argv
        if old_home is None:
            os.environ.pop("HOME", None)
        else:
            os.environ["HOME"] = old_home
        for s, h in handlers.items():
            signal.signal(s, h)
    return code, out.getvalue(), err.getvalue()


def cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """:func:`cli_in_process` with :func:`run_cli`'s answer (returncode, stdout, stderr): the
    real entry point without a new interpreter, so a test that runs many commands pays for
    importing torch, Open3D and the devkit once. A test of what a process does (its signals,
    its environment, what it leaves when killed) takes :func:`run_cli`."""
    code, out, err = cli_in_process(*args, cwd=cwd)
    return subprocess.CompletedProcess(["ssda-viz", *map(str, args)], code, out, err)


def one_line(code: int, err: str, *needles, exit_code: int = 2) -> str:
    """Assert a refusal: exit ``exit_code``, one line on stderr and no traceback, holding each of
    ``needles`` (paths are compared as text). Returns the line."""
    lines = err.strip().splitlines()
    assert code == exit_code and len(lines) == 1 and "Traceback" not in err, (code, err)
    for n in needles:
        assert str(n) in lines[0], lines[0]
    return lines[0]


def tree_digest(root: Path, skip=()) -> dict[str, str]:
    """Every file, folder and link below ``root`` (links not followed) -> its content's sha256 (a
    link: its target; a folder: "dir"), paths relative to ``root``; ``skip``: resolved paths left
    out with everything below them."""
    import hashlib

    skip = [Path(p) for p in skip]
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(dirpath) / name
            if any(p == s or s in p.parents for s in skip):
                continue
            key = str(p.relative_to(root))
            if p.is_symlink():
                out[key] = "link:" + os.readlink(p)
            elif p.is_dir():
                out[key] = "dir"
            else:
                out[key] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def pytest_collection_modifyitems(items):
    """Every test on the local Ray is marked ``ray`` and runs on one pytest-xdist worker (with
    ``--dist loadgroup``, as ``make test`` runs), so that a test run starts one Ray, not one per
    worker. They run first, so that the other worker's tests fill the time they spend waiting
    on Ray's processes to start. The two-node tests (the ``cluster`` fixture of
    tests/ssda_core/test_engine.py) go with them: one worker, one cluster for the run."""
    on_ray = [item for item in items if {"ray_local", "cluster"} & set(getattr(item, "fixturenames", ()))]
    for item in on_ray:
        item.add_marker(pytest.mark.ray)
        item.add_marker(pytest.mark.xdist_group("ray"))
    items[:] = on_ray + [item for item in items if item not in on_ray]


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray (2 CPUs) for the whole test run, started by the first test that needs it
    and shut down at the end; every --engine ray call in this process connects to it."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        pytest.skip("Ray is not installed")
    from ssda_core.engine import Engine, ensure_ray

    # ssda's own start: Ray on loopback alone, as every --engine ray run of ssda's gets it
    # (a plain ray.init listens on every interface while the tests run).
    ray = ensure_ray(Engine("ray", workers=2))
    yield ray
    ray.shutdown()


def synthetic_shard(rng, n_tracks=4, frames=6) -> dict:
    """A pseudo-label shard of ``n_tracks`` Car tracks of distinct shapes over ``frames`` frames
    (the arrays of a ``SSSS.meta.npz`` and its ``crops``)."""
    import numpy as np

    rows = {k: [] for k in ("track", "frame", "class_name", "ac", "n_raw", "boxes", "truth")}
    crops = []
    for t in range(n_tracks):
        shape = rng.normal(0, 1, (150, 3)) * [2, 0.8, 0.7] * (1 + 0.3 * t)
        for f in range(frames):
            rows["track"].append(t)
            rows["frame"].append(f)
            rows["class_name"].append("Car")
            rows["ac"].append(1.0 if f == 0 else 0.5 + 0.1 * t)
            rows["n_raw"].append(100)
            rows["boxes"].append(np.zeros(7))
            rows["truth"].append(t)
            crops.append((shape + rng.normal(0, 0.05, shape.shape)).astype(np.float16))
    out = {k: np.array(v) for k, v in rows.items()}
    out["crops"] = np.stack(crops)
    return out
