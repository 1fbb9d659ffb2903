import numpy as np

from ssda_core.data.base import Frame
from ssda_core.data.boxes import Boxes
from ssda_core.evaluation.hardness import association_hardness


class _Scripted:
    """A sequence built from per-frame box lists: truth (id, x, y) and detections (x, y)."""

    def __init__(self, truth: list[list[tuple[int, float, float]]], dets: list[list[tuple[float, float]]]):
        self.name, self.num_frames = "0000", len(truth)
        self.truth, self.dets = truth, dets

    @property
    def timestamps(self):
        return np.arange(self.num_frames) * 0.1

    def __getitem__(self, f):
        def car(xy):
            return np.array([[x, y, 0.0, 0.0, 4.0, 1.8, 1.5] for x, y in xy]).reshape(-1, 7)

        gt = Boxes(car([(x, y) for _, x, y in self.truth[f]]), np.array(["Car"] * len(self.truth[f])),
                   track_ids=np.array([i for i, _, _ in self.truth[f]], np.int64), frames=np.full(len(self.truth[f]), f))
        det = Boxes(car(self.dets[f]), np.array(["Car"] * len(self.dets[f])), scores=np.full(len(self.dets[f]), 5.0),
                    frames=np.full(len(self.dets[f]), f))
        return Frame(f, f * 0.1, lambda: None, gt, {"d": det})


def test_known_answer():
    # Two truth cars 1.5 m apart, both detected in all 6 frames; a false positive at (30, 10)
    # for frames 0-2 (one thing: it persists), then one far away at (5, -20) in frame 4 only.
    truth = [[(1, 10.0, 0.0), (2, 10.0, 1.5)] if f != 3 else [(1, 10.0, 0.0)] for f in range(6)]
    dets = [[(10.0, 0.0), (10.0, 1.5)] + ([(30.0, 10.0)] if f <= 2 else []) + ([(5.0, -20.0)] if f == 4 else [])
            for f in range(6)]
    h = association_hardness([_Scripted(truth, dets)], "d", ("Car",))
    n = h.numbers()
    # The persistent one is one track of 3 detections; the lone one, one of 1.
    assert sorted(h.fp_track_lengths) == [1, 3]
    assert n["fp_track_length_mean"] == 2.0 and n["fp_tracks_longer_than_5"] == 0.0
    # FP-ended track-frames: frames 1 and 2 find the next false positive in the gate, 3 does not
    # (nothing there), and the lone one's track sees nothing after frame 4 either.
    car = n["classes"]["Car"]
    assert h.persistent["Car"][:2] == [True, True] and not any(h.persistent["Car"][2:])
    assert car["neighbour_median_m"] == 1.5 and car["neighbour_under_2m"] == 1.0
    # Truth 2 is missing from frame 3 only: one gap of one frame.
    assert h.gaps["Car"] == [1] and car["occlusion_gaps"] == 1
