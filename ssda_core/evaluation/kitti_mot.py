"""KITTI 3D MOT evaluation with the rules behind the published AB3DMOT numbers.

The rules (the README's "KITTI 3D MOT evaluation" section says where they come from):

- Per frame, ground truth and tracker boxes of the class are matched by the Hungarian
  algorithm on ``1 - IoU3D``; a pair counts only when ``IoU3D >= min_iou`` (0.25).
- Ground truth with truncation > 0 or occlusion > 2, and the neighbouring class (Van for Car,
  Person_sitting for Pedestrian), is ignored: neither TP nor FN. DontCare rows become regions.
- An unmatched tracker box is no FP when its 2D height is <= 25 px, when more than half of its
  2D box lies in a DontCare region, or when it is of the neighbouring class.
- Each box's score is replaced by its track's mean score in the sequence; 40 recall thresholds
  are taken from the true positives' scores; at each, whole tracks below it are dropped and
  CLEAR MOT is recounted. sAMOTA / AMOTA / AMOTP are sums over the thresholds / 40.
  MOTA, MOTP, IDS, FRAG, FP, FN are reported at the threshold with the best MOTA.
- IDS and FRAG are counted on ground-truth trajectories as in the KITTI devkit.

Two details of that evaluation are kept on purpose because the published numbers depend on
them (with both, the shared reference results score exactly the published table):
- a tracker box matched in an earlier pass (the full pass runs first, then the thresholds
  from high to low) is never excused by the 25 px / DontCare / neighbour-class rules later;
- each pass re-averages the track scores that the previous pass assigned (sequential float
  sums), so a track whose mean equals a threshold may fall just below it and be dropped.

That second detail drops, at some thresholds, the very track whose score defines them: on
PointRCNN `val` it costs AB3DMOT's 2021 Cyclist output 14 points of sAMOTA (72.94 against 87.27
with each mean taken once). ``EvalConfig(reaverage=False)`` (``eval mot --exact-means``) takes
each track's mean once, for like-for-like comparisons; ``exact_track_mean_scores`` writes scores that
the re-averaging leaves exactly unchanged, so an output scores the same either way.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ssda_core.data.base import rows_by_frame
from ssda_core.data.boxes import Boxes
from ssda_core.data.geometry import iou3d_matrix
from ssda_core.data.kitti import KittiObjects, camera_to_pseudo_lidar, read_objects
from ssda_core.errors import ConfigError, DataFormatError, MissingDataError

NUM_SAMPLE_POINTS = 41  # 40 recall thresholds plus the dropped 0
MAX_COST = 1e9
NEIGHBOUR_CLASSES = {"car": ("van",), "pedestrian": ("person_sitting",)}
METRIC_NAMES = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG", "FP", "FN", "MT", "ML", "recall", "precision")


@dataclass(frozen=True)
class EvalConfig:
    """The KITTI 3D MOT evaluation's settings, AB3DMOT's by default: a match at 3D IoU >=
    ``min_iou``; truth boxes above ``max_truncation`` or ``max_occlusion`` are ignored (a
    match to one is neither credited nor penalised); an unmatched tracker box no taller than
    ``min_height_px`` in the image is not a false positive; ``reaverage``: each track's scores
    re-averaged on every pass, as the published evaluation does.
    """
    min_iou: float = 0.25
    max_truncation: float = 0
    max_occlusion: int = 2
    min_height_px: float = 25.0
    # True: re-average every pass as the published evaluation does; False: each track's mean once.
    reaverage: bool = True


@dataclass
class _Frame:
    gt_boxes: np.ndarray  # (G, 7) pseudo-LiDAR
    gt_ids: np.ndarray  # (G,)
    gt_ignore: np.ndarray  # (G,) bool: truncated / occluded / neighbour class
    gt_truncation: np.ndarray
    trk_rows: np.ndarray  # (T,) row indices into the sequence's tracker table
    iou: np.ndarray  # (G, T) against every tracker box of the frame


@dataclass
class _Sequence:
    frames: list[_Frame]
    trk_ids: np.ndarray  # (R,) per tracker row
    trk_track: np.ndarray  # (R,) index of the row's track in ``track_score``
    track_score: np.ndarray  # (K,) each track's current score (raw row scores before the first pass)
    raw_scores: list  # per track, its rows' raw scores in frame order
    trk_excusable: np.ndarray  # (R,) bool: small, in DontCare, or neighbour class
    valid: np.ndarray = field(default=None)  # (R,) bool, persists across passes (see module doc)
    passes: int = 0
    reaverage: bool = True

    def rescore(self) -> np.ndarray:
        """Per-row track-mean scores for this pass, recomputed the evaluation's way: each pass
        averages (by sequential float summation) the values the previous pass assigned to the
        track's rows. Re-averaging n copies of m need not give m back exactly, and a track whose
        mean equals a threshold can fall just below it: the published numbers depend on that."""
        if self.passes and not self.reaverage:
            return self.track_score[self.trk_track]
        for k, raw in enumerate(self.raw_scores):
            n = len(raw)
            values = raw if self.passes == 0 else np.full(n, self.track_score[k])
            self.track_score[k] = np.cumsum(values)[-1] / float(n)  # cumsum adds left to right
        self.passes += 1
        return self.track_score[self.trk_track]


def _matches_class(types: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    low = np.char.lower(types.astype(str))
    out = np.zeros(len(types), dtype=bool)
    for n in names:
        out |= np.char.find(low, n) >= 0
    return out


def _overlap_own_area(boxes: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """(T, 4) x (D, 4) 2D boxes -> (T, D) intersection over the first box's own area."""
    if len(boxes) == 0 or len(regions) == 0:
        return np.zeros((len(boxes), len(regions)))
    x1 = np.maximum(boxes[:, None, 0], regions[None, :, 0])
    y1 = np.maximum(boxes[:, None, 1], regions[None, :, 1])
    x2 = np.minimum(boxes[:, None, 2], regions[None, :, 2])
    y2 = np.minimum(boxes[:, None, 3], regions[None, :, 3])
    w, h = x2 - x1, y2 - y1
    inter = np.where((w > 0) & (h > 0), w * h, 0.0)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        return inter / area[:, None]


