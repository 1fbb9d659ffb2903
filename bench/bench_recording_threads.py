"""Where the recording's CPU goes: per-thread CPU time (Linux ``/proc/self/task``) of 100
simulated frames without and with recording, per frame. Threads are told apart by their
kernel names (Rerun's ``file_writer`` and ``ChunkBatcher``) and, for Python's own threads, by
order: the main thread, then the others (the simulator's raycasting pool in both runs, the
logger only in the recorded one).

    .venv/bin/python bench/bench_recording_threads.py [--frames 100]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

from ssda_core.sim.world import SimConfig, SimulatedSequence
from ssda_core.tracking.tracker import Tracker
from ssda_viz.debugger import record_sequence

TICK = os.sysconf("SC_CLK_TCK")


def thread_cpu() -> dict[tuple[int, str], float]:
    """(thread id, kernel name) -> CPU seconds so far, for every live thread of the process."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            stat = Path(f"/proc/self/task/{tid}/stat").read_text()
        except FileNotFoundError:
            continue  # ended meanwhile
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        out[(int(tid), name)] = (int(fields[11]) + int(fields[12])) / TICK
    return out


def measure(run) -> tuple[float, Counter]:
    """Wall seconds of ``run()`` and CPU seconds per thread group; threads that end during the
    run are caught by sampling every 20 ms."""
    seen: dict[tuple[int, str], float] = {}
    before = thread_cpu()
    stop = threading.Event()

    def watch():
        while not stop.wait(0.02):
            seen.update(thread_cpu())

    watcher = threading.Thread(target=watch)
    watcher.start()
    start = time.perf_counter()
    run()
    wall = time.perf_counter() - start
    stop.set()
    watcher.join()
    seen.update(thread_cpu())
    groups: Counter = Counter()
    main = threading.main_thread().native_id
    for (tid, name), cpu in seen.items():
        if tid == watcher.native_id:
            continue
        group = "main" if tid == main else (name if name != "python" else "other Python threads")
        groups[group.split(":")[0]] += cpu - before.get((tid, name), 0.0)
    return wall, groups


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args()
    cfg = SimConfig(frames=args.frames, actors=20)

    def base():
        seq, tracker = SimulatedSequence(cfg, seed=0), Tracker()
        for f in range(cfg.frames):
            frame = seq[f]
            _ = frame.points
            tracker.step(f, frame.timestamp, frame.detections["simulated"])

    def recorded():
        with tempfile.TemporaryDirectory() as tmp:
            record_sequence(SimulatedSequence(cfg, seed=0), "simulated", Path(tmp) / "bench.rrd")

    recorded()  # warm: numba's cache, imports
    for _ in range(2):
        walls, cpus = [], []
        for name, run in (("without recording", base), ("with recording", recorded)):
            wall, groups = measure(run)
            walls.append(wall)
            cpus.append(sum(groups.values()))
            per_frame = ", ".join(f"{g} {1000 * c / cfg.frames:.1f}" for g, c in sorted(groups.items(), key=lambda x: -x[1]) if c > 0)
            print(f"{name}: wall {1000 * wall / cfg.frames:.1f} ms a frame; CPU ms a frame: {per_frame}", flush=True)
        print(f"  recording adds {100 * (walls[1] / walls[0] - 1):.1f} % wall, {1000 * (cpus[1] - cpus[0]) / cfg.frames:.1f} ms CPU a frame", flush=True)


if __name__ == "__main__":
    main()
