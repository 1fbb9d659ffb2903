"""The paper's tables on the built-in world: three training regimes, four ablations, baselines.

Regimes (detections + associations of the pseudo-labels): ``oracle`` (truth boxes + truth
ids), ``weakly`` (truth boxes + the tracker), ``self`` (simulated detections + the tracker).
Ablations: ``none`` (no uncertainty weighting, random negatives), ``uncertainty``,
``hard-negatives``, ``both``. Baselines: ``random-init`` (an untrained network of the same
seed) and ``random-choice``. Everything is scored by SOT accuracy on the simulated ``test``
split, with and without noise; mean and spread over seeds. Table 3: tracking the test split
with the learned association score, without and with the self-supervised embedding. Every
claim of the paper becomes an effect with a 95 % interval and a verdict (:mod:`ssda_core.evaluation.claims`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ssda_core.data.datasets import open_dataset
from ssda_core.embedding.association import crop_embedder, fit_association
from ssda_core.embedding.compute import plan
from ssda_core.embedding.model import EmbeddingConfig, PointNetEmbedding
from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
from ssda_core.embedding.sot import SEQUENCE_STRIDE, collect_trials, trial_choices
from ssda_core.embedding.train import TrainConfig, TripletIndex, load_model, train
from ssda_core.engine import LOCAL, Engine
from ssda_core.errors import ConfigError
from ssda_core.evaluation.claims import (
    Claim,
    claim,
    claim_cells,
    claims_table,
    interval_claim,
    judge,
    resampled_interval,
)
from ssda_core.evaluation.judgement import KINDS, association_kinds
from ssda_core.evaluation.kitti_mot import PooledCurves, evaluate_results, result_curves
from ssda_core.io import output_folder, write_text_atomic
from ssda_core.pipelines.published import provenance, provenance_sentence, run_started
from ssda_core.pipelines.track import track_dataset
from ssda_core.sim.world import SimConfig, write_dataset

REGIMES = {"oracle": ("gt", "gt"), "weakly": ("gt", "tracker"), "self": ("simulated", "tracker")}
ABLATIONS = {"none": (False, False), "uncertainty": (True, False), "hard-negatives": (False, True), "both": (True, True)}
# Issue 31: the best any confidence weighting could do. Hard negatives, as "both", and each
# triplet weighted 1 where its associations are right and 0 where one is wrong (by the truth,
# which the self regime's pseudo-labels carry for analysis). Trained for the self regime only.
ORACLE_ARM = "self/oracle-weights"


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
    # Table 3: fit the association score on val, track the test split with and without
    # appearance (the self-supervised embedding of every seed), KITTI 3D MOT per test sequence.
    tracking: bool = True


PROFILES = {
    # A seconds-long run that exercises every step (the tests use it).
    "smoke": Profile(sequences=3, frames=10, epochs=1, batches_per_epoch=1, batch_size=4, lr=1e-3, widths=(16, 32, 64), seeds=1),
    # Sized for at most 20 minutes on two CPU cores: a narrower network, short training. (With
    # the oracle-weight arm: 1,614 s on a 2-core Xeon @ 2.00 GHz, over the bar; issue 31.)
    # 6 epochs, not 3: on the simulated val split (studies/investigate_pseudo_labels.py) the
    # self regime gained 3 points from them, the oracle 0.4.
    # 25 sequences x 100 frames (test: 5, 48 Car tracks), not 12 x 120 (test: 2, 17 tracks,
    # studies/split_evidence.py). Decided from the truth tracks alone.
    "quick": Profile(sequences=25, frames=100, epochs=6, batches_per_epoch=30, batch_size=32, lr=1e-3, widths=(64, 128, 256), seeds=3),
    # The paper's design at a size meant to decide within 90 minutes on two CPU cores, the
    # slowest of them included (float32 on a CPU without bfloat16): 60 sequences (test: 12, over
    # 100 Car tracks), 6 seeds (the seeds' spread is what left the quick profile's small effects
    # undecided), 10 trained arms a seed (the oracle-weight arm included). At 80 batches an epoch
    # a seed took about 22 minutes on a 2-core Xeon @ 2.00 GHz and 13.5 (9 arms) on the AVX2
    # EPYC: over two hours for 6 seeds. 40 batches an epoch halves the training; the measured
    # wall times of both settings are in docs/embedding.md.
    "standard": Profile(sequences=60, frames=100, epochs=6, batches_per_epoch=40, batch_size=32, lr=1e-3, widths=(64, 128, 256), seeds=6),
    # The paper's network and optimiser (input transform, 3-64-128-1024, Adam lr 2e-5, batch
    # 64), trained 100 epochs of 100 batches; meant for a GPU (--device cuda). FLOPs and time
    # estimates: docs/embedding.md.
    "full": Profile(sequences=60, frames=100, epochs=100, batches_per_epoch=100, batch_size=64, lr=2e-5, widths=(64, 128, 1024), seeds=3),
}


TRAIN = TrainConfig()  # what the profiles leave at the library's defaults


@dataclass(frozen=True)
class Setting:
    """The world's time base: ``key_every`` simulated 10 Hz frames per written frame, the
    written frame's points ``sweeps`` sweeps aggregated, and ``frames_factor`` times the
    profile's frames simulated (so that a 2 Hz scene keeps nuScenes' 20 s, 40 key frames)."""

    key_every: int
    sweeps: int
    frames_factor: int

    @property
    def frame_rate_hz(self) -> float:
        return 10.0 / self.key_every


SETTINGS = {
    # KITTI's: every 10 Hz sweep a frame.
    "10hz": Setting(key_every=1, sweeps=1, frames_factor=1),
    # The paper's tracking setting (nuScenes key frames): 2 Hz frames, each aggregating the 0.5 s
    # of sweeps since the last (nuScenes detectors see 10 sweeps of its 20 Hz LiDAR; the
    # simulator's LiDAR is 10 Hz, so 5 sweeps span the same time). Motion alone makes ID switches
    # here: 27 per 100 Car truth tracks on 12 sequences, against 6 at 10 Hz and 2 on KITTI val
    # (docs/embedding.md).
    "2hz": Setting(key_every=5, sweeps=5, frames_factor=2),
}

# The paper's numbers (Tables 1-3; Table 3 is nuScenes Car AMOTA with PanoNet3D detections).
PAPER_TABLE1 = {"oracle": (42.9, 39.4), "weakly": (42.7, 38.9), "self": (42.4, 39.5), "random-init": (38.8, 38.4), "random-choice": (25.3, 25.3)}
PAPER_TABLE2 = {"weakly": (40.3, 41.9, 41.4, 42.7), "self": (39.7, 41.4, 41.3, 42.4)}
PAPER_TABLE3_CAR = {"motion": 74.5, "motion + score": 74.3, "motion + score + appearance": 75.0}


def run_paper_experiment(out_dir: str | Path, profile: str = "quick", seeds: int | None = None, classes=("Car",),
                         log: Callable[[str], None] = print, compute=None, overwrite: bool = False,
                         engine: Engine = LOCAL, setting: str = "10hz", keep_world: bool = False) -> dict:
    """``ssda-viz experiment paper``: the paper's experiment on a simulated world (the three
    regimes' pseudo-labels, training with and without uncertainty and hard negatives, over
    seeds; single-object association accuracy and tracking on the test split; every claim with
    its interval and verdict).

    Built under ``OUT.partial-*`` and renamed at the end (:func:`ssda_core.io.output_folder`): a
    non-empty ``out_dir`` is refused unless ``overwrite``, and an interrupted run leaves nothing
    there.

    Args:
        out_dir: the folder written (results.md, results.json, data, pseudo-labels, checkpoints,
            tracking results).
        profile: the experiment's size, a key of :data:`PROFILES`.
        seeds: training seeds per arm; the profile's when None.
        classes: the classes trained and scored.
        log: called with each progress line.
        compute: where and in what precision the embedding runs.
        overwrite: replace ``out_dir`` if the experiment wrote it.
        engine: Ray runs the per-sequence stages one task per sequence, with the same files and so
            the same numbers; training and the SOT choices (one random stream across the test
            sequences) run in this process.
        setting: the world's time base, a key of :data:`SETTINGS`: "10hz" (KITTI's) or "2hz" (the
            paper's nuScenes key frames, sweeps aggregated; the tracker scales its process noise
            to the period).
        keep_world: keep the simulated world (``out_dir/data``: the points near its boxes,
            labels, detections) after the run; it is removed otherwise (the seed makes it again).

    Returns:
        What results.json holds.

    Raises:
        ConfigError: an unknown profile or setting, or fewer than one seed.

    Example:
        >>> sorted(PROFILES)
        ['full', 'quick', 'smoke', 'standard']
        >>> results = run_paper_experiment("paper-out", "smoke", log=lambda line: None)  # doctest: +SKIP
        >>> sorted(results)  # doctest: +SKIP
        [...]

        (About a minute even for "smoke": skipped here; tests/ssda_core/test_engine.py runs it.)
    """
    n_seeds = checked_seeds(profile, seeds, setting)
    compute = compute or plan()  # a ComputePlan; default what this machine does natively
    with output_folder(out_dir, overwrite, "experiment paper") as out:
        return _run(out, PROFILES[profile], profile, n_seeds, classes, log, compute, engine, setting, keep_world)


def checked_seeds(profile: str, seeds: int | None, setting: str) -> int:
    """An experiment's profile and setting checked, and its seeds (the profile's when None).

    Raises:
        ConfigError: an unknown profile or setting, or fewer than one seed.
    """
    if profile not in PROFILES:
        raise ConfigError(f"profile must be one of {', '.join(PROFILES)}, got {profile!r}", field="profile")
    if setting not in SETTINGS:
        raise ConfigError(f"setting must be one of {', '.join(SETTINGS)}, got {setting!r}", field="setting")
    n_seeds = seeds if seeds is not None else PROFILES[profile].seeds
    if n_seeds < 1:
        raise ConfigError(f"seeds must be at least 1, got {n_seeds}", field="seeds")
    return n_seeds


def _run(out: Path, p: "Profile", profile: str, n_seeds: int, classes, log, compute, engine: Engine = LOCAL,
         setting: str = "10hz", keep_world: bool = False) -> dict:
    started = run_started()  # the commit and machine as the run begins
    start = time.perf_counter()
    st = SETTINGS[setting]
    data, written = make_world(out, p, setting, log, compute)
    ds = open_dataset(data)
    shards = {}
    for regime, (source, assoc) in REGIMES.items():
        log(f"pseudo-labels: {regime} ({source} + {assoc})")
        summary = write_pseudo_labels(ds, source, assoc, out / "pseudo" / regime, "train", classes, overwrite=True, engine=engine)
        shards[regime] = (summary, load_pseudo_labels(out / "pseudo" / regime)[1])
    log("collecting the SOT test choices (with and without noise)")
    tests = {False: collect_trials(ds.sequences("test"), classes, False, seed=0),
             True: collect_trials(ds.sequences("test"), classes, True, seed=0)}
    emb = EmbeddingConfig(widths=p.widths)
    # arm -> "clean" / "noise" -> one (choices,) bool array per seed: the paired data of the claims.
    choices: dict[str, dict[str, list[np.ndarray]]] = {}
    tracking = TrackingArms(ds, out / "tracking", classes, log, engine=engine) if p.tracking else None

    def record(key: str, model_or_name, seed: int) -> None:
        for noise, trials in tests.items():
            c = trial_choices(trials, model_or_name, seed=seed, compute=compute)
            choices.setdefault(key, {}).setdefault("noise" if noise else "clean", []).append(c)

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
                losses = train(index, ckpt, cfg, emb=emb, compute=compute)
                record(f"{regime}/{ablation}", load_model(ckpt), seed)
                log(f"seed {seed} {regime}/{ablation}: loss {losses[-1]:.4f}, accuracy "
                    f"{100 * choices[f'{regime}/{ablation}']['clean'][-1].mean():.2f} % ({time.perf_counter() - start:.0f} s)")
            if regime == "self":
                cfg = TrainConfig(epochs=p.epochs, batch_size=p.batch_size, lr=p.lr, uncertainty=False, hard_negatives=True,
                                  oracle_weights=True, seed=seed, batches_per_epoch=p.batches_per_epoch)
                ckpt = out / "checkpoints" / f"self-oracle-weights-seed{seed}.pt"
                losses = train(index, ckpt, cfg, emb=emb, compute=compute)
                record(ORACLE_ARM, load_model(ckpt), seed)
                log(f"seed {seed} {ORACLE_ARM}: loss {losses[-1]:.4f}, accuracy "
                    f"{100 * choices[ORACLE_ARM]['clean'][-1].mean():.2f} % ({time.perf_counter() - start:.0f} s)")
        if tracking is not None:
            tracking.add_seed(load_model(out / "checkpoints" / f"self-both-seed{seed}.pt"), seed, compute)
            log(f"seed {seed} tracking with appearance ({time.perf_counter() - start:.0f} s)")

    def stat(values):
        return float(np.mean(values)), float(np.std(values))

    def acc(key, kind="clean"):
        return [100.0 * float(c.mean()) for c in choices[key][kind]]

    table1 = {}
    for row, key in TABLE1_ARMS.items():
        m, s = stat(acc(key))
        mn, sn = stat(acc(key, "noise"))
        table1[row] = {"accuracy": m, "accuracy_std": s, "accuracy_noise": mn, "accuracy_noise_std": sn}
    table2 = {r: {a: dict(zip(("accuracy", "accuracy_std"), stat(acc(f"{r}/{a}")))) for a in ABLATIONS} for r in ("weakly", "self")}
    table2["self"]["oracle-weights"] = dict(zip(("accuracy", "accuracy_std"), stat(acc(ORACLE_ARM))))
    # The claims resample whole test sequences with their tracks: tracks cluster in sequences (on
    # a 3-seed quick run, grouping by sequence gave 2.2x the variance of grouping by track;
    # tests/ssda_core/evaluation/test_claims.py: tracks resampled alone cover 88 % where 95 % is due).
    tracks = {kind: np.array([t.track for t in tests[kind == "noise"]]) for kind in ("clean", "noise")}
    groups = {kind: t // SEQUENCE_STRIDE for kind, t in tracks.items()}
    claims = sot_claims(choices, groups)
    table3 = None
    if tracking is not None:
        table3, tracking_claims = tracking.results()
        claims.update(tracking_claims)
    claims = judge(claims)  # each test corrected over its own family, the verdicts read from them
    remove_world(data, keep_world, log)
    # How wrong are the tracker's pseudo-labels, and what CAC do they get? (Truth is used here
    # for the analysis only, never in training.)
    analysis = {}
    for regime in ("weakly", "self"):
        analysis[regime] = pseudo_label_summary(shards[regime][1], shards[regime][0]["dropped"])
    results = {"table1": table1, "table2": table2, "table3": table3, "claims": {k: c.to_json() for k, c in claims.items()},
               "seeds": n_seeds, "profile": profile, "compute": compute.describe(),
               "setting": setting,
               "world": {"format": "kitti", "points": WORLD_POINTS, "kept": keep_world, "frame_rate_hz": st.frame_rate_hz,
                         "sequences": p.sequences,
                         "frames": written, "sweeps": st.sweeps,
                         "id_switches_per_100_truth_tracks": None if table3 is None else table3.get("motion_ids_per_100_tracks")},
               "test_choices": len(tests[False]), "test_tracks": int(len(np.unique(tracks["clean"]))),
               "mean_candidates": float(np.mean([len(t.candidates) for t in tests[False]])),
               "pseudo_labels": analysis, "seconds": round(time.perf_counter() - start, 1)}
    results["provenance"] = provenance(compute, n_seeds, results["seconds"], started)
    write_text_atomic(out / "results.json", json.dumps(results, indent=1) + "\n")
    write_text_atomic(out / "results.md", results_markdown(results))
    return results


# The paper's experiment reads the world's points only to crop them around boxes: the points
# near the boxes are all it keeps (a fifteenth of the disk; the results are the same, a test).
WORLD_POINTS = "near-boxes"


def make_world(out: Path, p: Profile, setting: str, log, compute, points: str | None = None) -> tuple[Path, int]:
    """The experiments' simulated world at ``out / "data"``: the profile's sequences, simulated
    at 10 Hz for ``frames_factor`` times its frames and written at the setting's rate (seed 0),
    ``points`` of each frame (:data:`WORLD_POINTS` by default; "all" for an experiment that
    detects on the sweeps). Returns the dataset's folder and the frames written a sequence."""
    st = SETTINGS[setting]
    frames = p.frames * st.frames_factor
    keys = "" if st.key_every == 1 else f", every {st.key_every}th a {st.frame_rate_hz:g} Hz key frame of {st.sweeps} sweeps"
    log(f"simulating {p.sequences} sequences x {frames} frames at 10 Hz{keys}; the embedding runs on {compute.describe()}")
    data = write_dataset(out / "data", p.sequences, SimConfig(frames=frames), seed=0, overwrite=True,
                         key_every=st.key_every, sweeps=st.sweeps, points=points or WORLD_POINTS)
    return Path(data), frames // st.key_every + (frames % st.key_every > 0)


