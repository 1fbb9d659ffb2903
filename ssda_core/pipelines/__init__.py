"""Whole jobs, one function each: track a dataset into KITTI results (:mod:`.track`), the
paper's experiment on the built-in world (:mod:`.paper`), the demo's pipeline (:mod:`.demo`).
Names load on first use (importing one job does not import the others' torch).
"""

from ssda_core import lazy_exports

__all__ = ["PROFILES", "run_paper_experiment", "track_dataset"]
__getattr__ = lazy_exports(__name__, {"PROFILES": "paper", "run_paper_experiment": "paper", "track_dataset": "track"})
