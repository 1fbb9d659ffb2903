"""Triplet training of the PointNet embedding from pseudo-labels (the paper's algorithm).

A triplet: a track (of at least ``min_track_length`` detections) and two of its usable
detections in distinct frames t and t + k (1 <= k <= ``max_gap``), weighted by their CAC (the
product of the ACs between them; 1 with ``uncertainty=False``); the negative is another usable
detection of the same class in frame t, the hardest one under the current network (highest
cosine to the anchor, computed batched) or, with ``hard_negatives=False``, a random one. The
loss is averaged over the batch. Every epoch ends with an atomically written checkpoint holding
the model, the optimiser and the random state, so that a killed run resumes to the same result.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.nn import functional as F

from ssda_core.check import check_positive_finite, check_range, check_seed
from ssda_core.embedding.compute import ComputePlan, plan
from ssda_core.embedding.model import (
    EmbeddingConfig,
    FastEmbedding,
    FoldedWeights,
    PointNetEmbedding,
    folded_forward,
    triplet_loss,
)
from ssda_core.errors import ConfigError, DataFormatError
from ssda_core.io import atomic_path, check_input_file

ARCHITECTURE = "ssda-pointnet-v1"
MAX_EPOCHS = 100_000
MAX_BATCH_SIZE = 65_536  # triplets a batch: far above what fits in memory, so a typo fails here, not in an allocation
MAX_BATCHES_PER_EPOCH = 10_000_000


@dataclass(frozen=True)
class TrainConfig:
    """The training's settings: ``epochs``, ``batch_size`` triplets, Adam's ``lr``; ``uncertainty``
    (weight each triplet by its CAC) and ``hard_negatives`` (the negative from the anchor's frame
    most similar under the current network, else a random one) as the paper's ablations; ``seed``; positives at most ``max_gap``
    frames apart; crops with at least ``min_points`` raw points; anchors from tracks of at least
    ``min_track_length`` detections; ``batches_per_epoch`` (default usable anchors / batch size);
    ``freeze_batchnorm``; ``oracle_weights`` (an ablation, needs the shards' truth column:
    weight 1 where every association between anchor and positive joins the same truth object,
    0 otherwise; the best any confidence weighting could do). Checked on construction (a
    ConfigError names the field).
    """
    epochs: int = 10
    batch_size: int = 64
    lr: float = 2e-5
    uncertainty: bool = True
    hard_negatives: bool = True
    seed: int = 0
    max_gap: int = 10
    min_points: int = 20
    # Anchors only from tracks of at least this many detections (TripletIndex): the tracker's
    # short tracks are mostly the detector's false positives. 3, chosen on the simulated val
    # split (studies/investigate_track_length.py): self-supervised +2.4 points over 1; the
    # truth-box regimes lose a dozen of 5,500 anchors.
    min_track_length: int = 3
    batches_per_epoch: int | None = None  # default: usable anchors / batch size
    # BatchNorm kept at its evaluation statistics while training (a learned per-channel affine):
    # the network trained is then the one evaluated and used to mine negatives. Updating the
    # statistics from anchor / positive / negative batches instead gained half as much over an
    # untrained network on the simulated val split (README, embedding section).
    freeze_batchnorm: bool = True
    oracle_weights: bool = False

    def __post_init__(self) -> None:
        check_range("epochs", self.epochs, 1, MAX_EPOCHS)
        check_range("batch_size", self.batch_size, 1, MAX_BATCH_SIZE)
        check_positive_finite("lr", self.lr, 1.0)
        check_seed(self.seed)
        if self.max_gap < 1:
            raise ConfigError(f"max_gap must be >= 1, got {self.max_gap}", field="max_gap")
        if self.batches_per_epoch is not None:
            check_range("batches_per_epoch", self.batches_per_epoch, 1, MAX_BATCHES_PER_EPOCH)
        if self.min_track_length < 1:
            raise ConfigError(f"min_track_length must be >= 1, got {self.min_track_length}", field="min_track_length")
        if self.oracle_weights and self.uncertainty:
            raise ConfigError("oracle_weights replaces the CAC weights: set uncertainty to False with it",
                              field="oracle_weights", also=("uncertainty",))

    def weights(self, index: "TripletIndex", a: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Each triplet's loss weight (B,) for anchors ``a`` and positives ``p``: CAC, the oracle's
        0 / 1, or 1."""
        if self.oracle_weights:
            return index.oracle(a, p)
        return index.cac(a, p) if self.uncertainty else np.ones(len(a))


