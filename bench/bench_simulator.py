"""Simulator speed, frames per second with files written (64 x 2048 rays, 20 actors), against
the in-run baseline of the raycasting alone (the static world and the actors, no labels,
detector or files):

- ``ssda-viz simulate`` as a user runs it, the whole process (start-up and imports included);
- ``write_dataset`` in this process, one worker against the default (a process per core);
- the paper experiment's world (2 Hz key frames of 5 sweeps, near-box points), default workers.

    .venv/bin/python bench/bench_simulator.py [--sequences 4] [--frames 100]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ssda_core.sim.world import SimConfig, SimulatedSequence, simulation_workers, write_dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args()
    n, frames = args.sequences, args.sequences * args.frames
    cfg = SimConfig(frames=args.frames, actors=20)

    sim = SimulatedSequence(cfg, seed=0).simulator
    start = time.perf_counter()
    for i in range(args.frames):
        scene, _ = sim.scene(i)
        sim._cast(scene, sim.rays)
    cast = args.frames / (time.perf_counter() - start)
    print(f"rays per frame {len(sim.directions)}, actors {cfg.actors}, {n} sequences x {args.frames} frames; "
          f"default workers here: {simulation_workers(n, args.frames)}")
    print(f"baseline, raycasting alone:                     {cast:6.1f} frames/s  1.00x")

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", "from apps.cli import main; main()", "simulate", "--out", f"{tmp}/cli",
                        "--sequences", str(n), "--frames", str(args.frames), "--actors", str(cfg.actors)], check=True,
                       capture_output=True)
        whole = frames / (time.perf_counter() - start)
        print(f"ssda-viz simulate, whole process:               {whole:6.1f} frames/s  {whole / cast:.2f}x  (bar: 30)")
        for label, workers in (("write_dataset, 1 worker:", 1), ("write_dataset, default workers:", None)):
            start = time.perf_counter()
            write_dataset(Path(tmp) / f"w{workers}", n, cfg, seed=0, workers=workers)
            fps = frames / (time.perf_counter() - start)
            print(f"{label:48s}{fps:6.1f} frames/s  {fps / cast:.2f}x")
        start = time.perf_counter()
        write_dataset(Path(tmp) / "paper", n, cfg, seed=0, key_every=5, sweeps=5, points="near-boxes")
        fps = frames / (time.perf_counter() - start)
        print(f"{'2 Hz key frames of 5 sweeps, near-box points:':48s}{fps:6.1f} frames/s  {fps / cast:.2f}x")


if __name__ == "__main__":
    main()
