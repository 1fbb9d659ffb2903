"""Scoring against the truth: the KITTI 3D MOT evaluation (AB3DMOT's protocol, :mod:`.kitti_mot`),
the judgement of every association as correct or not (:mod:`.judgement`), and effects with
intervals and verdicts for the paper's claims (:mod:`.claims`), how hard a dataset's
association is (:mod:`.hardness`: the statistics the simulator is fitted to), and one score
filter applied to every tracker's output before it is compared (:mod:`.postprocess`), and a
detector's recall and precision by class and range (:mod:`.detection`).
"""

from ssda_core import lazy_exports

_WHERE = {
    "Claim": "claims",
    "claim": "claims",
    "judge": "claims",
    "Interval": "claims",
    "paired_bootstrap": "claims",
    "paired_interval": "claims",
    "resampled_interval": "claims",
    "VERDICTS": "claims",
    "signed": "claims",
    "verdict_of": "claims",
    "DetectionCounts": "detection",
    "detection_quality": "detection",
    "AssociationHardness": "hardness",
    "association_hardness": "hardness",
    "COUNTED": "judgement",
    "ERROR_KINDS": "judgement",
    "FrameJudge": "judgement",
    "FrameJudgement": "judgement",
    "KINDS": "judgement",
    "KIND_NAMES": "judgement",
    "MISSED": "judgement",
    "describe_counts": "judgement",
    "Judged": "judgement",
    "assign_to_truth": "judgement",
    "auroc": "judgement",
    "judge_sequence": "judgement",
    "judge_sequences": "judgement",
    "report_numbers": "judgement",
    "HOTA_METRICS": "hota",
    "EvalConfig": "kitti_mot",
    "ErrorCurve": "kitti_mot",
    "PooledCurves": "kitti_mot",
    "result_curves": "kitti_mot",
    "results_boxes": "kitti_mot",
    "evaluate_class": "kitti_mot",
    "evaluate_results": "kitti_mot",
    "track_mean_score": "kitti_mot",
    "SCORE_FILTERS": "postprocess",
    "filter_results": "postprocess",
}
__all__ = list(_WHERE)
__getattr__ = lazy_exports(__name__, _WHERE)
