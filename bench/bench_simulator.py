"""Simulator speed: frames per second with files written (64 x 2048 rays, 20 actors), against
the in-run baseline of the raycasting alone (the static world and the actors, no labels,
detector or files).

    .venv/bin/python bench/bench_simulator.py [--frames 50]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from ssda_core.sim.world import SimConfig, SimulatedSequence, write_dataset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=50)
    args = ap.parse_args()
    cfg = SimConfig(frames=args.frames, actors=20)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        write_dataset(Path(tmp) / "ds", 1, cfg, seed=0)
        full = time.perf_counter() - start
        n_points = sum(p.stat().st_size for p in (Path(tmp) / "ds").rglob("*.bin")) / 16 / args.frames
    seq = SimulatedSequence(cfg, seed=0)
    sim = seq.simulator
    start = time.perf_counter()
    for i in range(args.frames):
        scene, _ = sim.scene(i)
        sim._cast(scene, sim.rays)
    cast = time.perf_counter() - start
    print(f"rays per frame {len(sim.directions)}, actors {cfg.actors}, points per frame {n_points:.0f}")
    print(f"simulate + write: {args.frames / full:.1f} frames/s (target 10)")
    print(f"raycasting alone: {args.frames / cast:.1f} frames/s; full pipeline costs {full / cast:.2f}x the raycasting")


if __name__ == "__main__":
    main()
