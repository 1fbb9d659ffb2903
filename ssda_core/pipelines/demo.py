"""The demo's pipeline: the paper's method end to end on a small built-in world, with the two
effects it is about measured honestly (an interval each, words where it spans zero).

simulate -> pseudo-labels from the simulated detector and the tracker (train split, no labels)
-> a short CAC-weighted triplet training with hard negatives -> SOT accuracy of the trained
network against an untrained one of the same seed (test split, paired, bootstrap over tracks)
-> the association score fitted on val without and with appearance -> the test split tracked
with motion only, motion + score and motion + score + appearance (KITTI 3D MOT, Car, per test
sequence) -> every association judged against the truth (the report's numbers).

The recording, renders and report are drawn by :mod:`ssda_viz.demo`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ssda_core.data.datasets import open_dataset
from ssda_core.embedding.association import save_model
from ssda_core.embedding.compute import ComputePlan, plan
from ssda_core.embedding.model import EmbeddingConfig, PointNetEmbedding
from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
from ssda_core.embedding.sot import collect_trials, trial_choices
from ssda_core.embedding.train import TrainConfig, TripletIndex, load_model, train
from ssda_core.errors import ConfigError
from ssda_core.evaluation.claims import Claim, claim, signed
from ssda_core.evaluation.judgement import Judged, judge_sequences, report_numbers
from ssda_core.io import write_text_atomic
from ssda_core.pipelines.paper import SETTINGS, TrackingArms
from ssda_core.sim.world import SimConfig, write_dataset


@dataclass(frozen=True)
class DemoConfig:
    """The demo's world and training: 20 sequences (train 12, val 4, test 4) of ``frames``
    written frames in ``setting``'s time base (:data:`ssda_core.pipelines.paper.SETTINGS`), the
    quick profile's 256-d network trained 3 epochs of 20 batches of 32 triplets.

    10 Hz by default: the paper's 2 Hz key frames (where motion alone makes ID switches for
    appearance to fix) simulate five sweeps a frame, too many for the demo's 45 s. The size was
    chosen on seeds 1-3, never the demo's own (``studies/demo_size.py``,
    docs/investigations.md)."""

    sequences: int = 20
    frames: int = 30
    setting: str = "10hz"
    seed: int = 0
    epochs: int = 3
    batches_per_epoch: int = 20
    batch_size: int = 32
    widths: tuple[int, ...] = (64, 128, 256)

    def __post_init__(self) -> None:
        if self.sequences < 3:
            raise ConfigError("sequences must be at least 3 (train, val and test)", field="sequences")
        if self.frames < 2:
            raise ConfigError(f"frames must be at least 2, got {self.frames}", field="frames")
        if self.setting not in SETTINGS:
            raise ConfigError(f"setting must be one of {', '.join(SETTINGS)}, got {self.setting!r}", field="setting")


@dataclass
class DemoResult:
    out: Path
    data: Path
    dataset: object
    model: PointNetEmbedding
    compute: ComputePlan
    sot: dict[str, float]  # arm -> accuracy (%)
    sot_choices: int
    sot_tracks: int
    sot_effect: Claim  # trained - random-init, points
    tracking: dict  # association -> pooled Car metrics
    tracking_effect: Claim | None  # appearance - motion only, AMOTA points (None: no Car tracks)
    test_sequences: int
    judged: dict[int, Judged]
    numbers: dict
    seconds: float


Stage = Callable[[str], None]
Progress = Callable[[int, str], AbstractContextManager[Callable[[], None]]]


def no_progress(total: int, what: str) -> AbstractContextManager[Callable[[], None]]:
    """The progress callback that shows nothing (the default of every pipeline that reports progress).

    Args:
        total: the steps to come.
        what: what they are ("simulating", "training").

    Returns:
        A context manager yielding ``advance(*_)``, which does nothing.

    Example:
        >>> with no_progress(10, "training") as advance:
        ...     advance(0.25)
    """
    return nullcontext(lambda *_: None)


def run_demo_pipeline(out: str | Path, config: DemoConfig = DemoConfig(), compute=None,
                      stage: Stage = lambda _t: None, progress: Progress = no_progress) -> DemoResult:
    """Everything ``make demo`` computes, without the drawing: a simulated world, pseudo-labels
    from the simulated detector and the tracker, a briefly trained embedding, single-object
    association accuracy against an untrained network, tracking with motion, score and appearance,
    and every association judged.

    Args:
        out: the folder written: ``data``, ``pseudo``, ``embedding.pt``, the association models,
            ``tracks_{motion,score,appearance}/`` and ``mot.json``.
        config: the world's and the training's size.
        compute: where and in what precision the embedding runs (default what this machine does natively).
        stage: called with a sentence as each stage starts.
        progress: ``progress(total, what)`` context manager yielding ``advance()``.

    Returns:
        A :class:`DemoResult`: the accuracies and their claims, the tracking table, the judgement.

    Example:
        >>> result = run_demo_pipeline("demo-out", DemoConfig(sequences=3, frames=10, epochs=1))  # doctest: +SKIP
        >>> sorted(result.sot)  # doctest: +SKIP
        ['random-choice', 'random-init', 'trained']

        (Minutes: skipped here; ``ssda-viz demo`` runs it in tests/apps/test_cli.py.)
    """
    out = Path(out)
    compute = compute or plan()  # a ComputePlan; default what this machine does natively
    start = time.perf_counter()
    st = SETTINGS[config.setting]
    keys = "" if st.key_every == 1 else f" at {st.frame_rate_hz:g} Hz, each aggregating {st.sweeps} sweeps"
    stage(f"simulating {config.sequences} sequences x {config.frames} frames{keys} (64-beam LiDAR, simulated detector); "
          f"the embedding runs on {compute.describe()}")
    data = out / "data"
    simulated = config.frames * st.key_every  # 10 Hz sweeps, every key_every-th written
    with progress(config.sequences * simulated, "simulating") as advance:
        # Only the points near the boxes, as the experiment's world: every crop is the whole
        # sweep's, and the recording simulates its sequence's whole sweeps again.
        write_dataset(data, config.sequences, SimConfig(frames=simulated), config.seed, overwrite=True, on_frame=advance,
                      key_every=st.key_every, sweeps=st.sweeps, points="near-boxes")
    ds = open_dataset(data)
    stage("pseudo-labels: simulated detections + the tracker, train split (no labels used)")
    summary = write_pseudo_labels(ds, "simulated", "tracker", out / "pseudo", "train", overwrite=True)
    stage(f"training the embedding briefly on {summary['detections']} pseudo-labelled detections")
    emb = EmbeddingConfig(widths=config.widths)
    cfg = TrainConfig(epochs=config.epochs, batches_per_epoch=config.batches_per_epoch, batch_size=config.batch_size,
                      lr=1e-3, seed=config.seed)
    index = TripletIndex(load_pseudo_labels(out / "pseudo")[1], cfg.min_points, cfg.max_gap, cfg.min_track_length)
    ckpt = out / "embedding.pt"
    with progress(cfg.epochs * config.batches_per_epoch, "training") as advance:
        train(index, ckpt, cfg, emb=emb, on_batch=lambda _loss: advance(), compute=compute)
    model = load_model(ckpt)
    stage("single-object association accuracy on the test split: trained against an untrained network of the same seed")
    trials = collect_trials(ds.sequences("test"), ("Car",), False, config.seed)
    torch.manual_seed(config.seed)
    arms = {"trained": model, "random-init": PointNetEmbedding(emb), "random-choice": "random-choice"}
    correct = {k: trial_choices(trials, v, seed=config.seed, compute=compute) for k, v in arms.items()}
    groups = np.array([t.track for t in trials])
    sot_effect = claim(correct["trained"][None], correct["random-init"][None], groups, paper_effect=42.4 - 38.8)
    tracking = TrackingArms(ds, out, ("Car",), stage, prefix="tracks_", records=True)  # the recording is checked against them
    tracking.add_seed(model, config.seed, compute, name="appearance")
    save_model(out / "association_score.json", tracking.score_model, {})
    save_model(out / "association_appearance.json", tracking.appearance_models[0], {})
    table, claims = tracking.results()
    write_text_atomic(out / "mot.json", json.dumps({k: table[k] for k in ("motion", "motion + score", "motion + score + appearance")},
                                                   indent=2) + "\n")
    stage("judging every association of the test split against the truth")
    missed: list = []
    judged = judge_sequences(ds.sequences("test"), "simulated", missed=missed)
    return DemoResult(out, data, ds, model, compute, {k: 100.0 * float(v.mean()) for k, v in correct.items()},
                      len(trials), int(len(np.unique(groups))), sot_effect, table,
                      claims.get("appearance in tracking: AMOTA vs motion"), table["test_sequences"], judged,
                      report_numbers(judged, missed=missed), time.perf_counter() - start)


def effect_words(c: Claim | None, unit: str) -> str:
    """A claim's effect in words, as the demo prints it.

    Args:
        c: the claim, or None where it could not be measured.
        unit: the effect's unit ("points").

    Returns:
        The effect, its interval and what it says.

    Example:
        >>> from ssda_core.evaluation import Claim
        >>> effect_words(Claim(1.23, -0.5, 2.96, None, "inconclusive"), "points")
        '+1.23 points [-0.50, +2.96]: no measurable difference'
        >>> effect_words(Claim(4.0, 1.0, 7.0, 3.6, "reproduced"), "points")
        '+4.00 points [+1.00, +7.00]: better'
        >>> effect_words(Claim(0.0, 0.0, 0.0, 0.7, "not decidable at this size", groups=1), "points")
        '+0.00 points [+0.00, +0.00]: not decidable from one test group'
    """
    if c is None:
        return "not measurable here (no Car track in the test split)"
    text = f"{signed(c.effect)} {unit} [{signed(c.ci_low)}, {signed(c.ci_high)}]"
    if c.groups == 1:  # one track or sequence: nothing to resample, the interval says nothing
        return text + ": not decidable from one test group"
    if c.ci_low <= 0 <= c.ci_high:
        return text + ": no measurable difference"
    return text + (": better" if c.ci_low > 0 else ": worse")
