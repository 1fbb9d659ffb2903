"""What the val-split investigations share: the quick profile's simulated world (written once
under OUT/data), its `val` SOT choices, and the table they print. The `test` split is never
looked at here."""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from ssda_core.data.datasets import open_dataset
from ssda_core.embedding.model import EmbeddingConfig, PointNetEmbedding
from ssda_core.embedding.sot import collect_trials, score_trials
from ssda_core.embedding.train import TrainConfig, TripletIndex, load_model, train
from ssda_core.pipelines.paper import PROFILES
from ssda_core.sim.world import SimConfig, write_dataset

# The world these studies were run on: the quick profile's of the time (12 sequences x 120
# frames; the profile has since grown to 25 x 100 for a larger test split), kept so that their
# numbers in the README still reproduce.
PROFILE = dataclasses.replace(PROFILES["quick"], sequences=12, frames=120)
# Crops with fewer points are never trained on (the training default).
MIN_POINTS = TrainConfig.min_points
# The world of the later studies: the quick profile's 25 sequences x 100 frames.
PROFILE_25 = dataclasses.replace(PROFILES["quick"], sequences=25, frames=100)


def quick_world(out: Path, profile=PROFILE):
    """A study's world (``profile``'s sequences and frames, seed 0) and its val SOT choices."""
    data = out / "data"
    if not (data / "splits.json").exists():
        write_dataset(data, profile.sequences, SimConfig(frames=profile.frames), seed=0, overwrite=True)
    ds = open_dataset(data)
    return ds, collect_trials(ds.sequences("val"), ("Car",), False, seed=0)


def open_study(doc: str, default_out: str, profile=PROFILE):
    """A study's command line (``--out``, default ``default_out``) and its world: (out, dataset,
    val SOT choices)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--out", default=default_out)
    out = Path(ap.parse_args().out)
    return (out, *quick_world(out, profile))


def profile_config(profile, seed: int, **overrides) -> TrainConfig:
    """The TrainConfig of ``profile``'s training for ``seed``, with ``overrides``."""
    settings = dict(epochs=profile.epochs, batch_size=profile.batch_size, lr=profile.lr, batches_per_epoch=profile.batches_per_epoch)
    return TrainConfig(seed=seed, **{**settings, **overrides})


def train_and_score(out: Path, val, profile, variants: list[tuple[str, TripletIndex, Callable[[int], TrainConfig]]]) -> dict[str, list[float]]:
    """Per seed of ``profile``: the untrained network, then each variant (name, index, its
    TrainConfig for a seed) trained to ``OUT/<name>-seed<seed>.pt`` and scored on ``val``.
    Returns name -> accuracy per seed."""
    emb, start = EmbeddingConfig(widths=profile.widths), time.perf_counter()
    acc: dict[str, list[float]] = {}
    for seed in range(profile.seeds):
        torch.manual_seed(seed)
        acc.setdefault("random-init", []).append(score_trials(val, PointNetEmbedding(emb), seed=seed).accuracy)
        for name, index, config in variants:
            ckpt = out / f"{name.replace(', ', '-').replace(' ', '-')}-seed{seed}.pt"
            train(index, ckpt, config(seed), emb=emb)
            acc.setdefault(name, []).append(score_trials(val, load_model(ckpt), seed=seed).accuracy)
            print(f"seed {seed} {name}: {acc[name][-1]:.2f} ({time.perf_counter() - start:.0f} s)", flush=True)
    return acc


def usable_truth(shards: list[dict], min_points: int = MIN_POINTS) -> np.ndarray:
    """The truth object of each TripletIndex row (its usable rows, in order; -1: none). For the
    analysis only: training never sees it."""
    return np.concatenate([s["truth"][s["n_raw"] >= min_points] for s in shards])


def truth_views(shards: list[dict], min_points: int = MIN_POINTS) -> set:
    """(sequence, truth object, frame) of the usable rows that match a truth object (analysis
    only)."""
    return {(s["sequence"], t, f) for s in shards
            for t, f in zip(s["truth"][s["n_raw"] >= min_points], s["frame"][s["n_raw"] >= min_points]) if t >= 0}


def print_table(acc: dict[str, list[float]], choices: int) -> None:
    width = max(map(len, acc))
    print(f"SOT accuracy on val ({choices} choices), mean ± std over {len(next(iter(acc.values())))} seeds:")
    for key, values in acc.items():
        print(f"  {key:<{width}} {np.mean(values):6.2f} ± {np.std(values):.2f}")