def remove_world(data: Path, keep: bool, log) -> None:
    """An experiment's world removed once read to the end (it is inside the run's own partial
    folder: ssda wrote every file of it), unless the run was asked to keep it."""
    import shutil

    if keep:
        return
    log(f"removing the simulated world {data.name}/ (--keep-world keeps it; the seed makes it again)")
    shutil.rmtree(data)


TABLE1_ARMS = {"oracle": "oracle/both", "weakly": "weakly/both", "self": "self/both", "random-init": "random-init",
               "random-choice": "random-choice"}
# name -> (arm a, arm b, the paper's effect a - b without noise, with noise (None: not in the paper)).
SOT_CLAIMS: dict[str, tuple[str, str, float | None, float | None]] = {
    "self vs oracle": ("self/both", "oracle/both", 42.4 - 42.9, 39.5 - 39.4),
    "weakly vs oracle": ("weakly/both", "oracle/both", 42.7 - 42.9, 38.9 - 39.4),
    "oracle vs random-init": ("oracle/both", "random-init", 42.9 - 38.8, 39.4 - 38.4),
    "weakly vs random-init": ("weakly/both", "random-init", 42.7 - 38.8, 38.9 - 38.4),
    "self vs random-init": ("self/both", "random-init", 42.4 - 38.8, 39.5 - 38.4),
}
for _r, (_none, _unc, _hard, _both) in PAPER_TABLE2.items():
    SOT_CLAIMS.update({
        f"uncertainty alone ({_r})": (f"{_r}/uncertainty", f"{_r}/none", _unc - _none, None),
        f"uncertainty on top of hard negatives ({_r})": (f"{_r}/both", f"{_r}/hard-negatives", _both - _hard, None),
        f"hard negatives alone ({_r})": (f"{_r}/hard-negatives", f"{_r}/none", _hard - _none, None),
        f"hard negatives on top of uncertainty ({_r})": (f"{_r}/both", f"{_r}/uncertainty", _both - _unc, None),
    })
