"""The paper's learned association score: a logistic regression over
(m, a, d, log m, log a, log d) -- Mahalanobis distance, embedding cosine, detection score --
that replaces the Mahalanobis distance in the greedy matching (the gate stays).

Maps into (0, 1] before the logs: the detection score through a sigmoid (PointRCNN's raw
confidences range from about -1 to 16), the cosine as (1 + cos) / 2. Without an embedding the
model uses (m, d, log m, log d). Fitted on labelled pairs: every track x detection pair under
the gate of a tracking run, positive when the detection belongs to the truth object of the
track's previous detection.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.errors import ConfigError, DataFormatError
from ssda_core.evaluation.judgement import assign_to_truth
from ssda_core.io import read_json, write_text_atomic
from ssda_core.tracking.stream import track_frames
from ssda_core.tracking.tracker import TrackerConfig

EPS = 1e-6


def score_to_unit(scores: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(scores, dtype=np.float64)))


def features(maha: np.ndarray, det_scores: np.ndarray, cosine: np.ndarray | None) -> np.ndarray:
    """(T, D) pair features: (m, [a,] d, log m, [log a,] log d) -> (T, D, 4 or 6)."""
    m = np.asarray(maha, dtype=np.float64)
    d = np.broadcast_to(score_to_unit(det_scores)[None, :], m.shape)
    cols = [m, d, np.log(m + EPS), np.log(d + EPS)]
    if cosine is not None:
        a = (1.0 + np.asarray(cosine, dtype=np.float64)) / 2.0
        cols = [m, a, d, np.log(m + EPS), np.log(a + EPS), np.log(d + EPS)]
    return np.stack(cols, -1)


@dataclass(frozen=True)
class AssociationModel:
    """The logistic association score :func:`fit_association` fits: feature ``names``, their
    standardisation (``mean``, ``std``), ``weights``, ``bias``, and whether it uses the
    embeddings' cosine (``uses_appearance``).
    """
    names: tuple[str, ...]
    mean: np.ndarray
    std: np.ndarray
    weights: np.ndarray
    bias: float
    uses_appearance: bool

    def probability(self, x: np.ndarray) -> np.ndarray:
        z = ((x - self.mean) / self.std) @ self.weights + self.bias
        return 1.0 / (1.0 + np.exp(-z))

    def cost(self, maha, det_scores, cosine=None) -> np.ndarray:
        """1 - P(same object): what the greedy matching takes in ascending order."""
        return 1.0 - self.probability(features(maha, det_scores, cosine if self.uses_appearance else None))

    def to_json(self) -> dict:
        return {"names": list(self.names), "mean": self.mean.tolist(), "std": self.std.tolist(),
                "weights": self.weights.tolist(), "bias": self.bias, "uses_appearance": self.uses_appearance}

    @staticmethod
    def load(path: str | Path) -> "AssociationModel":
        data = read_json(path, "association model not found")
        try:
            return AssociationModel(tuple(data["names"]), np.array(data["mean"]), np.array(data["std"]),
                                    np.array(data["weights"]), float(data["bias"]), bool(data["uses_appearance"]))
        except (KeyError, TypeError, ValueError):
            raise DataFormatError(path, "not an association model (run ssda-viz fit-association)") from None


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(mean, std, weights, bias) of an L2-regularised logistic regression on standardised x."""
    mean, std = x.mean(0), x.std(0) + 1e-9
    xs = (x - mean) / std
    n, k = xs.shape

    def loss(theta):
        w, b = theta[:k], theta[k]
        z = xs @ w + b
        nll = np.mean(np.logaddexp(0, z) - y * z) + l2 * (w @ w)
        p = 1 / (1 + np.exp(-z))
        g = np.r_[xs.T @ (p - y) / n + 2 * l2 * w, np.mean(p - y)]
        return nll, g

    res = minimize(loss, np.zeros(k + 1), jac=True, method="L-BFGS-B")
    return mean, std, res.x[:k], float(res.x[k])


def collect_pairs(sequences, source: str, config: TrackerConfig | None = None, classes=CLASSES, embedder=None):
    """Labelled (features, same-object) pairs under the gate from tracking runs with the
    Mahalanobis score. ``embedder(frame, boxes) -> (n, D) normalised embeddings`` adds the
    appearance cosine."""
    xs, ys = [], []
    config = config or TrackerConfig.default()
    for seq in sequences:
        track_truth: dict[int, int] = {}
        track_emb: dict[int, np.ndarray] = {}
        for step in track_frames(seq, source, config, classes):
            frame, dets = step.frame, step.detections
            truth = assign_to_truth(dets, frame.gt) if source != "gt" else dets.track_ids
            emb = embedder(frame, dets) if embedder is not None and len(dets) else None
            for rec in step.output.records:
                T, D = rec.mahalanobis.shape
                gate = config.for_class(rec.class_name).gate
                if T and D:
                    cos = None
                    if emb is not None:
                        te = np.stack([track_emb.get(int(t), np.zeros(emb.shape[1])) for t in rec.track_ids])
                        cos = te @ emb[rec.detection_indices].T
                    feat = features(rec.mahalanobis, dets.scores[rec.detection_indices], cos)
                    tt = np.array([track_truth.get(int(t), -1) for t in rec.track_ids])
                    dt = truth[rec.detection_indices]
                    label = (tt[:, None] == dt[None, :]) & (tt[:, None] >= 0)
                    under = rec.mahalanobis < gate
                    xs.append(feat[under])
                    ys.append(label[under])
                for (row, col) in rec.matches:
                    j = rec.detection_indices[col]
                    track_truth[int(rec.track_ids[row])] = int(truth[j])
                    if emb is not None:
                        track_emb[int(rec.track_ids[row])] = emb[j]
                for tid, col in zip(rec.born, rec.born_detections):
                    j = rec.detection_indices[col]
                    track_truth[int(tid)] = int(truth[j])
                    if emb is not None:
                        track_emb[int(tid)] = emb[j]
    if not xs:
        raise ConfigError("no labelled pairs under the gate in this split")
    return np.concatenate(xs), np.concatenate(ys).astype(np.float64)


