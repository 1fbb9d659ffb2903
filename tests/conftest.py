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


def run_cli(*args: str, cwd: Path | None = None, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run the real ``ssda-viz`` entry point in a subprocess (``env``: its whole environment)."""
    return subprocess.run(
        [sys.executable, "-c", "from apps.cli import main; main()", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd or ROOT,
        timeout=600,
        env=env,
    )


def pytest_collection_modifyitems(items):
    """Every test on the local Ray is marked ``ray`` and runs on one pytest-xdist worker (with
    ``--dist loadgroup``, as ``make test`` runs), so that a test run starts one Ray, not one per
    worker. They run first, so that the other worker's tests fill the time they spend waiting
    on Ray's processes to start."""
    on_ray = [item for item in items if "ray_local" in getattr(item, "fixturenames", ())]
    for item in on_ray:
        item.add_marker(pytest.mark.ray)
        item.add_marker(pytest.mark.xdist_group("ray"))
    items[:] = on_ray + [item for item in items if item not in on_ray]


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray (2 CPUs) for the whole test run, started by the first test that needs it
    and shut down at the end; every --engine ray call in this process connects to it."""
    ray = pytest.importorskip("ray")
    if not ray.is_initialized():
        ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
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
