"""Does a recording's memory stay bounded as the sequence gets longer? Records a simulated
sequence of 100 and of 1,000 frames (64 x 2048 rays, every 4th point logged, renders every 50th
frame, the error log and per-track entities), each in its own process, and prints each one's
peak resident memory and run time, and the ratio of the peaks (bounded: close to 1, not 10).

    .venv/bin/python bench/bench_recording_memory.py [--frames 100 1000] [--actors 20]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import json, resource, sys, time
from pathlib import Path
from ssda_core.sim.world import SimConfig, SimulatedSequence
from ssda_viz.debugger import RenderOptions, record_sequence
frames, actors, out = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
seq = SimulatedSequence(SimConfig(frames=frames, actors=actors), seed=0)
start = time.perf_counter()
summary = record_sequence(seq, "simulated", out / "seq.rrd", point_stride=4, render=RenderOptions(out / "renders", 50, "bev"))
seconds = time.perf_counter() - start
print(json.dumps({"frames": summary.frames, "seconds": seconds, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "file_mb": (out / "seq.rrd").stat().st_size / 1e6, "renders": len(summary.renders)}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--actors", type=int, default=20)
    args = parser.parse_args()
    root = Path(__file__).resolve().parents[1]
    rows = []
    for n in args.frames:
        with tempfile.TemporaryDirectory() as tmp:
            r = subprocess.run([sys.executable, "-c", CHILD, str(n), str(args.actors), tmp], capture_output=True, text=True, cwd=root)
            if r.returncode != 0:
                sys.exit(f"recording {n} frames failed:\n{r.stderr[-2000:]}")
            rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        row = rows[-1]
        print(f"{row['frames']:5d} frames: peak {row['peak_mb']:7.0f} MB, {row['seconds']:6.1f} s "
              f"({row['frames'] / row['seconds']:.1f} frames/s), file {row['file_mb']:.0f} MB, {row['renders']} renders", flush=True)
    if len(rows) >= 2:
        print(f"peak memory, {rows[-1]['frames']} against {rows[0]['frames']} frames: {rows[-1]['peak_mb'] / rows[0]['peak_mb']:.2f}x")


if __name__ == "__main__":
    main()
