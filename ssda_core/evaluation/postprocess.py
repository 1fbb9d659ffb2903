"""One post-processing for every tracker's output before it is scored (issue 31: HOTA compared
like for like). HOTA counts every reported box, so dropping low-score boxes moves it; a
comparison is fair only when each tracker's results go through the same filter.

Two filters, by what they may look at:

- ``box`` (online, causal): a box is kept when its own written score reaches the threshold.
  Nothing after its frame is used, so an online tracker could have reported exactly this.
- ``track-mean`` (offline): a whole track is kept when the mean of its boxes' scores reaches
  the threshold. The mean includes the track's future boxes: label it offline wherever it
  appears.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from ssda_core.errors import ConfigError

__all__ = ["SCORE_FILTERS", "ScoreFilter", "filter_results"]

ScoreFilter = Literal["box", "track-mean"]
SCORE_FILTERS: tuple[str, ...] = ("box", "track-mean")


def _kept(objects, thresholds: dict[str, float], by: str) -> np.ndarray:
    from ssda_core.evaluation.kitti_mot import track_mean_score

    keep = np.ones(len(objects), bool)
    types = np.char.lower(objects.types.astype(str))  # once, not per class
    for cls, t in thresholds.items():
        rows = types == cls.lower()
        if not rows.any():
            continue
        score = objects.scores[rows]
        if by == "track-mean":
            score = track_mean_score(objects.track_ids[rows], score)
        keep[np.nonzero(rows)[0][score < t]] = False
    return keep


def filter_results(results: str | Path, out: str | Path, thresholds: dict[str, float], by: ScoreFilter = "box") -> Path:
    """Write a KITTI results folder (``<Class>/SSSS.txt`` or ``SSSS.txt``, 18 columns) to ``out``
    with the low-score boxes of each class dropped, every other row and file as it was.

    Args:
        results: the results folder, any tracker's.
        out: the folder written (its files' paths relative to it as in ``results``).
        thresholds: class -> the lowest score kept (classes not named are kept whole).
        by: ``box`` (each box's own score: online) or ``track-mean`` (each track's mean score:
            offline, it uses the track's future boxes).

    Returns:
        ``out``.

    Raises:
        ConfigError: an unknown filter.
        DataFormatError: a results file that is not 18 columns (names the file and line).

    Example:
        >>> import pathlib
        >>> (pathlib.Path("res") / "Car").mkdir(parents=True, exist_ok=True)
        >>> rows = [f"{f} {t} Car 0 0 -1 10 10 50 50 1.5 1.6 3.9 1 1.6 10 0 {s}" for f, t, s in ((0, 1, 0.2), (1, 1, 0.9), (0, 2, 0.8))]
        >>> _ = (pathlib.Path("res") / "Car" / "0000.txt").write_text("\\n".join(rows) + "\\n")
        >>> def kept(by):
        ...     out = filter_results("res", f"res-{by}", {"Car": 0.5}, by)
        ...     return [line.split()[:2] for line in (out / "Car" / "0000.txt").read_text().splitlines()]
        >>> kept("box")
        [['1', '1'], ['0', '2']]
        >>> kept("track-mean")
        [['0', '1'], ['1', '1'], ['0', '2']]
    """
    from ssda_core.data.kitti import format_object_rows, read_objects

    if by not in SCORE_FILTERS:
        raise ConfigError(f"score filter must be one of {', '.join(SCORE_FILTERS)}, got {by!r}", field="score_filter")
    results, out = Path(results), Path(out)
    files = sorted(results.glob("*.txt")) + sorted(results.glob("*/*.txt"))
    for path in files:
        objects = read_objects(path, with_score=True)
        target = out / path.relative_to(results)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(format_object_rows(objects.select(_kept(objects, thresholds, by)), with_score=True))
    return out
