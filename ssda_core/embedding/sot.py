"""Single-object association accuracy (the paper's evaluation).

For each ground-truth track, its first-frame box is the anchor; in each later frame where it
appears together with at least one other box of its class, every truth box of the class is a
candidate and the one whose embedding is most similar (cosine) to the anchor's is chosen.
Accuracy = correct choices / choices. ``noise`` perturbs the candidate boxes first: centre and
size by uniform +-10 % of the box size, yaw by uniform +-5 degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ssda_core.data.boxes import CLASSES
from ssda_core.data.geometry import crop_and_align
from ssda_core.embedding.compute import ComputePlan
from ssda_core.embedding.model import FastEmbedding
from ssda_core.engine import LOCAL, Engine, map_sequences, resolve_sequence
from ssda_core.errors import ConfigError, MissingDataError

SEQUENCE_STRIDE = 1_000_000  # a trial's track: its sequence's index x this + the truth track id


@dataclass(frozen=True)
class SotResult:
    """Single-object association accuracy: ``accuracy`` in percent, the number of ``choices``, and
    the ``mean_candidates`` per choice (1 / it is random choice's expected accuracy).
    """
    accuracy: float  # percent
    choices: int
    mean_candidates: float

    def to_json(self) -> dict:
        return {"accuracy": self.accuracy, "choices": self.choices, "mean_candidates": self.mean_candidates}


def perturb(boxes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    b = np.array(boxes, dtype=np.float64, copy=True)
    size = b[:, 4:7]
    b[:, 0:3] += rng.uniform(-0.1, 0.1, (len(b), 3)) * size
    b[:, 4:7] = size * (1 + rng.uniform(-0.1, 0.1, (len(b), 3)))
    b[:, 3] += np.deg2rad(rng.uniform(-5, 5, len(b)))
    return b


def _crops(points, boxes, rng, n_points=150):
    return np.stack([crop_and_align(points[:, :3], b, n_points=n_points, rng=rng).points for b in boxes]) if len(boxes) else np.zeros((0, n_points, 3), np.float32)


@dataclass(frozen=True)
class SotTrial:
    """One choice: the anchor's crop (P, 3), the candidates' crops (n, P, 3), the right index,
    and the truth track it belongs to (sequence-qualified), by which the intervals resample."""

    anchor: np.ndarray
    candidates: np.ndarray
    target: int
    track: int = -1


def collect_trials(sequences, classes=CLASSES, noise: bool = False, seed: int = 0,
                   frames: tuple[int, int] | None = None, on_sequence=None, streams: str = "shared",
                   engine: Engine = LOCAL) -> list[SotTrial]:
    """The choices of the single-object association protocol (the module doc), with their crops:
    made once, scored by any model (:func:`score_trials`).

    Args:
        sequences: labelled sequences with points (the evaluation's split), or with a Ray
            ``engine`` the items of :func:`~ssda_core.engine.sequence_jobs`.
        classes: the classes whose tracks are anchors.
        noise: perturb the candidate boxes (the paper's "with noise" setting).
        seed: the crops' and noise's random seed.
        frames: only frames ``[start, end)`` of each sequence; all when None.
        on_sequence: called once per sequence done.
        streams: "shared" draws every sequence's crop points and noise from one random stream
            (what the experiment and the demo use, and their published numbers); "sequence" gives
            sequence i its own stream (``[seed, i]``), so that a Ray ``engine`` collects one
            sequence per task, the same trials as local.
        engine: local, or Ray with ``streams="sequence"``.

    Returns:
        The :class:`SotTrial` list.

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> trials = collect_trials([SimulatedSequence(SimConfig(frames=3, actors=12))])
        >>> t = trials[0]
        >>> t.anchor.shape, t.candidates.shape[1:], 0 <= t.target < len(t.candidates)
        ((150, 3), (150, 3), True)
    """
    if streams not in ("shared", "sequence"):
        raise ConfigError(f"streams must be shared or sequence, got {streams!r}")
    if streams == "shared":
        if engine.kind != "local":
            raise ConfigError("streams 'shared' (one random stream across sequences) cannot be shared out: "
                              "streams 'sequence' with a Ray engine", field="streams")
        rng = np.random.default_rng(seed)
        trials: list[SotTrial] = []
        for s_index, seq in enumerate(sequences):
            trials += sequence_trials(seq, s_index, classes, noise, rng, frames)
            if on_sequence is not None:
                on_sequence()
        return trials
    jobs = [(item, i, classes, noise, seed, frames) for i, item in enumerate(sequences)]
    done = (lambda i: on_sequence()) if on_sequence is not None else None
    return [t for part in map_sequences(_sequence_trials_job, jobs, engine, done) for t in part]


def _sequence_trials_job(item, s_index: int, classes, noise: bool, seed: int, frames) -> list[SotTrial]:
    return sequence_trials(resolve_sequence(item), s_index, classes, noise, np.random.default_rng([seed, s_index]), frames)


def sequence_trials(seq, s_index: int, classes, noise: bool, rng: np.random.Generator,
                    frames: tuple[int, int] | None = None) -> list[SotTrial]:
    """One sequence's choices (``s_index``: its place in the list, which keys its tracks)."""
    if not seq.has_points:
        raise MissingDataError(f"sequence {seq.name}", "no point clouds (SOT accuracy needs crops)")
    if seq.gt is None:
        raise MissingDataError(f"sequence {seq.name}", "no ground truth")
    trials: list[SotTrial] = []
    start, stop = frames if frames is not None else (0, seq.num_frames)
    anchors: dict[int, np.ndarray] = {}
    for f in range(start, stop):
        frame = seq[f]
        gt = frame.gt.select(np.isin(frame.gt.class_names, classes))
        if len(gt) == 0:
            continue
        points = frame.points
        ids = gt.track_ids
        new = [k for k in range(len(gt)) if int(ids[k]) not in anchors]
        for k, crop in zip(new, _crops(points, gt.params[new], rng)):
            anchors[int(ids[k])] = crop
        fresh = {int(ids[k]) for k in new}
        for c in classes:
            sel = np.nonzero(gt.class_names == c)[0]
            if len(sel) < 2:
                continue
            targets = [k for k in range(len(sel)) if int(ids[sel[k]]) not in fresh]
            if not targets:
                continue
            boxes = perturb(gt.params[sel], rng) if noise else gt.params[sel]
            cand = _crops(points, boxes, rng)
            for k in targets:
                tid = int(ids[sel[k]])
                trials.append(SotTrial(anchors[tid], cand, k, s_index * SEQUENCE_STRIDE + tid))
    return trials


def trial_choices(trials: list[SotTrial], scorer: str | torch.nn.Module, seed: int = 0, batch: int = 512,
                  compute: ComputePlan | None = None) -> np.ndarray:
    """(T,) bool: whether ``scorer`` (a model, or "random-choice") chose right in each trial; a
    model embeds through :class:`FastEmbedding` on ``compute`` (default: what this machine does
    natively), each frame's shared candidates once."""
    if not trials:
        raise ConfigError("no usable track: no frame has a tracked object beside another of its class")
    rng = np.random.default_rng(seed)
    n_cand = np.array([len(t.candidates) for t in trials])
    targets = np.array([t.target for t in trials])
    if isinstance(scorer, torch.nn.Module):
        # The trials of a frame share its candidates' crops (one array): embed each once.
        first: dict[int, int] = {}  # id of a candidates array -> its first trial
        for k, t in enumerate(trials):
            first.setdefault(id(t.candidates), k)
        unique = list(first.values())
        offsets = np.cumsum([0] + [len(trials[k].candidates) for k in unique])
        start_of = {id(trials[k].candidates): int(o) for k, o in zip(unique, offsets)}
        flat = np.concatenate([np.stack([t.anchor for t in trials])] + [trials[k].candidates for k in unique])
        fast = FastEmbedding(scorer, compute)
        emb = torch.cat([fast.normalized(flat[i:i + batch]) for i in range(0, len(flat), batch)]).cpu()
        anchors, cands = emb[: len(trials)], emb[len(trials):]
        picks = np.empty(len(trials), np.int64)
        for k, t in enumerate(trials):
            off = start_of[id(t.candidates)]
            picks[k] = int(torch.argmax(cands[off:off + len(t.candidates)] @ anchors[k]))
    elif scorer == "random-choice":
        picks = np.array([int(rng.integers(n)) for n in n_cand])
    else:
        raise ConfigError(f"unknown SOT scorer {scorer!r}")
    return picks == targets


def score_trials(trials: list[SotTrial], scorer: str | torch.nn.Module, seed: int = 0, batch: int = 512,
                 compute: ComputePlan | None = None) -> SotResult:
    """Single-object association accuracy of a scorer on collected trials.

    Args:
        trials: from :func:`collect_trials`.
        scorer: an embedding model, or "random-choice" (a uniformly random candidate).
        seed: the random choice's seed.
        batch: crops embedded at a time.
        compute: where and in what precision the model runs (default what this machine does natively).

    Returns:
        A :class:`SotResult`: accuracy in percent, the number of choices, the mean candidates per choice.

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> trials = collect_trials([SimulatedSequence(SimConfig(frames=3, actors=12))])
        >>> result = score_trials(trials, "random-choice")
        >>> result.choices == len(trials), 0 <= result.accuracy <= 100, result.mean_candidates >= 2
        (True, True, True)
    """
    correct = trial_choices(trials, scorer, seed, batch, compute)
    return SotResult(100.0 * float(correct.mean()), len(trials), float(np.mean([len(t.candidates) for t in trials])))


def scorer_from(checkpoint: str, seed: int = 0) -> str | torch.nn.Module:
    """The scorer ``eval sot --checkpoint`` names, loaded before any dataset work (a bad
    checkpoint fails first).

    Args:
        checkpoint: "random-choice", "random-init" (an untrained network) or a checkpoint path
            (loaded safely: weights only, no code runs).
        seed: the untrained network's seed.

    Returns:
        "random-choice", or a :class:`~ssda_core.embedding.model.PointNetEmbedding`.

    Example:
        >>> scorer_from("random-choice")
        'random-choice'
        >>> type(scorer_from("random-init")).__name__
        'PointNetEmbedding'
    """
    if checkpoint == "random-choice":
        return checkpoint
    if checkpoint == "random-init":
        from ssda_core.embedding.model import PointNetEmbedding

        torch.manual_seed(seed)
        return PointNetEmbedding()
    from ssda_core.embedding.train import load_model

    return load_model(checkpoint)


def evaluate_sot(sequences, scorer: str | torch.nn.Module, classes=CLASSES, noise: bool = False, seed: int = 0,
                 frames: tuple[int, int] | None = None, on_sequence=None, compute: ComputePlan | None = None,
                 engine: Engine = LOCAL) -> SotResult:
    """Single-object association accuracy (the paper's evaluation) of a scorer on sequences.

    Each sequence draws from its own random stream (``collect_trials(streams="sequence")``), so
    that a Ray ``engine`` collects the same trials, one sequence per task; the scoring runs here.

    Args:
        sequences: labelled sequences with points (score ``test`` once), or with a Ray ``engine``
            the items of :func:`~ssda_core.engine.sequence_jobs`.
        scorer: an embedding model, or "random-choice".
        classes: the classes whose tracks are anchors.
        noise: perturb the candidate boxes.
        seed: the crops', noise's and random choice's seed.
        frames: only frames ``[start, end)``; all when None.
        on_sequence: called once per sequence collected.
        compute: where and in what precision the model runs.
        engine: local or Ray.

    Returns:
        A :class:`SotResult`.

    Raises:
        ConfigError: an unknown scorer name.

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> evaluate_sot([SimulatedSequence(SimConfig(frames=3, actors=12))], "random-choice").choices > 0
        True
    """
    if not isinstance(scorer, torch.nn.Module) and scorer != "random-choice":
        raise ConfigError(f"unknown SOT scorer {scorer!r}")
    trials = collect_trials(sequences, classes, noise, seed, frames, on_sequence, streams="sequence", engine=engine)
    return score_trials(trials, scorer, seed, compute=compute)