class TripletIndex:
    """Which triplets the shards allow: per usable row, its track's other usable rows within
    ``max_gap`` frames and the usable rows of other tracks of its class in its frame."""

    def __init__(self, shards: list[dict], min_points: int, max_gap: int, min_track_length: int = TrainConfig.min_track_length):
        """``min_track_length``: anchors (and so positives) only from tracks of at least that
        many detections (usable or not); every usable detection can still be a negative."""
        self.min_points, self.max_gap, self.min_track_length = min_points, max_gap, min_track_length
        crops, track, frame, cls, log_ac, key, long_track, wrong = [], [], [], [], [], [], [], []
        for s, sh in enumerate(shards):
            usable = np.asarray(sh["n_raw"]) >= min_points
            _, inverse, counts = np.unique(sh["track"], return_inverse=True, return_counts=True)
            # Cumulative log AC along each track (over all its detections, usable or not):
            # CAC between two of its detections is exp(cum[later] - cum[earlier]).
            # Likewise the count of wrong associations (by the truth column, where the shards
            # have one): a positive is the anchor's object when no wrong join lies between them.
            cum, cum_wrong = np.zeros(len(sh["track"])), np.zeros(len(sh["track"]), np.int64)
            truth = sh.get("truth")
            for t in np.unique(sh["track"]):
                rows = np.nonzero(sh["track"] == t)[0]
                rows = rows[np.argsort(sh["frame"][rows], kind="stable")]
                la = np.log(np.clip(sh["ac"][rows], 1e-12, 1.0))
                la[0] = 0.0  # the first detection of a track joins nothing
                cum[rows] = np.cumsum(la)
                if truth is not None:
                    obj = np.asarray(truth)[rows]
                    bad = np.concatenate([[obj[0] < 0], (obj[1:] != obj[:-1]) | (obj[1:] < 0)])
                    cum_wrong[rows] = np.cumsum(bad)
            idx = np.nonzero(usable)[0]
            crops.append(sh["crops"][idx] if len(idx) else np.zeros((0,) + sh["crops"].shape[1:], np.float16))
            track.append(sh["track"][idx] + (s << 32))
            frame.append(sh["frame"][idx])
            cls.append(sh["class_name"][idx])
            log_ac.append(cum[idx])
            wrong.append(cum_wrong[idx] if truth is not None else np.full(len(idx), -1))
            key.append(np.full(len(idx), s))
            long_track.append(counts[inverse][idx] >= min_track_length)
        self.crops = np.concatenate(crops).astype(np.float32) if crops else np.zeros((0, 150, 3), np.float32)
        self.track = np.concatenate(track)
        self.frame = np.concatenate(frame)
        self.cls = np.concatenate(cls)
        self.cum_log_ac = np.concatenate(log_ac)
        self.cum_wrong = np.concatenate(wrong) if wrong else np.zeros(0, np.int64)
        self.has_truth = bool(shards) and all(sh.get("truth") is not None for sh in shards)
        self.shard = np.concatenate(key)
        eligible = np.concatenate(long_track) if long_track else np.zeros(0, bool)
        self.positives: list[np.ndarray] = []
        self.negatives: list[np.ndarray] = []
        by_track: dict[int, np.ndarray] = {}
        for t in np.unique(self.track):
            by_track[int(t)] = np.nonzero(self.track == t)[0]
        group = self.shard * 10_000_000 + self.frame
        by_frame: dict[tuple, np.ndarray] = {}
        for g in np.unique(group):
            by_frame[int(g)] = np.nonzero(group == g)[0]
        for i in range(len(self.track)):
            rows = by_track[int(self.track[i])]
            gap = self.frame[rows] - self.frame[i]
            self.positives.append(rows[(gap >= 1) & (gap <= max_gap)])
            cand = by_frame[int(group[i])]
            self.negatives.append(cand[(self.track[cand] != self.track[i]) & (self.cls[cand] == self.cls[i])])
        self.anchors = np.array([i for i in range(len(self.track)) if eligible[i] and len(self.positives[i]) and len(self.negatives[i])], np.int64)
        # The same lists flat (row i's are rows[ptr[i]:ptr[i + 1]]), for sampling a batch at once.
        self.positive_ptr, self.positive_rows = _flat(self.positives)
        self.negative_ptr, self.negative_rows = _flat(self.negatives)

    def cac(self, a: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.exp(self.cum_log_ac[p] - self.cum_log_ac[a])

    def oracle(self, a: np.ndarray, p: np.ndarray) -> np.ndarray:
        """1 where anchor ``a`` and positive ``p`` (B,) are one truth object joined by correct
        associations only (a false positive counts as wrong), else 0: needs the truth column."""
        if not self.has_truth:
            raise ConfigError("oracle weights need pseudo-labels with a truth column (simulated or labelled data)",
                              field="oracle_weights")
        return ((self.cum_wrong[p] == self.cum_wrong[a]) & (self.cum_wrong[a] >= 0)).astype(np.float64)

    def candidates(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The negative candidates of anchors ``a`` (B,) as a padded (B, C) matrix of rows and its
        (B, C) validity mask, C the most any of them has."""
        lo, n = self.negative_ptr[a], self.negative_ptr[a + 1] - self.negative_ptr[a]
        cols = np.arange(int(n.max()) if len(a) else 0)
        valid = cols[None, :] < n[:, None]
        return self.negative_rows[np.where(valid, lo[:, None] + cols[None, :], 0)], valid


def _flat(lists: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    ptr = np.zeros(len(lists) + 1, np.int64)
    ptr[1:] = np.cumsum([len(x) for x in lists])
    return ptr, (np.concatenate(lists).astype(np.int64) if lists else np.zeros(0, np.int64))


def _pick(ptr: np.ndarray, rows: np.ndarray, a: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One uniformly drawn member of each of the lists ``a`` (B,) of a flat (ptr, rows)."""
    return rows[ptr[a] + rng.integers(0, ptr[a + 1] - ptr[a])]


def _checkpoint_payload(model, optimizer, epoch, rng, config: TrainConfig, emb: EmbeddingConfig, losses,
                        how: str = "", seconds: list[float] | None = None) -> dict:
    return {
        "architecture": ARCHITECTURE,
        "embedding": emb.to_json(),
        "train": asdict(config),
        "how": how,  # loop and compute plan: the same seed on another machine's precision trains other weights
        "epoch": epoch,
        "model": {k: v.cpu() for k, v in model.state_dict().items()},
        "optimizer": optimizer.state_dict(),
        "numpy_rng": rng.bit_generator.state,
        "torch_rng": torch.get_rng_state(),
        "losses": list(losses),
        "epoch_seconds": list(seconds or []),  # wall time of each epoch's batches (the checkpoint's writing apart)
    }


def save_checkpoint(path: str | Path, payload: dict) -> None:
    with atomic_path(path, suffix=".pt") as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: str | Path) -> dict:
    """A checkpoint's payload (:func:`_checkpoint_payload`), read without running any code from
    the file: torch's ``weights_only`` unpickler admits tensors, numbers, strings and containers
    only, which is all a checkpoint holds; anything else (a pickled object or callable) is
    refused as one line, and nothing of it is run."""
    import pickle

    path = check_input_file(path, "checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        # torch's weights-only unpickler names the global it refused ("unsupported GLOBAL ...");
        # any other unpickling error is a damaged or foreign file.
        if "GLOBAL" not in str(e):
            raise DataFormatError(path, "not a loadable checkpoint (UnpicklingError)") from None
        raise DataFormatError(path, "holds pickled objects a checkpoint never has (refused, and nothing of it run: "
                              "loading them could run code)") from None
    except Exception as e:  # torch raises many types for a damaged file
        raise DataFormatError(path, f"not a loadable checkpoint ({type(e).__name__})") from None
    if not isinstance(payload, dict) or payload.get("architecture") != ARCHITECTURE:
        raise DataFormatError(path, f"checkpoint of another architecture (expected {ARCHITECTURE})")
    return payload


def load_model(path: str | Path) -> PointNetEmbedding:
    """Load an embedding checkpoint (what ``train`` writes) for inference.

    Loading never runs code from the file: the checkpoint is read with ``torch.load(...,
    weights_only=True)`` and checked before use.

    Args:
        path: the checkpoint.

    Returns:
        The :class:`~ssda_core.embedding.model.PointNetEmbedding`, in eval mode.

    Raises:
        MissingDataError: no such file.
        DataFormatError: not a checkpoint, or weights that do not fit the architecture.

    Example:
        >>> import tempfile
        >>> path = tempfile.mkdtemp() + "/notes.pt"
        >>> _ = open(path, "w").write("not a checkpoint")
        >>> load_model(path)
        Traceback (most recent call last):
        ...
        ssda_core.errors.DataFormatError: ...notes.pt: not a loadable checkpoint (UnpicklingError)
    """
    payload = load_checkpoint(path)
    model = PointNetEmbedding(EmbeddingConfig.from_json(payload["embedding"]))
    try:
        model.load_state_dict(payload["model"])
    except (RuntimeError, KeyError) as e:
        raise DataFormatError(path, f"checkpoint weights do not fit the architecture ({type(e).__name__})") from None
    model.eval()
    return model


LOOPS = ("fused", "reference")


class Worker:
    """Where a training loop runs: worker ``rank`` of ``world`` (plain ``train``: the one worker,
    and every method the identity). :class:`ProcessGroupWorker` is one of several in a
    torch.distributed process group (Ray Train's, :class:`ssda_core.embedding.train_ray.RayWorker`):
    its triplets come from its share of the shards (:func:`train_share`), its gradients are
    averaged with the others' (DistributedDataParallel) and worker 0 writes the checkpoint."""

    rank = 0
    world = 1

    def wrap(self, step: torch.nn.Module) -> torch.nn.Module:
        return step

    def total(self, value: float) -> float:
        """``value`` summed over the workers."""
        return value

    def end_epoch(self, epoch: int, losses: list[float]) -> None:
        """After worker 0 has written the epoch's checkpoint."""


SOLO = Worker()


class ProcessGroupWorker(Worker):
    """This process's place in an initialised ``torch.distributed`` process group (gloo on CPU,
    NCCL on GPU): gradients averaged by DistributedDataParallel, sums by ``all_reduce``. Ray
    Train's workers are these (:class:`ssda_core.embedding.train_ray.RayWorker`); so is any
    process group a launcher such as ``torchrun`` sets up."""

    def __init__(self, device: torch.device | None = None):
        import torch.distributed as dist

        self.rank = dist.get_rank()
        self.world = dist.get_world_size()
        self.device = device

    def wrap(self, step: torch.nn.Module) -> torch.nn.Module:
        if self.world == 1:
            return step
        on_gpu = self.device is not None and self.device.type == "cuda"
        return torch.nn.parallel.DistributedDataParallel(step, device_ids=[self.device] if on_gpu else None)

    def total(self, value: float) -> float:
        import torch.distributed as dist

        if self.world == 1:
            return value
        t = torch.tensor([float(value)], dtype=torch.float64, device=self.device)  # None: the CPU
        dist.all_reduce(t)
        return float(t.item())


def train_share(pseudo: str | Path, out: str | Path, config: TrainConfig, worker: Worker, resume: bool = False,
                emb: EmbeddingConfig = EmbeddingConfig(), compute: ComputePlan | None = None) -> list[float]:
    """``worker``'s part of training on the pseudo-label folder ``pseudo``: it reads every
    ``world``-th sequence's shard from its ``rank`` on (crops memory-mapped, never the whole
    set) and trains on them (:func:`train`). Worker 0 writes the checkpoint ``out``."""
    from ssda_core.embedding.pseudo_labels import load_pseudo_labels

    _, shards = load_pseudo_labels(pseudo)
    mine = shards[worker.rank::worker.world]
    index = TripletIndex(mine, config.min_points, config.max_gap, config.min_track_length)
    return train(index, out, config, resume=resume, emb=emb, compute=compute, worker=worker)


class TripletStep(torch.nn.Module):
    """One fused batch's loss (:func:`fused_batch`) as a module, so that DistributedDataParallel
    can wrap it and average the gradients of the folded forward across workers."""

    def __init__(self, model: PointNetEmbedding):
        super().__init__()
        self.model = model

    def forward(self, crops, index, a, p, n, weight, compute, stats=None):
        return fused_batch(self.model, crops, index, a, p, n, weight, compute, stats)


def batch_share(batch_size: int, worker: Worker) -> int:
    """Worker ``rank``'s part of a batch: the batch is split across the workers, so that the
    optimiser steps over the same number of triplets whatever their number."""
    return batch_size // worker.world + (worker.rank < batch_size % worker.world)


def train(index: TripletIndex, out: str | Path, config: TrainConfig = TrainConfig(), resume: bool = False,
          emb: EmbeddingConfig = EmbeddingConfig(), on_batch: Callable[[float], None] | None = None,
          compute: ComputePlan | None = None, loop: str = "fused", stats: dict | None = None,
          worker: Worker = SOLO) -> list[float]:
    """Train and checkpoint to ``out`` after every epoch. Returns the mean loss per epoch.

    ``compute``: device and matmul precision (default :func:`ssda_core.embedding.compute.plan`, what the
    machine does natively). ``loop="fused"`` (default) embeds each distinct crop of a batch once,
    mines negatives for the whole batch in one masked matmul and runs the network as folded
    matmuls (:func:`fused_batch`); ``"reference"`` is the loop of ssda 0.1 (module forward of
    anchor, positive and negative, one Python step per triplet; kept for the benchmark and the
    equivalence test). With frozen BatchNorm the two compute the same loss and gradients for
    the same triplets (float32; a test). ``worker``: one of several Ray Train workers, each with
    ``index`` over its share of the shards (with one, the weights are plain ``train``'s)."""
    if loop not in LOOPS:
        raise ConfigError(f"loop must be one of {', '.join(LOOPS)}, got {loop!r}")
    if worker.world > 1 and (loop != "fused" or not config.freeze_batchnorm):
        raise ConfigError("freeze_batchnorm must be on: training on several workers runs the fused loop, with BatchNorm "
                          "frozen", field="freeze_batchnorm")
    if worker.total(float(len(index.anchors) == 0)) > 0:
        raise ConfigError("no usable triplet: no track has two usable detections with another detection of its class in the frame"
                          + (f" (in some worker's share of the shards: fewer workers than {worker.world})" if worker.world > 1 else ""))
    made, asked = (index.min_points, index.max_gap, index.min_track_length), (config.min_points, config.max_gap, config.min_track_length)
    if made != asked:  # the checkpoint records the config: it must be what the triplets were drawn by
        raise ConfigError(f"the triplet index was made with min_points, max_gap, min_track_length {made}, the config says {asked}")
    if config.oracle_weights:
        index.oracle(index.anchors[:0], index.anchors[:0])  # refuses, before anything is written, without a truth column
    compute = compute if compute is not None else plan()
    torch.manual_seed(config.seed)
    model = PointNetEmbedding(emb).to(compute.device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    # Each worker draws its own triplets; the one worker of plain train draws train's.
    rng = np.random.default_rng(config.seed if worker.world == 1 else [config.seed, worker.rank])
    losses: list[float] = []
    seconds: list[float] = []
    start_epoch = 0
    out = Path(out)
    if resume and out.is_file():
        payload = load_checkpoint(out)
        model.load_state_dict(payload["model"])
        optimizer.load_state_dict(payload["optimizer"])
        start_epoch = payload["epoch"]
        if worker.rank == 0:
            rng.bit_generator.state = payload["numpy_rng"]
        else:  # the checkpoint holds worker 0's stream; the others restart theirs by epoch
            rng = np.random.default_rng([config.seed, worker.rank, start_epoch])
        torch.set_rng_state(payload["torch_rng"])
        losses = list(payload["losses"])
        seconds = list(payload.get("epoch_seconds", []))
    n_batches = config.batches_per_epoch or max(1, int(worker.total(len(index.anchors))) // config.batch_size)
    size = batch_share(config.batch_size, worker)
    step = worker.wrap(TripletStep(model))
    # Without frozen BatchNorm an embedding depends on its batch: only the reference loop applies.
    fused = loop == "fused" and config.freeze_batchnorm
    crops = torch.from_numpy(index.crops).to(compute.device)
    for epoch in range(start_epoch, config.epochs):
        epoch_losses = []
        started = time.perf_counter()
        for _ in range(n_batches):
            if fused:
                a = rng.choice(index.anchors, size=size, replace=len(index.anchors) < size)
                p = _pick(index.positive_ptr, index.positive_rows, a, rng)
                n = None if config.hard_negatives else _pick(index.negative_ptr, index.negative_rows, a, rng)
                w = config.weights(index, a, p)
                loss = step(crops, index, a, p, n, w, compute, stats)
            else:
                loss = reference_batch(model, crops, index, config, rng)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            epoch_losses.append(float(loss.detach()))
            if on_batch is not None:
                on_batch(epoch_losses[-1])
        seconds.append(time.perf_counter() - started)
        losses.append(float(worker.total(float(np.mean(epoch_losses))) / worker.world))
        how = f"{'fused' if fused else 'reference'} loop, {compute.describe()}" + (f", {worker.world} workers" if worker.world > 1 else "")
        if worker.rank == 0:
            save_checkpoint(out, _checkpoint_payload(model, optimizer, epoch + 1, rng, config, emb, losses, how, seconds))
        worker.end_epoch(epoch + 1, losses)
    return losses


def fused_batch(model: PointNetEmbedding, crops: torch.Tensor, index: TripletIndex, a: np.ndarray, p: np.ndarray,
                n: np.ndarray | None, weight: np.ndarray, compute: ComputePlan, stats: dict | None = None) -> torch.Tensor:
    """The loss of one batch of triplets (anchors a, positives p (B,) rows of ``crops``), the
    negatives ``n`` given or, with ``n=None``, the hardest candidate of each anchor under the
    current network. Each distinct crop is embedded once per pass: the mining pass (no
    gradient) over the anchors and all their candidates, the training pass over the distinct
    rows of a, p and n. Needs the BatchNorm frozen (its running statistics are folded in).
    ``stats`` (optional) counts the crops each pass embedded, for the benchmark's FLOP count."""
    dev, dtype = compute.device, compute.dtype
    folded = FoldedWeights.of(model)  # once a batch: the mining pass takes a detached copy
    if n is None:
        cand, valid = index.candidates(a)
        rows, inverse = np.unique(np.concatenate([a, cand.ravel()]), return_inverse=True)
        with torch.no_grad():
            weights = folded.cast(dtype, detach=True)
            e = F.normalize(folded_forward(weights, crops[torch.from_numpy(rows).to(dev)].to(dtype)).float(), dim=1)
        sims = e[torch.from_numpy(inverse[: len(a)]).to(dev)] @ e.t()  # (B, distinct rows)
        cand_cols = torch.from_numpy(inverse[len(a):].reshape(cand.shape)).to(dev)
        sims = sims.gather(1, cand_cols).masked_fill(~torch.from_numpy(valid).to(dev), -torch.inf)
        n = cand[np.arange(len(a)), sims.argmax(dim=1).cpu().numpy()]
        if stats is not None:
            stats["mined"] = stats.get("mined", 0) + len(rows)
    rows, inverse = np.unique(np.concatenate([a, p, n]), return_inverse=True)
    if stats is not None:
        stats["trained"] = stats.get("trained", 0) + len(rows)
    # Master weights stay float32 (Adam updates them); the matmuls run in the plan's dtype.
    e = folded_forward(folded.cast(dtype), crops[torch.from_numpy(rows).to(dev)].to(dtype)).float()
    ea, ep, en = e[torch.from_numpy(inverse).to(dev)].split(len(a))
    return triplet_loss(ea, ep, en, torch.as_tensor(weight, dtype=torch.float32, device=dev))


def reference_batch(model: PointNetEmbedding, crops: torch.Tensor, index: TripletIndex, config: TrainConfig,
                    rng: np.random.Generator, hardest: Callable | None = None) -> torch.Tensor:
    """The loss of one batch as ssda 0.1 computed it: triplets drawn one at a time, the
    negatives mined through :class:`FastEmbedding` in bfloat16 whatever the machine
    (``hardest`` overrides that embedder), the module's forward over anchors, positives and
    negatives concatenated."""
    a = rng.choice(index.anchors, size=config.batch_size, replace=len(index.anchors) < config.batch_size)
    p = np.array([rng.choice(index.positives[i]) for i in a])
    if config.hard_negatives:
        cand = [index.negatives[i] for i in a]
        flat = np.concatenate(cand)
        embedder = hardest or FastEmbedding(model, ComputePlan(crops.device, torch.bfloat16, "ssda 0.1"))
        emb_all = F.normalize(embedder(crops[np.concatenate([a, flat])]), dim=1)
        anchor_e, cand_e = emb_all[: len(a)], emb_all[len(a):]
        n, off = [], 0
        for k, c in enumerate(cand):
            sims = cand_e[off:off + len(c)] @ anchor_e[k]
            n.append(c[int(torch.argmax(sims))])
            off += len(c)
        n = np.array(n)
    else:
        n = np.array([rng.choice(index.negatives[i]) for i in a])
    w = torch.as_tensor(config.weights(index, a, p), dtype=torch.float32, device=crops.device)
    model.train()  # after the mining, which ran in eval mode
    if config.freeze_batchnorm:
        for module in model.modules():
            if isinstance(module, torch.nn.BatchNorm1d):
                module.eval()
    ea, ep, en = model(crops[np.concatenate([a, p, n])]).split(len(a))
    return triplet_loss(ea, ep, en, w)
