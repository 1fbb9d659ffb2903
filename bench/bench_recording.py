"""Cost of the Rerun logging: 100 simulated frames through the tracker with and without
recording, in the same run. Prints the ratio and the recording's bytes per frame.

    .venv/bin/python bench/bench_recording.py [--frames 100] [--point-stride 1]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from ssda_core.sim import SimConfig, SimulatedSequence
from ssda_core.tracking import Tracker
from ssda_viz.debugger import record_sequence


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--point-stride", type=int, default=1)
    args = ap.parse_args()
    cfg = SimConfig(frames=args.frames, actors=20)

    seq = SimulatedSequence(cfg, seed=0)
    start = time.perf_counter()
    tracker = Tracker()
    for f in range(args.frames):
        frame = seq[f]
        _ = frame.points
        tracker.step(f, frame.timestamp, frame.detections["simulated"])
    base = time.perf_counter() - start

    seq = SimulatedSequence(cfg, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.rrd"
        start = time.perf_counter()
        record_sequence(seq, "simulated", path, point_stride=args.point_stride)
        logged = time.perf_counter() - start
        size = os.path.getsize(path)
    print(f"frames {args.frames}: simulation + tracking {base:.1f} s, with recording {logged:.1f} s")
    print(f"logging costs {100 * (logged / base - 1):.1f} % on top (bar: < 25 %); {size / args.frames / 1e6:.2f} MB per frame")


if __name__ == "__main__":
    main()