# The paper's claims of equality: the self-supervised and weakly supervised embeddings are on a
# par with the oracle's (its -0.5 and -0.2 are within its own noise). They are decided by
# equivalence within +-EQUIVALENCE_MARGIN points.
EQUALITY_CLAIMS = ("self vs oracle", "weakly vs oracle")
# The margin: the smallest effect the paper calls an improvement, among its ablations (Table 2:
# weakly, hard negatives on top of uncertainty, 42.7 - 41.9 = 0.8 points). A difference smaller
# than that is one the paper itself would not call a gain.
EQUIVALENCE_MARGIN = round(min(e for n, (_, _, e, _) in SOT_CLAIMS.items() if e is not None and e > 0
                               and not n.endswith("random-init") and n not in EQUALITY_CLAIMS), 2)
# The paper states nothing of oracle weights: measured, verdict "no paper claim".
SOT_CLAIMS.update({
    "oracle weights vs no weighting (self)": (ORACLE_ARM, "self/hard-negatives", None, None),
    "oracle weights vs CAC (self)": (ORACLE_ARM, "self/both", None, None),
})


def sot_claims(choices: dict[str, dict[str, list[np.ndarray]]], groups: dict[str, np.ndarray]) -> dict[str, Claim]:
    """Every SOT claim without and with box noise (" (noise)"), paired over the same choices,
    bootstrapped over seeds and test sequences (``groups``: each choice's sequence). Where the paper states no effect with noise (the
    ablations), the row is measured and its verdict is "no paper claim"."""
    out = {}
    for name, (a, b, paper, paper_noise) in SOT_CLAIMS.items():
        for kind, suffix, effect in (("clean", "", paper), ("noise", " (noise)", paper_noise)):
            ca, cb = np.stack(choices[a][kind]), np.stack(choices[b][kind])
            out[name + suffix] = claim(ca, cb, groups[kind], None if effect is None else round(effect, 2),
                                       **claim_kind(name))
    return out


