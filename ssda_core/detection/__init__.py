"""Detectors that need no labels: :mod:`.geometric` (ground removal, clustering, box fitting and
size priors) for ``ssda-viz detect``."""

from ssda_core.detection.geometric import CLASS_PRIORS, Detection, GeometricConfig, detect_points

__all__ = ["CLASS_PRIORS", "Detection", "GeometricConfig", "detect_points"]
