"""Association records on disk: a sequence's per-frame :class:`AssociationRecord` list in one
``.npz`` (what ``track`` writes under ``records/`` and the debugger and report read)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ssda_core.errors import DataFormatError
from ssda_core.io import atomic_path
from ssda_core.tracking.tracker import AssociationRecord

_RECORD_ARRAYS = ("track_ids", "detection_indices", "predicted", "updated", "born", "born_detections")


def save_records(path: str | Path, records) -> None:
    """Store a sequence's :class:`~ssda_core.tracking.tracker.AssociationRecord` list in one
    ``.npz`` (per-record arrays concatenated, with counts to split them again), atomically.

    Args:
        path: the ``.npz`` file to write.
        records: the records, in frame order.

    Example:
        >>> import tempfile
        >>> from ssda_core.sim import SimConfig, SimulatedSequence
        >>> from ssda_core.tracking import track_frames
        >>> seq = SimulatedSequence(SimConfig(frames=3, actors=3))
        >>> records = [r for step in track_frames(seq, "gt") for r in step.output.records]
        >>> path = tempfile.mkdtemp() + "/0000.npz"
        >>> save_records(path, records)
        >>> back = load_records(path)
        >>> len(back) == len(records), all(np.array_equal(a.matches, b.matches) for a, b in zip(records, back))
        (True, True)
    """
    write_record_arrays(path, record_arrays(records))


def record_arrays(records) -> dict[str, np.ndarray]:
    """The flat arrays a record file holds (per-record arrays concatenated, with counts to split
    them again), from a list of records."""
    recs = list(records)
    data = {
        "frame": np.array([r.frame for r in recs], np.int64),
        "class_name": np.array([r.class_name for r in recs], dtype=str),
        "n_tracks": np.array([len(r.track_ids) for r in recs], np.int64),
        "n_detections": np.array([len(r.detection_indices) for r in recs], np.int64),
        "n_matches": np.array([len(r.matches) for r in recs], np.int64),
        "n_born": np.array([len(r.born) for r in recs], np.int64),
        "mahalanobis": np.concatenate([r.mahalanobis.ravel() for r in recs]) if recs else np.zeros(0),
        "association": np.concatenate([r.association.ravel() for r in recs]) if recs else np.zeros(0),
        "matches": np.concatenate([r.matches.reshape(-1, 2) for r in recs]) if recs else np.zeros((0, 2), np.int64),
        "confidence": np.concatenate([r.confidence for r in recs]) if recs else np.zeros(0),
    }
    for name in _RECORD_ARRAYS:
        parts = [getattr(r, name) for r in recs]
        data[name] = np.concatenate(parts) if parts else np.zeros(0)
    return data


def write_record_arrays(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write :func:`record_arrays`' arrays (or :class:`~ssda_core.tracking.tracker.SequenceOutput`'s
    records) to one ``.npz``, atomically.

    Stored uncompressed, and the association matrix left out where it is the Mahalanobis one
    (tracking on the Mahalanobis distance): measured on the dense benchmark's records, deflate
    saved a third of the bytes (floats compress badly) at 28 times the writing time, which was
    then longer than the tracking (issue 32)."""
    arrays = dict(arrays)
    if arrays.get("association") is arrays.get("mahalanobis") or np.array_equal(arrays["association"], arrays["mahalanobis"], equal_nan=True):
        del arrays["association"]
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


def load_records(path: str | Path):
    """Read what :func:`save_records` wrote.

    Args:
        path: an association-record ``.npz`` (``track`` writes one per sequence under ``records/``).

    Returns:
        The :class:`~ssda_core.tracking.tracker.AssociationRecord` list, in the order saved.

    Raises:
        DataFormatError: the file is not an association-record file (``allow_pickle`` stays off:
            loading never runs code from it).

    Example:
        >>> import tempfile
        >>> save_records(tempfile.mkdtemp() + "/empty.npz", [])
        >>> load_records(tempfile.mkdtemp() + "/missing.npz")
        Traceback (most recent call last):
        ...
        ssda_core.errors.DataFormatError: ...missing.npz: not an association-record file (FileNotFoundError)
    """
    path = Path(path)
    try:
        z = np.load(path)
        d = {k: z[k] for k in z.files}
        d.setdefault("association", d["mahalanobis"])  # left out where it is the Mahalanobis matrix
    except (OSError, ValueError, KeyError) as e:
        raise DataFormatError(path, f"not an association-record file ({type(e).__name__})") from None
    out = []
    o = dict.fromkeys(("t", "d", "m", "b", "md"), 0)
    for i in range(len(d["frame"])):
        nt, nd, nm, nb = (int(d[k][i]) for k in ("n_tracks", "n_detections", "n_matches", "n_born"))
        out.append(
            AssociationRecord(
                frame=int(d["frame"][i]),
                class_name=str(d["class_name"][i]),
                track_ids=d["track_ids"][o["t"]:o["t"] + nt].astype(np.int64),
                detection_indices=d["detection_indices"][o["d"]:o["d"] + nd].astype(np.int64),
                mahalanobis=d["mahalanobis"][o["md"]:o["md"] + nt * nd].reshape(nt, nd),
                association=d["association"][o["md"]:o["md"] + nt * nd].reshape(nt, nd),
                matches=d["matches"][o["m"]:o["m"] + nm].astype(np.int64).reshape(-1, 2),
                confidence=d["confidence"][o["m"]:o["m"] + nm],
                predicted=d["predicted"][o["t"]:o["t"] + nt].reshape(-1, 7),
                updated=d["updated"][o["t"]:o["t"] + nt].reshape(-1, 7),
                born=d["born"][o["b"]:o["b"] + nb].astype(np.int64),
                born_detections=d["born_detections"][o["b"]:o["b"] + nb].astype(np.int64),
            )
        )
        o["t"] += nt
        o["d"] += nd
        o["m"] += nm
        o["b"] += nb
        o["md"] += nt * nd
    return out