def claim_kind(name: str) -> dict:
    """A claim's ``kind`` and ``margin`` (:func:`~ssda_core.evaluation.claims.claim`) by its name:
    the claims of equality (:data:`EQUALITY_CLAIMS`, with and without box noise) and the rest."""
    base = name.removesuffix(" (noise)")
    return {"kind": "equality", "margin": EQUIVALENCE_MARGIN} if base in EQUALITY_CLAIMS else {"kind": "difference"}


def verdict_examples(judged: dict[str, Claim]) -> str:
    """A worked example of each verdict the run gives (its first claim of that word), with the
    tests that decided it, as docs/embedding.md shows them."""
    lines, seen = [], set()
    for name, c in judged.items():
        if c.verdict in seen or c.verdict == "no paper claim":
            continue
        seen.add(c.verdict)
        cells = claim_cells(c)
        lines.append(f"- **{cells['verdict']}**: {name}, {cells['effect']}, paper {cells['paper']}; no effect? p "
                     f"{cells['zero']}; the paper's size? p {cells['size']}.")
    return "\n".join(lines) + "\n"


def decided_sentence(judged: dict[str, Claim]) -> str:
    """The sentence the README says of a run's claims (those the paper states, without box
    noise): the decided ones by verdict, generated so that it never drifts from the table.

    Example:
        >>> c = Claim(5.0, 1.0, 9.0, 1.0, "larger than the paper")
        >>> decided_sentence({"a vs b": c, "c vs d": replace(c, verdict="inconclusive")}).split(": ", 1)[1]
        'larger than the paper: a vs b.\\n'
    """
    undecided = {"inconclusive", "no paper claim", "not decidable at this size"}
    by_word: dict[str, list[str]] = {}
    for name, c in judged.items():
        if not name.endswith("(noise)") and c.paper_effect is not None and c.verdict not in undecided:
            by_word.setdefault(c.verdict, []).append(name)
    if not by_word:
        return "Nothing the paper states is decided at this size: every claim is inconclusive.\n"
    parts = "; ".join(f"{word}: {', '.join(names)}" for word, names in by_word.items())
    return f"Decided at this size (every other claim the paper states is inconclusive at this size): {parts}.\n"


