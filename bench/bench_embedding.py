"""Embedding throughput against this machine's own limit, every number measured in this run.

1. Inference crops/s (150 points, 256 crops) of the module's plain float32 forward, the folded
   float32 and bfloat16 paths, and the path ``auto`` chooses here; no chosen path may be slower
   than the plain forward (the run says so if it is).
2. The roofline: the matmul rate (GFLOP/s) of the chosen precision at the shape of the
   network's widest layer (150-point crops as rows, 128 -> 1024), and a training triplet's FLOPs
   (forward + backward of anchor, positive and negative, plus the mining forwards of the anchor
   and its candidates; backward counted as twice the forward).
3. Training triplets/s with hard negatives, ssda 0.1's loop (``loop="reference"``) against the
   fused loop, for the paper's 1024-d network and the quick profile's 256-d one, on a synthetic
   world of 11 objects a frame (10 candidates an anchor). Prints the speed-up and the fused
   loop's share of the roofline (its triplets/s over the matmul rate / a triplet's FLOPs), and
   the FLOPs it actually executed (each distinct crop once a pass) over the matmul rate.

    .venv/bin/python bench/bench_embedding.py [--batches 6] [--precision auto|fp32|bf16]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np
import torch

from ssda_core.embedding.compute import cpu_bf16_instructions, plan
from ssda_core.embedding.model import EmbeddingConfig, FastEmbedding, PointNetEmbedding
from ssda_core.embedding.train import TrainConfig, TripletIndex, train

POINTS = 150


def crops_per_s(fn, x, seconds: float = 1.0) -> float:
    fn(x)
    n, start = 0, time.perf_counter()
    while n == 0 or time.perf_counter() - start < seconds:
        fn(x)
        n += 1
    return len(x) * n / (time.perf_counter() - start)


def matmul_gflops(dtype: torch.dtype, m: int, k: int, n: int, device: torch.device, tries: int = 5) -> float:
    """Best of ``tries`` rates of ``(m, k) @ (k, n)`` over about 0.3 s each (the machines are noisy)."""
    a, b = torch.randn(m, k, device=device).to(dtype), torch.randn(k, n, device=device).to(dtype)
    torch.mm(a, b)
    best = 0.0
    for _ in range(tries):
        reps, start = 0, time.perf_counter()
        while reps < 3 or time.perf_counter() - start < 0.3:
            torch.mm(a, b)
            reps += 1
        if device.type == "cuda":
            torch.cuda.synchronize()
        best = max(best, 2 * m * k * n * reps / (time.perf_counter() - start) / 1e9)
    return best


def forward_flops(cfg: EmbeddingConfig, points: int = POINTS) -> float:
    """FLOPs of one crop's forward: 2 per multiply-add of every layer (the T-Net's shared layers
    and head, the 3x3 transform, the feature layers)."""
    macs = 0
    if cfg.input_transform:
        tnet = [3, 64, 128, 256]
        macs += points * sum(a * b for a, b in zip(tnet, tnet[1:])) + 256 * 128 + 128 * 9 + points * 9
    widths = [cfg.in_channels, *cfg.widths]
    macs += points * sum(a * b for a, b in zip(widths, widths[1:]))
    return 2.0 * macs


def synthetic_index(per_frame: int = 11, frames: int = 60, track_len: int = 20) -> TripletIndex:
    """``per_frame`` lanes of objects, each lane a new track every ``track_len`` frames."""
    rng = np.random.default_rng(0)
    frame = np.tile(np.arange(frames), per_frame)
    lane = np.repeat(np.arange(per_frame), frames)
    track = lane * 1000 + frame // track_len
    n = len(track)
    shard = {"track": track, "frame": frame, "class_name": np.full(n, "Car"), "ac": rng.uniform(0.6, 1.0, n),
             "n_raw": np.full(n, 100), "boxes": np.zeros((n, 7)), "truth": track,
             "crops": rng.normal(0, 1, (n, POINTS, 3)).astype(np.float16)}
    return TripletIndex([shard], 20, 10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", type=int, default=6, help="training batches of 64 per loop and network")
    parser.add_argument("--precision", default="auto", choices=("auto", "fp32", "bf16"),
                        help="force the training precision (the roofline follows it)")
    args = parser.parse_args()
    chosen = plan(precision=args.precision)
    dev = chosen.device
    print(f"machine: torch {torch.__version__}, CPU capability {torch.backends.cpu.get_cpu_capability()}, "
          f"native bfloat16 instructions {cpu_bf16_instructions()}, {torch.get_num_threads()} threads")
    print(f"chosen path: {chosen.describe()}")

    torch.manual_seed(0)
    model = PointNetEmbedding()
    model.train()
    with torch.no_grad():
        for _ in range(3):  # non-trivial BatchNorm statistics
            model(torch.randn(64, POINTS, 3))
    model.eval()
    x = torch.randn(256, POINTS, 3)
    with torch.no_grad():
        ref = model(x)
        plain = crops_per_s(model, x)
    print(f"\ninference, 1024-d network, {len(x)} crops of {POINTS} points")
    print(f"  plain fp32 forward (module): {plain:8.0f} crops/s  1.0x")
    bf16_native = cpu_bf16_instructions() or dev.type == "cuda"
    for name in ("fp32", "bf16"):
        fast = FastEmbedding(model, plan(dev.type, name))
        # Emulated bfloat16 runs ~50x slower: measured on a few crops so the run stays short.
        xs = x if (name == "fp32" or bf16_native) else x[:16]
        rate = crops_per_s(fast, xs, 0.5)
        cos = torch.nn.functional.cosine_similarity(fast(x[:16]).cpu(), ref[:16]).min().item()
        print(f"  folded {name}:                {rate:8.0f} crops/s  {rate / plain:.1f}x  (min cosine to the module {cos:.6f})")
    auto = crops_per_s(FastEmbedding(model), x)
    verdict = "not slower than the plain forward" if auto >= plain else "SLOWER THAN THE PLAIN FORWARD"
    print(f"  auto ({chosen.precision}):                {auto:8.0f} crops/s  {auto / plain:.1f}x  -> {verdict}")

    # The machine's matmul limit for the precision: the best of the widest layer's shape (8 crops'
    # points as rows, as the loop runs it, and 64 crops') and a large square matmul.
    shapes = {"8 crops x 128 -> 1024": (8 * POINTS, 128, 1024), "64 crops x 128 -> 1024": (64 * POINTS, 128, 1024),
              "2048^3": (2048, 2048, 2048)}
    rates = {name: matmul_gflops(chosen.dtype, *shape, dev) for name, shape in shapes.items()}
    peak = max(rates.values())
    index = synthetic_index()
    cand = float(np.mean(index.negative_ptr[index.anchors + 1] - index.negative_ptr[index.anchors]))
    print(f"\nroofline: {chosen.precision} matmul {peak:.0f} GFLOP/s, the best of "
          + ", ".join(f"{name} {r:.0f}" for name, r in rates.items()))

    for widths in ((64, 128, 1024), (64, 128, 256)):
        emb = EmbeddingConfig(widths=widths)
        f = forward_flops(emb)
        nominal = 9 * f + (1 + cand) * f
        print(f"\ntraining, {widths[-1]}-d network with hard negatives ({cand:.0f} candidates an anchor, batch 64): "
              f"a crop's forward {f / 1e6:.1f} MFLOP, a triplet {nominal / 1e6:.0f} MFLOP "
              f"(3 x forward+backward {9 * f / 1e6:.0f} + mining {(1 + cand) * f / 1e6:.0f}); "
              f"bound {peak * 1e9 / nominal:.0f} triplets/s")
        speed = {}
        for loop in ("reference", "fused"):
            cfg = TrainConfig(epochs=1, batch_size=64, lr=1e-3, batches_per_epoch=args.batches)
            stats: dict = {}
            with tempfile.TemporaryDirectory() as tmp:
                train(index, f"{tmp}/warm.pt", TrainConfig(epochs=1, batch_size=64, batches_per_epoch=1), emb=emb, loop=loop,
                      compute=chosen)
                start = time.perf_counter()
                train(index, f"{tmp}/b.pt", cfg, emb=emb, loop=loop, stats=stats, compute=chosen)
                dt = time.perf_counter() - start
            speed[loop] = args.batches * 64 / dt
            line = f"  {loop:9s} loop: {speed[loop]:7.1f} triplets/s"
            if loop == "fused":
                executed = (stats["mined"] * f + stats["trained"] * 3 * f) / dt / 1e9
                line += (f"  (each distinct crop once a pass: {stats['mined'] / args.batches:.0f} mined + "
                         f"{stats['trained'] / args.batches:.0f} trained crops a batch of 64)")
            print(line)
        # The roofline share counts the FLOPs the fused loop executed (never more than the
        # machine's rate); the triplet's nominal bound above is what a loop without the
        # de-duplication could reach at best.
        share = executed / peak
        print(f"  training speed-up: {speed['fused'] / speed['reference']:.1f}x, roofline {100 * share:.0f} % "
              f"({widths[-1]}-d, {chosen.precision}: {executed:.0f} of {peak:.0f} GFLOP/s executed; "
              f"{speed['fused'] / (peak * 1e9 / nominal):.2f}x the nominal bound)")

if __name__ == "__main__":
    main()
