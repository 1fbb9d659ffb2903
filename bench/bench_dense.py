"""Dense detections end to end (issue 32): `track` as a user runs it on a generated KITTI-layout
folder of 20 sequences x 300 frames (6,000 frames), about 50 boxes a frame over 7 classes with
scores in 0-1, against the same command of a baseline commit in the same run; then the split of
one in-process run (imports, reading, tracking, writing results, writing records) and the
tracking loop alone for Car (about 22 detections a frame).

    .venv/bin/python bench/bench_dense.py [--work DIR] [--baseline COMMIT] [--repeats 2]

The baseline is checked out into a temporary git worktree and run with the same interpreter.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# Boxes a frame by class (50 in all) and each class's (length, width, height) and speed (m/s).
CLASSES = {"Car": (22, (4.2, 1.8, 1.5), 10.0), "Pedestrian": (10, (0.8, 0.7, 1.75), 1.4), "Cyclist": (4, (1.8, 0.6, 1.7), 5.0),
           "Truck": (5, (8.0, 2.5, 3.2), 8.0), "Bus": (2, (11.0, 2.9, 3.4), 8.0), "Trailer": (4, (10.0, 2.5, 3.5), 8.0),
           "Motorcycle": (3, (2.1, 0.8, 1.5), 10.0)}


def generate(root: Path, sequences: int = 20, frames: int = 300, seed: int = 0) -> Path:
    """A KITTI-layout folder of detections only (no labels or points; the simulator's identity
    calibration): per class a steady number of objects in view, moving at constant velocity
    with box noise, replaced when they leave; scores in 0-1."""
    from ssda_core.data.kitti import Calibration, format_detection_rows, lidar_to_camera

    rng = np.random.default_rng(seed)
    calib = Calibration.identity()
    (root / "training" / "calib").mkdir(parents=True, exist_ok=True)
    for sid in range(sequences):
        name = f"{sid:04d}"
        (root / "training" / "calib" / f"{name}.txt").write_text(calib.to_text())
        for cls, (count, size, speed) in CLASSES.items():
            pos = np.c_[rng.uniform(5, 70, count), rng.uniform(-30, 30, count)]
            vel = rng.normal(0, speed, (count, 2)) * 0.1
            parts = []
            for f in range(frames):
                pos += vel
                gone = (pos[:, 0] < 2) | (pos[:, 0] > 75) | (np.abs(pos[:, 1]) > 35)
                pos[gone] = np.c_[rng.uniform(5, 70, gone.sum()), rng.uniform(-30, 30, gone.sum())]
                noisy = pos + rng.normal(0, 0.1, pos.shape)
                params = np.c_[noisy, np.full(count, -0.9), np.arctan2(vel[:, 1], vel[:, 0]), np.tile(size, (count, 1))]
                parts.append((np.full(count, f), params, np.clip(rng.beta(5, 2, count), 0.01, 0.99)))
            f_all = np.concatenate([p[0] for p in parts])
            params = np.concatenate([p[1] for p in parts])
            scores = np.concatenate([p[2] for p in parts])
            folder = root / "detections" / "dense" / cls
            folder.mkdir(parents=True, exist_ok=True)
            (folder / f"{name}.txt").write_text(format_detection_rows(
                f_all, np.full(len(f_all), cls), np.tile([100.0, 100.0, 200.0, 200.0], (len(f_all), 1)), scores,
                lidar_to_camera(params, calib)))
    return root


def timed_track(python_path: Path, data: Path, out: Path, records: bool, classes: str | None = None) -> float:
    env = {**os.environ, "PYTHONPATH": str(python_path)}
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "apps", "track", str(data), "--detections", "dense", "--out", str(out)] + (["--records"] if records else [])
    cmd += ["--classes", classes] if classes else []
    start = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=python_path)
    took = time.perf_counter() - start
    if r.returncode:
        raise SystemExit(f"{python_path}: track failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
    return took


def split(data: Path, out: Path) -> dict[str, float]:
    """One in-process run, timed by stage as `track` runs them (the imports in a fresh
    interpreter; numba's loading of its compiled cache on the first call its own line)."""
    code = "import apps.cli; from ssda_core.data import open_dataset; import ssda_core.pipelines.track; import ssda_core.tracking.kernels"
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    parts = {"imports (a fresh interpreter)": time.perf_counter() - start}
    code += "; import numpy as np; ssda_core.tracking.kernels.greedy_match(np.zeros((1, 1)), 1.0)"
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    parts["numba's first call (its cache)"] = time.perf_counter() - start - parts["imports (a fresh interpreter)"]
    from ssda_core.data import open_dataset
    from ssda_core.data.kitti import format_object_rows
    from ssda_core.evaluation.kitti_mot import exact_track_mean_scores
    from ssda_core.pipelines.track import tracks_to_kitti
    from ssda_core.tracking.records import write_record_arrays
    from ssda_core.tracking.stream import track_sequence

    t = time.perf_counter()
    ds = open_dataset(data)
    seqs = ds.sequences()
    for s in seqs:
        s.detections("dense")
    parts["reading"] = time.perf_counter() - t
    t = time.perf_counter()
    outputs = {s.name: track_sequence(s, "dense", None, ds.classes, records=True) for s in seqs}
    parts["tracking (with records)"] = time.perf_counter() - t
    t = time.perf_counter()
    for s in seqs:
        rows = tracks_to_kitti(outputs[s.name].tracks, s)
        for c in ds.classes:
            (out / c).mkdir(parents=True, exist_ok=True)
            rows_c = rows.select(rows.types == c)
            rows_c.scores[:] = exact_track_mean_scores(rows_c.track_ids, rows_c.scores)
            (out / c / f"{s.name}.txt").write_text(format_object_rows(rows_c, with_score=True))
    parts["writing results"] = time.perf_counter() - t
    t = time.perf_counter()
    for s in seqs:
        write_record_arrays(out / "records" / f"{s.name}.npz", outputs[s.name].records)
    parts["writing records"] = time.perf_counter() - t
    return parts


def loop_only(data: Path) -> tuple[float, float, float]:
    """Car's tracking alone, detections read first: the whole-sequence compiled loop `track`
    runs (frames/s), the per-frame `ClassTracker.step` the frame stream runs (frames/s), and
    the detections a frame."""
    sys.path.insert(0, str(ROOT / "bench"))
    from bench_tracker import frames_of

    from ssda_core.data import open_dataset
    from ssda_core.tracking.tracker import ClassTracker, Tracker, TrackerConfig

    ds = open_dataset(data)
    seqs = ds.sequences()
    tables = [(s.detections("dense").of_class("Car"), s.timestamps) for s in seqs]
    Tracker(None, ("Car",)).track_sequence(*tables[0])  # numba's cache loaded
    start = time.perf_counter()
    for table, timestamps in tables:
        Tracker(None, ("Car",)).track_sequence(table, timestamps)
    n = sum(s.num_frames for s in seqs)
    whole = n / (time.perf_counter() - start)
    per_seq = [frames_of(s, "dense", "Car") for s in seqs]
    cfg = TrackerConfig.default().for_class("Car")
    start = time.perf_counter()
    for frames in per_seq:
        tracker = ClassTracker("Car", cfg)
        for f, (params, scores) in enumerate(frames):
            tracker.step(f, 0.1 * f, params, None, scores)
    stepped = n / (time.perf_counter() - start)
    return whole, stepped, sum(len(p) for fr in per_seq for p, _ in fr) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--baseline", default="b1e6f5a", help="The commit compared against (default: before issue 32's work).")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    if args.work is None:  # a folder of its own, removed after
        with tempfile.TemporaryDirectory(prefix="ssda-dense-") as tmp:
            return bench(Path(tmp), args.baseline, args.repeats)
    return bench(args.work, args.baseline, args.repeats)


def bench(work: Path, baseline: str, repeats: int) -> None:
    data = work / "dense"
    if not (data / "training").is_dir():
        generate(data)
    frames = 20 * 300
    base = work / "baseline"
    if not base.is_dir():
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-f", "--detach", str(base), baseline], check=True,
                       capture_output=True)
    try:
        print(f"{frames} frames, {sum(c for c, _, _ in CLASSES.values())} boxes a frame over {len(CLASSES)} classes; "
              f"track end to end (one process), best of {repeats} after a warm-up run each (numba's cache), frames/s:")
        kitti = "Car,Pedestrian,Cyclist"  # what the baseline reads of such a folder: like for like
        for path in (ROOT, base):
            timed_track(path, data, work / "warm", False, kitti)
        then = min(timed_track(base, data, work / "out-base", False, kitti) for _ in range(repeats))
        for records in (False, True):
            now = min(timed_track(ROOT, data, work / "out", records, kitti) for _ in range(repeats))
            every = min(timed_track(ROOT, data, work / "out", records) for _ in range(repeats))
            # The baseline has no --records: it always wrote them.
            print(f"  records {'on ' if records else 'off'}: {kitti} {frames / now:6.0f} ({now:.1f} s), baseline {baseline} "
                  f"{frames / then:6.0f} ({then:.1f} s, records always on): ratio {then / now:.2f}x; all 7 classes "
                  f"{frames / every:6.0f} ({every:.1f} s)")
        print("split of one in-process run (s):")
        for name, seconds in split(data, work / "split").items():
            print(f"  {name:<30} {seconds:7.2f}")
        whole, stepped, dets = loop_only(data)
        print(f"tracking alone, Car ({dets:.1f} detections a frame): the whole-sequence loop {whole:,.0f} frames/s, "
              f"per-frame step {stepped:,.0f} frames/s")
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], capture_output=True)


if __name__ == "__main__":
    main()
