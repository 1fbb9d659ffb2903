"""Associating boxes over time: the probabilistic Kalman tracker (Chiu et al.; 11-variable
state, Mahalanobis distance, greedy or Hungarian matching under a gate), the association
confidence AC of every match and its product CAC over frames, the covariances fitted from
labels, and the per-frame association records on disk. :func:`track_frames` is the one frame
stream the commands read (:class:`FrameStep` per frame); :func:`track_sequence` the same
tracking of a whole sequence at once, with the frame loop compiled (what results files are
written from).
"""

from ssda_core.tracking.costs import (
    COSTS,
    AssociationCost,
    LearnedAssociation,
    MahalanobisCost,
    cost_by_name,
    register_cost,
)
from ssda_core.tracking.covariance import fit_covariances, write_covariances
from ssda_core.tracking.records import load_records, save_records
from ssda_core.tracking.stream import FrameStep, replay_frames, track_frames, track_sequence
from ssda_core.tracking.tracker import (
    AssociationRecord,
    ClassTrackerConfig,
    FrameOutput,
    SequenceOutput,
    Tracker,
    TrackerConfig,
    association_confidence,
    cumulative_confidence,
    greedy_match,
    resolve_score_thresholds,
)

__all__ = ["COSTS", "AssociationCost", "MahalanobisCost", "cost_by_name", "register_cost", "fit_covariances", "write_covariances", "load_records", "save_records", "FrameStep", "replay_frames", "track_frames", "track_sequence", "AssociationRecord",
           "ClassTrackerConfig", "FrameOutput", "SequenceOutput", "resolve_score_thresholds",
           "LearnedAssociation", "Tracker", "TrackerConfig", "association_confidence", "cumulative_confidence",
           "greedy_match"]
