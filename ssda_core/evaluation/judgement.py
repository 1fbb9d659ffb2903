"""Association confidence against correctness: one judgement of every association, used by
the report, the debugger, the experiment's pseudo-label analysis and ``report --json``.

Detections are assigned to truth by 3D IoU >= 0.25, greedily, within a class (-1: no truth
object, a false positive). An association links a track's previous detection (object
``before``) to the detection it is matched to now (object ``after``); its kind
(:func:`association_kinds`, :data:`KINDS`):

- ``correct``: the same truth object at both ends;
- ``id_switch``: two different truth objects;
- ``truth_to_fp``: a truth object at one end, a false positive at the other (a track jumping
  between an object and clutter);
- ``fp_to_fp``: false positives at both ends: a detection error carried on, not an association
  between objects (whether the two boxes are the same physical thing is not known: they match
  no labelled object);

and a live track whose object is detected in a frame without being matched to it is a
``missed`` match (:data:`MISSED`; no AC). "Incorrect" is every kind but ``correct``; the
association errors proper are ``id_switch`` and ``truth_to_fp``. Across k frames of a track,
the cumulative confidence CAC (the product of the k ACs between two of its detections) is
judged the same way on the two end detections.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ssda_core.data.boxes import CLASSES, Boxes
from ssda_core.data.geometry import iou3d_matrix
from ssda_core.engine import LOCAL, Engine, map_sequences, resolve_sequence
from ssda_core.tracking.stream import track_frames
from ssda_core.tracking.tracker import TrackerConfig, greedy_match

CAC_STEPS = (1, 2, 5, 10)
KINDS = ("correct", "id_switch", "truth_to_fp", "fp_to_fp")
ERROR_KINDS = ("id_switch", "truth_to_fp")  # association errors between objects
MISSED = "missed"
COUNTED = (*KINDS, MISSED)  # what every surface counts, in this order
# The one name of each kind, as every surface writes it (docs/report.md defines them).
KIND_NAMES = {"correct": "correct", "id_switch": "ID switch", "truth_to_fp": "object <-> false positive",
              "fp_to_fp": "false positive carried on", MISSED: "missed match"}


def describe_counts(counts: dict[str, int]) -> str:
    """The one sentence of a judgement's counts, as the summary lines print it.

    Args:
        counts: kind -> count, for every kind of :data:`COUNTED`.

    Returns:
        The sentence, association errors first.

    Example:
        >>> describe_counts({"correct": 90, "id_switch": 2, "truth_to_fp": 3, "fp_to_fp": 40, "missed": 7})
        '5 association errors (ID switch 2, object <-> false positive 3); missed match 7, false positive carried on 40, correct 90'
    """
    errors = sum(counts[k] for k in ERROR_KINDS)
    parts = ", ".join(f"{KIND_NAMES[k]} {counts[k]}" for k in ERROR_KINDS)
    rest = ", ".join(f"{KIND_NAMES[k]} {counts[k]}" for k in (MISSED, "fp_to_fp", "correct"))
    return f"{errors} association errors ({parts}); {rest}"


def association_kinds(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """The kind (:data:`KINDS`) of associations from truth objects ``before`` (N,) to ``after``
    (N,) (-1: a false positive)."""
    before, after = np.asarray(before, np.int64), np.asarray(after, np.int64)
    return np.select([(before >= 0) & (before == after), (before >= 0) & (after >= 0), (before >= 0) | (after >= 0)],
                     ["correct", "id_switch", "truth_to_fp"], "fp_to_fp").astype("<U11")


def missed_matches(track_ids: np.ndarray, matched_rows, track_object: dict[int, int], truth_of_columns: np.ndarray) -> list[tuple[int, int]]:
    """(row, column) of each live track (``track_ids`` (T,), rows of a class's matrix) left
    unmatched this frame although its object (``track_object``: track id -> truth object of its
    last detection) is detected (``truth_of_columns`` (D,): the truth object of each column)."""
    out = []
    matched = set(int(r) for r in matched_rows)
    for row, tid in enumerate(track_ids):
        prev = track_object.get(int(tid), -1)
        if row in matched or prev < 0:
            continue
        cols = np.nonzero(truth_of_columns == prev)[0]
        if len(cols):
            out.append((row, int(cols[0])))
    return out


def assign_to_truth(dets: Boxes, gt: Boxes | None, min_iou: float = 0.25) -> np.ndarray:
    """The truth object of each detection: greedy matching on 3D IoU within a class.

    Args:
        dets: (N,) boxes of one frame.
        gt: the frame's truth boxes, or None.
        min_iou: a detection is its truth box's at this 3D IoU or more.

    Returns:
        (N,) int64 truth track ids; -1 for a false positive.

    Example:
        >>> from ssda_core.data import Boxes
        >>> gt = Boxes(np.array([[10, 0, 0, 0, 4, 2, 1.5]]), np.array(["Car"]), track_ids=np.array([7]))
        >>> dets = Boxes(np.array([[10.3, 0, 0, 0, 4, 2, 1.5], [30, 0, 0, 0, 4, 2, 1.5]]), np.array(["Car", "Car"]))
        >>> assign_to_truth(dets, gt)
        array([ 7, -1])
    """
    out = np.full(len(dets), -1, np.int64)
    if gt is None or len(gt) == 0 or len(dets) == 0:
        return out
    same = dets.class_names[:, None] == gt.class_names[None, :]
    iou = np.where(same, iou3d_matrix(dets.params, gt.params), 0.0)
    r, c = greedy_match(-iou, -min_iou + 1e-12)
    out[r] = gt.track_ids[c]
    return out



@dataclass(frozen=True)
class Judged:
    """Judged associations (or k-step pairs), as columns.

    confidence (N,), correct (N,) bool, class_name (N,), sequence (N,), frame (N,) the frame of
    the later detection, track (N,), object_before (N,), object_after (N,) (-1: no truth object),
    kind (N,) (:data:`KINDS`).
    """

    confidence: np.ndarray
    correct: np.ndarray
    class_name: np.ndarray
    sequence: np.ndarray
    frame: np.ndarray
    track: np.ndarray
    object_before: np.ndarray
    object_after: np.ndarray
    kind: np.ndarray

    def __len__(self) -> int:
        return len(self.confidence)

    def select(self, mask) -> "Judged":
        return Judged(*(getattr(self, f)[mask] for f in self.__dataclass_fields__))

    @staticmethod
    def concatenate(parts: list["Judged"]) -> "Judged":
        parts = [p for p in parts if len(p)] or parts[:1]
        return Judged(*(np.concatenate([getattr(p, f) for p in parts]) for f in Judged.__dataclass_fields__))


@dataclass(frozen=True)
class FrameJudgement:
    """One frame's associations judged, as columns (N,), in the tracker's order (class by class:
    its matches, then its missed matches).

    kind (:data:`KINDS`, or :data:`MISSED`), class_name, track (id), object_before (truth object
    of the track's previous detection), object_after (of the detection it takes now; for a
    missed match the one it left), confidence (the AC; NaN for a missed match and for a results
    folder's steps), detection (index in the frame's detections; -1 for a results folder's
    steps), track_box (N, 7) the track's predicted box (a results folder: its box now).
    born (B,) the tracks started this frame, born_object (B,) their truth objects and born_class
    (B,) their classes;
    detection_truth (D,) the truth object of each of the frame's detections (-1: none).
    """

    frame: int
    kind: np.ndarray
    class_name: np.ndarray
    track: np.ndarray
    object_before: np.ndarray
    object_after: np.ndarray
    confidence: np.ndarray
    detection: np.ndarray
    track_box: np.ndarray
    born: np.ndarray
    born_object: np.ndarray
    born_class: np.ndarray
    detection_truth: np.ndarray

    def __len__(self) -> int:
        return len(self.kind)

    def counts(self) -> dict[str, int]:
        """Associations per kind, and missed matches (every key of :data:`COUNTED`)."""
        return {k: int(np.sum(self.kind == k)) for k in COUNTED}

    @property
    def errors(self) -> np.ndarray:
        """(N,) bool: the association errors (:data:`ERROR_KINDS`)."""
        return np.isin(self.kind, ERROR_KINDS)

    def describe(self, i: int) -> str:
        """The one line that names association ``i`` wherever it is listed (the recording's
        error log, the window)."""
        kind, tid, c = str(self.kind[i]), int(self.track[i]), self.class_name[i]
        head = f"frame {self.frame} {c} {KIND_NAMES[kind]}: track {tid} (object {int(self.object_before[i])})"
        if kind == MISSED:
            return f"{head} missed detection {int(self.detection[i])} of the same object"
        if self.detection[i] < 0:  # a results folder's step: no detection, no AC
            return f"{head} now on object {int(self.object_after[i])}"
        return (f"{head} matched detection {int(self.detection[i])} (object {int(self.object_after[i])}) "
                f"with AC {float(self.confidence[i]):.2f}")


class FrameJudge:
    """The one judgement of a tracking run, frame by frame: feed it each
    :class:`~ssda_core.tracking.stream.FrameStep` in order (:meth:`judge`), or each frame's boxes
    of a results folder (:meth:`judge_tracks`), and read each association's kind.

    It remembers the truth object of each track's last detection (``track_object``): an
    association is judged from it to the object of the detection matched now. Every command
    that judges (report, sequence, view, experiment) reads this class, so they count alike.

    Example:
        >>> from ssda_core.sim.world import SimConfig, SimulatedSequence
        >>> from ssda_core.tracking.stream import track_frames
        >>> judge = FrameJudge()
        >>> judged = [judge.judge(s) for s in track_frames(SimulatedSequence(SimConfig(frames=5, actors=3)), "gt")]
        >>> sum(j.counts()["correct"] for j in judged) > 0, sum(j.counts()["id_switch"] for j in judged)
        (True, 0)
    """

    def __init__(self, min_iou: float = 0.25):
        self.min_iou = min_iou
        self.track_object: dict[int, int] = {}  # track id -> truth object of its last detection

    def judge(self, step) -> FrameJudgement:
        """Judge a frame's associations (``step.frame.gt`` must hold its truth); a replayed
        results folder's frame by :meth:`judge_tracks`."""
        if step.replayed:
            return self.judge_tracks(step.index, step.output.tracks, step.frame.gt)
        dets = step.detections
        truth = dets.track_ids if step.source == "gt" else assign_to_truth(dets, step.frame.gt, self.min_iou)
        cols: dict[str, list] = {n: [] for n in _COLUMNS}
        born, born_object, born_class = [], [], []
        for rec in step.output.records:
            truth_cols = truth[rec.detection_indices] if len(rec.detection_indices) else np.zeros(0, np.int64)
            rows = rec.matches[:, 0] if len(rec.matches) else np.zeros(0, np.int64)
            det_cols = rec.matches[:, 1] if len(rec.matches) else np.zeros(0, np.int64)
            before = np.array([self.track_object.get(int(rec.track_ids[r]), -1) for r in rows], np.int64)
            after = truth_cols[det_cols]
            missed = missed_matches(rec.track_ids, rows, self.track_object, truth_cols)
            m_rows = np.array([r for r, _ in missed], np.int64)
            m_cols = np.array([c for _, c in missed], np.int64)
            m_tracks = rec.track_ids[m_rows]
            cols["kind"] += [association_kinds(before, after), np.full(len(missed), MISSED)]
            cols["class_name"].append(np.full(len(rows) + len(missed), rec.class_name))
            cols["track"] += [rec.track_ids[rows], m_tracks]
            cols["object_before"] += [before, np.array([self.track_object[int(t)] for t in m_tracks], np.int64)]
            cols["object_after"] += [after, truth_cols[m_cols]]
            cols["confidence"] += [np.asarray(rec.confidence, np.float64), np.full(len(missed), np.nan)]
            cols["detection"] += [rec.detection_indices[det_cols], rec.detection_indices[m_cols]]
            cols["track_box"] += [rec.predicted[rows].reshape(-1, 7), rec.predicted[m_rows].reshape(-1, 7)]
            for tid, now in zip(rec.track_ids[rows], after):
                self.track_object[int(tid)] = int(now)
            for tid, col in zip(rec.born, rec.born_detections):
                self.track_object[int(tid)] = obj = int(truth_cols[col])
                born.append(int(tid)), born_object.append(obj), born_class.append(rec.class_name)
        return _frame_judgement(step.index, cols, born, born_object, born_class, truth)

    def judge_tracks(self, frame: int, tracks: Boxes, gt: Boxes | None) -> FrameJudgement:
        """Judge a results folder's frame (no association records): each track's step from its
        box in its previous frame to its box now (both assigned to truth by 3D IoU); a track's
        first box is its birth, not an association."""
        truth = assign_to_truth(tracks, gt, self.min_iou)
        tids = tracks.track_ids.astype(np.int64)
        stepped = np.array([int(t) in self.track_object for t in tids], bool)
        before = np.array([self.track_object.get(int(t), -1) for t in tids[stepped]], np.int64)
        idx = np.nonzero(stepped)[0]
        cols = {"kind": [association_kinds(before, truth[idx])], "class_name": [tracks.class_names[idx]],
                "track": [tids[idx]], "object_before": [before], "object_after": [truth[idx]],
                "confidence": [np.full(len(idx), np.nan)], "detection": [np.full(len(idx), -1, np.int64)],
                "track_box": [tracks.params[idx].reshape(-1, 7)]}
        new = np.nonzero(~stepped)[0]
        for k, tid in enumerate(map(int, tids)):
            self.track_object[tid] = int(truth[k])
        return _frame_judgement(frame, cols, tids[new].tolist(), truth[new].tolist(), tracks.class_names[new].tolist(),
                                np.zeros(0, np.int64))


_COLUMNS = ("kind", "class_name", "track", "object_before", "object_after", "confidence", "detection", "track_box")
_EMPTY = {"kind": np.zeros(0, "<U11"), "class_name": np.zeros(0, "<U1"), "track": np.zeros(0, np.int64),
          "object_before": np.zeros(0, np.int64), "object_after": np.zeros(0, np.int64), "confidence": np.zeros(0),
          "detection": np.zeros(0, np.int64), "track_box": np.zeros((0, 7))}


def _frame_judgement(frame, cols, born, born_object, born_class, truth) -> FrameJudgement:
    arrays = {n: np.concatenate([np.asarray(p) for p in v]) if v else _EMPTY[n] for n, v in cols.items()}
    arrays["kind"] = arrays["kind"].astype("<U11")
    arrays["track_box"] = arrays["track_box"].reshape(-1, 7)
    return FrameJudgement(frame, **arrays, born=np.array(born, np.int64), born_object=np.array(born_object, np.int64),
                          born_class=np.array(born_class, dtype=str), detection_truth=np.asarray(truth, np.int64))


def judge_sequence(sequence, source: str, config: TrackerConfig | None = None, classes=CLASSES, steps=CAC_STEPS,
                   missed: list | None = None) -> dict[int, Judged]:
    """Track a sequence and judge every association against the truth (:class:`FrameJudge`), and
    every k-step pair of a track's detections by its CAC.

    Args:
        sequence: a labelled sequence.
        source: its detection source, or "gt".
        config: the tracker's settings (the shipped defaults when None).
        classes: the classes tracked.
        steps: the k of the k-step pairs (k = 1: each association and its AC).
        missed: a list to which each missed match is appended as (class, sequence, frame,
            track, truth object); not collected when None.

    Returns:
        k -> :class:`Judged` pairs (confidence, correct, kind, class, frame, track, objects).

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> judged = judge_sequence(SimulatedSequence(SimConfig(frames=10, actors=8)), "simulated")
        >>> sorted(judged), set(judged[1].kind) <= set(KINDS)
        ([1, 2, 5, 10], True)
    """
    history: dict[int, list[tuple[int, float, int, str]]] = {}  # track -> [(frame, AC, truth object, class)]
    judge = FrameJudge()
    for step in track_frames(sequence, source, config, classes):
        f, j = step.index, judge.judge(step)
        # Class by class, as the tracker reports them: its associations, then its births.
        for c in (r.class_name for r in step.output.records):
            for i in np.nonzero(j.class_name == c)[0]:
                if j.kind[i] == MISSED:
                    if missed is not None:
                        missed.append((c, sequence.name, f, int(j.track[i]), int(j.object_after[i])))
                    continue
                history.setdefault(int(j.track[i]), []).append((f, float(j.confidence[i]), int(j.object_after[i]), c))
            for tid, obj in zip(j.born[j.born_class == c], j.born_object[j.born_class == c]):
                history[int(tid)] = [(f, 1.0, int(obj), c)]
    out: dict[int, Judged] = {}
    for k in steps:
        cols = {name: [] for name in Judged.__dataclass_fields__}
        for tid, h in history.items():
            if len(h) <= k:
                continue
            acs = np.array([e[1] for e in h])
            objs = np.array([e[2] for e in h])
            log_cum = np.cumsum(np.log(np.clip(acs, 1e-300, 1.0)))
            i = np.arange(len(h) - k)
            cac = np.exp(log_cum[i + k] - log_cum[i])
            before, after = objs[i], objs[i + k]
            cols["confidence"].append(cac)
            cols["correct"].append((before >= 0) & (before == after))
            cols["class_name"].append(np.full(len(i), h[0][3]))
            cols["sequence"].append(np.full(len(i), sequence.name))
            cols["frame"].append(np.array([h[j + k][0] for j in i]))
            cols["track"].append(np.full(len(i), tid))
            cols["object_before"].append(before)
            cols["object_after"].append(after)
            cols["kind"].append(association_kinds(before, after))
        empty = {"confidence": np.zeros(0), "correct": np.zeros(0, bool), "class_name": np.zeros(0, str),
                 "sequence": np.zeros(0, str), "frame": np.zeros(0, np.int64), "track": np.zeros(0, np.int64),
                 "object_before": np.zeros(0, np.int64), "object_after": np.zeros(0, np.int64), "kind": np.zeros(0, "<U11")}
        out[k] = Judged(**{n: np.concatenate(v) if v else empty[n] for n, v in cols.items()})
    return out


def _judge_one(item, source, config, classes, steps, with_missed: bool) -> tuple[dict[int, Judged], list | None]:
    """One sequence's judgement (in this process or a Ray task)."""
    missed = [] if with_missed else None
    return judge_sequence(resolve_sequence(item), source, config, classes, steps, missed), missed


def judge_sequences(sequences, source: str, config: TrackerConfig | None = None, classes=CLASSES, steps=CAC_STEPS,
                    on_sequence=None, missed: list | None = None, engine: Engine = LOCAL) -> dict[int, Judged]:
    """:func:`judge_sequence` over many sequences, each k's pairs concatenated in the sequences' order.

    Args:
        sequences: labelled sequences, or with a Ray ``engine`` the items of
            :func:`~ssda_core.engine.sequence_jobs` (one task per sequence, the same judgement).
        source: the detection source, or "gt".
        config: the tracker's settings.
        classes: the classes tracked.
        steps: the k of the k-step pairs.
        on_sequence: called once per sequence judged.
        missed: a list collecting the missed matches (:func:`judge_sequence`).
        engine: local or Ray.

    Returns:
        k -> :class:`Judged`.

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> seqs = [SimulatedSequence(SimConfig(frames=6, actors=6), seed=s) for s in (0, 1)]
        >>> judged = judge_sequences(seqs, "simulated", steps=(1,))
        >>> len(judged[1].kind) == sum(len(judge_sequence(s, "simulated", steps=(1,))[1].kind) for s in seqs)
        True
    """
    parts: dict[int, list[Judged]] = {}
    jobs = [(item, source, config, classes, steps, missed is not None) for item in sequences]
    done = (lambda i: on_sequence()) if on_sequence is not None else None
    for judged, seq_missed in map_sequences(_judge_one, jobs, engine, done):
        for k, j in judged.items():
            parts.setdefault(k, []).append(j)
        if missed is not None:
            missed.extend(seq_missed)
    return {k: Judged.concatenate(v) for k, v in parts.items()}


def auroc(scores: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of scores as a detector of the positives (ties count half).

    Args:
        scores: (N,) scores, higher meaning more likely positive.
        positive: (N,) bool.

    Returns:
        The AUROC in [0, 1]; NaN without both classes.

    Example:
        >>> auroc(np.array([0.9, 0.8, 0.3, 0.3]), np.array([True, False, True, False]))
        0.625
    """
    from scipy.stats import rankdata

    scores = np.asarray(scores, dtype=np.float64)
    positive = np.asarray(positive, dtype=bool)
    n_pos, n_neg = int(positive.sum()), int((~positive).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = rankdata(scores)
    return float((ranks[positive].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def separation(j: Judged, kinds: tuple[str, ...]) -> dict:
    """How well the confidence tells correct associations from those of ``kinds``: the mean
    confidence of each and the AUROC of confidence as a detector of correct ones among both."""
    ok, bad = j.kind == "correct", np.isin(j.kind, kinds)
    both = ok | bad
    a = auroc(j.confidence[both], ok[both])
    return {"mean_conf_correct": float(j.confidence[ok].mean()) if ok.any() else None,
            "mean_conf_these": float(j.confidence[bad].mean()) if bad.any() else None,
            "n": int(bad.sum()), "auroc": None if np.isnan(a) else a}


def summarize(j: Judged, bins: int = 10) -> dict:
    """Numbers of one group: means, AUROC, counts (per kind too), the separation of correct
    associations from association errors and from carried false positives, the reliability
    curve."""
    c, ok = j.confidence, j.correct
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(c, edges) - 1, 0, bins - 1)
    reliability = []
    for b in range(bins):
        sel = which == b
        reliability.append({"low": float(edges[b]), "high": float(edges[b + 1]), "n": int(sel.sum()),
                            "fraction_correct": float(ok[sel].mean()) if sel.any() else None})
    return {
        "mean_conf_correct": float(c[ok].mean()) if ok.any() else None,
        "mean_conf_incorrect": float(c[~ok].mean()) if (~ok).any() else None,
        "auroc": None if np.isnan(a := auroc(c, ok)) else a,
        "n_correct": int(ok.sum()),
        "n_incorrect": int((~ok).sum()),
        "kinds": {k: int((j.kind == k).sum()) for k in KINDS},
        "association_errors": separation(j, ERROR_KINDS),
        "carried_false_positives": separation(j, ("fp_to_fp",)),
        "reliability": reliability,
    }


def report_numbers(judged: dict[int, Judged], classes=CLASSES, missed: list | None = None) -> dict:
    """The report's numbers of judged associations: per class and over all, the mean confidence of
    correct and wrong associations, AUROC, counts per kind, the separation of correct ones from
    association errors and from carried false positives, and the reliability curve.

    Args:
        judged: k -> :class:`Judged` (:func:`judge_sequences`).
        classes: the classes reported (those with pairs).
        missed: the missed matches :func:`judge_sequences` collected; counts 0 without them.

    Returns:
        ``{"ac": {class|"all": summary}, "cac": {k: {class|"all": summary}}, "missed": {class|"all": count}}``.

    Example:
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> missed = []
        >>> judged = judge_sequences([SimulatedSequence(SimConfig(frames=10, actors=8))], "simulated", missed=missed)
        >>> numbers = report_numbers(judged, missed=missed)
        >>> sorted(numbers), sorted(numbers["cac"]), numbers["ac"]["all"]["n_correct"] > 0
        (['ac', 'cac', 'missed'], ['1', '10', '2', '5'], True)
    """
    def by_class(j: Judged) -> dict:
        out = {c: summarize(j.select(j.class_name == c)) for c in classes if (j.class_name == c).any()}
        out["all"] = summarize(j)
        return out

    rows = missed or []
    counts = {c: sum(1 for m in rows if m[0] == c) for c in classes}
    counts["all"] = len(rows)
    return {"ac": by_class(judged[1]), "cac": {str(k): by_class(v) for k, v in judged.items()}, "missed": counts}
