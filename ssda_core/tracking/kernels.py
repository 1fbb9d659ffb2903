"""Compiled (numba) inner loops of the tracker: one call per phase of a class's frame instead
of dozens of small numpy operations. With a few tracks and detections a frame, numpy's
per-call overhead, not arithmetic, was the cost.

State layout: the (T, 30) array of :class:`ssda_core.tracking.tracker._Tracks` (columns 0-10 the
state, 11-17 the observed variances, 18-21 the position-velocity covariances, 22-25 the
velocity variances, 26 id, 27 hits, 28 frames since the last update, 29 score). The equations
are those of the numpy version they replace, term by term (filterpy's predict and Joseph-form
update on the block-diagonal covariance); the tests compare them with filterpy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_TWO_PI = 2.0 * math.pi
_HALF_PI = math.pi / 2.0
ID, HITS, AGE, SCORE, WIDTH = 26, 27, 28, 29, 30


@njit(cache=True, inline="always")
def _wrap(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


@njit(cache=True, inline="always")
def _fold_half_pi(diff: float) -> float:
    """``(diff + pi/2) % pi - pi/2`` bit for bit, without the floating modulo where the sum lies
    in [-pi, 2 pi): there Python's ``%`` is the sum itself, the sum less pi (exact, Sterbenz) or
    the sum plus pi (the one rounding Python's ``%`` does too)."""
    t = diff + _HALF_PI
    if 0.0 <= t < math.pi:
        return t - _HALF_PI
    if math.pi <= t < _TWO_PI:
        return (t - math.pi) - _HALF_PI
    if -math.pi <= t < 0.0:
        return (t + math.pi) - _HALF_PI
    return t % math.pi - _HALF_PI


@njit(cache=True)
def predict_and_distances(d, dt, q_obs, q_vel, r_diag, z):
    """Predict every track in place (x = F x, P = F P F^T + Q), then the Mahalanobis matrix to
    the detections z (D, 7), the yaw difference folded into [-pi/2, pi/2).

    Returns predicted (T, 7), inv_var (T, 7) the reciprocals of diag(S) = diag(H P H^T + R)
    (S is diagonal: see ``_Tracks``), mahalanobis (T, D)."""
    n_t, n_d = d.shape[0], z.shape[0]
    predicted = np.empty((n_t, 7))
    inv_var = np.empty((n_t, 7))
    maha = np.empty((n_t, n_d))
    for t in range(n_t):
        for k in range(4):
            d[t, k] += dt * d[t, 7 + k]
            a, b, v = d[t, 11 + k], d[t, 18 + k], d[t, 22 + k]
            d[t, 11 + k] = a + (2.0 * dt * b + dt * dt * v)
            d[t, 18 + k] = b + dt * v
            d[t, 22 + k] = v + q_vel[k]
        for k in range(7):
            d[t, 11 + k] += q_obs[k]
        d[t, 3] = _wrap(d[t, 3])
        for k in range(7):
            predicted[t, k] = d[t, k]
            inv_var[t, k] = 1.0 / (d[t, 11 + k] + r_diag[k])
        for j in range(n_d):
            s = 0.0
            for k in range(7):
                diff = z[j, k] - predicted[t, k]
                if k == 3:
                    diff = _fold_half_pi(diff)
                s += diff * diff * inv_var[t, k]
            maha[t, j] = math.sqrt(s)
    return predicted, inv_var, maha


@njit(cache=True)
def greedy_match(cost, gate):
    """Pairs in ascending cost (ties in row-major order), each row and column once, cost < gate."""
    n_rows, n_cols = cost.shape
    flat = cost.ravel()
    # Only pairs under the gate are sorted (few of the T x D): a stable sort of them is the
    # full stable sort's order restricted to them (NaN never passes).
    candidates = np.nonzero(flat < gate)[0]
    order = candidates[np.argsort(flat[candidates], kind="mergesort")]
    n_max = min(n_rows, n_cols)
    rows = np.empty(n_max, np.int64)
    cols = np.empty(n_max, np.int64)
    row_used = np.zeros(n_rows, np.bool_)
    col_used = np.zeros(n_cols, np.bool_)
    n = 0
    for idx in order:
        if n == n_max:
            break
        r, c = idx // n_cols, idx % n_cols
        if row_used[r] or col_used[c]:
            continue
        row_used[r] = col_used[c] = True
        rows[n], cols[n] = r, c
        n += 1
    return rows[:n].copy(), cols[:n].copy()


@njit(cache=True)
def association_confidence(m, rows, cols, eps):
    """AC of each match (rows[k], cols[k]) of the (T, D) matrix m; a row or column without a
    competitor counts as an infinite ratio (AC = 1)."""
    n_t, n_d = m.shape
    out = np.empty(len(rows))
    for k in range(len(rows)):
        i, j = rows[k], cols[k]
        competitor = np.inf
        for jj in range(n_d):
            if jj != j and m[i, jj] < competitor:
                competitor = m[i, jj]
        for ii in range(n_t):
            if ii != i and m[ii, j] < competitor:
                competitor = m[ii, j]
        out[k] = 1.0 - math.exp(-(competitor / (m[i, j] + eps)))
    return out


@njit(cache=True)
def update_birth_report(d, rows, cols, z, det_scores, inv_var, r_diag, cov0, next_id,
                        frame_count, min_hits, max_age, report_coasting, confirm_score):
    """The rest of a class's frame after matching, on the predicted state d (T, 30):

    update the matched tracks (yaw flipped by pi first when the detection points back; gains
    K = P H^T S^-1 per block; Joseph form (I - K H) P (I - K H)^T + K R K^T), age every track,
    start a track from each unmatched detection, report the confirmed tracks matched this frame
    (and coasting ones with ``report_coasting``), drop the tracks too long unmatched. Confirmed:
    ``min_hits`` matches, or the first ``min_hits`` frames, or this frame's detection scoring at
    least ``confirm_score``.

    Returns (state after deaths, updated boxes (T, 7), born ids, their detection columns,
    reported ids, their detection columns (-1 coasting), reported boxes (R, 7), their scores).
    """
    n_t, n_d = d.shape[0], z.shape[0]
    y = np.empty(7)
    k_obs = np.empty(7)
    for m in range(len(rows)):
        t, j = rows[m], cols[m]
        if abs(_wrap(z[j, 3] - d[t, 3])) > _HALF_PI:
            d[t, 3] = _wrap(d[t, 3] + math.pi)
        for k in range(7):
            y[k] = z[j, k] - d[t, k]
            k_obs[k] = d[t, 11 + k] * inv_var[t, k]
        y[3] = _wrap(y[3])
        for k in range(4):
            a, b, v = d[t, 11 + k], d[t, 18 + k], d[t, 22 + k]
            kp = k_obs[k]
            k_vel = b * inv_var[t, k]
            rp = r_diag[k]
            d[t, 18 + k] = (1.0 - kp) * (b - k_vel * a) + rp * kp * k_vel
            d[t, 22 + k] = k_vel**2 * a - 2.0 * k_vel * b + v + rp * k_vel**2
            d[t, 7 + k] += k_vel * y[k]
        for k in range(7):
            a = d[t, 11 + k]
            d[t, 11 + k] = (1.0 - k_obs[k]) ** 2 * a + r_diag[k] * k_obs[k] ** 2
            d[t, k] += k_obs[k] * y[k]
        d[t, 3] = _wrap(d[t, 3])
        d[t, HITS] += 1.0
        d[t, AGE] = -1.0  # becomes 0 below
        d[t, SCORE] = det_scores[j]
    updated = np.empty((n_t, 7))
    for t in range(n_t):
        d[t, AGE] += 1.0
        for k in range(7):
            updated[t, k] = d[t, k]

    free = np.ones(n_d, np.bool_)
    for m in range(len(cols)):
        free[cols[m]] = False
    unmatched = np.nonzero(free)[0]
    n_b = len(unmatched)
    born_ids = np.arange(next_id, next_id + n_b).astype(np.int64)
    full = np.zeros((n_t + n_b, WIDTH))
    full[:n_t] = d
    det_col = np.full(n_t + n_b, -1, np.int64)
    for m in range(len(rows)):
        det_col[rows[m]] = cols[m]
    for b in range(n_b):
        j = unmatched[b]
        for k in range(7):
            full[n_t + b, k] = z[j, k]
        full[n_t + b, 11:26] = cov0
        full[n_t + b, ID] = born_ids[b]
        full[n_t + b, HITS] = 1.0
        full[n_t + b, SCORE] = det_scores[j]
        det_col[n_t + b] = j

    early = frame_count <= min_hits
    report = np.zeros(n_t + n_b, np.bool_)
    n_rep = n_alive = 0
    for t in range(n_t + n_b):
        fresh = full[t, AGE] == 0.0
        confirmed = full[t, HITS] >= min_hits or early or (fresh and full[t, SCORE] >= confirm_score)
        report[t] = confirmed and (fresh or report_coasting)
        n_rep += report[t]
        n_alive += full[t, AGE] < max_age
    rep_ids = np.empty(n_rep, np.int64)
    rep_cols = np.empty(n_rep, np.int64)
    rep_boxes = np.empty((n_rep, 7))
    rep_scores = np.empty(n_rep)
    alive = np.empty((n_alive, WIDTH))
    r = a = 0
    for t in range(n_t + n_b):
        if report[t]:
            rep_ids[r] = np.int64(full[t, ID])
            rep_cols[r] = det_col[t]
            rep_boxes[r] = full[t, :7]
            rep_scores[r] = full[t, SCORE]
            r += 1
        if full[t, AGE] < max_age:
            alive[a] = full[t]
            a += 1
    return alive, updated, born_ids, unmatched.astype(np.int64), rep_ids, rep_cols, rep_boxes, rep_scores


@njit(cache=True)
def _grown(a, need):
    """``a`` with room for ``need`` rows along its first axis (doubling; the rows kept)."""
    if need <= a.shape[0]:
        return a
    shape = (max(need, 2 * a.shape[0]),) + a.shape[1:]
    b = np.empty(shape, a.dtype)
    b[:a.shape[0]] = a
    return b


@njit(cache=True)
def track_class(z_all, scores_all, offsets, dts, steps, q_obs, q_vel, r_diag, cov0, gate, next_id,
                min_hits, max_age, report_coasting, confirm_score, eps, with_records):
    """A whole sequence of one class in one call: per frame the kernels above, in the order
    :meth:`ssda_core.tracking.tracker.ClassTracker.step` calls them (so the same arithmetic), the
    per-frame Python between them gone. Greedy matching on the Mahalanobis distance only.

    Frame f's detections are rows ``offsets[f]:offsets[f + 1]`` of z_all (N, 7) and scores_all
    (N,); its time step dts[f] and process-noise multiple steps[f]; ``eps`` the AC's
    (:data:`ssda_core.tracking.tracker.CONFIDENCE_EPS`).

    Returns (reported, records, next_id): reported = (frame, id, detection column, box (R, 7),
    score) of every reported track; records (with_records; else empty) = per frame (F, 4) the
    numbers of tracks, detections, matches and births, then flat over frames: the Mahalanobis
    entries, matches (M, 2), AC, track ids, predicted (T, 7), updated (T, 7), born ids, born
    columns.
    """
    n_frames = len(offsets) - 1
    d = np.zeros((0, WIDTH))
    r_frame = np.empty(16, np.int64)
    r_id = np.empty(16, np.int64)
    r_col = np.empty(16, np.int64)
    r_box = np.empty((16, 7))
    r_score = np.empty(16)
    n_rep = 0
    counts = np.zeros((n_frames if with_records else 0, 4), np.int64)
    maha_flat = np.empty(16)
    matches = np.empty((16, 2), np.int64)
    conf = np.empty(16)
    ids = np.empty(16, np.int64)
    predicted_all = np.empty((16, 7))
    updated_all = np.empty((16, 7))
    born_all = np.empty(16, np.int64)
    born_cols = np.empty(16, np.int64)
    n_maha = n_m = n_t_all = n_b_all = 0
    frame_count = 0
    for f in range(n_frames):
        frame_count += 1
        z = z_all[offsets[f]:offsets[f + 1]]
        n_t, n_d = d.shape[0], z.shape[0]
        if n_t == 0 and n_d == 0:
            continue
        track_ids = d[:, ID].astype(np.int64)
        predicted, inv_var, maha = predict_and_distances(d, dts[f], q_obs * steps[f], q_vel * steps[f], r_diag, z)
        rows, cols = greedy_match(maha, gate)
        confidence = association_confidence(maha, rows, cols, eps)
        d, updated, born_ids, unmatched, rep_ids, rep_cols, rep_boxes, rep_scores = update_birth_report(
            d, rows, cols, z, scores_all[offsets[f]:offsets[f + 1]], inv_var, r_diag, cov0, next_id,
            frame_count, min_hits, max_age, report_coasting, confirm_score)
        next_id += len(unmatched)
        k = len(rep_ids)
        r_frame, r_id, r_col = _grown(r_frame, n_rep + k), _grown(r_id, n_rep + k), _grown(r_col, n_rep + k)
        r_box, r_score = _grown(r_box, n_rep + k), _grown(r_score, n_rep + k)
        r_frame[n_rep:n_rep + k] = f
        r_id[n_rep:n_rep + k] = rep_ids
        r_col[n_rep:n_rep + k] = rep_cols
        r_box[n_rep:n_rep + k] = rep_boxes
        r_score[n_rep:n_rep + k] = rep_scores
        n_rep += k
        if not with_records:
            continue
        m, b = len(rows), len(born_ids)
        counts[f, 0], counts[f, 1], counts[f, 2], counts[f, 3] = n_t, n_d, m, b
        maha_flat = _grown(maha_flat, n_maha + n_t * n_d)
        maha_flat[n_maha:n_maha + n_t * n_d] = maha.ravel()
        matches, conf = _grown(matches, n_m + m), _grown(conf, n_m + m)
        matches[n_m:n_m + m, 0] = rows
        matches[n_m:n_m + m, 1] = cols
        conf[n_m:n_m + m] = confidence
        ids, predicted_all, updated_all = _grown(ids, n_t_all + n_t), _grown(predicted_all, n_t_all + n_t), _grown(updated_all, n_t_all + n_t)
        ids[n_t_all:n_t_all + n_t] = track_ids
        predicted_all[n_t_all:n_t_all + n_t] = predicted
        updated_all[n_t_all:n_t_all + n_t] = updated
        born_all, born_cols = _grown(born_all, n_b_all + b), _grown(born_cols, n_b_all + b)
        born_all[n_b_all:n_b_all + b] = born_ids
        born_cols[n_b_all:n_b_all + b] = unmatched
        n_maha += n_t * n_d
        n_m += m
        n_t_all += n_t
        n_b_all += b
    reported = (r_frame[:n_rep].copy(), r_id[:n_rep].copy(), r_col[:n_rep].copy(), r_box[:n_rep].copy(), r_score[:n_rep].copy())
    records = (counts, maha_flat[:n_maha].copy(), matches[:n_m].copy(), conf[:n_m].copy(), ids[:n_t_all].copy(),
               predicted_all[:n_t_all].copy(), updated_all[:n_t_all].copy(), born_all[:n_b_all].copy(), born_cols[:n_b_all].copy())
    return reported, records, next_id
