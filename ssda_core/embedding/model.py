"""PointNet embedding of aligned box crops, and the uncertainty-weighted cosine triplet loss.

Input: crops (B, N, C) of points aligned to their box (:func:`ssda_core.data.geometry.crop_and_align`),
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

from ssda_core.embedding.compute import ComputePlan, plan


@dataclass(frozen=True)
class EmbeddingConfig:
    """The PointNet's shape: ``in_channels`` per point (3: x, y, z), the shared MLP's ``widths``
    (the last is the embedding's size; the paper's 1024), and whether a learned 3 x 3 input
    transform aligns the crop first.
    """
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
    """The PointNet embedding of a box's aligned crop (the paper's network): an optional input
    transform, a shared per-point MLP, max pooling. ``forward`` (B, N, C) -> (B, D); normalise
    for cosines.

    Example:
        >>> _ = torch.manual_seed(0)
        >>> net = PointNetEmbedding(EmbeddingConfig(widths=(16, 32))).eval()
        >>> net(torch.zeros(2, 150, 3)).shape, net.dim
        (torch.Size([2, 32]), 32)
    """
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
    """The paper's weighted cosine triplet loss: the batch mean of
    ``weight * max(cos(a, n) - cos(a, p) + margin, 0)``.

    Args:
        anchor: (B, E) anchor embeddings.
        positive: (B, E) embeddings of the same track.
        negative: (B, E) embeddings of other objects (hard negatives: the same frame's).
        weight: (B,) each triplet's weight (its CAC with uncertainty weighting, else 1).
        margin: the cosine margin.

    Returns:
        The scalar loss.

    Example:
        >>> a = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
        >>> p = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
        >>> n = torch.tensor([[0.0, 1.0], [1.0, 0.0]])
        >>> triplet_loss(a, p, n, torch.tensor([1.0, 0.5]))  # (0 + 0.5 * 1.2) / 2
        tensor(0.3000)
    """
    pos = F.cosine_similarity(anchor, positive, dim=1)
    neg = F.cosine_similarity(anchor, negative, dim=1)
    return (weight * torch.clamp(neg - pos + margin, min=0.0)).mean()


def embed(model: nn.Module, crops, batch_size: int = 256) -> torch.Tensor:
    """Embeddings of many crops ((N, P, C) array or tensor) through the module itself, in eval
    mode, float32, without gradients: the reference the fast paths are checked against."""
    import numpy as np

    x = torch.as_tensor(np.asarray(crops, dtype=np.float32))
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(x), batch_size):
            out.append(model(x[i:i + batch_size]))
    return torch.cat(out) if out else torch.zeros((0, getattr(model, "dim", 1)))


Layer = tuple[torch.Tensor, torch.Tensor]  # (W^T (C_in, C_out), b (C_out,)): rows @ W^T + b


@dataclass(frozen=True)
class FoldedWeights:
    """The network as matmuls over points-as-rows, each Conv1d + BatchNorm (running
    statistics) folded into one (W^T, b). Built from the parameters by differentiable
    expressions, so gradients reach the Conv1d and BatchNorm parameters as through the module."""

    transform: list[Layer] | None  # the T-Net's shared layers, 3 -> ... -> 256
    head: list[Layer] | None  # its two Linear layers -> 9
    layers: list[Layer]  # C -> ... -> D

    @staticmethod
    def of(model: "PointNetEmbedding") -> "FoldedWeights":
        t = model.transform
        head = None if t is None else [(m.weight.t(), m.bias) for m in t.head if isinstance(m, nn.Linear)]
        return FoldedWeights(None if t is None else _fold(t.features), head, _fold(model.features))

    def cast(self, dtype: torch.dtype, detach: bool = False, device: torch.device | None = None) -> "FoldedWeights":
        """The same weights in ``dtype`` (on ``device``); the cast is differentiable unless ``detach``."""
        def conv(layers):
            if layers is None:
                return None
            return [((w.detach() if detach else w).to(device, dtype), (b.detach() if detach else b).to(device, dtype)) for w, b in layers]
        return FoldedWeights(conv(self.transform), conv(self.head), conv(self.layers))


def _rows_mlp(x: torch.Tensor, layers: list[Layer]) -> torch.Tensor:
    for w, b in layers:
        x = torch.relu(torch.addmm(b, x, w))
    return x


class _LinearMaxPool(torch.autograd.Function):
    """max over points of ``x @ W + b`` for (B, N, C) x, in chunks of crops so that the (N, D)
    pre-pool activations stay in cache and are never kept: only the winning point per
    channel is. Its backward scatters each channel's gradient to that point (a dense (chunk,
    N, D) matrix, in cache) and runs the two matmuls from it: about 3x faster than autograd
    through ``amax`` on the 1024-d layer (bfloat16, 2 cores, measured)."""

    @staticmethod
    def forward(ctx, x, w, b, chunk: int):
        B, N, C = x.shape
        values = x.new_empty(B, w.shape[1])
        winner = torch.empty(B, w.shape[1], dtype=torch.long, device=x.device)
        for i in range(0, B, chunk):
            z = torch.addmm(b, x[i:i + chunk].reshape(-1, C), w).view(-1, N, w.shape[1])
            torch.max(z, dim=1, out=(values[i:i + chunk], winner[i:i + chunk]))
        ctx.save_for_backward(x, w, winner)
        ctx.chunk = chunk
        return values

    @staticmethod
    def backward(ctx, grad):
        x, w, winner = ctx.saved_tensors
        B, N, C = x.shape
        D = w.shape[1]
        grad = grad.to(x.dtype)
        grad_x = torch.empty_like(x)
        grad_w = torch.zeros(C, D, dtype=torch.float32, device=x.device)
        for i in range(0, B, ctx.chunk):
            g = grad[i:i + ctx.chunk]
            dense = torch.zeros(len(g), N, D, dtype=x.dtype, device=x.device)
            dense = dense.scatter_(1, winner[i:i + ctx.chunk].unsqueeze(1), g.unsqueeze(1)).view(-1, D)
            grad_x[i:i + ctx.chunk] = (dense @ w.t()).view(-1, N, C)
            grad_w += (x[i:i + ctx.chunk].reshape(-1, C).t() @ dense).float()
        return grad_x, grad_w.to(w.dtype), grad.float().sum(0).to(w.dtype), None


def linear_max(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor, chunk: int = 8) -> torch.Tensor:
    """(B, N, C) -> (B, D): ``max_n (x[:, n] @ w + b)``; with gradients through
    :class:`_LinearMaxPool`, without them through ``amax`` (the faster reduction) per chunk."""
    if torch.is_grad_enabled() and (x.requires_grad or w.requires_grad or b.requires_grad):
        return _LinearMaxPool.apply(x, w, b, chunk)
    B, N, C = x.shape
    return torch.cat([torch.addmm(b, x[i:i + chunk].reshape(-1, C), w).view(-1, N, w.shape[1]).amax(dim=1)
                      for i in range(0, B, chunk)])


def folded_forward(weights: FoldedWeights, crops: torch.Tensor) -> torch.Tensor:
    """crops (B, N, C) -> embeddings (B, D): the module's forward with its BatchNorm at the
    running statistics (eval mode, or training with frozen BatchNorm), points as matmul rows,
    in the dtype of ``weights`` (``crops`` must have it too). The T-Net's last ReLU is taken
    after its max-pool: max and ReLU commute."""
    B, N, C = crops.shape
    x = crops
    if weights.transform is not None:
        h = _rows_mlp(x[..., :3].reshape(B * N, 3), weights.transform[:-1]).view(B, N, -1)
        g = torch.relu(linear_max(h, *weights.transform[-1]))
        (w1, b1), (w2, b2) = weights.head
        t = torch.addmm(b2, torch.relu(torch.addmm(b1, g, w1)), w2).view(B, 3, 3)
        t = t + torch.eye(3, device=t.device, dtype=t.dtype)
        xyz = torch.bmm(x[..., :3], t.transpose(1, 2))
        x = torch.cat([xyz, x[..., 3:]], dim=2)
    h = _rows_mlp(x.reshape(B * N, C), weights.layers[:-1]).view(B, N, -1)
    return linear_max(h, *weights.layers[-1])


class FastEmbedding:
    """Inference-only PointNet for every tool that embeds (mining, SOT scoring, tracking with
    appearance, the debugger): the folded matmuls of :func:`folded_forward` on the device and
    in the precision of a :class:`ssda_core.embedding.compute.ComputePlan` (by default what this machine
    does natively and fastest), in chunks of crops so that the widest activations stay in
    cache on a CPU. Same embeddings as the module in eval mode (float32: to rounding; bfloat16:
    cosine > 0.999; a test compares them). Returns float32 on the plan's device."""

    def __init__(self, model: "PointNetEmbedding", compute: ComputePlan | None = None, chunk: int | None = None):
        self.plan = compute if compute is not None else plan()
        self.chunk = chunk or (32 if self.plan.device.type == "cpu" else 4096)
        self.weights = FoldedWeights.of(model.eval()).cast(self.plan.dtype, detach=True, device=self.plan.device)
        self.dim = model.dim

    def __call__(self, crops) -> torch.Tensor:
        x = torch.as_tensor(crops)
        out = []
        with torch.no_grad():
            for i in range(0, len(x), self.chunk):
                chunk = x[i:i + self.chunk].to(self.plan.device, self.plan.dtype, non_blocking=True)
                out.append(folded_forward(self.weights, chunk).float())
        return torch.cat(out) if out else torch.zeros((0, self.dim), device=self.plan.device)

    def normalized(self, crops) -> torch.Tensor:
        return F.normalize(self(crops), dim=1)


def _fold(seq: nn.Sequential) -> list[Layer]:
    """(W^T, b) per Conv1d(1x1) + BatchNorm1d pair, the BatchNorm's running statistics folded in."""
    mods = list(seq)
    out = []
    for i, m in enumerate(mods):
        if isinstance(m, nn.Conv1d):
            bn = mods[i + 1]
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            w = m.weight.squeeze(-1) * scale[:, None]
            b = (m.bias - bn.running_mean) * scale + bn.bias
            out.append((w.t(), b))
    return out
