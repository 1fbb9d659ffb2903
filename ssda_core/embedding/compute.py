"""Where and in what precision the embedding runs, chosen from what the machine does natively.

``--device auto`` is CUDA when torch sees a GPU, else the CPU. On the CPU, bfloat16 is used
only where the processor computes it natively (AVX-512 BF16 or AMX) *and* a micro-probe run
once per process finds bfloat16 matmuls faster than float32 ones: on a CPU without those
instructions torch emulates bfloat16 some 50x slower than float32 (measured on an AVX2 EPYC),
so it must never be assumed. On CUDA, bfloat16 where the GPU supports it.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Literal

import torch

from ssda_core.errors import ConfigError

DeviceName = Literal["auto", "cpu", "cuda"]
PrecisionName = Literal["auto", "fp32", "bf16"]
DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")
PRECISIONS: tuple[str, ...] = ("auto", "fp32", "bf16")
# bfloat16 must beat float32 by this much in the probe to be chosen: a tie is not worth the rounding.
BF16_MIN_SPEEDUP = 1.25


@dataclass(frozen=True)
class ComputePlan:
    """A device and the dtype of the embedding's matmuls there, with why they were chosen."""

    device: torch.device
    dtype: torch.dtype
    reason: str
    asked: str = "auto"  # the device asked for: what a Ray worker plans from on its own machine

    @property
    def precision(self) -> str:
        return "bf16" if self.dtype == torch.bfloat16 else "fp32"

    def describe(self) -> str:
        return f"{self.device.type} {self.precision} ({self.reason})"


def resolve_device(name: str = "auto") -> torch.device:
    if name not in DEVICES:
        raise ConfigError(f"device must be one of {', '.join(DEVICES)}, got {name!r}", field="device")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device cuda: torch sees no CUDA GPU on this machine (device auto or cpu runs without one)", field="device")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def cpu_bf16_instructions() -> bool:
    """Whether the processor has native bfloat16 arithmetic (AVX-512 BF16 or AMX tiles)."""
    checks = [getattr(torch.cpu, n, None) for n in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    return any(bool(c()) for c in checks if c is not None)


def _matmul_seconds(dtype: torch.dtype, m: int, k: int, n: int, repeats: int) -> float:
    a, b = torch.randn(m, k).to(dtype), torch.randn(k, n).to(dtype)
    torch.mm(a, b)
    start = time.perf_counter()
    for _ in range(repeats):
        torch.mm(a, b)
    return (time.perf_counter() - start) / repeats


@functools.cache
def cpu_bf16_speedup() -> float:
    """float32 / bfloat16 time of a matmul shaped like the embedding's widest layer (points as
    rows x 128 -> 256), best of three; measured once per process (a few milliseconds)."""
    shape = (1024, 128, 256)
    fp32 = min(_matmul_seconds(torch.float32, *shape, repeats=3) for _ in range(3))
    bf16 = min(_matmul_seconds(torch.bfloat16, *shape, repeats=3) for _ in range(3))
    return fp32 / bf16


@functools.cache
def _auto_cpu_dtype() -> tuple[torch.dtype, str]:
    if not cpu_bf16_instructions():
        return torch.float32, f"no native bfloat16 on this CPU ({torch.backends.cpu.get_cpu_capability()})"
    speedup = cpu_bf16_speedup()
    if speedup < BF16_MIN_SPEEDUP:
        return torch.float32, f"bfloat16 matmuls only {speedup:.1f}x float32 in the probe"
    return torch.bfloat16, f"native bfloat16, {speedup:.1f}x float32 in the probe"


def plan(device: str = "auto", precision: str = "auto") -> ComputePlan:
    """The device and matmul precision to run the embedding with, and why.

    Args:
        device: "auto" (CUDA when present, else the CPU), "cpu" or "cuda".
        precision: "auto" picks bfloat16 only where it is native and measured faster than
            float32 on this machine (a short probe); "fp32" / "bf16" force a path (tests force
            each one).

    Returns:
        A :class:`ComputePlan`.

    Raises:
        ConfigError: an unknown precision, or a device this machine lacks.

    Example:
        >>> p = plan("cpu", "fp32")
        >>> p.device.type, p.dtype, p.reason
        ('cpu', torch.float32, 'forced')
    """
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    dev = resolve_device(device)
    if precision == "fp32":
        return ComputePlan(dev, torch.float32, "forced", device)
    if precision == "bf16":
        return ComputePlan(dev, torch.bfloat16, "forced", device)
    if dev.type == "cuda":
        if torch.cuda.is_bf16_supported():
            return ComputePlan(dev, torch.bfloat16, "CUDA with bfloat16", device)
        return ComputePlan(dev, torch.float32, "CUDA without bfloat16", device)
    dtype, reason = _auto_cpu_dtype()
    return ComputePlan(dev, dtype, reason, device)
