"""Pseudo-labelling a large simulated world on Ray with 1 and 2 workers: the speed-up, and each
worker's peak memory for 100 against 1,000 sequences (bounded: it must not grow with them).

The world is streamed (`SimulatedSequenceSource`: each task simulates its own sequence, no
point cloud is written); each run starts a fresh local Ray with as many CPUs as workers, and
the shards go to a temporary folder. The in-run baseline is the same world in this process
(`--engine local`).

With ``--cluster``: the driver at scale instead. A two-node cluster on loopback (a head and a
second node of one CPU each, token authentication on: tests/ray_cluster.py, docs/scale.md's
recipe) pseudo-labels ``--small`` and then ``--sequences`` streamed sequences, each from a
driver process of its own joined with ``--address``, which reports its peak memory (VmHWM),
the most files it held open at once, and how many sequences each node ran.

    .venv/bin/python bench/bench_scale.py [--sequences 1000] [--small 100] [--frames 5]
    .venv/bin/python bench/bench_scale.py --cluster --sequences 10000 --small 1000 --frames 2 [--beams 8 --azimuth 256]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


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


def _config(frames: int, beams: int = 32, azimuth: int = 1024):
    from ssda_core.sim.world import LidarConfig, SimConfig

    # A coarse LiDAR (32 x 1024 rays) keeps a sequence's work about a quarter of a second; the
    # driver at 10,000 sequences takes a coarser one still (--beams, --azimuth): what it holds
    # per task does not depend on the points its tasks simulate.
    return SimConfig(frames=frames, lidar=LidarConfig(beams=beams, azimuth_steps=azimuth))


def _drive(n: int, frames: int, address: str, beams: int, azimuth: int) -> None:
    """One driver on the cluster at ``address``: ``n`` streamed sequences pseudo-labelled into a
    temporary folder; prints one JSON line (seconds, peak memory, most open files, by node)."""
    from ssda_core.embedding.pseudo_labels import write_pseudo_labels
    from ssda_core.engine import Engine
    from ssda_core.sim.world import SimulatedSequenceSource

    most_fds, running = [0], True

    def count_fds() -> None:  # sampled: the driver's open files rise and fall with tasks in flight
        while running:
            most_fds[0] = max(most_fds[0], len(os.listdir("/proc/self/fd")))
            time.sleep(0.05)

    sampler = threading.Thread(target=count_fds, daemon=True)
    sampler.start()
    nodes: list = []
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        world = [SimulatedSequenceSource(_config(frames, beams, azimuth), seed=i, sequence_id=i) for i in range(n)]
        write_pseudo_labels(world, "simulated", "tracker", Path(tmp) / "pseudo", None, ("Car",),
                            engine=Engine("ray", address=address), nodes=nodes)
        seconds = time.perf_counter() - start
    running = False
    sampler.join()
    peak = next(int(line.split()[1]) / 1024 for line in Path("/proc/self/status").read_text().splitlines()
                if line.startswith("VmHWM:"))
    print(json.dumps({"sequences": n, "seconds": seconds, "peak_mb": peak, "most_open_files": most_fds[0],
                      "sequences_by_node": sorted(Counter(nodes).values())}))


def _cluster(sequences: int, small: int, frames: int, beams: int, azimuth: int) -> None:
    sys.path.insert(0, str(ROOT))
    from tests.ray_cluster import LocalCluster

    print(f"the driver on a two-node loopback cluster (1 CPU each, token authentication): {small} and {sequences} "
          f"simulated sequences of {frames} frames ({beams} x {azimuth} rays), Car, pseudo-labels streamed", flush=True)
    runs = {}
    with LocalCluster("token", nodes=1) as cluster:
        for n in (small, sequences):
            done = subprocess.run([sys.executable, __file__, "--drive", str(n), "--frames", str(frames), "--address",
                                   cluster.address, "--beams", str(beams), "--azimuth", str(azimuth)],
                                  env={**cluster.env, "PYTHONPATH": str(ROOT)}, cwd=ROOT,
                                  capture_output=True, text=True, check=True)
            runs[n] = json.loads(done.stdout.strip().splitlines()[-1])
            r = runs[n]
            print(f"  {n:6d} sequences: {r['seconds']:7.1f} s  {n / r['seconds']:6.1f} sequences/s  driver peak "
                  f"{r['peak_mb']:.0f} MB, at most {r['most_open_files']} open files; sequences by node "
                  f"{' + '.join(map(str, r['sequences_by_node']))}", flush=True)
    a, b = runs[small], runs[sequences]
    print(f"driver, {sequences} against {small} sequences: peak memory {b['peak_mb'] / a['peak_mb']:.2f}x, "
          f"most open files {b['most_open_files'] / a['most_open_files']:.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sequences", type=int, default=1000)
    parser.add_argument("--small", type=int, default=100, help="the smaller world of the memory comparison")
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--cluster", action="store_true", help="the driver's memory and open files on a two-node cluster")
    parser.add_argument("--beams", type=int, default=32, help="the simulated LiDAR's beams (with --cluster)")
    parser.add_argument("--azimuth", type=int, default=1024, help="its azimuth steps (with --cluster)")
    parser.add_argument("--drive", type=int, help=argparse.SUPPRESS)  # one driver of --cluster
    parser.add_argument("--address", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.drive is not None:
        return _drive(args.drive, args.frames, args.address, args.beams, args.azimuth)
    if args.cluster:
        return _cluster(args.sequences, args.small, args.frames, args.beams, args.azimuth)

    import ray

    from ssda_core.embedding.pseudo_labels import write_pseudo_labels
    from ssda_core.engine import Engine
    from ssda_core.sim.world import SimulatedSequenceSource

    config = _config(args.frames)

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
