"""Cost of the Rerun logging: simulated frames through the tracker with and without
recording, alternated in the same run. The machines here are noisy, so it prints two
estimates of the wall-clock cost: best of ``--repeats`` against best, and the median of the
back-to-back pairs' ratios; then the CPU time added (all threads) and the recording's bytes
per frame.

    .venv/bin/python bench/bench_recording.py [--frames 100] [--point-stride 1] [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from ssda_core.sim.world import SimConfig, SimulatedSequence
from ssda_core.tracking.tracker import Tracker
from ssda_viz.debugger import record_sequence


def simulate_and_track(cfg: SimConfig) -> tuple[float, float]:
    """Wall and CPU seconds (all threads of the process)."""
    seq = SimulatedSequence(cfg, seed=0)
    start, cpu = time.perf_counter(), time.process_time()
    tracker = Tracker()
    for f in range(cfg.frames):
        frame = seq[f]
        _ = frame.points
        tracker.step(f, frame.timestamp, frame.detections["simulated"])
    return time.perf_counter() - start, time.process_time() - cpu


def simulate_track_and_record(cfg: SimConfig, point_stride: int) -> tuple[float, float, int]:
    seq = SimulatedSequence(cfg, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.rrd"
        start, cpu = time.perf_counter(), time.process_time()
        record_sequence(seq, "simulated", path, point_stride=point_stride)
        return time.perf_counter() - start, time.process_time() - cpu, os.path.getsize(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--point-stride", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg = SimConfig(frames=args.frames, actors=20)
    base, logged, base_cpu, logged_cpu = [], [], [], []
    for _ in range(args.repeats):
        wall, cpu = simulate_and_track(cfg)
        base.append(wall)
        base_cpu.append(cpu)
        wall, cpu, size = simulate_track_and_record(cfg, args.point_stride)
        logged.append(wall)
        logged_cpu.append(cpu)
    b, g = min(base), min(logged)
    pairs = sorted(lg / bs for bs, lg in zip(base, logged))
    print(f"frames {args.frames}, point stride {args.point_stride}, best of {args.repeats}: "
          f"simulation + tracking {b:.2f} s, with recording {g:.2f} s")
    print(f"logging costs {100 * (g / b - 1):.1f} % on top (best vs best), {100 * (statistics.median(pairs) - 1):.1f} % "
          f"(median of pairs; bar: < 25 %); {size / args.frames / 1e6:.2f} MB per frame")
    print("each pair (sorted): " + ", ".join(f"{100 * (r - 1):.1f}" for r in pairs) + " %")
    print(f"CPU time, all threads (less sensitive to other load, but counts work that overlaps): "
          f"{100 * (min(logged_cpu) / min(base_cpu) - 1):.1f} % on top")


if __name__ == "__main__":
    main()