def stored_claims(stored: dict[str, dict], prefix: str = "") -> dict[str, Claim]:
    """A results file's claims as :class:`Claim` objects with their kind (:func:`claim_kind`),
    named ``prefix + name``, to be judged (alone, or with another run's as one family)."""
    return {prefix + n: replace(Claim.from_json(c), **claim_kind(n)) for n, c in stored.items()}


def judged_claims(stored: dict[str, dict]) -> dict[str, Claim]:
    """The claims of a results file judged by the current rule (:func:`~ssda_core.evaluation.claims.judge`)
    from the numbers it stores (effect, interval, se, dof, seeds, groups): a file written under
    an earlier rule gets today's verdicts without a re-run."""
    return judge(stored_claims(stored))


class TrackingArms:
    """Table 3 on the built-in world: the tracker on the test split's simulated detections
    with (1) motion only, (2) the association score over motion + detection score and (3) over
    motion + score + appearance (each seed's self-supervised embedding), both scores fitted on
    the val split; KITTI 3D MOT (Car). AMOTA and sAMOTA are pooled over the test sequences as
    the paper's Table 3 is, and each claim's interval resamples whole sequences and pools them
    again (:class:`PooledCurves`); the per-sequence means stand beside them. Results go to
    ``out / (prefix + name)``; the fitted association models stay in ``score_model`` and
    ``appearance_models``."""

    METRICS = ("AMOTA", "sAMOTA", "IDS")
    POOLED = ("AMOTA", "sAMOTA")  # what :class:`PooledCurves` re-pools; IDS is the best-MOTA pass's count

    def __init__(self, ds, out: Path, classes, log, prefix: str = "", engine: Engine = LOCAL, records: bool = False):
        self.ds, self.out, self.classes, self.log, self.prefix = ds, Path(out), tuple(classes), log, prefix
        self.records = records
        self.engine = engine
        self.test = [str(i) for i in ds.split_ids("test")]
        self.cls = self.classes[0]
        log("tracking the test split: motion only, motion + score, motion + score + appearance (scores fitted on val)")
        self.motion = self._run("motion", None, None)
        self.score_model, _ = fit_association(ds.sequences("val"), "simulated", classes=self.classes)
        self.score = self._run("score", self.score_model, None)
        self.appearance: list[dict] = []
        self.appearance_models: list = []

    def _run(self, name: str, model, embedder) -> dict:
        """metric -> (test sequences,) values, "pooled" -> the split's metrics and "curves" ->
        its :class:`PooledCurves`."""
        folder = self.out / (self.prefix + name)
        split = ",".join(self.test)
        track_dataset(self.ds, "simulated", folder, split, self.classes, association_model=model, embedder=embedder,
                      overwrite=True, engine=self.engine, records=self.records)
        per = {m: [] for m in self.METRICS}
        for sid in self.test:
            metrics = evaluate_results(self.ds, folder, sid, self.classes).get(self.cls, {})
            for m in self.METRICS:
                per[m].append(float(metrics.get(m, np.nan)))
        pooled = evaluate_results(self.ds, folder, split, self.classes).get(self.cls, {})
        return {**{m: np.array(v) for m, v in per.items()}, "pooled": {m: float(pooled.get(m, np.nan)) for m in self.METRICS},
                "curves": result_curves(self.ds, folder, split, self.cls)}

    def add_seed(self, model, seed: int, compute, name: str | None = None) -> None:
        embedder = crop_embedder(model, compute=compute)
        app_model, _ = fit_association(self.ds.sequences("val"), "simulated", classes=self.classes, embedder=embedder)
        self.appearance_models.append(app_model)
        self.appearance.append(self._run(name or f"appearance-seed{seed}", app_model, embedder))

    def results(self) -> tuple[dict, dict[str, Claim]]:
        """Table 3 and the tracking claims, by one definition: each row's metric is pooled over
        the test split (the mean over the seeds for appearance), which is what a claim's effect
        is the difference of. ``per_sequence`` beside it: each metric's mean over the sequences
        with Car tracks in every arm, and the IDS claims are on those (a count at the pool's
        best threshold would not re-pool)."""
        arms = {"motion": [self.motion], "motion + score": [self.score], "motion + score + appearance": self.appearance}
        kept = {m: np.logical_and.reduce([np.isfinite(run[m]) for runs in arms.values() for run in runs]) for m in self.METRICS}
        table = {row: {m: float(np.mean([run["pooled"][m] for run in runs])) for m in self.METRICS} for row, runs in arms.items()}
        table["per_sequence"] = {row: {m: float(np.mean([run[m][kept[m]] for run in runs])) if kept[m].any() else float("nan")
                                       for m in self.METRICS} for row, runs in arms.items()}
        # How much motion alone leaves to fix: its CLEAR MOT ID switches over the split per 100
        # truth tracks of the class (KITTI val with PointRCNN: 2.1 for Car, measured the same way).
        truth_tracks = sum(len(np.unique(s.gt.track_ids[s.gt.class_names == self.cls])) for s in self.ds.sequences(
            ",".join(self.test)) if s.gt is not None)
        table.update({"paper_car_amota": PAPER_TABLE3_CAR, "test_sequences": len(self.test),
                      "sequences_averaged": {m: int(k.sum()) for m, k in kept.items()}, "truth_tracks": truth_tracks,
                      "motion_ids_per_100_tracks": 100.0 * self.motion["pooled"]["IDS"] / truth_tracks if truth_tracks else None})
        claims = {}
        paper_app = PAPER_TABLE3_CAR["motion + score + appearance"]
        seeds = len(self.appearance)
        for base, base_name in ((self.score, "motion + score"), (self.motion, "motion")):
            for m in self.POOLED:
                paper = round(paper_app - PAPER_TABLE3_CAR[base_name], 2) if m == "AMOTA" else None
                interval = resampled_interval(_pooled_effects([a["curves"] for a in self.appearance], base["curves"], m),
                                              len(self.test))
                claims[f"appearance in tracking: {m} vs {base_name}"] = interval_claim(interval, seeds, len(self.test), paper)
            app = np.stack([a["IDS"] for a in self.appearance])  # (seeds, sequences)
            keep = kept["IDS"]
            if keep.any():
                claims[f"appearance in tracking: IDS per sequence vs {base_name}"] = claim(
                    app[:, keep], np.broadcast_to(base["IDS"], app.shape)[:, keep], np.nonzero(keep)[0], None, scale=1.0)
        return table, claims


