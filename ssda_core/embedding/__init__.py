"""Learning appearance from tracks: pseudo-labels from the tracker (:mod:`.pseudo_labels`), the
PointNet embedding and its fast paths (:mod:`.model`, on the device and precision of
:mod:`.compute`), CAC-weighted triplet training with hard negatives (:mod:`.train`), single-object
association accuracy (:mod:`.sot`), and the learned association score that brings the embedding
into tracking (:mod:`.association`).
"""

from ssda_core import lazy_exports

_WHERE = {
    "AssociationModel": "association",
    "crop_embedder": "association",
    "fit_association": "association",
    "save_model": "association",
    "ComputePlan": "compute",
    "plan": "compute",
    "EmbeddingConfig": "model",
    "FastEmbedding": "model",
    "PointNetEmbedding": "model",
    "triplet_loss": "model",
    "load_pseudo_labels": "pseudo_labels",
    "write_pseudo_labels": "pseudo_labels",
    "SotResult": "sot",
    "collect_trials": "sot",
    "evaluate_sot": "sot",
    "score_trials": "sot",
    "scorer_from": "sot",
    "TrainConfig": "train",
    "TripletIndex": "train",
    "load_model": "train",
}
__all__ = list(_WHERE)  # train() itself: ssda_core.embedding.train.train (the name is its module's)
__getattr__ = lazy_exports(__name__, _WHERE)
