"""Does training on 2 Ray Train workers learn as well as on 1? SOT accuracy on the quick
profile's world, 3 seeds, the self-supervised regime with uncertainty and hard negatives.

The quick world (25 sequences x 100 frames, seed 0, as ``experiment paper --profile quick``),
pseudo-labelled on ``train`` by the tracker; each seed trains the quick network (64-128-256,
6 epochs x 30 batches of 32, lr 1e-3) once on one worker (plain ``train``: one Ray worker
trains the same weights, tests/ssda_core/embedding/test_train_ray.py) and once on two Ray
Train workers (each half of each batch, from its half of the sequences). Scored on the ``test``
split's Car tracks once, with the effect "2 workers - 1 worker" and its paired 95 % interval
over seeds and tracks (ssda_core.evaluation.claims).

    .venv/bin/python studies/ray_train_workers.py [--seeds 3] [--out runs/ray-train-study]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("runs/ray-train-study"))
    args = parser.parse_args()

    import numpy as np

    from ssda_core.data.datasets import open_dataset
    from ssda_core.embedding.compute import plan
    from ssda_core.embedding.model import EmbeddingConfig
    from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
    from ssda_core.embedding.sot import collect_trials, trial_choices
    from ssda_core.embedding.train import TrainConfig, TripletIndex, load_model, train
    from ssda_core.embedding.train_ray import train_on_ray
    from ssda_core.engine import Engine
    from ssda_core.evaluation.claims import claim
    from ssda_core.pipelines.paper import PROFILES
    from ssda_core.sim.world import SimConfig, write_dataset

    start = time.perf_counter()
    p = PROFILES["quick"]
    out = args.out
    data = out / "data"
    if not data.is_dir():
        write_dataset(data, p.sequences, SimConfig(frames=p.frames), seed=0)
    ds = open_dataset(data)
    pseudo = out / "pseudo-self"
    if not pseudo.is_dir():
        write_pseudo_labels(ds, "simulated", "tracker", pseudo, "train", ("Car",))
    _, shards = load_pseudo_labels(pseudo)
    index = TripletIndex(shards, 20, 10)
    trials = collect_trials(ds.sequences("test"), ("Car",), False, seed=0)
    groups = np.array([t.track for t in trials])
    compute = plan("cpu")
    emb = EmbeddingConfig(widths=p.widths)
    print(f"world and pseudo-labels ready ({time.perf_counter() - start:.0f} s): {len(shards)} train shards, "
          f"{len(trials)} test choices on {len(np.unique(groups))} Car tracks; {compute.describe()}")
    choices: dict[str, list[np.ndarray]] = {"1 worker": [], "2 workers": []}
    for seed in range(args.seeds):
        cfg = TrainConfig(epochs=p.epochs, batch_size=p.batch_size, lr=p.lr, seed=seed, batches_per_epoch=p.batches_per_epoch)
        one, two = out / f"one-seed{seed}.pt", out / f"two-seed{seed}.pt"
        train(index, one, cfg, emb=emb, compute=compute)
        train_on_ray(pseudo, two, cfg, Engine("ray", 2), emb=emb, compute=compute, shards=len(shards))
        for name, path in (("1 worker", one), ("2 workers", two)):
            choices[name].append(trial_choices(trials, load_model(path), seed=seed, compute=compute))
        print(f"seed {seed}: 1 worker {100 * choices['1 worker'][-1].mean():.2f} %, "
              f"2 workers {100 * choices['2 workers'][-1].mean():.2f} % ({time.perf_counter() - start:.0f} s)")
    a, b = np.array(choices["2 workers"], float), np.array(choices["1 worker"], float)
    c = claim(a, b, groups, None)
    summary = {name: {"accuracy": [100 * float(x.mean()) for x in v], "mean": 100 * float(np.mean([x.mean() for x in v])),
                      "std": 100 * float(np.std([x.mean() for x in v]))} for name, v in choices.items()}
    summary["2 workers - 1 worker"] = {"effect": c.effect, "ci_low": c.ci_low, "ci_high": c.ci_high}
    summary["seconds"] = round(time.perf_counter() - start, 1)
    (out / "results.json").write_text(json.dumps(summary, indent=1) + "\n")
    for name in ("1 worker", "2 workers"):
        s = summary[name]
        print(f"{name}: {s['mean']:.2f} +- {s['std']:.2f} % over {args.seeds} seeds ({', '.join(f'{x:.2f}' for x in s['accuracy'])})")
    print(f"2 workers - 1 worker: {c.effect:+.2f} [{c.ci_low:+.2f}, {c.ci_high:+.2f}] points; {summary['seconds']:.0f} s")


if __name__ == "__main__":
    main()
