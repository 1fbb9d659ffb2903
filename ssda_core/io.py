"""Atomic file writing and the association-record store."""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import DataFormatError, SsdaError


@contextmanager
def atomic_path(path: str | Path, suffix: str = ""):
    """Yield a temporary path beside ``path``; on success rename it onto ``path``, otherwise
    delete it. A reader never sees a half-written file under the final name."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or ".tmp", dir=path.parent)
    except OSError as e:
        raise SsdaError(f"{path}: cannot write ({e.strerror})") from None
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_json(path: str | Path, missing: str = "file not found"):
    """Parse a JSON file; a missing or malformed one raises a typed error naming the file (and line)."""
    import json

    from .errors import MissingDataError

    path = Path(path)
    if not path.is_file():
        raise MissingDataError(path, missing)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DataFormatError(path, f"invalid JSON: {e.msg}", e.lineno) from None


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


_RECORD_ARRAYS = ("track_ids", "detection_indices", "predicted", "updated", "born", "born_detections")


def save_records(path: str | Path, records) -> None:
    """Store a sequence's :class:`~ssda_core.tracking.AssociationRecord` list in one ``.npz``:
    per-record arrays concatenated, with counts to split them again."""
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
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **data)


def load_records(path: str | Path):
    from .tracking import AssociationRecord

    path = Path(path)
    try:
        z = np.load(path)
        d = {k: z[k] for k in z.files}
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
