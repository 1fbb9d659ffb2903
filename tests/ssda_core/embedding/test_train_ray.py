"""train --engine ray: Ray Train workers (DistributedDataParallel) on real pseudo-label files; the
same workers' code in a plain gloo process group of two."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import ROOT, synthetic_shard

from ssda_core.embedding.compute import plan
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
    """One Ray Train fit (each costs about 20 s of Ray Train start-up here): it resumes plain
    train's first epoch and must reach the weights of plain train's uninterrupted two epochs
    (plain train's own resume is bit-exact); plain train then resumes its checkpoint."""
    from ssda_core.embedding.train_ray import train_on_ray

    pseudo = _pseudo_folder(tmp_path / "pl")
    cfg = TrainConfig(epochs=1, batch_size=8, lr=1e-3, batches_per_epoch=3, seed=5)
    two = TrainConfig(**{**cfg.__dict__, "epochs": 2})
    _, shards = load_pseudo_labels(pseudo)
    index = TripletIndex(shards, cfg.min_points, cfg.max_gap, cfg.min_track_length)
    # The precision this machine's probe would not choose, forced: the worker must keep it, not
    # probe again (a worker's probe on a loaded machine once chose otherwise than the driver's).
    forced = plan("cpu", "fp32" if plan("cpu").precision == "bf16" else "bf16")
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # as the one worker, which gets the local Ray's 2 CPUs: the same sums in the same order
    try:
        plain = train(index, tmp_path / "plain.pt", two, emb=SMALL, compute=forced)
        train(index, tmp_path / "ray.pt", cfg, emb=SMALL, compute=forced)
    finally:
        torch.set_num_threads(threads)
    first_epoch_seconds = load_checkpoint(tmp_path / "ray.pt")["epoch_seconds"]
    on_ray = train_on_ray(pseudo, tmp_path / "ray.pt", two, Engine("ray", 1), resume=True, emb=SMALL, compute=forced,
                          shards=len(shards))
    assert on_ray == plain and len(on_ray) == 2
    a, b = load_checkpoint(tmp_path / "plain.pt"), load_checkpoint(tmp_path / "ray.pt")
    assert b["epoch"] == 2 and all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert b["epoch_seconds"][:1] == first_epoch_seconds  # it resumed: a fresh run would have timed its own first epoch
    assert not list(tmp_path.glob("*.ray-*"))  # Ray Train's run state is removed

    # Plain train goes on from Ray Train's checkpoint exactly as from its own.
    three = TrainConfig(**{**cfg.__dict__, "epochs": 3})
    after_plain = train(index, tmp_path / "plain.pt", three, resume=True, emb=SMALL, compute=forced)
    after_ray = train(index, tmp_path / "ray.pt", three, resume=True, emb=SMALL, compute=forced)
    assert after_ray == after_plain and len(after_ray) == 3
    a, b = load_checkpoint(tmp_path / "plain.pt")["model"], load_checkpoint(tmp_path / "ray.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


# Two workers in a gloo process group, as Ray Train's are: the same train_share, without Ray's
# start-up (about 20 s a fit on a 2-core machine: docs/scale.md).
_WORKER = """
import sys, torch, torch.distributed as dist
from ssda_core.embedding.model import EmbeddingConfig
from ssda_core.embedding.train import ProcessGroupWorker, TrainConfig, train_share
rank, pseudo, out, init = int(sys.argv[1]), *sys.argv[2:]
torch.set_num_threads(1)
dist.init_process_group("gloo", init_method="file://" + init, rank=rank, world_size=2)
cfg = TrainConfig(epochs=2, batch_size=8, lr=1e-3, batches_per_epoch=3, seed=5)
train_share(pseudo, out, cfg, ProcessGroupWorker(), resume=True, emb=EmbeddingConfig(widths=(16, 32, 64)))
dist.destroy_process_group()
"""


def test_two_workers_resume_plain_trains_checkpoint_and_plain_train_resumes_theirs(tmp_path):
    pseudo = _pseudo_folder(tmp_path / "pl")
    cfg = TrainConfig(epochs=1, batch_size=8, lr=1e-3, batches_per_epoch=3, seed=5)
    _, shards = load_pseudo_labels(pseudo)
    index = TripletIndex(shards, cfg.min_points, cfg.max_gap, cfg.min_track_length)
    plain = train(index, tmp_path / "ckpt.pt", cfg, emb=SMALL)
    first = load_checkpoint(tmp_path / "ckpt.pt")["model"]
    workers = [subprocess.Popen([sys.executable, "-c", _WORKER, str(rank), str(pseudo), str(tmp_path / "ckpt.pt"),
                                 str(tmp_path / "group")], cwd=ROOT, stderr=subprocess.PIPE, text=True) for rank in (0, 1)]
    for w in workers:
        assert w.wait(timeout=300) == 0, w.stderr.read()
    payload = load_checkpoint(tmp_path / "ckpt.pt")
    assert payload["losses"][:1] == plain and len(payload["losses"]) == 2 and payload["epoch"] == 2
    assert "2 workers" in payload["how"]
    assert not any(torch.equal(payload["model"][k], first[k]) for k in first if k.endswith("weight"))
    three = train(index, tmp_path / "ckpt.pt", TrainConfig(**{**cfg.__dict__, "epochs": 3}), resume=True, emb=SMALL)
    assert three[:2] == payload["losses"] and len(three) == 3


def test_more_workers_than_shards_is_one_line(tmp_path):
    from ssda_core.embedding.train_ray import train_on_ray

    pseudo = _pseudo_folder(tmp_path / "pl", shards=1)
    with pytest.raises(ConfigError, match="^workers 2: the pseudo-labels hold 1 sequence shards"):
        train_on_ray(pseudo, tmp_path / "x.pt", TrainConfig(), Engine("ray", 2), shards=1)
