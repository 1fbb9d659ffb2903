"""Fit the tracker's per-class covariances from ground truth and detections (Chiu et al. 2020).

- R (7,): variance of detection-minus-truth errors (yaw folded to [-pi/2, pi/2)) of detections
  matched to ground truth (greedy on 3D IoU >= ``min_iou``, per frame).
- Q (11,): variance of the truth's frame-to-frame motion not explained by constant velocity:
  for (x, y, z, yaw) the second difference of the track, for their velocities the change of
  velocity per frame, for (l, w, h) the frame-to-frame size change (floored, see ``FLOOR``).
- P0 (11,): R for the observed part, the variance of the truth's velocity for the rest.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import replace

import numpy as np

from ssda_core.data.base import rows_by_frame
from ssda_core.data.boxes import CLASSES
from ssda_core.data.geometry import fold_angle_half_pi, iou3d_matrix
from ssda_core.engine import LOCAL, Engine, map_sequences, resolve_sequence
from ssda_core.tracking.tracker import STAND_IN, ClassTrackerConfig, TrackerConfig, greedy_match

FLOOR = 1e-4  # variances never below this (sizes of a rigid truth box never change)


def _matched_errors(gt, det, min_iou: float) -> np.ndarray:
    iou = iou3d_matrix(gt.params, det.params)
    rows, cols = greedy_match(-iou, -min_iou + 1e-12)
    err = det.params[cols] - gt.params[rows]
    err[:, 3] = fold_angle_half_pi(err[:, 3])
    return err


def _sequence_statistics(item, source: str, classes, min_iou: float) -> dict[str, tuple[list, list, list]]:
    """One sequence's matched detection errors, truth second differences and truth steps per
    class (in this process or a Ray task)."""
    seq = resolve_sequence(item)
    out = {}
    gt_all, det_all = seq.gt, seq.detections(source)
    for c in classes:
        errors, second_diffs, velocities = [], [], []
        g, d = gt_all.of_class(c), det_all.of_class(c)
        g_rows, d_rows = rows_by_frame(g.frames, seq.num_frames), rows_by_frame(d.frames, seq.num_frames)
        for f in range(seq.num_frames):
            gf, df = g.select(g_rows[f]), d.select(d_rows[f])
            if len(gf) and len(df):
                errors.append(_matched_errors(gf, df, min_iou))
        for tid in np.unique(g.track_ids):
            tr = g.select(g.track_ids == tid)
            o = np.argsort(tr.frames)
            frames, p = tr.frames[o], tr.params[o]
            if len(p) < 3:
                continue
            consecutive = np.diff(frames) == 1
            step = np.diff(p, axis=0)
            step[:, 3] = fold_angle_half_pi(step[:, 3])
            velocities.append(step[consecutive][:, :4])
            both = consecutive[1:] & consecutive[:-1]
            acc = step[1:] - step[:-1]
            second_diffs.append(acc[both])
        out[c] = (errors, second_diffs, velocities)
    return out


def fit_covariances(sequences, source: str, classes=CLASSES, min_iou: float = 0.25, base: TrackerConfig | None = None,
                    dt: float = 0.1, engine: Engine = LOCAL) -> tuple[TrackerConfig, dict]:
    """Fit the Kalman filter's P0, Q and R per class from a detector's boxes against the labels
    (Chiu et al.'s recipe: R from detection errors, Q from second differences of the truth, P0
    from R and the truth's velocities).

    Args:
        sequences: labelled sequence objects, or with a Ray ``engine`` the
            :class:`~ssda_core.engine.SequenceSource` items of :func:`~ssda_core.engine.sequence_jobs`.
        source: the detection source whose errors R measures.
        classes: the classes fitted.
        min_iou: a detection matches a truth box at this 3D IoU or more.
        base: the settings kept (gate, life cycle, matching) and used for a class without data;
            the shipped defaults when None.
        dt: the frame period in seconds (velocities are per second in the state).
        engine: local or Ray; the numbers are the same either way.

    Returns:
        The fitted :class:`~ssda_core.tracking.tracker.TrackerConfig`, and per class the counts it
        rests on (``matched_detections``, ``motion_steps``, ``fitted``).

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> seq = SimulatedSequence(SimConfig(frames=5, actors=5, classes=("Car",)))
        >>> config, counts = fit_covariances([seq], "simulated", classes=("Car",))
        >>> counts["Car"]["fitted"], len(config.classes["Car"].Q)
        (True, 11)
    """
    errors: dict[str, list] = defaultdict(list)
    second_diffs: dict[str, list] = defaultdict(list)
    velocities: dict[str, list] = defaultdict(list)
    for stats in map_sequences(_sequence_statistics, [(item, source, classes, min_iou) for item in sequences], engine):
        for c, (e, a, v) in stats.items():
            errors[c] += e
            second_diffs[c] += a
            velocities[c] += v
    base = base or TrackerConfig.default()
    fitted, counts = {}, {}
    for c in classes:
        known = c in base.classes or STAND_IN.get(c.lower()) in base.classes
        if not errors[c] or not second_diffs[c]:
            if known:  # kept as the base has it (a nuScenes class: its stand-in's settings)
                fitted[c] = base.for_class(c)
            counts[c] = {"matched_detections": 0, "motion_steps": 0, "fitted": False}
            continue
        err = np.concatenate(errors[c])
        acc = np.concatenate(second_diffs[c])
        vel = np.concatenate(velocities[c])
        r = np.maximum(err.var(0), FLOOR)
        q_obs = np.maximum(acc.var(0), FLOOR)
        # Velocities are per second in the state: per-frame differences / dt.
        q = np.r_[q_obs, np.maximum(q_obs[:4] / dt**2, FLOOR)]
        p0 = np.r_[r, np.maximum(vel.var(0) / dt**2, FLOOR)]
        template = base.for_class(c) if known else ClassTrackerConfig(P0=tuple(p0), Q=tuple(q), R=tuple(r))
        # The template's settings (gate, life cycle, matching) are kept; only the covariances are fitted.
        fitted[c] = replace(template, P0=tuple(p0), Q=tuple(q), R=tuple(r), frame_period=float(dt))
        counts[c] = {"matched_detections": len(err), "motion_steps": len(acc), "fitted": True}
    return TrackerConfig(fitted), counts


def write_covariances(dataset, source: str, split: str | None, classes, out, engine: Engine = LOCAL) -> dict:
    """``ssda-viz fit-covariance``: :func:`fit_covariances` on a split of a dataset, at the
    dataset's own frame period, written as a tracker config JSON (atomically) with where it came
    from (dataset, detections, split, frame period, counts).

    Args:
        dataset: a labelled :class:`~ssda_core.data.base.Dataset`.
        source: its detection source.
        split: the split fitted on (train: never the split you evaluate on); None for all.
        classes: the classes fitted.
        out: the JSON file written (never inside the dataset).
        engine: local or Ray.

    Returns:
        The per-class counts of :func:`fit_covariances`.

    Example:
        >>> import json, tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> folder = tempfile.mkdtemp()
        >>> dataset = open_dataset(write_dataset(folder + "/world", 1, SimConfig(frames=4, actors=4)))
        >>> counts = write_covariances(dataset, "simulated", None, ("Car",), folder + "/car.json")
        >>> saved = json.load(open(folder + "/car.json"))
        >>> saved["source"]["frame_period_s"], sorted(saved["classes"])
        (0.1, ['Car'])
    """
    import json

    from ssda_core.data.base import frame_period
    from ssda_core.engine import sequence_jobs
    from ssda_core.io import check_output_file, write_text_atomic

    check_output_file(out, [dataset.root])
    dt = frame_period(dataset.sequences(split))
    config, counts = fit_covariances(sequence_jobs(dataset, split, engine), source, classes, dt=dt, engine=engine)
    payload = {"source": {"dataset": str(dataset.root), "detections": source, "split": split, "frame_period_s": dt,
                          "counts": counts}, "classes": config.to_json()}
    write_text_atomic(out, json.dumps(payload, indent=1) + "\n")
    return counts
