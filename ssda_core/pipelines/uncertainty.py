"""``ssda-viz experiment uncertainty``: does confidence weighting matter more when the detector
has no labels behind it? (issue 33)

The self regime's uncertainty ablation, run twice on one simulated world: once on the simulated
PointRCNN-like detector's boxes (``simulated``) and once on the label-free geometric detector's
(``geometric``, :mod:`ssda_core.detection`). For each detector and seed three arms are trained
with hard negatives: no weighting, CAC weighting (the paper's) and oracle weights (1 where a
triplet's associations are right by the truth, 0 where one is wrong: the best any confidence
weighting could do). All are scored by SOT accuracy on the same test choices, beside an
untrained network of the same seed. The question is the difference of differences: CAC's gain
over no weighting on geometric boxes minus its gain on simulated ones, with its interval.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ssda_core.data.datasets import open_dataset
from ssda_core.detection import GeometricConfig
from ssda_core.embedding.compute import plan
from ssda_core.embedding.model import EmbeddingConfig, PointNetEmbedding
from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
from ssda_core.embedding.sot import SEQUENCE_STRIDE, collect_trials, trial_choices
from ssda_core.embedding.train import TrainConfig, TripletIndex, load_model, train
from ssda_core.engine import LOCAL, Engine
from ssda_core.evaluation.claims import Claim, claim, claims_table, judge
from ssda_core.io import output_folder, write_text_atomic
from ssda_core.pipelines.paper import (
    PAPER_TABLE1,
    PAPER_TABLE2,
    PROFILES,
    SETTINGS,
    TRAIN,
    checked_seeds,
    make_world,
    pseudo_label_cells,
    pseudo_label_summary,
    remove_world,
)
from ssda_core.pipelines.published import provenance, provenance_sentence, run_started
from ssda_core.sim.world import SimConfig

__all__ = ["ARMS", "DETECTORS", "run_uncertainty_experiment", "uncertainty_sections"]

DETECTORS = ("simulated", "geometric")
# arm -> TrainConfig flags; every arm mines hard negatives, as the paper's "both" does.
ARMS = {"no weighting": {"uncertainty": False, "oracle_weights": False},
        "CAC": {"uncertainty": True, "oracle_weights": False},
        "oracle weights": {"uncertainty": False, "oracle_weights": True}}
# The paper's self regime is a trained detector's boxes, the simulated detector's stand-in here:
# its Table 2 gain of uncertainty on top of hard negatives and Table 1's over an untrained network.
_PAPER = {"CAC vs no weighting (simulated)": round(PAPER_TABLE2["self"][3] - PAPER_TABLE2["self"][2], 2),
          "CAC vs random-init (simulated)": round(PAPER_TABLE1["self"][0] - PAPER_TABLE1["random-init"][0], 2)}


def run_uncertainty_experiment(out_dir: str | Path, profile: str = "quick", seeds: int | None = None, classes=("Car",),
                               log: Callable[[str], None] = print, compute=None, overwrite: bool = False,
                               engine: Engine = LOCAL, setting: str = "10hz", keep_world: bool = False) -> dict:
    """The self regime's uncertainty ablation on the simulated and on the geometric detector's
    boxes of one simulated world, every effect with a paired 95 % interval over seeds and test
    sequences (Holm-corrected over the experiment's questions).

    Built under ``OUT.partial-*`` and renamed at the end: an interrupted run leaves nothing.

    Args:
        out_dir: the folder written (results.md, results.json, data with both detection
            sources, pseudo-labels, checkpoints).
        profile: the world and training size, a key of :data:`ssda_core.pipelines.paper.PROFILES`.
        seeds: training seeds; the profile's when None.
        classes: the classes trained and scored.
        log: called with each progress line.
        compute: where and in what precision the embedding runs.
        overwrite: replace ``out_dir`` if this command wrote it.
        engine: where the pseudo-labels' per-sequence tracking runs (the same files either way).
        setting: the world's time base, a key of :data:`ssda_core.pipelines.paper.SETTINGS`.
        keep_world: keep the simulated world (``out_dir/data``, whole sweeps) after the run.

    Returns:
        What results.json holds: ``accuracy`` (detector -> arm -> mean and spread over seeds),
        ``claims``, ``pseudo_labels`` (how wrong each detector's pseudo-labels are and the mean
        AC of wrong and right associations), ``detection`` (what ``detect`` found), provenance.

    Raises:
        ConfigError: an unknown profile or setting, or fewer than one seed.

    Example:
        >>> sorted(ARMS), DETECTORS
        (['CAC', 'no weighting', 'oracle weights'], ('simulated', 'geometric'))
        >>> run_uncertainty_experiment("out", "no-such-profile")
        Traceback (most recent call last):
        ...
        ssda_core.errors.ConfigError: profile must be one of smoke, quick, standard, full, got 'no-such-profile'
    """
    n_seeds = checked_seeds(profile, seeds, setting)
    compute = compute or plan()
    with output_folder(out_dir, overwrite, "experiment uncertainty") as out:
        return _run(out, profile, n_seeds, tuple(classes), log, compute, engine, setting, keep_world)


def _run(out: Path, profile: str, n_seeds: int, classes, log, compute, engine: Engine, setting: str, keep_world: bool) -> dict:
    from ssda_core.pipelines.detect import detect_dataset

    started = run_started()  # the commit and machine as the run begins
    start = time.perf_counter()
    p = PROFILES[profile]
    # Whole sweeps: the geometric detector reads all of each.
    data, frames = make_world(out, p, setting, log, compute, points="all")
    # The simulated detector, as a KITTI detector, reports only where the world is labelled (the
    # front 90 degrees to 70 m); the geometric one is held to the same field, so that a box the
    # truth cannot judge (one behind the sensor) is never counted wrong, nor weighted 0.
    sim = SimConfig()
    log(f"detecting every sweep with the geometric detector (no labels; the front {sim.fov_deg:g} degrees to {sim.label_range:g} m)")
    detection = detect_dataset(data, config=GeometricConfig(max_range=sim.label_range, fov_deg=sim.fov_deg))
    ds = open_dataset(data)
    shards, analysis = {}, {}
    for det in DETECTORS:
        log(f"pseudo-labels: self regime on {det} detections")
        summary = write_pseudo_labels(ds, det, "tracker", out / "pseudo" / det, "train", classes, overwrite=True, engine=engine)
        shards[det] = load_pseudo_labels(out / "pseudo" / det)[1]
        analysis[det] = pseudo_label_summary(shards[det], summary["dropped"])
    log("collecting the SOT test choices")
    trials = collect_trials(ds.sequences("test"), classes, False, seed=0)
    emb = EmbeddingConfig(widths=p.widths)
    choices: dict[str, list[np.ndarray]] = {}  # arm key -> one (choices,) bool array per seed
    for seed in range(n_seeds):
        torch.manual_seed(seed)
        choices.setdefault("random-init", []).append(trial_choices(trials, PointNetEmbedding(emb), seed=seed, compute=compute))
        for det in DETECTORS:
            index = TripletIndex(shards[det], TRAIN.min_points, TRAIN.max_gap, TRAIN.min_track_length)
            for arm, flags in ARMS.items():
                cfg = TrainConfig(epochs=p.epochs, batch_size=p.batch_size, lr=p.lr, hard_negatives=True, seed=seed,
                                  batches_per_epoch=p.batches_per_epoch, **flags)
                ckpt = out / "checkpoints" / f"{det}-{arm.replace(' ', '-')}-seed{seed}.pt"
                losses = train(index, ckpt, cfg, emb=emb, compute=compute)
                key = f"{det}/{arm}"
                choices.setdefault(key, []).append(trial_choices(trials, load_model(ckpt), seed=seed, compute=compute))
                log(f"seed {seed} {key}: loss {losses[-1]:.4f}, accuracy {100 * choices[key][-1].mean():.2f} % "
                    f"({time.perf_counter() - start:.0f} s)")
    groups = np.array([t.track for t in trials]) // SEQUENCE_STRIDE  # each choice's test sequence
    claims = judge(uncertainty_claims(choices, groups), family="all")
    remove_world(data, keep_world, log)
    accuracy = {key: {"accuracy": float(np.mean([100 * c.mean() for c in cs])),
                      "accuracy_std": float(np.std([100 * c.mean() for c in cs]))} for key, cs in choices.items()}
    results = {"kind": "uncertainty-by-detector", "profile": profile, "seeds": n_seeds, "setting": setting,
               "world": {"sequences": p.sequences, "frames": frames, "kept": keep_world, "frame_rate_hz": SETTINGS[setting].frame_rate_hz},
               "test_choices": len(trials), "test_tracks": int(len({t.track for t in trials})),
               "accuracy": accuracy, "claims": {k: {**c.to_json(), "reading": reading(c)} for k, c in claims.items()},
               "pseudo_labels": analysis,
               "detection": {k: detection[k] for k in ("frames", "boxes", "sweeps_per_second")},
               "seconds": round(time.perf_counter() - start, 1)}
    results["provenance"] = {**provenance(compute, n_seeds, results["seconds"], started),
                             "command": f"ssda-viz experiment uncertainty --profile {profile}"
                                        f"{'' if setting == '10hz' else ' --setting ' + setting} --seeds {n_seeds} "
                                        f"--precision {compute.precision} --out DIR"}
    write_text_atomic(out / "results.json", json.dumps(results, indent=1) + "\n")
    write_text_atomic(out / "results.md", "\n".join(uncertainty_sections(results).values()))
    return results


def uncertainty_claims(choices: dict[str, list[np.ndarray]], groups: np.ndarray) -> dict[str, Claim]:
    """Each detector's weighting effects, and how much larger each is on geometric boxes than on
    simulated ones, paired over the same test choices (``groups``: each choice's sequence).

    Example:
        >>> rng = np.random.default_rng(0)
        >>> arms = ["random-init"] + [f"{d}/{a}" for d in DETECTORS for a in ARMS]
        >>> choices = {k: [rng.random(40) < 0.6 for _ in range(2)] for k in arms}
        >>> claims = uncertainty_claims(choices, np.arange(40) // 10)
        >>> len(claims), claims["CAC vs no weighting (simulated)"].paper_effect
        (10, 1.1)
        >>> claims["CAC's gain: geometric minus simulated"].verdict
        'no paper claim'
    """
    def arm(key):
        return np.stack(choices[key]).astype(np.float64)

    out = {}
    for det in DETECTORS:
        for a, b in (("CAC", "no weighting"), ("oracle weights", "no weighting"), ("oracle weights", "CAC"),
                     ("CAC", "random-init")):
            name = f"{a} vs {b} ({det})"
            out[name] = claim(arm(f"{det}/{a}"), arm(b if b == "random-init" else f"{det}/{b}"), groups, _PAPER.get(name))
    # The question: the same gain measured on both detectors' pseudo-labels, their difference per
    # seed and choice (the choices are the same, so the pairing holds).
    for a, b, label in (("CAC", "no weighting", "CAC's gain"), ("oracle weights", "no weighting", "oracle weights' gain")):
        gain = {det: arm(f"{det}/{a}") - arm(f"{det}/{b}") for det in DETECTORS}
        out[f"{label}: geometric minus simulated"] = claim(gain["geometric"], gain["simulated"], groups, None)
    return out


def reading(c: Claim) -> str:
    """What a claim's corrected interval says, whatever the paper claimed: "positive" or
    "negative" (it excludes zero on that side), "holds zero", or "not decidable at this size".

    Example:
        >>> reading(Claim(2.0, 1.0, 3.0, None, "no paper claim", se=0.5, seeds=3, groups=5))
        'positive'
        >>> reading(Claim(0.5, -1.0, 2.0, None, "no paper claim", se=0.75, seeds=3, groups=5))
        'holds zero'
    """
    if not c.decidable:
        return "not decidable at this size"
    low = c.ci_low if c.ci_low_corrected is None else c.ci_low_corrected
    high = c.ci_high if c.ci_high_corrected is None else c.ci_high_corrected
    return "positive" if low > 0 else "negative" if high < 0 else "holds zero"


def uncertainty_sections(r: dict) -> dict[str, str]:
    """The blocks of an ``experiment uncertainty`` results file (``ssda-viz experiment
    tables`` writes them into the docs): ``uncertainty-accuracy``, ``uncertainty-claims``,
    ``uncertainty-pseudo-labels`` and ``provenance``."""
    lines = ["| detector | " + " | ".join(ARMS) + " | untrained network |", "|---|" + "---|" * (len(ARMS) + 1)]
    acc = r["accuracy"]

    def cell(key):
        return f"{acc[key]['accuracy']:.2f} ± {acc[key]['accuracy_std']:.2f}"

    for det in DETECTORS:
        lines.append(f"| {det} | " + " | ".join(cell(f"{det}/{a}") for a in ARMS) + f" | {cell('random-init')} |")
    sec = {"uncertainty-accuracy": "\n".join(lines) + f"\n\nSOT accuracy in % (mean ± standard deviation over {r['seeds']} seeds; "
           f"{r['test_choices']} test choices of {r['test_tracks']} tracks).\n"}
    # Judged by the current rule from the numbers stored (every decidable claim in the zero family).
    judged = judge({n: Claim.from_json(c) for n, c in r["claims"].items()}, family="all")
    sec["uncertainty-claims"] = "\n".join(claims_table(judged, first=("effect", "a - b [95 % interval]"), extra={"reading": reading})) + "\n"
    lines = ["| detector | detections | matching no truth | wrong associations | of which ID switch | object <-> false positive | "
             "false positive carried on | mean AC wrong | mean AC right |", "|---|---|---|---|---|---|---|---|---|"]
    for det, a in r["pseudo_labels"].items():
        lines.append(f"| {det} | {a['detections']} | {a['no_truth_detections']} | {pseudo_label_cells(a)} |")
    sec["uncertainty-pseudo-labels"] = "\n".join(lines) + "\n"
    pv = r.get("provenance") or {}
    sec["provenance"] = provenance_sentence(pv, pv.get("command", "?"))
    return sec
