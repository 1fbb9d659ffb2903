"""The one box convention and every data source.

Boxes are (x, y, z, yaw, l, w, h) in the LiDAR frame, z at the box's centre (:mod:`.boxes`,
:mod:`.geometry`). A dataset opens sequences of :class:`Frame` (:mod:`.base`); KITTI tracking
(:mod:`.datasets`, :mod:`.kitti`), the Argoverse 2 sample (:mod:`.av2`), nuScenes, read
through its official devkit (:mod:`.nuscenes`), and folders of raw sweeps with no labels
(:mod:`.raw`) are the sources; :func:`open_dataset` tells them apart.
"""

from ssda_core.data.av2 import Av2Dataset
from ssda_core.data.base import (
           FRAME_PERIOD_S,
           Dataset,
           Frame,
           Sequence,
           frame_detections,
           resolve_split,
)
from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.data.datasets import (
           READERS,
           DatasetReader,
           KittiSequence,
           KittiTrackingDataset,
           open_dataset,
           register_reader,
)
from ssda_core.data.geometry import box_corners, crop_and_align, iou3d_matrix, point_box_labels
from ssda_core.data.nuscenes import NuScenesDataset
from ssda_core.data.raw import RawSweepsDataset
from ssda_core.data.summary import dataset_summary

__all__ = ["FRAME_PERIOD_S", "Dataset", "DatasetReader", "READERS", "register_reader", "Frame", "Sequence", "frame_detections", "resolve_split", "CLASSES", "Boxes",
           "KittiSequence", "KittiTrackingDataset", "Av2Dataset", "NuScenesDataset", "RawSweepsDataset", "open_dataset", "crop_and_align",
           "iou3d_matrix", "box_corners", "point_box_labels", "dataset_summary"]
