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
    """Truth id of each detection (-1: none): greedy on 3D IoU >= ``min_iou`` within a class."""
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


def judge_sequence(sequence, source: str, config: TrackerConfig | None = None, classes=CLASSES, steps=CAC_STEPS,
                   missed: list | None = None) -> dict[int, Judged]:
    """Run the tracker over a sequence and judge it: k -> judged k-step pairs (k = 1 is AC).
    ``missed`` (optional): a list to which each missed match is appended as (class, sequence,
    frame, track, truth object)."""
    history: dict[int, list[tuple[int, float, int, str]]] = {}  # track -> [(frame, AC, truth object, class)]
    for step in track_frames(sequence, source, config, classes):
        f, dets = step.index, step.detections
        truth = assign_to_truth(dets, step.frame.gt) if source != "gt" else dets.track_ids
        for rec in step.output.records:
            if missed is not None:
                last = {tid: h[-1][2] for tid in map(int, rec.track_ids) if (h := history.get(tid))}
                cols_truth = truth[rec.detection_indices] if len(rec.detection_indices) else np.zeros(0, np.int64)
                for row, col in missed_matches(rec.track_ids, rec.matches[:, 0] if len(rec.matches) else [], last, cols_truth):
                    missed.append((rec.class_name, sequence.name, f, int(rec.track_ids[row]), int(cols_truth[col])))
            for (row, col), ac in zip(rec.matches, rec.confidence):
                j = rec.detection_indices[col]
                history.setdefault(int(rec.track_ids[row]), []).append((f, float(ac), int(truth[j]), rec.class_name))
            for tid, col in zip(rec.born, rec.born_detections):
                history[int(tid)] = [(f, 1.0, int(truth[rec.detection_indices[col]]), rec.class_name)]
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
    """:func:`judge_sequence` over many sequences, each k's pairs concatenated in the
    sequences' order. ``engine`` ray (``sequences`` from :func:`~ssda_core.engine.sequence_jobs`):
    one task per sequence, the same judgement."""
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
    """Area under the ROC curve of ``scores`` as a detector of ``positive`` (ties count half);
    NaN without both classes."""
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
    """{"ac": {class|all: summary}, "cac": {k: {class|all: summary}}, "missed": {class|all: count}}
    (``missed`` as :func:`judge_sequences` collects it; counts 0 without it)."""
    def by_class(j: Judged) -> dict:
        out = {c: summarize(j.select(j.class_name == c)) for c in classes if (j.class_name == c).any()}
        out["all"] = summarize(j)
        return out

    rows = missed or []
    counts = {c: sum(1 for m in rows if m[0] == c) for c in classes}
    counts["all"] = len(rows)
    return {"ac": by_class(judged[1]), "cac": {str(k): by_class(v) for k, v in judged.items()}, "missed": counts}
