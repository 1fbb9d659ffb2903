"""The built-in world: roads with moving and parked actors, a 64-beam LiDAR cast against their
meshes, and a detector whose errors are measured from PointRCNN on KITTI (:mod:`.detector_model`),
written in the KITTI tracking layout (:func:`write_dataset`) or streamed (:class:`SimulatedSequence`;
:class:`SimulatedSequenceSource` names one for a Ray task to simulate where it runs); a world that
keeps only the points near its boxes shows its whole sweeps through :func:`with_whole_sweeps`.
"""

from ssda_core.sim.detector_model import DetectorModel, fit_detector_model
from ssda_core.sim.world import (
           DETECTION_SOURCE,
           SIM_CLASSES,
           SimConfig,
           SimulatedSequence,
           SimulatedSequenceSource,
           split_ids,
           with_whole_sweeps,
           write_dataset,
)

__all__ = ["DetectorModel", "fit_detector_model", "DETECTION_SOURCE", "SIM_CLASSES", "SimConfig", "SimulatedSequence",
           "SimulatedSequenceSource", "split_ids", "with_whole_sweeps", "write_dataset"]