def fit_association(sequences, source: str, config=None, classes=CLASSES, embedder=None) -> tuple[AssociationModel, dict]:
    """Fit the logistic association score (the paper's use of the embedding in tracking): the
    probability that a track and a detection are the same object, from their Mahalanobis
    distance, the detection's score and, with an ``embedder``, the cosine of their embeddings.

    Pairs are every (live track, detection) of the tracker's frames, labelled by whether both
    are the same truth object.

    Args:
        sequences: labelled sequences (the fit's split: train).
        source: the detection source tracked.
        config: the tracker's settings (the shipped defaults when None).
        classes: the classes whose pairs are fitted.
        embedder: ``embedder(frame, boxes) -> (N, E)`` normalised embeddings
            (:func:`crop_embedder`); None fits on motion and score alone.

    Returns:
        The :class:`AssociationModel`, and what it was fitted on (``pairs``, ``positive``,
        ``train_accuracy``).

    Raises:
        ConfigError: the pairs are all of one kind.

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> seq = SimulatedSequence(SimConfig(frames=8, actors=6, classes=("Car",)))
        >>> model, info = fit_association([seq], "simulated", classes=("Car",))
        >>> model.names, model.uses_appearance, info["positive"] > 0
        (('m', 'd', 'log m', 'log d'), False, True)
    """
    x, y = collect_pairs(sequences, source, config, classes, embedder)
    if y.min() == y.max():
        raise ConfigError("the labelled pairs are all of one kind; a logistic regression needs both")
    mean, std, w, b = fit_logistic(x, y)
    names = ("m", "a", "d", "log m", "log a", "log d") if embedder is not None else ("m", "d", "log m", "log d")
    model = AssociationModel(names, mean, std, w, b, embedder is not None)
    acc = float(((model.probability(x) > 0.5) == (y > 0.5)).mean())
    return model, {"pairs": int(len(y)), "positive": int(y.sum()), "train_accuracy": acc}


def save_model(path: str | Path, model: AssociationModel, info: dict) -> None:
    """Write a fitted association model as JSON (atomically), with what it was fitted on; what
    ``track --association`` reads.

    Args:
        path: the JSON file.
        model: the fitted model.
        info: what :func:`fit_association` returned beside it (and anything else worth keeping).

    Example:
        >>> import json, tempfile
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> model, info = fit_association([SimulatedSequence(SimConfig(frames=8, actors=6))], "simulated")
        >>> path = tempfile.mkdtemp() + "/association.json"
        >>> save_model(path, model, info)
        >>> sorted(json.load(open(path))["fit"])
        ['pairs', 'positive', 'train_accuracy']
    """
    write_text_atomic(path, json.dumps({**model.to_json(), "fit": info}, indent=1) + "\n")


def crop_embedder(model, n_points: int = 150, compute=None):
    """An embedder for :func:`fit_association` and tracking with appearance: the normalised
    embeddings of boxes' aligned crops.

    Args:
        model: a :class:`~ssda_core.embedding.model.PointNetEmbedding`.
        n_points: points per crop.
        compute: a :class:`~ssda_core.embedding.compute.ComputePlan` (default what this
            machine does natively).

    Returns:
        ``embed(frame, boxes) -> (N, E)`` float64 unit vectors, through
        :class:`~ssda_core.embedding.model.FastEmbedding`.

    Example:
        >>> import torch
        >>> from ssda_core.embedding import PointNetEmbedding, plan
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> frame = SimulatedSequence(SimConfig(frames=1, actors=3))[0]
        >>> _ = torch.manual_seed(0)
        >>> embed = crop_embedder(PointNetEmbedding().eval(), compute=plan("cpu", "fp32"))
        >>> e = embed(frame, frame.gt)
        >>> e.shape == (len(frame.gt), 1024), bool(np.allclose(np.linalg.norm(e, axis=1), 1))
        (True, True)
    """
    from ssda_core.data.geometry import crop_and_align
    from ssda_core.embedding.model import FastEmbedding

    fast = FastEmbedding(model, compute)

    def embed(frame, boxes: Boxes) -> np.ndarray:
        points = frame.points
        rng = np.random.default_rng(0)
        crops = np.stack([crop_and_align(points[:, :3], b, n_points=n_points, rng=rng).points for b in boxes.params])
        return fast.normalized(crops.astype(np.float32)).cpu().numpy().astype(np.float64)

    return embed
