"""Training on Ray Train with 1 and 2 workers against plain ``train``, in one run: triplets/s of
each and the ratios.

The paper's network (1024-d, input transform) with hard negatives and CAC weights, batch 64, on
pseudo-labels of a simulated world (made first, or ``--pseudo DIR``). Each run's rate is its
epochs after the first (warm-up) from the wall times its checkpoint records. One Ray worker
runs with both of a 2-core machine's cores, and with one; two workers with one each.

    .venv/bin/python bench/bench_train_scale.py [--pseudo DIR] [--epochs 3] [--batches 20]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pseudo", type=Path, default=None, help="a pseudo-label folder (default: made from 8 simulated sequences)")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--batches", type=int, default=20, help="batches per epoch")
    parser.add_argument("--batch-size", type=int, default=64)
    args = parser.parse_args()

    import numpy as np
    import torch

    from ssda_core.embedding.compute import plan
    from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
    from ssda_core.embedding.train import TrainConfig, TripletIndex, load_checkpoint, train
    from ssda_core.embedding.train_ray import train_on_ray
    from ssda_core.engine import Engine
    from ssda_core.sim.world import SimConfig, SimulatedSequenceSource

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        pseudo = args.pseudo
        if pseudo is None:
            pseudo = tmp / "pl"
            world = [SimulatedSequenceSource(SimConfig(frames=60), seed=0, sequence_id=i) for i in range(8)]
            write_pseudo_labels(world, "simulated", "tracker", pseudo)
        _, shards = load_pseudo_labels(pseudo)
        cfg = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=2e-5, batches_per_epoch=args.batches)
        triplets = cfg.batch_size * args.batches
        compute = plan("cpu")
        print(f"{len(shards)} shards; 1024-d network, hard negatives, batch {cfg.batch_size}, {args.batches} batches x "
              f"{args.epochs} epochs; {compute.describe()}; {torch.get_num_threads()} threads in this process")

        def rate(path: Path) -> float:
            seconds = load_checkpoint(path)["epoch_seconds"][1:] or load_checkpoint(path)["epoch_seconds"]
            return triplets / float(np.mean(seconds))

        index = TripletIndex(shards, cfg.min_points, cfg.max_gap, cfg.min_track_length)
        train(index, tmp / "plain.pt", cfg, compute=compute)
        plain = rate(tmp / "plain.pt")
        print(f"plain train (this process):   {plain:7.1f} triplets/s")
        rates = {}
        for workers, cpus in ((1, 2), (1, 1), (2, 1)):
            path = tmp / f"ray{workers}-{cpus}.pt"
            train_on_ray(pseudo, path, cfg, Engine("ray", workers), compute=compute, shards=len(shards), cpus_per_worker=cpus)
            rates[workers, cpus] = rate(path)
            print(f"Ray Train, {workers} worker{'s' if workers > 1 else ' '} x {cpus} CPU{'s' if cpus > 1 else ' '}: "
                  f"{rates[workers, cpus]:7.1f} triplets/s ({rates[workers, cpus] / plain:.2f}x plain)")
        print(f"training speed-up, 2 workers over 1 (this machine's 2 cores either way): {rates[2, 1] / rates[1, 2]:.2f}x")
        print(f"training speed-up, 2 workers over 1 (one core each): {rates[2, 1] / rates[1, 1]:.2f}x")


if __name__ == "__main__":
    main()
