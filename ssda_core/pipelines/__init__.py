"""Whole jobs, one function each: track a dataset into KITTI results (:mod:`.track`), the
paper's experiment on the built-in world (:mod:`.paper`), the demo's pipeline (:mod:`.demo`).
"""

from ssda_core.pipelines.paper import PROFILES, run_paper_experiment
from ssda_core.pipelines.track import track_dataset

__all__ = ["PROFILES", "run_paper_experiment", "track_dataset"]
