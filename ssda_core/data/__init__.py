"""The one box convention and every data source.

Boxes are (x, y, z, yaw, l, w, h) in the LiDAR frame, z at the bottom face (:mod:`.boxes`,
:mod:`.geometry`). A dataset opens sequences of :class:`Frame` (:mod:`.base`); KITTI tracking
(:mod:`.datasets`, :mod:`.kitti`) and the Argoverse 2 sample (:mod:`.av2`) are the sources.
"""

from ssda_core.data.base import FRAME_PERIOD_S, Frame, Sequence, frame_detections, resolve_split
from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.data.datasets import KittiSequence, KittiTrackingDataset, open_dataset
from ssda_core.data.geometry import crop_and_align, iou3d_matrix

__all__ = ["FRAME_PERIOD_S", "Frame", "Sequence", "frame_detections", "resolve_split", "CLASSES", "Boxes",
           "KittiSequence", "KittiTrackingDataset", "open_dataset", "crop_and_align", "iou3d_matrix"]
