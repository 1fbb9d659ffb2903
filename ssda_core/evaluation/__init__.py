"""Scoring against the truth: the KITTI 3D MOT evaluation (AB3DMOT's protocol, :mod:`.kitti_mot`),
the judgement of every association as correct or not (:mod:`.judgement`), and effects with
intervals and verdicts for the paper's claims (:mod:`.claims`), and how hard a dataset's
association is (:mod:`.hardness`: the statistics the simulator is fitted to).
"""

from ssda_core.evaluation.claims import Claim, claim, paired_bootstrap, signed, verdict
from ssda_core.evaluation.hardness import AssociationHardness, association_hardness
from ssda_core.evaluation.judgement import (
    Judged,
    assign_to_truth,
    auroc,
    judge_sequence,
    judge_sequences,
    report_numbers,
)
from ssda_core.evaluation.kitti_mot import (
    EvalConfig,
    evaluate_class,
    evaluate_results,
    track_mean_score,
)

__all__ = ["Claim", "claim", "paired_bootstrap", "signed", "verdict", "AssociationHardness", "association_hardness", "Judged", "assign_to_truth", "auroc",
           "judge_sequence", "judge_sequences", "report_numbers", "EvalConfig", "evaluate_class", "evaluate_results",
           "track_mean_score"]
