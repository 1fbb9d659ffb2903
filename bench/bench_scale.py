"""Pseudo-labelling a large simulated world on Ray with 1 and 2 workers: the speed-up, and each
worker's peak memory for 100 against 1,000 sequences (bounded: it must not grow with them).

The world is streamed (`SimulatedSequenceSource`: each task simulates its own sequence, no
point cloud is written); each run starts a fresh local Ray with as many CPUs as workers, and
the shards go to a temporary folder. The in-run baseline is the same world in this process
(`--engine local`).

    .venv/bin/python bench/bench_scale.py [--sequences 1000] [--small 100] [--frames 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def _worker_peaks_mb() -> list[float]:
    """VmHWM (peak resident set) of every live Ray worker process on this machine."""
    peaks = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            if not (proc / "cmdline").read_bytes().startswith(b"ray::"):
                continue
            for line in (proc / "status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    peaks.append(int(line.split()[1]) / 1024)
        except OSError:
            continue
    return peaks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sequences", type=int, default=1000)
    parser.add_argument("--small", type=int, default=100, help="the smaller world of the memory comparison")
    parser.add_argument("--frames", type=int, default=5)
    args = parser.parse_args()

    import ray

    from ssda_core.embedding.pseudo_labels import write_pseudo_labels
    from ssda_core.engine import Engine
    from ssda_core.sim.world import LidarConfig, SimConfig, SimulatedSequenceSource

    # A coarse LiDAR (32 x 1024 rays) keeps a sequence's work about a quarter of a second.
    config = SimConfig(frames=args.frames, lidar=LidarConfig(beams=32, azimuth_steps=1024))

    def world(n: int) -> list:
        return [SimulatedSequenceSource(config, seed=i, sequence_id=i) for i in range(n)]

    def run(n: int, engine: Engine) -> tuple[float, list[float]]:
        with tempfile.TemporaryDirectory() as tmp:
            if engine.kind == "ray":
                ray.init(num_cpus=engine.workers, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
            try:
                start = time.perf_counter()
                write_pseudo_labels(world(n), "simulated", "tracker", Path(tmp) / "pseudo", None, ("Car",), engine=engine)
                seconds = time.perf_counter() - start
                peaks = _worker_peaks_mb() if engine.kind == "ray" else []
            finally:
                if engine.kind == "ray":
                    ray.shutdown()
        return seconds, peaks

    print(f"{args.sequences} simulated sequences of {args.frames} frames (32 x 1024 rays), Car, pseudo-labels streamed", flush=True)
    local, _ = run(args.sequences, Engine())
    print(f"  local (this process): {local:7.1f} s  {args.sequences / local:6.1f} sequences/s", flush=True)
    times, peaks = {}, {}
    for workers in (1, 2):
        times[workers], peaks[workers] = run(args.sequences, Engine("ray", workers=workers))
        print(f"  ray, {workers} worker{'s' if workers > 1 else ' '}:       {times[workers]:7.1f} s  "
              f"{args.sequences / times[workers]:6.1f} sequences/s  worker peaks {', '.join(f'{p:.0f}' for p in peaks[workers])} MB",
              flush=True)
    print(f"speed-up, 2 workers against 1: {times[1] / times[2]:.2f}x (against this process: {local / times[2]:.2f}x)")
    _, small = run(args.small, Engine("ray", workers=2))
    print(f"worker peak memory, {args.sequences} against {args.small} sequences (2 workers): "
          f"{max(peaks[2]):.0f} against {max(small):.0f} MB ({max(peaks[2]) / max(small):.2f}x)")


if __name__ == "__main__":
    main()
