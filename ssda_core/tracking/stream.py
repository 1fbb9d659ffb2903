"""The one frame stream: a sequence tracked frame by frame, as every command that tracks reads it.

A consumer iterates :func:`track_frames` and reads each :class:`FrameStep`; it never makes or
steps a tracker itself, so the same sequence, detections and settings give every consumer the
same associations (norfair's shape: one ``update`` per frame, the loop the caller's).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from ssda_core.data.base import Frame, frame_detections, truth_as_detections
from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.tracking.costs import AssociationCost
from ssda_core.tracking.tracker import FrameOutput, SequenceOutput, Tracker, TrackerConfig


@dataclass(frozen=True)
class FrameStep:
    """One frame of a tracking run.

    ``index``: the frame's index in its sequence; ``timestamp``: seconds; ``frame``: the
    sequence's frame (truth boxes, points loaded on demand); ``detections``: the (N,) boxes the
    tracker was given; ``output``: what it made of them (reported tracks, and one
    :class:`~ssda_core.tracking.tracker.AssociationRecord` per class: the tracks before, the
    Mahalanobis matrix, the matches with their AC, births and deaths); ``source``: the
    detection source; ``replayed``: the tracks were read from a results folder
    (:func:`replay_frames`), not tracked, so there are no association records."""

    index: int
    timestamp: float
    frame: Frame
    detections: Boxes
    output: FrameOutput
    source: str
    replayed: bool = False


def track_frames(sequence, source: str, config: TrackerConfig | None = None, classes=CLASSES,
                 min_score: float | None = None, association: AssociationCost | None = None) -> Iterator[FrameStep]:
    """Track ``sequence`` from its first frame with detections ``source`` ("gt": its truth
    boxes, score 1) of ``classes``: one :class:`FrameStep` per frame, in order.

    Args:
        sequence: a :class:`~ssda_core.data.base.Sequence`.
        source: a detection source of the sequence, or "gt".
        config: the tracker's settings (the shipped defaults when None).
        classes: the classes tracked; other detections are not given to the tracker.
        min_score: detections scored below it are dropped before tracking.
        association: the cost to match on (:mod:`ssda_core.tracking.costs`, e.g. a learned
            association score); None: the Mahalanobis distance.

    Returns:
        An iterator of :class:`FrameStep`.

    Example:
        >>> from ssda_core.sim.world import SimConfig, SimulatedSequence
        >>> steps = list(track_frames(SimulatedSequence(SimConfig(frames=3, actors=4)), "simulated"))
        >>> [s.index for s in steps], len(steps[-1].output.records)
        ([0, 1, 2], 3)
    """
    tracker = Tracker(config, classes)
    timestamps = sequence.timestamps
    for f in range(sequence.num_frames):
        frame = sequence[f]
        dets = frame_detections(frame, source, classes)
        if min_score is not None:
            dets = dets.select(dets.scores >= min_score)
        if association is not None:
            association.prepare(frame, dets)
        out = tracker.step(f, float(timestamps[f]), dets, association)
        if association is not None:
            association.update(out)
        yield FrameStep(f, float(timestamps[f]), frame, dets, out, source)


def track_sequence(sequence, source: str, config: TrackerConfig | None = None, classes=CLASSES,
                   min_score: float | None = None, records: bool = False) -> SequenceOutput:
    """The whole of ``sequence`` tracked at once, on the Mahalanobis distance: the tracks
    :func:`track_frames` reports, concatenated, and its records as flat arrays (bit for bit the
    same; :meth:`~ssda_core.tracking.tracker.Tracker.track_sequence` compiles the frame loop).
    What a results file is written from; a consumer that reads frames reads :func:`track_frames`.

    Args:
        sequence, source, config, classes, min_score: as :func:`track_frames`.
        records: also return the association records.

    Returns:
        A :class:`~ssda_core.tracking.tracker.SequenceOutput`.

    Example:
        >>> from ssda_core.sim.world import SimConfig, SimulatedSequence
        >>> seq = SimulatedSequence(SimConfig(frames=3, actors=4))
        >>> stepped = Boxes.concatenate([s.output.tracks for s in track_frames(seq, "simulated")])
        >>> bool(np.array_equal(track_sequence(seq, "simulated").tracks.track_ids, stepped.track_ids))
        True
    """
    tracker = Tracker(config, classes)
    if any(t.config.matching != "greedy" for t in tracker.trackers.values()):  # no compiled loop: the frames stepped
        return collect_sequence(track_frames(sequence, source, config, classes, min_score), records)
    table = detection_table(sequence, source, classes)  # the tracker leaves out other classes itself
    if min_score is not None:
        table = table.select(table.scores >= min_score)
    return tracker.track_sequence(table, sequence.timestamps, records)


def collect_sequence(steps, records: bool = False, on_step=None) -> SequenceOutput:
    """A stream's steps gathered as :func:`track_sequence` returns a sequence (for a stream it
    cannot compile: a learned association cost, Hungarian matching).

    Args:
        steps: the :class:`FrameStep` of one sequence, in order (:func:`track_frames`).
        records: also gather the association records.
        on_step: called after each step (a progress bar).

    Returns:
        A :class:`~ssda_core.tracking.tracker.SequenceOutput`.

    Example:
        >>> from ssda_core.sim.world import SimConfig, SimulatedSequence
        >>> seq = SimulatedSequence(SimConfig(frames=3, actors=4))
        >>> out = collect_sequence(track_frames(seq, "simulated"), records=True)
        >>> bool(np.array_equal(out.tracks.track_ids, track_sequence(seq, "simulated").tracks.track_ids)), len(out.records["frame"])
        (True, 9)
    """
    from ssda_core.tracking.records import record_arrays

    outputs = []
    for step in steps:
        outputs.append(step.output)
        if on_step is not None:
            on_step()
    return SequenceOutput(Boxes.concatenate([o.tracks for o in outputs]),
                          np.concatenate([o.detection_index for o in outputs]) if outputs else np.zeros(0, np.int64),
                          record_arrays([r for o in outputs for r in o.records]) if records else None)


def detection_table(sequence, source: str, classes=CLASSES) -> Boxes:
    """All of a sequence's detections of ``source`` with their frames ("gt": its truth boxes of
    ``classes``, score 1; a detection source's rows of every class): what
    :func:`track_sequence` tracks."""
    return truth_as_detections(sequence.gt, classes) if source == "gt" else sequence.detections(source)


def replay_frames(sequence, source: str, results: Boxes, classes=CLASSES) -> Iterator[FrameStep]:
    """A results folder's tracks as a stream, so that every surface judges any tracker's output as
    it judges ssda's own.

    Args:
        sequence: the sequence the results are of.
        source: the detection source the frames' detections come from ("gt" for truth boxes).
        results: any tracker's boxes with track ids and frames (e.g.
            :func:`ssda_core.evaluation.kitti_mot.results_boxes`).
        classes: the classes kept.

    Returns:
        An iterator of :class:`FrameStep`, one per frame of ``sequence``: its reported tracks
        those of the frame, ``replayed`` True, no association records.

    Example:
        >>> from ssda_core.sim.world import SimConfig, SimulatedSequence
        >>> seq = SimulatedSequence(SimConfig(frames=3, actors=2))
        >>> [len(s.output.tracks) for s in replay_frames(seq, "gt", seq.gt)] == [len(seq[f].gt) for f in range(3)]
        True
    """
    timestamps = sequence.timestamps
    for f in range(sequence.num_frames):
        frame = sequence[f]
        boxes = results.in_frame(f)
        out = FrameOutput(boxes, np.full(len(boxes), -1, np.int64), [])
        yield FrameStep(f, float(timestamps[f]), frame, frame_detections(frame, source, classes), out, source, True)