def _pooled_effects(appearance: list[PooledCurves], base: PooledCurves, metric: str) -> Callable[[np.ndarray], np.ndarray]:
    """weights -> (seeds,) each seed's pooled ``metric`` less the base arm's, the sequences weighted so."""
    def effects(weights: np.ndarray) -> np.ndarray:
        reference = base.amota(weights)[metric]
        return np.array([a.amota(weights)[metric] - reference for a in appearance])
    return effects


def pseudo_label_summary(shards: list[dict], dropped: int) -> dict:
    """:func:`pseudo_label_errors` with the counts beside them: ``detections``,
    ``no_truth_detections`` and ``dropped_crops`` (``dropped``, the writer's count)."""
    return {**pseudo_label_errors(shards), "detections": int(sum(len(s["track"]) for s in shards)),
            "no_truth_detections": int(sum(int((s["truth"] < 0).sum()) for s in shards)), "dropped_crops": dropped}


def pseudo_label_cells(a: dict) -> str:
    """A table row's cells of :func:`pseudo_label_errors`' rates and mean ACs: wrong
    associations, ID switches, object <-> false positive, false positive carried on (in %),
    mean AC of wrong and of right associations."""
    def ac(x):
        return "-" if x is None else f"{x:.3f}"

    return (f"{100 * a['wrong_associations']:.2f} % | {100 * a['id_switch']:.2f} % | {100 * a['truth_to_fp']:.2f} % | "
            f"{100 * a['fp_to_fp']:.2f} % | {ac(a['mean_ac_wrong'])} | {ac(a['mean_ac_right'])}")


