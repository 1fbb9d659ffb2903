"""Whole jobs, one function each, one module per command: simulate (:mod:`.simulate`), track a
dataset into KITTI or nuScenes results (:mod:`.track`), train the embedding (:mod:`.train`),
score tracking results (:mod:`.evaluate`), detect objects without labels (:mod:`.detect`), the
paper's experiment on the built-in world (:mod:`.paper`), the uncertainty ablation by detector
(:mod:`.uncertainty`), the published tables (:mod:`.published`), the demo's pipeline (:mod:`.demo`).
Names load on first use (importing one job does not import the others' torch).
"""

from ssda_core import lazy_exports

_WHERE = {
    "detect_dataset": "detect",
    "sweeps_to_detect": "detect",
    "DemoConfig": "demo",
    "Progress": "demo",
    "Stage": "demo",
    "effect_words": "demo",
    "no_progress": "demo",
    "run_demo_pipeline": "demo",
    "evaluate_tracking": "evaluate",
    "PROFILES": "paper",
    "run_paper_experiment": "paper",
    "run_uncertainty_experiment": "uncertainty",
    "provenance": "published",
    "publish_tables": "published",
    "all_runs_table": "published",
    "stale_results": "published",
    "score_thresholds": "track",
    "simulate_dataset": "simulate",
    "threshold_note": "track",
    "track_dataset": "track",
    "train_embedding": "train",
}
__all__ = list(_WHERE)
__getattr__ = lazy_exports(__name__, _WHERE)
