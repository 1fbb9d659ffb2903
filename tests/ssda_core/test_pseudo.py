import numpy as np
import pytest

from ssda_core.errors import ConfigError
from ssda_core.geometry import crop_and_align
from ssda_core.pseudo import frame_detections, pseudo_label_sequence
from ssda_core.sim import SimConfig, SimulatedSequence
from ssda_core.tracking import Tracker


def test_track_crop_boxes_are_the_trackers_updated_boxes():
    seq = SimulatedSequence(SimConfig(frames=10, actors=12), seed=3)
    by_detection = pseudo_label_sequence(seq, "simulated", "tracker", ("Car",), crop_box="detection")
    by_track = pseudo_label_sequence(seq, "simulated", "tracker", ("Car",))
    for key in ("track", "frame", "ac", "truth", "score"):
        np.testing.assert_array_equal(by_track[key], by_detection[key])
    # The same tracker run by hand: a matched detection's box is its track's updated box, a
    # new track's its detection.
    tracker, detection_boxes, track_boxes = Tracker(None, ("Car",)), [], []
    for f in range(seq.num_frames):
        dets = frame_detections(seq[f], "simulated", ("Car",))
        boxes = dets.params.copy()
        for rec in tracker.step(f, float(seq.timestamps[f]), dets).records:
            for row, col in rec.matches:
                boxes[rec.detection_indices[col]] = rec.updated[row]
        detection_boxes.append(dets.params)
        track_boxes.append(boxes)
    np.testing.assert_allclose(by_detection["boxes"], np.concatenate(detection_boxes))
    np.testing.assert_allclose(by_track["boxes"], np.concatenate(track_boxes))
    moved = np.abs(by_track["boxes"] - by_detection["boxes"]).max(1) > 1e-6
    assert moved.mean() > 0.5
    # Each crop is cut from its stored box.
    for i in np.nonzero(moved)[0][:20]:
        points = seq[int(by_track["frame"][i])].points[:, :3]
        assert by_track["n_raw"][i] == crop_and_align(points, by_track["boxes"][i]).n_raw
    with pytest.raises(ConfigError, match="--crop-box"):
        pseudo_label_sequence(seq, "simulated", "tracker", ("Car",), crop_box="truth")
