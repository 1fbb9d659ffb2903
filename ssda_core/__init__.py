"""ssda_core: self-supervised 3D data association, in packages by stage of the pipeline.

Each package imports only those listed before it (and the shared ``errors`` and ``io``):

- ``data``: the one box convention, geometry, and every data source (KITTI, AV2).
- ``tracking``: the Kalman tracker, its confidences (AC, CAC) and its records on disk.
- ``sim``: the built-in world: roads, actors, a LiDAR and a detector model fitted to PointRCNN.
- ``evaluation``: scoring against the truth: KITTI 3D MOT, the judgement of associations, claims.
- ``embedding``: learning appearance from tracks: pseudo-labels, the PointNet, training, SOT
  accuracy, and the learned association score that uses it in tracking.
- ``pipelines``: whole jobs, one function each: track a dataset, the paper's experiment.

It never imports rerun, ``ssda_viz`` or ``apps``.
"""

import importlib


def lazy_exports(package: str, where: dict[str, str]):
    """A package's module ``__getattr__`` that imports a submodule when one of its names is first
    asked for: ``import ssda_core.pipelines.track`` then costs no torch import (about 3 s)."""

    def __getattr__(name: str):
        if name in where:
            return getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__
