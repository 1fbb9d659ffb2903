"""The label-free detector's speed (issue 33): sweeps a second on 120k-point simulated sweeps, by
stage, in process and end to end (`ssda-viz detect` as a user runs it, one process: imports,
reading the .bin files, detecting, writing the KITTI results), with the other stage choices as
ratios against the default measured in the same run.

    PYTHONPATH=. .venv/bin/python bench/bench_detect.py [--sweeps 40] [--work DIR]

Bar (issue 33): at least 10 sweeps a second on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def loop(sweeps, config) -> dict:
    from ssda_core.detection import detect_points

    detect_points(sweeps[0], config)  # imports and first-call costs out of the timing
    stages = {"ground": 0.0, "cluster": 0.0, "fit": 0.0}
    start = time.perf_counter()
    boxes = 0
    for points in sweeps:
        found = detect_points(points, config)
        boxes += len(found.boxes)
        for k, v in found.seconds.items():
            stages[k] += v
    seconds = time.perf_counter() - start
    return {"sweeps_per_s": len(sweeps) / seconds, "boxes_per_sweep": boxes / len(sweeps),
            "ms": {k: 1000 * v / len(sweeps) for k, v in stages.items()}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sweeps", type=int, default=40, help="sweeps in all, over 4 simulated sequences")
    parser.add_argument("--work", type=Path, default=None, help="where the simulated world is written (by default a temp dir, removed after)")
    args = parser.parse_args(argv)
    if args.work is None:  # a world of its own, removed after (73 MB at 40 sweeps)
        with tempfile.TemporaryDirectory(prefix="bench-detect-") as tmp:
            return run(args.sweeps, Path(tmp))
    return run(args.sweeps, args.work)


def run(n_sweeps: int, work: Path) -> int:
    from ssda_core.detection import GeometricConfig
    from ssda_core.sim import SimConfig, write_dataset

    per_seq = max(1, n_sweeps // 4)
    world = write_dataset(work / "world", 4, SimConfig(frames=per_seq), seed=0, overwrite=True)
    files = sorted((world / "training" / "velodyne").rglob("*.bin"))
    sweeps = [np.fromfile(p, np.float32).reshape(-1, 4) for p in files]
    print(f"{len(sweeps)} simulated sweeps, {np.mean([len(s) for s in sweeps]):,.0f} points each; "
          f"{os.cpu_count()} CPUs; {GeometricConfig()}")
    base = loop(sweeps, GeometricConfig())
    print(f"\nin process, default: {base['sweeps_per_s']:.1f} sweeps/s ({base['boxes_per_sweep']:.1f} boxes a sweep); "
          + ", ".join(f"{k} {v:.1f} ms" for k, v in base["ms"].items()))
    for name, cfg in {"ground plane (RANSAC)": GeometricConfig(ground="plane"),
                      "box area (min-area rectangle)": GeometricConfig(box="area"),
                      "no gap bridging": GeometricConfig(cluster_bridge=0),
                      "no overhang retry": GeometricConfig(overhang_height=0)}.items():
        r = loop(sweeps, cfg)
        print(f"  {name}: {r['sweeps_per_s']:.1f} sweeps/s, {r['sweeps_per_s'] / base['sweeps_per_s']:.2f}x the default")
    start = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", "from apps.cli import main; main()", "detect", str(world), "--overwrite", "--json"],
                         capture_output=True, text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    wall = time.perf_counter() - start
    if run.returncode:
        print(run.stderr)
        return 1
    summary = json.loads(run.stdout)
    inside = summary["sweeps_per_second"]
    # What the command costs before and after its sweeps (interpreter, imports, the dataset
    # opened for the progress bar): paid once a run, so a longer folder amortises it.
    fixed = wall - len(sweeps) / inside
    print(f"\nend to end (`ssda-viz detect`, one process, imports included): {len(sweeps) / wall:.1f} sweeps/s "
          f"({wall:.2f} s; {inside:.1f} sweeps/s inside the command, {fixed:.2f} s outside it); "
          f"{len(sweeps) / wall / base['sweeps_per_s']:.2f}x the in-process loop")
    if inside > 10:
        print(f"  end to end reaches 10 sweeps/s from {10 * fixed / (1 - 10 / inside):.0f} sweeps a run "
              f"(the fixed {fixed:.2f} s at {inside:.1f} sweeps/s)")
    print(f"bar: >= 10 sweeps/s -> inside the command {'met' if inside >= 10 else 'NOT met'}, end to end at "
          f"{len(sweeps)} sweeps {'met' if len(sweeps) / wall >= 10 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
