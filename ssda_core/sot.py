"""Single-object association accuracy (the paper's evaluation).

For each ground-truth track, its first-frame box is the anchor; in each later frame where it
appears together with at least one other box of its class, every truth box of the class is a
candidate and the one whose embedding is most similar (cosine) to the anchor's is chosen.
Accuracy = correct choices / choices. ``noise`` perturbs the candidate boxes first: centre and
size by uniform +-10 % of the box size, yaw by uniform +-5 degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .boxes import CLASSES, Boxes
from .errors import ConfigError, MissingDataError
from .geometry import crop_and_align


@dataclass(frozen=True)
class SotResult:
    accuracy: float  # percent
    choices: int
    mean_candidates: float

    def to_json(self) -> dict:
        return {"accuracy": self.accuracy, "choices": self.choices, "mean_candidates": self.mean_candidates}


def perturb(boxes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    b = np.array(boxes, dtype=np.float64, copy=True)
    size = b[:, 4:7]
    b[:, 0:3] += rng.uniform(-0.1, 0.1, (len(b), 3)) * size
    b[:, 4:7] = size * (1 + rng.uniform(-0.1, 0.1, (len(b), 3)))
    b[:, 3] += np.deg2rad(rng.uniform(-5, 5, len(b)))
    return b


def _crops(points, boxes, rng, n_points=150):
    return np.stack([crop_and_align(points[:, :3], b, n_points=n_points, rng=rng).points for b in boxes]) if len(boxes) else np.zeros((0, n_points, 3), np.float32)


def evaluate_sot(sequences, scorer: str | torch.nn.Module, classes=CLASSES, noise: bool = False, seed: int = 0,
                 frames: tuple[int, int] | None = None, on_sequence=None) -> SotResult:
    """``scorer``: a model, or "random-choice" (a uniformly random candidate)."""
    rng = np.random.default_rng(seed)
    correct = choices = 0
    n_candidates = 0
    model = scorer if isinstance(scorer, torch.nn.Module) else None
    if model is None and scorer != "random-choice":
        raise ConfigError(f"unknown SOT scorer {scorer!r}")
    if model is not None:
        model.eval()
    for seq in sequences:
        if not seq.has_points:
            raise MissingDataError(f"sequence {seq.name}", "no point clouds (SOT accuracy needs crops)")
        gt_all = seq.gt
        if gt_all is None:
            raise MissingDataError(f"sequence {seq.name}", "no ground truth")
        start, stop = frames if frames is not None else (0, seq.num_frames)
        anchors: dict[int, torch.Tensor | None] = {}
        for f in range(start, stop):
            frame = seq[f]
            gt = frame.gt.select(np.isin(frame.gt.class_names, classes))
            if len(gt) == 0:
                continue
            points = frame.points
            new = [k for k in range(len(gt)) if int(gt.track_ids[k]) not in anchors]
            if new:
                emb = _embed(model, _crops(points, gt.params[new], rng))
                for j, k in enumerate(new):
                    anchors[int(gt.track_ids[k])] = emb[j] if emb is not None else None
            for c in classes:
                sel = np.nonzero(gt.class_names == c)[0]
                if len(sel) < 2:
                    continue
                boxes = gt.params[sel]
                if noise:
                    boxes = perturb(boxes, rng)
                ids = gt.track_ids[sel]
                targets = [k for k in range(len(sel)) if int(ids[k]) not in new_ids(gt, new)]
                if not targets:
                    continue
                cand = _embed(model, _crops(points, boxes, rng))
                for k in targets:
                    if model is None:
                        pick = int(rng.integers(len(sel)))
                    else:
                        pick = int(torch.argmax(cand @ anchors[int(ids[k])]))
                    correct += int(pick == k)
                    choices += 1
                    n_candidates += len(sel)
        if on_sequence is not None:
            on_sequence()
    if choices == 0:
        raise ConfigError("no usable track: no frame has a tracked object beside another of its class")
    return SotResult(100.0 * correct / choices, choices, n_candidates / choices)


def new_ids(gt: Boxes, new: list[int]) -> set[int]:
    return {int(gt.track_ids[k]) for k in new}


def _embed(model, crops):
    if model is None:
        return None
    with torch.no_grad():
        return torch.nn.functional.normalize(model(torch.from_numpy(np.asarray(crops, np.float32))), dim=1)
