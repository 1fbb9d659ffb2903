"""Embedding throughput: inference crops/s (150 points, batch 256) of the straightforward
PointNet forward (fp32, eval mode) against the folded bfloat16 path used by the tools
(``FastEmbedding``), measured in the same run; and training triplets/s with hard negatives.

    .venv/bin/python bench/bench_embedding.py
"""

from __future__ import annotations

import time

import numpy as np
import torch

from ssda_core.embedding import FastEmbedding, PointNetEmbedding
from ssda_core.train import TrainConfig, TripletIndex, train


def rate(fn, x, repeats=3) -> float:
    fn(x)
    start = time.perf_counter()
    for _ in range(repeats):
        fn(x)
    return len(x) * repeats / (time.perf_counter() - start)


def main() -> None:
    torch.manual_seed(0)
    model = PointNetEmbedding()
    model.train()
    with torch.no_grad():
        for _ in range(3):  # non-trivial BatchNorm statistics
            model(torch.randn(64, 150, 3))
    model.eval()
    x = torch.randn(256, 150, 3)
    with torch.no_grad():
        ref_rate = rate(model, x)
        ref = model(x)
    fast = FastEmbedding(model)
    fast_rate = rate(fast, x)
    cos = torch.nn.functional.cosine_similarity(fast(x), ref).min().item()
    fp32 = FastEmbedding(model, bf16=False, chunk=256)
    print(f"reference fp32 forward: {ref_rate:.0f} crops/s")
    print(f"folded fp32:            {rate(fp32, x):.0f} crops/s")
    print(f"folded bf16, chunks 32: {fast_rate:.0f} crops/s ({fast_rate / ref_rate:.1f}x; min cosine to the reference {cos:.6f}; target 2,000)")

    rng = np.random.default_rng(0)
    n_tracks, frames = 24, 8
    shard = {
        "track": np.repeat(np.arange(n_tracks), frames), "frame": np.tile(np.arange(frames), n_tracks),
        "class_name": np.full(n_tracks * frames, "Car"), "ac": np.full(n_tracks * frames, 0.9),
        "n_raw": np.full(n_tracks * frames, 100), "boxes": np.zeros((n_tracks * frames, 7)),
        "truth": np.repeat(np.arange(n_tracks), frames),
        "crops": rng.normal(0, 1, (n_tracks * frames, 150, 3)).astype(np.float16),
    }
    index = TripletIndex([shard], 20, 10)
    cfg = TrainConfig(epochs=1, batch_size=64, lr=2e-5, batches_per_epoch=5)
    start = time.perf_counter()
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        train(index, f"{tmp}/b.pt", cfg)
    dt = time.perf_counter() - start
    print(f"training with hard negatives (23 candidates each): {5 * 64 / dt:.0f} triplets/s")


if __name__ == "__main__":
    main()
