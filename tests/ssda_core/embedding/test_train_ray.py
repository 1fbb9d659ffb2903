"""train --engine ray: Ray Train workers (DistributedDataParallel) on real pseudo-label files."""

import json

import numpy as np
import pytest
import torch
from conftest import synthetic_shard

from ssda_core.embedding.model import EmbeddingConfig
from ssda_core.embedding.pseudo_labels import load_pseudo_labels
from ssda_core.embedding.train import TrainConfig, TripletIndex, load_checkpoint, train
from ssda_core.engine import Engine
from ssda_core.errors import ConfigError

SMALL = EmbeddingConfig(widths=(16, 32, 64))


def _pseudo_folder(root, shards=2):
    """A pseudo-label folder as pseudo-label writes it: SSSS.crops.npy, SSSS.meta.npz, pseudo.json."""
    root.mkdir()
    for s in range(shards):
        shard = synthetic_shard(np.random.default_rng(s))
        np.save(root / f"{s:04d}.crops.npy", shard.pop("crops"))
        np.savez(root / f"{s:04d}.meta.npz", **shard)
    (root / "pseudo.json").write_text(json.dumps({"shards": [{"sequence": f"{s:04d}"} for s in range(shards)], "min_points": 20}))
    return root


def test_one_worker_trains_plain_trains_weights_and_checkpoints_resume_across_engines(ray_local, tmp_path):
    from ssda_core.embedding.train_ray import train_on_ray

    pseudo = _pseudo_folder(tmp_path / "pl")
    cfg = TrainConfig(epochs=1, batch_size=8, lr=1e-3, batches_per_epoch=3, seed=5)
    _, shards = load_pseudo_labels(pseudo)
    index = TripletIndex(shards, cfg.min_points, cfg.max_gap, cfg.min_track_length)
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # as the one worker, which gets the local Ray's 2 CPUs: the same sums in the same order
    try:
        plain = train(index, tmp_path / "plain.pt", cfg, emb=SMALL)
    finally:
        torch.set_num_threads(threads)
    on_ray = train_on_ray(pseudo, tmp_path / "ray.pt", cfg, Engine("ray", 1), emb=SMALL, device="cpu", shards=len(shards))
    assert on_ray == plain
    a, b = load_checkpoint(tmp_path / "plain.pt")["model"], load_checkpoint(tmp_path / "ray.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)

    # Two workers (each one shard, half of each batch) go on from plain train's checkpoint for
    # a second epoch; plain train then resumes from theirs for a third.
    two = TrainConfig(**{**cfg.__dict__, "epochs": 2})
    losses = train_on_ray(pseudo, tmp_path / "plain.pt", two, Engine("ray", 2), resume=True, emb=SMALL, device="cpu", shards=2)
    payload = load_checkpoint(tmp_path / "plain.pt")
    assert losses[:1] == plain and len(losses) == 2 and payload["epoch"] == 2 and "2 workers" in payload["how"]
    assert not any(torch.equal(payload["model"][k], a[k]) for k in a if k.endswith("weight"))
    three = train(index, tmp_path / "plain.pt", TrainConfig(**{**cfg.__dict__, "epochs": 3}), resume=True, emb=SMALL)
    assert three[:2] == losses and len(three) == 3
    assert not list(tmp_path.glob("*.ray-*"))  # Ray Train's run state is removed


def test_more_workers_than_shards_is_one_line(tmp_path):
    from ssda_core.embedding.train_ray import train_on_ray

    pseudo = _pseudo_folder(tmp_path / "pl", shards=1)
    with pytest.raises(ConfigError, match="--workers 2: the pseudo-labels hold 1 sequence shards"):
        train_on_ray(pseudo, tmp_path / "x.pt", TrainConfig(), Engine("ray", 2), shards=1)
