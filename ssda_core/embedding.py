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


class FastEmbedding:
    """Inference-only PointNet: each Conv1d + BatchNorm (eval statistics) folded into one
    matrix, points as rows of matmuls, optional bfloat16 (AMX / AVX-512 on these CPUs), chunks
    of crops so that the widest activations stay in cache. Same embeddings as the model in
    eval mode (to rounding; a test compares them)."""

    def __init__(self, model: PointNetEmbedding, bf16: bool = True, chunk: int = 32):
        model = model.eval()
        self.bf16 = bf16
        self.chunk = chunk
        self.transform = None
        if model.transform is not None:
            self.transform = (_fold(model.transform.features), [l for l in model.transform.head if isinstance(l, nn.Linear)])
        self.layers = _fold(model.features)

    def _mlp(self, x: torch.Tensor, layers, last_relu: bool) -> torch.Tensor:
        for k, (w, b) in enumerate(layers):
            x = torch.addmm(b, x, w)
            if last_relu or k < len(layers) - 1:
                x = torch.relu(x)
        return x

    def __call__(self, crops: torch.Tensor) -> torch.Tensor:
        out = []
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            for i in range(0, len(crops), self.chunk):
                x = crops[i:i + self.chunk]
                B, N, C = x.shape
                if self.transform is not None:
                    feats, (l1, l2) = self.transform
                    g = self._mlp(x[..., :3].reshape(B * N, 3), feats, True).view(B, N, -1).amax(dim=1)
                    t = l2(torch.relu(l1(g))).view(B, 3, 3) + torch.eye(3)
                    xyz = torch.bmm(x[..., :3], t.transpose(1, 2).to(x.dtype))
                    x = torch.cat([xyz, x[..., 3:]], dim=2)
                h = self._mlp(x.reshape(B * N, C), self.layers, False)
                out.append(h.view(B, N, -1).amax(dim=1).float())
        return torch.cat(out)


def _fold(seq: nn.Sequential) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(W^T, b) per Conv1d(1x1) + BatchNorm1d pair, the BatchNorm folded in."""
    mods = list(seq)
    out = []
    for i, m in enumerate(mods):
        if isinstance(m, nn.Conv1d):
            bn = mods[i + 1]
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            w = m.weight.squeeze(-1) * scale[:, None]
            b = (m.bias - bn.running_mean) * scale + bn.bias
            out.append((w.t().contiguous().detach(), b.detach()))
    return out