def pseudo_label_errors(shards: list[dict]) -> dict:
    """How the tracker's pseudo-labels go wrong, per association joining a track's consecutive
    detections, by the one judgement (:func:`ssda_core.evaluation.judgement.association_kinds`):
    ``wrong_associations`` the fraction that are not correct, split into ``id_switch`` (two
    different truth objects), ``truth_to_fp`` (an object and a false positive) and ``fp_to_fp``
    (the detector's false positives, which the tracker links into tracks of their own); the
    mean AC of wrong and right ones; ``counts`` the associations of each kind (what ``report``
    and ``sequence`` count for the same tracks, a test)."""
    kinds, acs = [], []
    for sh in shards:
        order = np.lexsort((sh["frame"], sh["track"]))
        t, truth, ac = sh["track"][order], sh["truth"][order], sh["ac"][order]
        same_track = t[1:] == t[:-1]
        kinds.append(association_kinds(truth[:-1][same_track], truth[1:][same_track]))
        acs.append(ac[1:][same_track])
    kind = np.concatenate(kinds) if kinds else np.zeros(0, str)
    ac = np.concatenate(acs) if acs else np.zeros(0)
    n, right = len(kind), kind == "correct"
    share = {k: float((kind == k).mean()) if n else 0.0 for k in ("id_switch", "truth_to_fp", "fp_to_fp")}
    return {"wrong_associations": float((~right).mean()) if n else 0.0, **share,
            "counts": {k: int((kind == k).sum()) for k in KINDS},
            "mean_ac_wrong": float(ac[~right].mean()) if (~right).any() else None,
            "mean_ac_right": float(ac[right].mean()) if right.any() else None}


def results_markdown(r: dict) -> str:
    """results.md: the sections of :func:`results_sections` in order (the README's shorter
    claims table left out)."""
    return "\n".join(text for name, text in results_sections(r).items() if name not in ("claims-headline", "claims-decided", "verdict-examples"))


