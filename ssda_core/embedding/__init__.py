"""Learning appearance from tracks: pseudo-labels from the tracker (:mod:`.pseudo_labels`), the
PointNet embedding and its fast paths (:mod:`.model`, on the device and precision of
:mod:`.compute`), CAC-weighted triplet training with hard negatives (:mod:`.train`), single-object
association accuracy (:mod:`.sot`), and the learned association score that brings the embedding
into tracking (:mod:`.association`).
"""

from ssda_core.embedding.association import AssociationModel, crop_embedder, fit_association
from ssda_core.embedding.compute import ComputePlan, plan
from ssda_core.embedding.model import (
           EmbeddingConfig,
           FastEmbedding,
           PointNetEmbedding,
           triplet_loss,
)
from ssda_core.embedding.pseudo_labels import load_pseudo_labels, write_pseudo_labels
from ssda_core.embedding.sot import SotResult, collect_trials, evaluate_sot, score_trials
from ssda_core.embedding.train import TrainConfig, TripletIndex, load_model, train

__all__ = ["AssociationModel", "crop_embedder", "fit_association", "ComputePlan", "plan", "EmbeddingConfig",
           "FastEmbedding", "PointNetEmbedding", "triplet_loss", "load_pseudo_labels", "write_pseudo_labels",
           "SotResult", "collect_trials", "evaluate_sot", "score_trials", "TrainConfig", "TripletIndex", "load_model",
           "train"]
