"""Training on several workers with Ray Train (``train --engine ray --workers N``).

Ray Train's ``TorchTrainer`` starts N workers in one torch process group (gloo on CPU, NCCL on
GPU). Worker r reads its share of the pseudo-label shards (every N-th sequence, its crops
memory-mapped: never the whole set), draws its part of each batch from them, and steps through
DistributedDataParallel, which averages the gradients: the optimiser steps over the same number
of triplets as plain ``train`` (:func:`~ssda_core.embedding.train.batch_share`). Worker 0 writes
the same atomic checkpoint as plain ``train`` after every epoch, so ``--resume`` works across
engines. With one worker it trains plain ``train``'s weights for the same seed (a test).

A triplet's anchor, positive and negatives come from one sequence, so sharding by sequence
loses none; what changes with N is which triplets each step sees (each worker's own random
stream), so N workers reach other weights than one.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import asdict
from pathlib import Path

from ssda_core.embedding.train import ProcessGroupWorker
from ssda_core.engine import Engine, ensure_ray
from ssda_core.errors import ConfigError, EngineError, last_error_line


class RayWorker(ProcessGroupWorker):
    """This Ray Train worker's place in the process group Ray Train set up (its world rank is
    the group's rank); it reports each epoch's end to Ray Train."""

    def end_epoch(self, epoch: int, losses: list[float]) -> None:
        import ray.train

        ray.train.report({"epoch": epoch, "loss": losses[-1]})  # also the workers' barrier at an epoch's end


def _worker_loop(cfg: dict) -> None:
    """One worker's training (runs in a Ray Train worker process)."""
    import torch

    from ssda_core.embedding.compute import plan
    from ssda_core.embedding.model import EmbeddingConfig
    from ssda_core.embedding.train import TrainConfig, train_share

    torch.set_num_threads(cfg["threads"])
    compute = plan(cfg["device"], cfg["precision"])
    train_share(cfg["pseudo"], cfg["out"], TrainConfig(**cfg["train"]), RayWorker(compute.device), resume=cfg["resume"],
                emb=EmbeddingConfig.from_json(cfg["embedding"]), compute=compute)


def train_on_ray(pseudo: str | Path, out: str | Path, config, engine: Engine, resume: bool = False, emb=None,
                 compute=None, shards: int | None = None, cpus_per_worker: int | None = None) -> list[float]:
    """Train with ``engine.workers`` Ray Train workers (default 1) on the shards of ``pseudo``;
    checkpoint to ``out`` after every epoch. Returns the mean loss per epoch (over the workers).
    ``pseudo`` and ``out`` must be on storage every node sees. ``shards``: how many the folder
    holds (each worker needs at least one). ``cpus_per_worker``: CPUs (and torch threads) each
    worker takes; default the local Ray's CPUs shared out (one on a cluster given by address).
    ``compute``: a :class:`~ssda_core.embedding.compute.ComputePlan` (default ``plan()``); each
    worker plans again from the device it asked for, on its own machine (its GPU, its CPU's
    bfloat16), since a plan measured here does not hold there; a forced precision is kept."""
    from ssda_core.embedding.model import EmbeddingConfig

    workers = engine.workers or 1
    if shards is not None and shards < workers:
        raise ConfigError(f"workers {workers}: the pseudo-labels hold {shards} sequence shards, and each worker needs one", field="workers")
    ray = ensure_ray(Engine("ray", None, engine.address))  # a local Ray with every core: a worker may want several
    try:
        from ray.train import FailureConfig, RunConfig, ScalingConfig
        from ray.train.torch import TorchTrainer
    except ImportError:
        raise ConfigError('engine ray for train needs Ray Train: pip install -e ".[scale]"', field="engine") from None
    device = compute.asked if compute is not None else "auto"
    # A forced precision holds on every worker (a run repeats exactly); "auto" is planned again
    # there: a worker's probe, not the driver's, says what its CPU does fast.
    precision = compute.precision if compute is not None and compute.reason == "forced" else "auto"
    use_gpu = device == "cuda"
    cpus = cpus_per_worker or (max(1, int(ray.cluster_resources().get("CPU", 1)) // workers) if engine.address is None else 1)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    storage = Path(tempfile.mkdtemp(prefix=f"{out.name}.ray-", dir=out.parent))  # Ray Train's run state, removed after
    cfg = {"pseudo": str(Path(pseudo).resolve()), "out": str(out.resolve()), "train": asdict(config), "resume": resume,
           "embedding": (emb or EmbeddingConfig()).to_json(), "device": device, "precision": precision, "threads": cpus}
    trainer = TorchTrainer(
        _worker_loop,
        train_loop_config=cfg,
        scaling_config=ScalingConfig(num_workers=workers, use_gpu=use_gpu, resources_per_worker={"CPU": cpus}),
        run_config=RunConfig(name="ssda-train", storage_path=str(storage), failure_config=FailureConfig(max_failures=0)),
    )
    try:
        trainer.fit()
    except Exception as e:  # a worker's error comes back wrapped; its last line says what it was
        raise EngineError(f"training on Ray failed: {last_error_line(str(e) or type(e).__name__)}") from None
    finally:
        shutil.rmtree(storage, ignore_errors=True)
    from ssda_core.embedding.train import load_checkpoint

    return list(load_checkpoint(out)["losses"])  # worker 0's checkpoint: Ray keeps no metrics without a Ray checkpoint