def results_sections(r: dict) -> dict[str, str]:
    """The markdown of each part of a results file (the blocks the README and docs generate
    from ``docs/results/``: :mod:`ssda_core.pipelines.published`), each ending in a newline."""
    where = "" if r.get("setting", "10hz") == "10hz" else f", {r['setting']} key frames"
    sec = {"heading": f"# SOT association accuracy on the simulator ({r['profile']} profile{where}, {r['seeds']} seeds, "
           f"{r['test_choices']} test choices of {r['test_tracks']} tracks, {r['mean_candidates']:.2f} candidates each; "
           "mean ± standard deviation over seeds)\n"}
    lines = ["## Table 1", "", "| row | accuracy | with noise | paper | paper with noise |", "|---|---|---|---|---|"]
    for row, v in r.get("table1", {}).items():
        pa, pn = PAPER_TABLE1[row]
        lines.append(f"| {row} | {v['accuracy']:.2f} ± {v['accuracy_std']:.2f} | {v['accuracy_noise']:.2f} ± {v['accuracy_noise_std']:.2f} | {pa} | {pn} |")
    sec["table1"] = "\n".join(lines) + "\n"
    lines = ["## Table 2 (accuracy without noise; oracle weights: the self regime's hard negatives with each triplet weighted "
             "1 if its associations are right, 0 if not)", "",
             "| regime | none | uncertainty | hard negatives | both | oracle weights | paper |", "|---|---|---|---|---|---|---|"]
    for regime, v in r.get("table2", {}).items():
        cells = " | ".join(f"{v[a]['accuracy']:.2f} ± {v[a]['accuracy_std']:.2f}" if a in v else "-"
                           for a in (*ABLATIONS, "oracle-weights"))
        lines.append(f"| {regime} | {cells} | {' / '.join(str(x) for x in PAPER_TABLE2[regime])} |")
    sec["table2"] = "\n".join(lines) + "\n"
    lines = []
    if r.get("table3"):
        t3 = r["table3"]
        ids = t3.get("motion_ids_per_100_tracks")
        # A file from before the claims pooled the split holds per-sequence means as its rows
        # and the pool beside them; it is shown as it was measured.
        pooled_rows = "per_sequence" in t3
        beside = t3.get("per_sequence" if pooled_rows else "pooled", {})
        what = ("each metric pooled over the split as the paper's is, the claims' definition; the mean over the sequences "
                "with Car tracks in every arm beside it" if pooled_rows else
                "each metric the mean over the sequences with Car tracks in every arm, the claims' definition; pooled over "
                "the split beside it")
        lines += [f"## Table 3 (tracking the test split's {t3['test_sequences']} sequences, Car, KITTI 3D MOT; {what})", "",
                  *([] if ids is None else [f"Motion alone: {ids:.1f} ID switches per 100 truth tracks over the split "
                                            f"({t3['truth_tracks']} tracks; KITTI val with PointRCNN: 2.1).", ""]),
                  f"| association | AMOTA | sAMOTA | IDS (CLEAR MOT) | {'per-sequence mean' if pooled_rows else 'pooled'} AMOTA "
                  "| paper AMOTA (nuScenes Car) |", "|---|---|---|---|---|---|"]
        for row in ("motion", "motion + score", "motion + score + appearance"):
            v, other = t3[row], beside.get(row, {})
            lines.append(f"| {row} | {v['AMOTA']:.2f} | {v['sAMOTA']:.2f} | {v['IDS']:.1f} | {other.get('AMOTA', float('nan')):.2f} | "
                         f"{t3['paper_car_amota'][row]} |")
    sec["table3"] = "\n".join(lines) + "\n" if lines else "(no tracking arms in this profile)\n"
    judged = judged_claims(r.get("claims", {}))
    lines = ["## Claims (effect a - b in points, its 95 % interval: paired, bootstrap over seeds and test sequences; "
             "each test's p-value with its Holm-adjusted one in brackets, corrected over its own family; the verdict "
             "combines them: docs/embedding.md, \"How to read each word\")", "", *claims_table(judged)]
    sec["claims"] = "\n".join(lines) + "\n"
    # The README's: the claims the paper states, without box noise, and the oracle-weight bound.
    headline = {n: c for n, c in judged.items()
                if not n.endswith("(noise)") and (c.paper_effect is not None or n.startswith("oracle weights"))}
    sec["claims-headline"] = "\n".join(claims_table(headline)) + "\n"
    sec["claims-decided"] = decided_sentence(judged)
    sec["verdict-examples"] = verdict_examples(judged)
    lines = ["## Pseudo-labels", "",
             "| regime | detections | matching no truth | dropped crops | wrong associations | of which ID switch | object <-> false positive | false positive carried on | mean AC wrong | mean AC right |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for regime, a in r.get("pseudo_labels", {}).items():
        lines.append(f"| {regime} | {a['detections']} | {a['no_truth_detections']} | {a['dropped_crops']} | {pseudo_label_cells(a)} |")
    sec["pseudo-labels"] = "\n".join(lines) + "\n"
    pv = r.get("provenance")
    if pv:
        where = "" if r.get("setting", "10hz") == "10hz" else f" --setting {r['setting']}"
        sec["provenance"] = provenance_sentence(pv, f"ssda-viz experiment paper --profile {r['profile']}{where} --seeds "
                                                    f"{r['seeds']} --precision {pv['precision']} --out DIR")
    else:
        sec["provenance"] = f"Embedding on {r.get('compute', 'an unrecorded device')}. Run time: {r.get('seconds', float('nan')):.0f} s.\n"
    return sec
