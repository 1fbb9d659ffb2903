"""What the tracker matches on: an :class:`AssociationCost` per run, chosen by name from a
registry (norfair's ``Distance`` classes and their ``get_distance_by_name``).

A cost sees, per class and frame, the Mahalanobis distances (T, D) of the live tracks'
predictions to the detections, the predictions, the track ids and the detections, and returns
the (T, D) matrix the tracker matches on (lower is better). The Mahalanobis gate applies
whatever the cost says, so a cost can re-rank the pairs inside the gate but never admit one
outside it. :meth:`AssociationCost.prepare` runs once per frame before matching and
:meth:`AssociationCost.update` after it, for costs that keep per-track state (appearance).

To add one: subclass, set ``name``, decorate with :func:`register_cost`; ``cost_by_name`` then
makes it.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar, Protocol

import numpy as np

from ssda_core.data.boxes import Boxes
from ssda_core.errors import ConfigError

COSTS: dict[str, type[AssociationCost]] = {}


def register_cost(cls: type[AssociationCost]) -> type[AssociationCost]:
    """Make an :class:`AssociationCost` subclass choosable by its ``name`` (a class decorator).

    Args:
        cls: the cost class; its ``name`` must be set and new.

    Returns:
        ``cls``.

    Raises:
        ValueError: no name, or a name taken.

    Example:
        >>> @register_cost
        ... class Euclidean(AssociationCost):
        ...     name = "euclidean-doc"
        ...     def cost(self, mahalanobis, predicted, track_ids, detections, columns):
        ...         return np.linalg.norm(predicted[:, None, :2] - detections.params[None, :, :2], axis=-1)
        >>> cost_by_name("euclidean-doc").name
        'euclidean-doc'
        >>> del COSTS["euclidean-doc"]
    """
    if not cls.name or cls.name in COSTS:
        raise ValueError(f"an association cost needs a name of its own, got {cls.name!r}")
    COSTS[cls.name] = cls
    return cls


def cost_by_name(name: str, **kwargs) -> AssociationCost:
    """A registered cost, made by its name.

    Args:
        name: a key of :data:`COSTS`.
        **kwargs: the cost's constructor arguments.

    Returns:
        The :class:`AssociationCost`.

    Raises:
        ConfigError: no cost of that name.

    Example:
        >>> cost_by_name("mahalanobis").name, sorted(COSTS)
        ('mahalanobis', ['learned', 'mahalanobis'])
    """
    if name not in COSTS:
        raise ConfigError(f"no association cost {name!r}; known: {', '.join(sorted(COSTS))}")
    return COSTS[name](**kwargs)


class AssociationCost(ABC):
    """The cost the tracker matches a class's tracks and detections on (see the module doc)."""

    name: ClassVar[str] = ""

    def prepare(self, frame, detections: Boxes) -> None:  # noqa: B027 - optional
        """Once per frame, before matching: ``frame`` the sequence's frame, ``detections`` (N,)
        every detection given to the tracker."""

    @abstractmethod
    def cost(self, mahalanobis: np.ndarray, predicted: np.ndarray, track_ids: np.ndarray, detections: Boxes,
             columns: np.ndarray) -> np.ndarray:
        """(T, D) cost of each live track (``predicted`` (T, 7), ``track_ids`` (T,)) against
        each detection of the class (``detections`` (D,), at ``columns`` (D,) of the frame's
        detections), given their ``mahalanobis`` (T, D) distances."""

    def update(self, output) -> None:  # noqa: B027 - optional
        """After each frame, with the tracker's :class:`~ssda_core.tracking.tracker.FrameOutput`."""


@register_cost
class MahalanobisCost(AssociationCost):
    """The motion cost of Chiu et al.: the Mahalanobis distance itself (the tracker's default)."""

    name = "mahalanobis"

    def cost(self, mahalanobis, predicted, track_ids, detections, columns):
        return mahalanobis


class ScoreModel(Protocol):
    """A probability-of-the-same-object model, as fit-association makes
    (:class:`ssda_core.embedding.association.AssociationModel`)."""

    uses_appearance: bool

    def cost(self, maha: np.ndarray, det_scores: np.ndarray, cosine: np.ndarray | None = None) -> np.ndarray: ...


@register_cost
class LearnedAssociation(AssociationCost):
    """1 - P(same object) of a fitted :class:`ScoreModel` on the Mahalanobis distance, the
    detection score and, for a model that uses appearance, the cosine of each track's last
    detection embedding with each detection's (``embedder(frame, boxes) -> (N, E)``)."""

    name = "learned"

    def __init__(self, model: ScoreModel, embedder=None):
        if model.uses_appearance and embedder is None:
            raise ConfigError("this association model uses appearance: it needs its embedding's checkpoint", also=("checkpoint",))
        self.model = model
        self.embedder = embedder if model.uses_appearance else None
        self.track_emb: dict[int, np.ndarray] = {}
        self.det_emb: np.ndarray | None = None

    def prepare(self, frame, detections: Boxes) -> None:
        self.det_emb = self.embedder(frame, detections) if self.embedder is not None and len(detections) else None

    def cost(self, mahalanobis, predicted, track_ids, detections, columns):
        cos = None
        if self.det_emb is not None:
            dim = self.det_emb.shape[1]
            te = np.stack([self.track_emb.get(int(t), np.zeros(dim)) for t in track_ids]) if len(track_ids) else np.zeros((0, dim))
            cos = te @ self.det_emb[columns].T
        elif self.embedder is not None:  # a frame without detections: an empty (tracks, 0) matrix
            cos = np.zeros((len(track_ids), len(columns)))
        # No threshold on the probability beyond the Mahalanobis gate: on KITTI train, also
        # requiring P > 0.5 broke tracks (Car IDS 4 -> 929).
        return self.model.cost(mahalanobis, detections.scores, cos)

    def update(self, output) -> None:
        if self.det_emb is None:
            return
        for rec in output.records:
            for row, col in rec.matches:
                self.track_emb[int(rec.track_ids[row])] = self.det_emb[rec.detection_indices[col]]
            for tid, col in zip(rec.born, rec.born_detections):
                self.track_emb[int(tid)] = self.det_emb[rec.detection_indices[col]]
