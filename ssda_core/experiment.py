"""The paper's tables on the built-in world: three training regimes, four ablations, baselines.

Regimes (detections + associations of the pseudo-labels): ``oracle`` (truth boxes + truth
ids), ``weakly`` (truth boxes + the tracker), ``self`` (simulated detections + the tracker).
Ablations: ``none`` (no uncertainty weighting, random negatives), ``uncertainty``,
``hard-negatives``, ``both``. Baselines: ``random-init`` (an untrained network of the same
seed) and ``random-choice``. Everything is scored by SOT accuracy on the simulated ``test``
split, with and without noise; mean and spread over seeds.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from .datasets import open_dataset
from .embedding import EmbeddingConfig, PointNetEmbedding
from .errors import ConfigError
from .io import write_text_atomic
from .pseudo import load_pseudo_labels, write_pseudo_labels
from .sim import SimConfig, write_dataset
from .sot import collect_trials, score_trials
from .train import TrainConfig, TripletIndex, load_model, train

REGIMES = {"oracle": ("gt", "gt"), "weakly": ("gt", "tracker"), "self": ("simulated", "tracker")}
ABLATIONS = {"none": (False, False), "uncertainty": (True, False), "hard-negatives": (False, True), "both": (True, True)}


@dataclass(frozen=True)
class Profile:
    sequences: int
    frames: int
    epochs: int
    batches_per_epoch: int
    batch_size: int
    lr: float
    widths: tuple[int, ...]
    seeds: int


PROFILES = {
    # Sized for the 20-minute budget on two CPU cores: a narrower network, short training.
    # 6 epochs, not 3: on the simulated val split (scripts/investigate_pseudo_labels.py) the
    # self regime gained 3 points from them, the oracle 0.4.
    # 25 sequences x 100 frames (test: 5), not 12 x 120 (test: 2): the 2 test sequences held 17
    # Car tracks, the evidence of about 10 equal ones (scripts/split_evidence.py), too few to
    # judge a bar of 2 points; the 5 hold 48 (34.8 equal ones). Decided from the truth tracks
    # alone, before a model was scored on this world.
    "quick": Profile(sequences=25, frames=100, epochs=6, batches_per_epoch=30, batch_size=32, lr=1e-3, widths=(64, 128, 256), seeds=2),
    # A seconds-long run that exercises every step (the tests use it).
    "smoke": Profile(sequences=3, frames=10, epochs=1, batches_per_epoch=1, batch_size=4, lr=1e-3, widths=(16, 32, 64), seeds=1),
    # Not run here: 27 trainings of 20 epochs at about 100 s an epoch, some 15 hours (README).
    "full": Profile(sequences=20, frames=200, epochs=20, batches_per_epoch=100, batch_size=64, lr=2e-5, widths=(64, 128, 1024), seeds=3),
}


TRAIN = TrainConfig()  # what the profiles leave at the library's defaults


def run_paper_experiment(out_dir: str | Path, profile: str = "quick", seeds: int | None = None, classes=("Car",),
                         log: Callable[[str], None] = print) -> dict:
    if profile not in PROFILES:
        raise ConfigError(f"--profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    p = PROFILES[profile]
    n_seeds = seeds if seeds is not None else p.seeds
    if n_seeds < 1:
        raise ConfigError(f"--seeds must be at least 1, got {n_seeds}")
    out = Path(out_dir)
    start = time.perf_counter()
    log(f"simulating {p.sequences} sequences x {p.frames} frames")
    data = write_dataset(out / "data", p.sequences, SimConfig(frames=p.frames), seed=0, overwrite=True)
    ds = open_dataset(data)
    shards = {}
    for regime, (source, assoc) in REGIMES.items():
        log(f"pseudo-labels: {regime} ({source} + {assoc})")
        summary = write_pseudo_labels(ds, source, assoc, out / "pseudo" / regime, "train", classes)
        shards[regime] = (summary, load_pseudo_labels(out / "pseudo" / regime)[1])
    log("collecting the SOT test choices (with and without noise)")
    tests = {False: collect_trials(ds.sequences("test"), classes, False, seed=0),
             True: collect_trials(ds.sequences("test"), classes, True, seed=0)}
    emb = EmbeddingConfig(widths=p.widths)
    acc: dict[str, dict[str, list[float]]] = {}

    def record(key: str, model_or_name, seed: int) -> None:
        for noise, trials in tests.items():
            r = score_trials(trials, model_or_name, seed=seed)
            acc.setdefault(key, {}).setdefault("noise" if noise else "clean", []).append(r.accuracy)

    for seed in range(n_seeds):
        torch.manual_seed(seed)
        record("random-init", PointNetEmbedding(emb), seed)
        record("random-choice", "random-choice", seed)
        for regime in REGIMES:
            index = TripletIndex(shards[regime][1], TRAIN.min_points, TRAIN.max_gap, TRAIN.min_track_length)
            for ablation, (unc, hard) in ABLATIONS.items():
                if regime == "oracle" and ablation != "both":
                    continue
                cfg = TrainConfig(epochs=p.epochs, batch_size=p.batch_size, lr=p.lr, uncertainty=unc, hard_negatives=hard,
                                  seed=seed, batches_per_epoch=p.batches_per_epoch)
                ckpt = out / "checkpoints" / f"{regime}-{ablation}-seed{seed}.pt"
                losses = train(index, ckpt, cfg, emb=emb)
                record(f"{regime}/{ablation}", load_model(ckpt), seed)
                log(f"seed {seed} {regime}/{ablation}: loss {losses[-1]:.4f}, accuracy {acc[f'{regime}/{ablation}']['clean'][-1]:.2f} %"
                    f" ({time.perf_counter() - start:.0f} s)")

    def stat(values):
        return float(np.mean(values)), float(np.std(values))

    table1 = {}
    for row, key in (("oracle", "oracle/both"), ("weakly", "weakly/both"), ("self", "self/both"),
                     ("random-init", "random-init"), ("random-choice", "random-choice")):
        m, s = stat(acc[key]["clean"])
        mn, sn = stat(acc[key]["noise"])
        table1[row] = {"accuracy": m, "accuracy_std": s, "accuracy_noise": mn, "accuracy_noise_std": sn}
    table2 = {r: {a: dict(zip(("accuracy", "accuracy_std"), stat(acc[f"{r}/{a}"]["clean"]))) for a in ABLATIONS} for r in ("weakly", "self")}
    # How wrong are the tracker's pseudo-labels, and what CAC do they get? (Truth is used here
    # for the analysis only, never in training.)
    analysis = {}
    for regime in ("weakly", "self"):
        sh = shards[regime][1]
        analysis[regime] = {**_pseudo_label_errors(sh), "detections": int(sum(len(s["track"]) for s in sh)),
                            "no_truth_detections": int(sum(int((s["truth"] < 0).sum()) for s in sh)),
                            "dropped_crops": shards[regime][0]["dropped"]}
    results = {"table1": table1, "table2": table2, "seeds": n_seeds, "profile": profile,
               "test_choices": len(tests[False]), "mean_candidates": float(np.mean([len(t.candidates) for t in tests[False]])),
               "pseudo_labels": analysis, "seconds": round(time.perf_counter() - start, 1)}
    write_text_atomic(out / "results.json", json.dumps(results, indent=1) + "\n")
    write_text_atomic(out / "results.md", results_markdown(results))
    return results


def _pseudo_label_errors(shards: list[dict]) -> dict:
    """How the tracker's pseudo-labels go wrong, per association joining a track's consecutive
    detections: ``wrong_associations`` the fraction that are not the same truth object, split
    into ``switches`` (two different truth objects) and ``false_positive_links`` (a detection
    that matches no truth object at either end: the detector's false positives, which the
    tracker links into tracks of their own); the mean AC of wrong and right ones."""
    ac_w, ac_r, switches = [], [], 0
    for sh in shards:
        order = np.lexsort((sh["frame"], sh["track"]))
        t, truth, ac = sh["track"][order], sh["truth"][order], sh["ac"][order]
        same_track = t[1:] == t[:-1]
        right = same_track & (truth[1:] == truth[:-1]) & (truth[1:] >= 0)
        wrong = same_track & ~right
        switches += int((wrong & (truth[1:] >= 0) & (truth[:-1] >= 0)).sum())
        ac_w.extend(ac[1:][wrong].tolist())
        ac_r.extend(ac[1:][right].tolist())
    n = len(ac_w) + len(ac_r)
    return {"wrong_associations": len(ac_w) / n if n else 0.0,
            "switches": switches / n if n else 0.0,
            "false_positive_links": (len(ac_w) - switches) / n if n else 0.0,
            "mean_ac_wrong": float(np.mean(ac_w)) if ac_w else None,
            "mean_ac_right": float(np.mean(ac_r)) if ac_r else None}


PAPER_TABLE1 = {"oracle": (42.9, 39.4), "weakly": (42.7, 38.9), "self": (42.4, 39.5), "random-init": (38.8, 38.4), "random-choice": (25.3, 25.3)}
PAPER_TABLE2 = {"weakly": (40.3, 41.9, 41.4, 42.7), "self": (39.7, 41.4, 41.3, 42.4)}


def results_markdown(r: dict) -> str:
    lines = [f"# SOT association accuracy on the simulator ({r['profile']} profile, {r['seeds']} seeds, "
             f"{r['test_choices']} test choices, {r['mean_candidates']:.2f} candidates each)", "",
             "## Table 1", "", "| row | accuracy | with noise | paper | paper with noise |", "|---|---|---|---|---|"]
    for row, v in r["table1"].items():
        pa, pn = PAPER_TABLE1[row]
        lines.append(f"| {row} | {v['accuracy']:.2f} ± {v['accuracy_std']:.2f} | {v['accuracy_noise']:.2f} ± {v['accuracy_noise_std']:.2f} | {pa} | {pn} |")
    lines += ["", "## Table 2 (accuracy without noise)", "", "| regime | none | uncertainty | hard negatives | both | paper |", "|---|---|---|---|---|---|"]
    for regime, v in r["table2"].items():
        cells = " | ".join(f"{v[a]['accuracy']:.2f} ± {v[a]['accuracy_std']:.2f}" for a in ABLATIONS)
        lines.append(f"| {regime} | {cells} | {' / '.join(str(x) for x in PAPER_TABLE2[regime])} |")
    lines += ["", "## Pseudo-labels", "",
              "| regime | detections | matching no truth | dropped crops | wrong associations | of which switches | of which false-positive links | mean AC wrong | mean AC right |",
              "|---|---|---|---|---|---|---|---|---|"]
    for regime, a in r["pseudo_labels"].items():
        fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
        lines.append(f"| {regime} | {a['detections']} | {a['no_truth_detections']} | {a['dropped_crops']} | {100 * a['wrong_associations']:.2f} % | "
                     f"{100 * a['switches']:.2f} % | {100 * a['false_positive_links']:.2f} % | {fmt(a['mean_ac_wrong'])} | {fmt(a['mean_ac_right'])} |")
    lines += ["", f"Run time: {r['seconds']:.0f} s."]
    return "\n".join(lines) + "\n"
