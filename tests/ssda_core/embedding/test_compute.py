import pytest
import torch

from ssda_core.embedding.compute import cpu_bf16_instructions, plan, resolve_device
from ssda_core.errors import ConfigError


def test_forced_paths_and_bad_names():
    assert plan("cpu", "fp32").dtype == torch.float32
    assert plan("cpu", "bf16").dtype == torch.bfloat16
    assert plan("cpu", "fp32").device.type == "cpu"
    with pytest.raises(ConfigError, match="^device must be one of"):
        plan("tpu")
    with pytest.raises(ConfigError, match="precision must be one of"):
        plan("cpu", "fp8")


def test_cuda_without_a_gpu_is_a_one_line_error():
    if torch.cuda.is_available():
        assert resolve_device("cuda").type == "cuda"
        assert resolve_device("auto").type == "cuda"
    else:
        with pytest.raises(ConfigError, match="no CUDA GPU"):
            resolve_device("cuda")
        assert resolve_device("auto").type == "cpu"


def test_auto_never_picks_emulated_bfloat16():
    """bfloat16 only where the CPU has the instructions, and then only if the probe measured it
    faster; the choice is made once per process."""
    chosen = plan("cpu")
    if not cpu_bf16_instructions():
        assert chosen.dtype == torch.float32 and "no native bfloat16" in chosen.reason
    else:
        assert chosen.dtype in (torch.float32, torch.bfloat16) and "probe" in chosen.reason
    assert plan("cpu") == chosen