def _prepare_sequence(labels: KittiObjects, results: KittiObjects, cls: str, num_frames: int, cfg: EvalConfig, path: Path) -> _Sequence:
    neighbours = NEIGHBOUR_CLASSES.get(cls, ())
    keep = _matches_class(labels.types, (cls, *neighbours, "dontcare"))
    lab = labels.select(keep)
    is_dc = np.char.lower(lab.types.astype(str)) == "dontcare"
    valid_gt = (~is_dc) & (lab.track_ids != -1)
    gt = lab.select(valid_gt)
    dc = lab.select(is_dc)
    gt_neighbour = _matches_class(gt.types, neighbours) if neighbours else np.zeros(len(gt), bool)
    gt_ignore = (gt.occlusion > cfg.max_occlusion) | (gt.truncation > cfg.max_truncation) | gt_neighbour

    trk = results.select(_matches_class(results.types, (cls, *neighbours)) & (results.track_ids != -1))
    if len(trk):
        key = trk.frames * (int(trk.track_ids.max()) + 1) + trk.track_ids
        uniq, counts = np.unique(key, return_counts=True)
        if np.any(counts > 1):
            dup = np.nonzero(np.isin(key, uniq[counts > 1]))[0][0]
            raise DataFormatError(path, f"track id {int(trk.track_ids[dup])} occurs twice in frame {int(trk.frames[dup])}")
    ids, inverse = np.unique(trk.track_ids, return_inverse=True)
    order = np.argsort(trk.frames, kind="stable")  # frame order, file order within a frame
    raw_scores = [trk.scores[order[inverse[order] == k]] for k in range(len(ids))]
    trk_neighbour = _matches_class(trk.types, neighbours) if neighbours else np.zeros(len(trk), bool)
    height = np.abs(trk.bbox2d[:, 1] - trk.bbox2d[:, 3])
    excusable = trk_neighbour | (height <= cfg.min_height_px)

    n = max(num_frames, int(gt.frames.max()) + 1 if len(gt) else 0, int(trk.frames.max()) + 1 if len(trk) else 0)
    gt_boxes = camera_to_pseudo_lidar(gt.cam_boxes)
    trk_boxes = camera_to_pseudo_lidar(trk.cam_boxes)
    gt_by_frame = rows_by_frame(gt.frames, n)
    trk_by_frame = rows_by_frame(trk.frames, n)
    dc_by_frame = rows_by_frame(dc.frames, n)
    frames = []
    for f in range(n):
        gi, ti, di = gt_by_frame[f], trk_by_frame[f], dc_by_frame[f]
        if len(ti) and len(di):
            excusable[ti] |= (_overlap_own_area(trk.bbox2d[ti], dc.bbox2d[di]) > 0.5).any(1)
        frames.append(
            _Frame(
                gt_boxes=gt_boxes[gi],
                gt_ids=gt.track_ids[gi],
                gt_ignore=gt_ignore[gi],
                gt_truncation=gt.truncation[gi],
                trk_rows=ti,
                iou=iou3d_matrix(gt_boxes[gi], trk_boxes[ti]),
            )
        )
    return _Sequence(frames, trk.track_ids, inverse.reshape(-1), np.zeros(len(ids)), raw_scores, excusable,
                     np.zeros(len(trk), dtype=bool), reaverage=cfg.reaverage)


