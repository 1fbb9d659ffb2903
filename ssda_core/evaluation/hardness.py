"""How hard a dataset's association is: the statistics that decide what confidence weighting
can do, measured the same way on real data (KITTI with a detector's output) and on the
simulator, so that the simulated world can be fitted to the real one.

Per class, over the frames of the given sequences, tracking the detections with the default
tracker:

- **false-positive persistence**: of the track-frames whose track's last detection was a false
  positive (no truth box of its class at 3D IoU >= 0.25), the share with another false positive
  inside the gate in the next frame;
- **truth neighbours**: the distance (m, centres) from each truth object to the nearest other
  truth object of its class in the same frame;
- **occlusion gaps**: frames missing between two appearances of a truth track;

and over all classes, the lengths of the tracker's **false-positive-only tracks** (every one of
their detections a false positive).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ssda_core.evaluation.judgement import assign_to_truth
from ssda_core.tracking.stream import track_frames
from ssda_core.tracking.tracker import TrackerConfig


@dataclass
class AssociationHardness:
    """Raw samples: ``persistent[cls]`` one bool per FP-ended track-frame, ``neighbour_m[cls]``
    one distance per truth box with a same-class neighbour, ``gaps[cls]`` one length per gap,
    ``fp_track_lengths`` one length per false-positive-only track."""

    persistent: dict[str, list[bool]] = field(default_factory=dict)
    neighbour_m: dict[str, list[float]] = field(default_factory=dict)
    gaps: dict[str, list[int]] = field(default_factory=dict)
    fp_track_lengths: list[int] = field(default_factory=list)

    def numbers(self) -> dict:
        """The summary the simulator is fitted to (NaN where there is no sample)."""
        def mean(v):
            return float(np.mean(v)) if len(v) else float("nan")

        lengths = np.asarray(self.fp_track_lengths)
        out: dict = {"fp_tracks": int(len(lengths)), "fp_track_length_mean": mean(lengths),
                     "fp_tracks_longer_than_5": mean(lengths > 5) if len(lengths) else float("nan"), "classes": {}}
        for cls in sorted(set(self.persistent) | set(self.neighbour_m)):
            nn = np.asarray(self.neighbour_m.get(cls, []))
            out["classes"][cls] = {
                "fp_persistence": mean(self.persistent.get(cls, [])),
                "fp_ended_track_frames": len(self.persistent.get(cls, [])),
                "neighbour_median_m": float(np.median(nn)) if len(nn) else float("nan"),
                "neighbour_under_2m": mean(nn < 2.0) if len(nn) else float("nan"),
                "occlusion_gaps": len(self.gaps.get(cls, [])),
            }
        return out


def association_hardness(sequences, source: str, classes: tuple[str, ...],
                         tracker_config: TrackerConfig | None = None) -> AssociationHardness:
    """How hard a detector's associations are (what the simulated detector is fitted to imitate):
    how long false-positive tracks live, how often a track ending in a false positive goes on
    with another, how close truth objects come, how often objects are lost and found again.

    Args:
        sequences: labelled sequences.
        source: their detection source.
        classes: the classes measured.
        tracker_config: the tracker's settings (the shipped defaults when None).

    Returns:
        The raw samples, an :class:`AssociationHardness`; its ``numbers()`` summarise them.

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> seq = SimulatedSequence(SimConfig(frames=10, actors=8))
        >>> numbers = association_hardness([seq], "simulated", ("Car",)).numbers()
        >>> sorted(numbers["classes"]["Car"])
        ['fp_ended_track_frames', 'fp_persistence', 'neighbour_median_m', 'neighbour_under_2m', 'occlusion_gaps']
    """
    out = AssociationHardness()
    for seq in sequences:
        _sequence(seq, source, classes, tracker_config or TrackerConfig.default(), out)
    return out


def _sequence(seq, source: str, classes: tuple[str, ...], config: TrackerConfig, out: AssociationHardness) -> None:
    gates = {c: config.for_class(c).gate for c in classes}
    track_dets: dict[int, list[bool]] = {}  # track id -> is each of its detections a false positive
    last_fp: dict[int, bool] = {}  # track id -> was its last detection a false positive
    seen: dict[tuple[str, int], list[int]] = {}  # truth object -> its frames
    for step in track_frames(seq, source, config, classes):
        f, frame = step.index, step.frame
        fp = assign_to_truth(step.detections, frame.gt) < 0
        for r in step.output.records:
            cls = r.class_name
            cols_fp = fp[r.detection_indices] if len(r.detection_indices) else np.zeros(0, bool)
            for row, tid in enumerate(r.track_ids):
                if last_fp.get(int(tid)):
                    close = (r.mahalanobis[row] < gates[cls]) & cols_fp
                    out.persistent.setdefault(cls, []).append(bool(close.any()))
            for row, col in r.matches:
                tid, j = int(r.track_ids[row]), int(r.detection_indices[col])
                track_dets.setdefault(tid, []).append(bool(fp[j]))
                last_fp[tid] = bool(fp[j])
            for tid, col in zip(r.born, r.born_detections):
                j = int(r.detection_indices[col])
                track_dets.setdefault(int(tid), []).append(bool(fp[j]))
                last_fp[int(tid)] = bool(fp[j])
        if frame.gt is not None and len(frame.gt):
            for cls in classes:
                g = frame.gt.select(frame.gt.class_names == cls)
                for tid in g.track_ids:
                    seen.setdefault((cls, int(tid)), []).append(f)
                if len(g) >= 2:
                    d = np.linalg.norm(g.params[:, None, :2] - g.params[None, :, :2], axis=2)
                    np.fill_diagonal(d, np.inf)
                    out.neighbour_m.setdefault(cls, []).extend(d.min(axis=1).tolist())
    out.fp_track_lengths.extend(len(d) for d in track_dets.values() if all(d))
    for (cls, _), frames in seen.items():
        gaps = np.diff(sorted(frames)) - 1
        out.gaps.setdefault(cls, []).extend(int(g) for g in gaps[gaps > 0])
