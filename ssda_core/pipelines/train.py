"""``train`` as one job: pseudo-labels in, a checkpoint out, in this process or on Ray Train."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ssda_core.engine import LOCAL, Engine
from ssda_core.errors import ConfigError
from ssda_core.io import check_output_file


@dataclass(frozen=True)
class TrainResult:
    """What a training run did: the checkpoint, the mean loss of each epoch, where it ran."""

    out: Path
    losses: list[float]
    compute: str
    workers: int | None = None  # Ray Train workers; None in this process

    def to_json(self) -> dict:
        return {"out": str(self.out), "epochs": len(self.losses), "losses": self.losses, "compute": self.compute,
                **({} if self.workers is None else {"workers": self.workers})}

    def describe(self) -> str:
        where = self.compute if self.workers is None else f"{self.workers} Ray Train workers ({self.compute})"
        return (f"wrote {self.out}: {len(self.losses)} epochs on {where}, loss per epoch "
                + ", ".join(f"{x:.4f}" for x in self.losses))


def train_embedding(pseudo: str | Path, out: str | Path, settings: dict, compute=None, engine: Engine = LOCAL,
                    resume: bool = False, progress=None) -> TrainResult:
    """``ssda-viz train``: train the embedding on a pseudo-label folder, checkpointing after every
    epoch.

    Args:
        pseudo: the pseudo-label folder (:func:`~ssda_core.embedding.write_pseudo_labels`).
        out: the checkpoint written (never inside ``pseudo``).
        settings: :class:`~ssda_core.embedding.train.TrainConfig` fields (its ``min_points`` is
            the pseudo-labels' unless given).
        compute: a :class:`~ssda_core.embedding.compute.ComputePlan` (default what this machine
            does natively).
        engine: local, or Ray Train's workers.
        resume: go on from ``out``'s last epoch.
        progress: ``progress(total, what)`` context manager yielding ``advance(loss)``, called per
            batch (in this process; Ray Train reports per epoch).

    Returns:
        A :class:`TrainResult`: the checkpoint, each epoch's mean loss, where it ran.

    Raises:
        ConfigError: ``out`` is the pseudo-label folder or inside it; no usable track.

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.embedding import plan, write_pseudo_labels
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> folder = tempfile.mkdtemp()
        >>> dataset = open_dataset(write_dataset(folder + "/world", 1, SimConfig(frames=6, actors=5)))
        >>> _ = write_pseudo_labels(dataset, "simulated", "tracker", folder + "/pseudo")
        >>> settings = {"epochs": 1, "batch_size": 8, "batches_per_epoch": 2, "min_points": 5}
        >>> result = train_embedding(folder + "/pseudo", folder + "/model.pt", settings, compute=plan("cpu", "fp32"))
        >>> len(result.losses), result.out.name
        (1, 'model.pt')
    """
    from ssda_core.embedding.compute import plan
    from ssda_core.embedding.pseudo_labels import load_pseudo_labels
    from ssda_core.embedding.train import TrainConfig, TripletIndex, train

    check_output_file(out, [pseudo])
    compute = compute or plan()
    summary, shards = load_pseudo_labels(pseudo)
    cfg = TrainConfig(**{"min_points": summary.get("min_points", 20), **settings})
    if engine.kind == "ray":
        from ssda_core.embedding.train_ray import train_on_ray

        losses = train_on_ray(pseudo, out, cfg, engine, resume=resume, compute=compute, shards=len(shards))
        return TrainResult(Path(out), losses, compute.describe(), engine.workers or 1)
    index = TripletIndex(shards, cfg.min_points, cfg.max_gap, cfg.min_track_length)
    if len(index.anchors) == 0:
        raise ConfigError(f"{pseudo}: no usable track (no track with two usable detections and a negative in the frame)")
    n_batches = cfg.batches_per_epoch or max(1, len(index.anchors) // cfg.batch_size)
    if progress is None:
        return TrainResult(Path(out), train(index, out, cfg, resume=resume, compute=compute), compute.describe())
    with progress(cfg.epochs * n_batches, "training") as advance:
        losses = train(index, out, cfg, resume=resume, on_batch=advance, compute=compute)
    return TrainResult(Path(out), losses, compute.describe())