# Multiples of 2^-16 below 2^20 in magnitude: n copies (n < 2^17) sum without rounding.
TRACK_SCORE_GRID = 2.0 ** -16


def track_mean_score(track: np.ndarray, score: np.ndarray) -> np.ndarray:
    """Each row's track's mean score: what the KITTI evaluation ranks tracks by.

    Args:
        track: (N,) each row's track id.
        score: (N,) each row's score.

    Returns:
        (N,) float64 means.

    Example:
        >>> track_mean_score(np.array([1, 1, 2]), np.array([0.2, 0.6, 0.9]))
        array([0.4, 0.4, 0.9])
    """
    _, inverse = np.unique(track, return_inverse=True)
    return (np.bincount(inverse, score) / np.bincount(inverse))[inverse]


def exact_track_mean_scores(track_ids: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """Each row's score replaced by its track's mean score, rounded to a multiple of 2^-16.

    track_ids (N,), scores (N,) of one class of one sequence -> (N,). The evaluation replaces
    every box's score by its track's mean anyway, but re-averages it each pass (module doc), so
    a track can drop just below the threshold its own score defines. n equal multiples of 2^-16
    sum exactly and divide back exactly: these scores survive every pass unchanged, and the
    output scores what it would with each mean taken once. Written losslessly
    (``format_object_rows``), they read back bit for bit."""
    means = track_mean_score(np.asarray(track_ids), np.asarray(scores, dtype=np.float64))
    if np.any(np.abs(means) >= 2.0 ** 20) or not np.all(np.isfinite(means)):
        raise ValueError("track scores must be finite and below 2^20 in magnitude")
    return np.round(means / TRACK_SCORE_GRID) * TRACK_SCORE_GRID


@dataclass
class _Counts:
    tp: int = 0  # includes ignored true positives (as the devkit's)
    fp: int = 0
    fn: int = 0
    n_gt: int = 0
    total_iou: float = 0.0
    ids: int = 0
    frag: int = 0
    mt: int = 0
    ml: int = 0
    n_trajectories: int = 0
    scores: list = field(default_factory=list)


def _clear_mot(seqs: list[_Sequence], threshold: float, cfg: EvalConfig) -> _Counts:
    out = _Counts()
    min_cost = 1.0 - cfg.min_iou
    for seq in seqs:
        scores = seq.rescore()
        kept = scores >= threshold
        trajectories: dict[int, list[int]] = {}
        ignored_traj: dict[int, list[bool]] = {}
        for fr in seq.frames:
            rows = fr.trk_rows[kept[fr.trk_rows]]
            cols = np.nonzero(kept[fr.trk_rows])[0]
            n_g, n_t = len(fr.gt_ids), len(rows)
            out.n_gt += n_g
            matched_trk = np.full(n_g, -1, dtype=np.int64)
            n_assoc = 0
            tp_frame = 0
            if n_g and n_t:
                cost = 1.0 - fr.iou[:, cols]
                cost = np.where(cost <= min_cost, cost, MAX_COST)
                # Imported here: scipy.optimize costs about a second, which the track path need not pay.
                from scipy.optimize import linear_sum_assignment

                r, c = linear_sum_assignment(cost)
                n_assoc = len(r)
                for i, j in zip(r, c):
                    if cost[i, j] < MAX_COST:
                        row = rows[j]
                        matched_trk[i] = seq.trk_ids[row]
                        seq.valid[row] = True
                        out.total_iou += 1.0 - cost[i, j]
                        out.tp += 1
                        tp_frame += 1
                        out.scores.append(scores[row])
                    else:
                        out.fn += 1
            ignored_trackers = int(np.count_nonzero(seq.trk_excusable[rows] & ~seq.valid[rows]))
            ign = fr.gt_ignore
            ignored_fn = int(np.count_nonzero(ign & (matched_trk < 0)))
            ignored_tp = int(np.count_nonzero(ign & (matched_trk >= 0)))
            tp_frame -= ignored_tp
            out.n_gt -= ignored_fn + ignored_tp
            out.fn += n_g - n_assoc - ignored_fn
            out.fp += n_t - tp_frame - ignored_trackers - ignored_tp
            for k in range(n_g):
                gid = int(fr.gt_ids[k])
                trajectories.setdefault(gid, []).append(int(matched_trk[k]))
                ignored_traj.setdefault(gid, []).append(bool(ign[k]))
        for gid, g in trajectories.items():
            _trajectory_counts(g, ignored_traj[gid], out)
    return out


def _trajectory_counts(g: list[int], ign: list[bool], out: _Counts) -> None:
    """ID switches, fragmentations and MT / ML of one ground-truth trajectory (devkit rules)."""
    if all(ign):
        return
    out.n_trajectories += 1
    if all(x == -1 for x in g):
        out.ml += 1
        return
    last_id = g[0]
    tracked = 1 if g[0] >= 0 else 0
    n = len(g)
    for f in range(1, n):
        if ign[f]:
            last_id = -1
            continue
        if last_id != g[f] and last_id != -1 and g[f] != -1 and g[f - 1] != -1:
            out.ids += 1
        if f < n - 1 and g[f - 1] != g[f] and last_id != -1 and g[f] != -1 and g[f + 1] != -1:
            out.frag += 1
        if g[f] != -1:
            tracked += 1
            last_id = g[f]
    f = n - 1
    if n > 1 and g[f - 1] != g[f] and last_id != -1 and g[f] != -1 and not ign[f]:
        out.frag += 1
    ratio = tracked / float(n - sum(ign))
    if ratio > 0.8:
        out.mt += 1
    elif ratio < 0.2:
        out.ml += 1


def _thresholds(scores: list[float], num_gt: int) -> tuple[list[float], list[float]]:
    """One score threshold per 1/40 recall step, from the true positives' scores (devkit rule)."""
    s = np.sort(np.asarray(scores, dtype=np.float64))[::-1]
    current = 0.0
    thresholds, recalls = [], []
    for i, score in enumerate(s):
        left = (i + 1) / float(num_gt)
        right = (i + 2) / float(num_gt) if i < len(s) - 1 else left
        if (right - current) < (current - left) and i < len(s) - 1:
            continue
        thresholds.append(float(score))
        recalls.append(current)
        current += 1.0 / (NUM_SAMPLE_POINTS - 1.0)
    return thresholds[1:], recalls[1:]


def _metrics(c: _Counts, recall_threshold: float) -> dict[str, float]:
    if c.n_gt == 0:
        mota = smota = float("-inf")
    else:
        mota = 1.0 - (c.fn + c.fp + c.ids) / float(c.n_gt)
        smota = min(1.0, max(0.0, 1.0 - (c.fn + c.fp + c.ids - (1.0 - recall_threshold) * c.n_gt) / float(recall_threshold * c.n_gt)))
    motp = c.total_iou / c.tp if c.tp else 0.0
    recall = c.tp / float(c.tp + c.fn) if (c.tp + c.fn) and (c.tp + c.fp) else 0.0
    precision = c.tp / float(c.tp + c.fp) if (c.tp + c.fn) and (c.tp + c.fp) else 0.0
    return {"MOTA": mota, "sMOTA": smota, "MOTP": motp, "recall": recall, "precision": precision}


def evaluate_class(
    labels: dict[int, KittiObjects],
    results: dict[int, KittiObjects],
    num_frames: dict[int, int],
    cls: str,
    cfg: EvalConfig = EvalConfig(),
    result_paths: dict[int, Path] | None = None,
) -> dict[str, float] | None:
    """The KITTI tracking benchmark's CLEAR MOT metrics of one class over sequences, as AB3DMOT's
    evaluation computes them (sAMOTA / AMOTA / AMOTP over 40 recall thresholds; the module doc).

    Args:
        labels: sequence id -> its truth objects.
        results: sequence id -> the tracker's objects (with scores).
        num_frames: sequence id -> its frame count.
        cls: the class ("Car", "Pedestrian", "Cyclist").
        cfg: the evaluation's settings.
        result_paths: sequence id -> the results file, for error messages.

    Returns:
        Metric name -> value: percentages 0-100, except IDS, FRAG, FP and FN (counts); MT and ML
        in percent of the truth trajectories. All zero but FN and ML when the tracker has no box
        of a class the truth has; None when neither has one.

    Example:
        >>> import dataclasses, tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> seq = open_dataset(write_dataset(tempfile.mkdtemp() + "/world", 1, SimConfig(frames=10, actors=8))).sequence(0)
        >>> truth = seq.labels
        >>> as_results = dataclasses.replace(truth, scores=np.ones(len(truth.frames)))  # the truth, scored 1
        >>> m = evaluate_class({0: truth}, {0: as_results}, {0: seq.num_frames}, "Car")
        >>> m["MOTA"], m["IDS"], m["FP"], m["FN"]
        (100.0, 0, 0, 0)
    """
    cls = cls.lower()
    paths = result_paths or {}
    seqs = [
        _prepare_sequence(labels[s], results[s], cls, num_frames[s], cfg, paths.get(s, Path(f"{s:04d}.txt")))
        for s in sorted(labels)
    ]
    full = _clear_mot(seqs, -10000.0, cfg)
    if sum(len(s.trk_ids) for s in seqs) == 0:
        if full.fn == 0:
            return None  # neither truth nor tracker boxes: the class is not in this data
        # Truth but no tracker box: a tracker that found nothing, scored as such (it used to
        # drop the class without a word).
        return {**dict.fromkeys(METRIC_NAMES, 0.0), "IDS": 0, "FRAG": 0, "FP": 0, "FN": full.fn, "ML": 100.0}
    thresholds, recalls = _thresholds(full.scores, full.tp + full.fn)
    sum_smota = sum_mota = sum_motp = 0.0
    best_mota, best_threshold = 0.0, -10000.0
    for threshold, recall in zip(thresholds, recalls):
        m = _metrics(_clear_mot(seqs, threshold, cfg), recall)
        sum_smota += m["sMOTA"]
        sum_mota += m["MOTA"]
        sum_motp += m["MOTP"]
        if m["MOTA"] > best_mota:
            best_mota, best_threshold = m["MOTA"], threshold
    best = _clear_mot(seqs, best_threshold, cfg)
    bm = _metrics(best, 1.0)
    steps = NUM_SAMPLE_POINTS - 1
    return {
        "sAMOTA": 100.0 * sum_smota / steps,
        "AMOTA": 100.0 * sum_mota / steps,
        "AMOTP": 100.0 * sum_motp / steps,
        "MOTA": 100.0 * bm["MOTA"],
        "MOTP": 100.0 * bm["MOTP"],
        "IDS": best.ids,
        "FRAG": best.frag,
        "FP": best.fp,
        "FN": best.fn,
        "MT": 100.0 * best.mt / max(best.n_trajectories, 1),
        "ML": 100.0 * best.ml / max(best.n_trajectories, 1),
        "recall": 100.0 * bm["recall"],
        "precision": 100.0 * bm["precision"],
    }


RESULTS_ID_STRIDE = 1_000_000  # classes' track ids kept apart, as the tracker does


def results_boxes(results_dir: str | Path, sequence, classes=("Car", "Pedestrian", "Cyclist")) -> Boxes:
    """Any tracker's KITTI results of one sequence as boxes in the LiDAR frame (through the
    sequence's calibration), with frames, scores and track ids.

    Args:
        results_dir: the results folder (``DIR/<Class>/SSSS.txt`` or ``DIR/SSSS.txt``).
        sequence: the KITTI-layout sequence the results are of.
        classes: the classes read; class k's ids are offset by k x :data:`RESULTS_ID_STRIDE`,
            since a tracker may number each class from 1.

    Returns:
        The :class:`~ssda_core.data.boxes.Boxes`.

    Raises:
        MissingDataError: no folder, or no file for the sequence.
        DataFormatError: a malformed row, or a frame past the sequence's end.

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.pipelines import track_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> folder = tempfile.mkdtemp()
        >>> dataset = open_dataset(write_dataset(folder + "/world", 1, SimConfig(frames=10, actors=8)))
        >>> counts = track_dataset(dataset, "simulated", folder + "/results")
        >>> len(results_boxes(folder + "/results", dataset.sequence(0))) == sum(counts.values())
        True
    """
    from ssda_core.data.kitti import camera_to_lidar

    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise MissingDataError(results_dir, "results folder not found")
    parts = []
    for k, cls in enumerate(classes):
        rows = results_rows(results_dir, cls, sequence)
        parts.append(Boxes(camera_to_lidar(rows.cam_boxes, sequence.calibration), np.full(len(rows), cls),
                           scores=rows.scores, track_ids=rows.track_ids + k * RESULTS_ID_STRIDE, frames=rows.frames))
    return Boxes.concatenate(parts)


def results_rows(results_dir: Path, cls: str, sequence) -> KittiObjects:
    """One class's rows of a sequence's results file (a one-line error if the file is missing
    or a frame is past the sequence's end)."""
    path = results_path(results_dir, cls, sequence.name)
    if not path.is_file():
        raise MissingDataError(path, f"results folder is missing sequence {sequence.name} ({cls})")
    rows = read_objects(path, with_score=True)
    rows = rows.select(np.array([t.lower() == cls.lower() for t in rows.types], bool))
    if len(rows) and rows.frames.max() >= sequence.num_frames:
        raise DataFormatError(path, f"frame {int(rows.frames.max())} is past the sequence's {sequence.num_frames} frames")
    return rows


def results_path(results_dir: Path, cls: str, sequence_name: str) -> Path:
    """Where a class's results of a sequence are: ``DIR/<Class>/SSSS.txt`` or ``DIR/SSSS.txt``."""
    per_class = results_dir / cls / f"{sequence_name}.txt"
    if (results_dir / cls).is_dir():
        return per_class
    return results_dir / f"{sequence_name}.txt"


def evaluate_results(dataset, results_dir: str | Path, split: str | None = "val", classes=("Car", "Pedestrian", "Cyclist"), cfg: EvalConfig = EvalConfig()) -> dict[str, dict[str, float]]:
    """``ssda-viz eval mot``: a results folder scored against a KITTI-layout dataset's labels.

    Args:
        dataset: a labelled KITTI-layout dataset.
        results_dir: any tracker's results in the KITTI layout.
        split: the split scored (``test`` once; None for all).
        classes: the classes scored (a class neither side has is left out).
        cfg: the evaluation's settings.

    Returns:
        Class name -> metrics (:func:`evaluate_class`).

    Raises:
        MissingDataError: no folder, a sequence's file missing, or labels missing.
        ConfigError: no tracker box of any of ``classes``.

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.pipelines import track_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> folder = tempfile.mkdtemp()
        >>> dataset = open_dataset(write_dataset(folder + "/world", 1, SimConfig(frames=10, actors=8)))
        >>> _ = track_dataset(dataset, "simulated", folder + "/results")
        >>> metrics = evaluate_results(dataset, folder + "/results", split=None)
        >>> sorted(metrics), 0 <= metrics["Car"]["sAMOTA"] <= 100
        (['Car', 'Pedestrian'], True)
    """
    results_dir = Path(results_dir)
    sequences = dataset.sequences(split)
    out: dict[str, dict[str, float]] = {}
    for cls in classes:
        labels, results, frames, paths = _class_inputs(sequences, results_dir, cls)
        metrics = evaluate_class(labels, results, frames, cls, cfg, paths)
        if metrics is not None:
            out[cls] = metrics
    if not out:
        raise ConfigError(f"{results_dir}: no tracker box of {', '.join(classes)} in the results")
    return out


def _class_inputs(sequences, results_dir: Path, cls: str) -> tuple[dict, dict, dict, dict]:
    """The labels, results, frame counts and results paths of one class, by sequence id."""
    if not results_dir.is_dir():
        raise MissingDataError(results_dir, "results folder not found")
    labels, results, frames, paths = {}, {}, {}, {}
    for seq in sequences:
        if seq.labels is None:
            raise MissingDataError(seq.label_path, "label file not found (evaluation needs ground truth)")
        path = results_path(results_dir, cls, seq.name)
        if not path.is_file():
            raise MissingDataError(path, f"results folder is missing sequence {seq.name} ({cls})")
        labels[seq.sequence_id] = seq.labels
        results[seq.sequence_id] = read_objects(path, with_score=True)
        frames[seq.sequence_id] = seq.num_frames
        paths[seq.sequence_id] = path
    return labels, results, frames, paths


def result_curves(dataset, results_dir: str | Path, split: str | None, cls: str = "Car") -> PooledCurves:
    """A results folder's :class:`ErrorCurve` per sequence of the split, ready to pool.

    Args:
        dataset: a labelled KITTI-layout dataset.
        results_dir: a tracker's results in the KITTI layout.
        split: the split's sequences (None for all).
        cls: the class.

    Returns:
        The :class:`PooledCurves` of the split's sequences in order.

    Raises:
        MissingDataError: as :func:`evaluate_results`.

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.pipelines import track_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> folder = tempfile.mkdtemp()
        >>> dataset = open_dataset(write_dataset(folder + "/world", 2, SimConfig(frames=10, actors=8)))
        >>> _ = track_dataset(dataset, "simulated", folder + "/results")
        >>> curves = result_curves(dataset, folder + "/results", None)
        >>> round(curves.amota()["AMOTA"], 6) == round(evaluate_results(dataset, folder + "/results", None)["Car"]["AMOTA"], 6)
        True
    """
    labels, results, frames, paths = _class_inputs(dataset.sequences(split), Path(results_dir), cls)
    curves = error_curves(labels, results, frames, cls, result_paths=paths)
    return PooledCurves([curves[s] for s in sorted(curves)])


@dataclass(frozen=True)
class ErrorCurve:
    """One sequence's CLEAR MOT errors as a step function of the score threshold: what AMOTA
    pooled over any multiset of sequences needs (:func:`pooled_amota`), so that an interval can
    resample whole sequences and pool them again without re-running the evaluation.

    ``scores``: (V,) the sequence's distinct track scores, descending; ``errors``: (V,) its
    FN + FP + IDS with the tracks scoring at least ``scores[i]`` kept; ``n_gt``: the truth boxes
    counted (ignored ones left out), its errors when every track is dropped; ``tp_scores``: (P,)
    the scores of the true positives with every track kept (where the thresholds come from);
    ``recall_gt``: true positives plus misses of that pass, the devkit's recall denominator.
    """

    scores: np.ndarray
    errors: np.ndarray
    n_gt: int
    tp_scores: np.ndarray
    recall_gt: int

    def errors_at(self, thresholds: np.ndarray) -> np.ndarray:
        """(N,) the errors with the tracks scoring at least each threshold kept."""
        kept = len(self.scores) - np.searchsorted(self.scores[::-1], thresholds, side="left")
        return np.where(kept > 0, self.errors[np.maximum(kept - 1, 0)] if len(self.errors) else 0, self.n_gt)


def error_curves(labels: dict[int, KittiObjects], results: dict[int, KittiObjects], num_frames: dict[int, int], cls: str,
                 cfg: EvalConfig = EvalConfig(), result_paths: dict[int, Path] | None = None) -> dict[int, ErrorCurve]:
    """Each sequence's :class:`ErrorCurve` (the arguments as :func:`evaluate_class`'s).

    Each track's mean score is taken once (``reaverage=False``: ssda's outputs score the same
    either way, :func:`exact_track_mean_scores`), and a tracker box matched at any threshold is
    not excused at a lower one. With every sequence once, :func:`pooled_amota` gives
    :func:`evaluate_class`'s AMOTA and sAMOTA (a test holds them to 1e-9 on simulated runs).

    Example:
        >>> import dataclasses, tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> seq = open_dataset(write_dataset(tempfile.mkdtemp() + "/world", 1, SimConfig(frames=10, actors=8))).sequence(0)
        >>> truth = seq.labels
        >>> curve = error_curves({0: truth}, {0: dataclasses.replace(truth, scores=np.ones(len(truth.frames)))},
        ...                      {0: seq.num_frames}, "Car")[0]
        >>> curve.scores.tolist(), curve.errors.tolist(), curve.n_gt > 0
        ([1.0], [0], True)
    """
    cls, paths, cfg = cls.lower(), result_paths or {}, replace(cfg, reaverage=False)
    out = {}
    for s in sorted(labels):
        seq = _prepare_sequence(labels[s], results[s], cls, num_frames[s], cfg, paths.get(s, Path(f"{s:04d}.txt")))
        full = _clear_mot([seq], -10000.0, cfg)
        scores = np.unique(seq.track_score)[::-1].copy()
        passes = (_clear_mot([seq], v, cfg) for v in scores)  # from the highest threshold down, as the module doc says
        errors = np.array([c.fn + c.fp + c.ids for c in passes], dtype=np.int64)
        out[s] = ErrorCurve(scores, errors, full.n_gt, np.asarray(full.scores, np.float64), full.tp + full.fn)
    return out


def _threshold_positions(n_scores: int, recall_gt: int) -> tuple[np.ndarray, np.ndarray]:
    """The positions in the ``n_scores`` descending true-positive scores that :func:`_thresholds`
    picks and their recalls (the first, at recall 0, included), without its walk over every
    score: whether position i is picked at recall c is monotone in i, so the j-th pick is the
    later of the first position that qualifies at c_j and one past the previous pick
    (i_j = j + cummax(first_j - j)), and the walk ends at the last position. The recalls are
    summed one step at a time as there, and each position is tested with its arithmetic."""
    steps = NUM_SAMPLE_POINTS + 4  # a 41st pick at c > 1 already lies past every score
    recalls = np.concatenate([[0.0], np.cumsum(np.full(steps - 1, 1.0 / (NUM_SAMPLE_POINTS - 1.0)))])
    n_gt = float(recall_gt)
    first = np.maximum(np.floor(recalls * n_gt - 1.5).astype(np.int64) - 2, 0)
    for _ in range(6):  # the estimate is within a few positions; step until the devkit's test passes
        fails = ((first + 2) / n_gt - recalls) < (recalls - (first + 1) / n_gt)
        first = first + fails
    j = np.arange(steps)
    picks = j + np.maximum.accumulate(first - j)
    inside = picks < n_scores - 1
    count = int(np.argmin(inside)) if not inside.all() else steps
    return np.append(picks[:count], n_scores - 1), recalls[:count + 1]


class PooledCurves:
    """Sequences' :class:`ErrorCurve` s, ready to be pooled with any whole-number weight each
    (a bootstrap resample of sequences): :meth:`amota`."""

    def __init__(self, curves: list[ErrorCurve]):
        self.curves = list(curves)
        scores = np.concatenate([c.tp_scores for c in self.curves]) if self.curves else np.zeros(0)
        owner = np.concatenate([np.full(len(c.tp_scores), k) for k, c in enumerate(self.curves)]) if self.curves else np.zeros(0, int)
        order = np.argsort(-scores, kind="stable")
        self.sorted_scores, self.sorted_owner = scores[order], owner[order]
        self.n_gt = np.array([c.n_gt for c in self.curves], np.float64)
        self.recall_gt = np.array([c.recall_gt for c in self.curves], np.int64)
        # Every threshold a pool can pick is one of these scores: each curve's errors at each,
        # once, where that table is small (a test split's dozen sequences, not a population).
        small = len(self.curves) * len(self.sorted_scores) <= 20_000_000
        self.errors = (np.array([c.errors_at(self.sorted_scores) for c in self.curves], np.float64).reshape(len(self.curves), -1)
                       if small else None)

    def amota(self, weights: np.ndarray | None = None) -> dict[str, float]:
        """AMOTA and sAMOTA (percent) of the sequences pooled, each counted ``weights[k]`` times
        (once each by default), as :func:`evaluate_class` computes them on such a pool; NaN
        where the pool has no truth or no true positive."""
        w = np.ones(len(self.curves), np.int64) if weights is None else np.asarray(weights, np.int64)
        n_gt, recall_gt = float(w @ self.n_gt), int(w @ self.recall_gt)
        cum = np.cumsum(w[self.sorted_owner])
        n_scores = int(cum[-1]) if len(cum) else 0
        if n_gt == 0 or n_scores == 0 or recall_gt == 0:
            return {"AMOTA": float("nan"), "sAMOTA": float("nan")}
        picks, recalls = (v[1:] for v in _threshold_positions(n_scores, recall_gt))
        at = np.searchsorted(cum, picks, side="right")
        errors = (w @ self.errors[:, at] if self.errors is not None else
                  sum(float(wk) * c.errors_at(self.sorted_scores[at]) for wk, c in zip(w, self.curves) if wk))
        mota = 1.0 - errors / n_gt
        smota = np.clip(1.0 - (errors - (1.0 - recalls) * n_gt) / (recalls * n_gt), 0.0, 1.0)
        steps = NUM_SAMPLE_POINTS - 1
        return {"AMOTA": 100.0 * float(mota.sum()) / steps, "sAMOTA": 100.0 * float(smota.sum()) / steps}
