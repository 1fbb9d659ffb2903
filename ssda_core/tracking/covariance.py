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
    """Fit P0, Q, R per class over ``sequences`` (sequence objects, or with ``engine`` ray
    :class:`~ssda_core.engine.SequenceSource` items: :func:`~ssda_core.engine.sequence_jobs`).
    Returns the config (other settings from ``base``) and counts of what the fit used; the same
    numbers whatever the engine."""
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
        known = c in base.classes or STAND_IN.get(c) in base.classes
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
        fitted[c] = replace(template, P0=tuple(p0), Q=tuple(q), R=tuple(r))
        counts[c] = {"matched_detections": len(err), "motion_steps": len(acc), "fitted": True}
    return TrackerConfig(fitted), counts


def write_covariances(dataset, source: str, split: str | None, classes, out, engine: Engine = LOCAL) -> dict:
    """``fit-covariance``: :func:`fit_covariances` on ``split`` of ``dataset`` (per-step variances
    at the dataset's frame period), written to the tracker config JSON ``out`` (atomically) with
    where it came from. Returns the per-class counts."""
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
