"""PointNet embedding of aligned box crops, and the uncertainty-weighted cosine triplet loss.

Input: crops (B, N, C) of points aligned to their box (:func:`ssda_core.geometry.crop_and_align`),
C = 3 (xyz) or 4 (with intensity). Output: (B, D) embeddings, D = 1024 by default: the
max-pooled global feature after a learned input transform and shared per-point layers
3 -> 64 -> 128 -> 1024 (Qi et al. 2017).

Loss of a triplet (anchor a, positive p, negative n) with weight w (the positive pair's CAC,
or 1 without uncertainty): ``w * max(cos(a, n) - cos(a, p) + margin, 0)``, margin 0.2,
averaged over the batch (:func:`triplet_loss`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class EmbeddingConfig:
    in_channels: int = 3
    widths: tuple[int, ...] = (64, 128, 1024)
    input_transform: bool = True

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @staticmethod
    def from_json(data: dict) -> "EmbeddingConfig":
        return EmbeddingConfig(int(data["in_channels"]), tuple(int(x) for x in data["widths"]), bool(data["input_transform"]))


def _mlp(widths: list[int], last_relu: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(widths) - 1):
        layers.append(nn.Conv1d(widths[i], widths[i + 1], 1))
        layers.append(nn.BatchNorm1d(widths[i + 1]))
        if last_relu or i < len(widths) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class InputTransform(nn.Module):
    """T-Net predicting a 3x3 transform of the xyz channels, initialised to the identity."""

    def __init__(self):
        super().__init__()
        self.features = _mlp([3, 64, 128, 256])
        self.head = nn.Sequential(nn.Linear(256, 128), nn.ReLU(inplace=True), nn.Linear(128, 9))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:  # (B, 3, N) -> (B, 3, 3)
        g = self.features(xyz).amax(dim=2)
        return self.head(g).view(-1, 3, 3) + torch.eye(3, device=xyz.device, dtype=xyz.dtype)


class PointNetEmbedding(nn.Module):
    def __init__(self, config: EmbeddingConfig = EmbeddingConfig()):
        super().__init__()
        self.config = config
        self.transform = InputTransform() if config.input_transform else None
        self.features = _mlp([config.in_channels, *config.widths], last_relu=False)

    @property
    def dim(self) -> int:
        return self.config.widths[-1]

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        """crops (B, N, C) -> embeddings (B, D)."""
        x = crops.transpose(1, 2)  # (B, C, N)
        if self.transform is not None:
            xyz = torch.bmm(self.transform(x[:, :3]), x[:, :3])
            x = torch.cat([xyz, x[:, 3:]], dim=1)
        return self.features(x).amax(dim=2)


def triplet_loss(anchor: torch.Tensor, positive: torch.Tensor, negative: torch.Tensor, weight: torch.Tensor, margin: float = 0.2) -> torch.Tensor:
    """Mean over the batch of ``weight * max(cos(a, n) - cos(a, p) + margin, 0)``."""
    pos = F.cosine_similarity(anchor, positive, dim=1)
    neg = F.cosine_similarity(anchor, negative, dim=1)
    return (weight * torch.clamp(neg - pos + margin, min=0.0)).mean()


def embed(model: nn.Module, crops, batch_size: int = 256) -> torch.Tensor:
    """Embeddings of many crops ((N, P, C) array or tensor) in eval mode, without gradients."""
    import numpy as np

    x = torch.as_tensor(np.asarray(crops, dtype=np.float32))
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch_size):
            out.append(model(x[i:i + batch_size]))
    return torch.cat(out) if out else torch.zeros((0, getattr(model, "dim", 1)))
