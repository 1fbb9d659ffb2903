import numpy as np
import pytest

from ssda_core.data.base import frame_detections
from ssda_core.data.geometry import crop_and_align
from ssda_core.embedding.pseudo_labels import (
    pseudo_label_sequence,
    rts_smooth_track_boxes,
    smooth_track_boxes,
)
from ssda_core.errors import ConfigError
from ssda_core.sim.world import SimConfig, SimulatedSequence
from ssda_core.tracking.tracker import Tracker, TrackerConfig


def test_track_crop_boxes_are_the_trackers_updated_boxes():
    seq = SimulatedSequence(SimConfig(frames=10, actors=12), seed=3)
    by_detection = pseudo_label_sequence(seq, "simulated", "tracker", ("Car",), crop_box="detection")
    by_track = pseudo_label_sequence(seq, "simulated", "tracker", ("Car",), crop_box="track")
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
    # Smoothed: the detections' boxes smoothed along each track, everything else the same.
    smoothed = pseudo_label_sequence(seq, "simulated", "tracker", ("Car",), crop_box="smoothed")
    np.testing.assert_array_equal(smoothed["track"], by_detection["track"])
    np.testing.assert_allclose(smoothed["boxes"], smooth_track_boxes(by_detection["track"], by_detection["frame"], by_detection["boxes"]))
    rts = pseudo_label_sequence(seq, "simulated", "tracker", ("Car",), crop_box="rts")
    np.testing.assert_array_equal(rts["track"], by_detection["track"])
    np.testing.assert_allclose(rts["boxes"], rts_smooth_track_boxes(by_detection["track"], by_detection["frame"], by_detection["class_name"],
                                                                    by_detection["boxes"], seq.timestamps, TrackerConfig.default()))
    # The default: RTS-smoothed boxes for a detector, the boxes themselves for truth boxes.
    np.testing.assert_array_equal(pseudo_label_sequence(seq, "simulated", "tracker", ("Car",))["boxes"], rts["boxes"])
    truth_rows = pseudo_label_sequence(seq, "gt", "tracker", ("Car",))
    np.testing.assert_array_equal(truth_rows["boxes"], pseudo_label_sequence(seq, "gt", "tracker", ("Car",), crop_box="detection")["boxes"])
    with pytest.raises(ConfigError, match="^crop_box"):
        pseudo_label_sequence(seq, "simulated", "tracker", ("Car",), crop_box="truth")


def test_smoothing_fits_lines_takes_median_sizes_and_undoes_flips():
    frames = np.arange(10)
    moving = np.c_[2.0 + 1.5 * frames, -1.0 + 0.2 * frames, np.full(10, -0.8), 0.3 + 0.01 * frames,
                   np.full(10, 4.0), np.full(10, 1.8), np.full(10, 1.5)]
    noisy = moving.copy()
    noisy[3, 4] = 5.0                  # one bad length: the median ignores it
    noisy[[0, 6], 3] += np.pi          # two flipped boxes, the first among them
    still = np.array([[10.0, 5.0, -0.8, -2.0, 4.2, 1.7, 1.4], [10.2, 5.0, -0.8, -2.0, 4.2, 1.7, 1.4]])
    track = np.r_[np.full(10, 7), [9, 9]]
    frame = np.r_[frames, [4, 5]]
    order = np.random.default_rng(0).permutation(12)  # rows in any order
    out = smooth_track_boxes(track[order], frame[order], np.r_[noisy, still][order])
    back = np.empty_like(out)
    back[order] = out
    # A straight line in time is reproduced exactly, with the majority's heading.
    np.testing.assert_allclose(back[:10, :4], moving[:, :4], atol=1e-9)
    np.testing.assert_allclose(back[:10, 4:], moving[:, 4:], atol=1e-9)
    # Two boxes: their mean; the tracks do not mix.
    np.testing.assert_allclose(back[10:, :3], [[10.1, 5.0, -0.8]] * 2)
    np.testing.assert_allclose(back[10:, 3:], still[:, 3:])


def test_rts_smoothing_beats_the_noise_undoes_flips_and_bridges_gaps():
    rng = np.random.default_rng(0)
    config = TrackerConfig.default()
    n = 40
    frames = np.arange(n)
    frames = frames[frames != 17]  # a frame without a detection
    timestamps = 0.1 * np.arange(n)
    truth = np.c_[5.0 + 1.2 * frames, 2.0 - 0.3 * frames, np.full(len(frames), -0.9), np.full(len(frames), -0.24),
                  np.full(len(frames), 4.0), np.full(len(frames), 1.7), np.full(len(frames), 1.5)]
    noisy = truth + rng.normal(0, 1, truth.shape) * np.sqrt(config.for_class("Car").R)
    noisy[[3, 20], 3] += np.pi  # two flipped boxes
    still = np.tile([[20.0, -4.0, -0.8, 1.0, 4.2, 1.8, 1.4]], (5, 1))  # a parked car, no noise
    lone = np.array([[1.0, 1.0, -1.0, 0.0, 4.0, 1.6, 1.5]])  # a one-box track: left alone
    track = np.r_[np.zeros(len(frames), int), np.full(5, 1), [2]]
    frame = np.r_[frames, np.arange(5), [7]]
    names = np.full(len(track), "Car")
    out = rts_smooth_track_boxes(track, frame, names, np.r_[noisy, still, lone], timestamps, config)
    moving = out[: len(frames)]
    err = moving - truth
    err[:, 3] = np.angle(np.exp(1j * err[:, 3]))
    # Flips undone, and the centre and heading closer to the truth than the detections.
    assert np.all(np.abs(err[:, 3]) < np.radians(5))
    raw = noisy[:, :2] - truth[:, :2]
    assert np.sqrt((err[:, :2] ** 2).mean()) < 0.6 * np.sqrt((raw ** 2).mean())
    np.testing.assert_allclose(out[len(frames):len(frames) + 5], still, atol=1e-9)
    np.testing.assert_allclose(out[-1], lone[0])
