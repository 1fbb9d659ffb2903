"""``eval mot`` as one job: a results folder scored by the protocol of its dataset."""

from __future__ import annotations

from pathlib import Path

from ssda_core.errors import ConfigError
from ssda_core.pipelines.track import NUSCENES_RESULTS, native_format


def evaluate_tracking(dataset, results: Path, split: str | None, protocol: str | None = None, metrics: str = "clear",
                      classes: tuple[str, ...] | None = None, min_iou: float = 0.25,
                      exact_means: bool = False, min_score: dict[str, float] | None = None,
                      score_filter: str = "box") -> tuple[str, dict[str, dict[str, float]], str | None]:
    """``ssda-viz eval mot``: score a results folder on a split of a dataset, by the dataset's
    protocol.

    Args:
        dataset: a labelled dataset.
        results: the results folder (or a nuScenes results JSON).
        split: the split scored (``test`` once; None for all).
        protocol: "kitti" or "nuscenes"; the dataset's by default (a protocol it cannot be scored
            by is refused).
        metrics: "clear" (the KITTI 3D MOT table, 3D IoU >= ``min_iou``) or "hota" (TrackEval's
            HOTA table); KITTI protocol only.
        classes: the classes scored; the dataset's when None.
        min_iou: the CLEAR MOT match threshold.
        exact_means: each track's scores averaged once (the official evaluation re-averages them
            on every pass).
        min_score: class -> the lowest score kept, the same post-processing for any tracker's
            output (:func:`ssda_core.evaluation.postprocess.filter_results`); KITTI protocol only.
        score_filter: with ``min_score``: ``box`` (each box's own score, online) or
            ``track-mean`` (each track's mean, offline).

    Returns:
        (protocol, class -> metrics, the nuScenes eval set or None).

    Raises:
        ConfigError: a protocol the dataset cannot be scored by, or options it does not take.

    Example:
        >>> import tempfile
        >>> from ssda_core.data import open_dataset
        >>> from ssda_core.pipelines import track_dataset
        >>> from ssda_core.sim import SimConfig, write_dataset
        >>> folder = tempfile.mkdtemp()
        >>> dataset = open_dataset(write_dataset(folder + "/world", 1, SimConfig(frames=10, actors=8)))
        >>> _ = track_dataset(dataset, "simulated", folder + "/results")
        >>> protocol, table, _ = evaluate_tracking(dataset, folder + "/results", None)
        >>> protocol, "AMOTA" in table["Car"]
        ('kitti', True)
    """
    from ssda_core.evaluation.postprocess import SCORE_FILTERS

    if score_filter not in SCORE_FILTERS:
        raise ConfigError(f"score_filter must be one of {', '.join(SCORE_FILTERS)}, got {score_filter!r}", field="score_filter")
    native = native_format(dataset)
    protocol = protocol or native
    if protocol != native:
        raise ConfigError(f"protocol {protocol} needs a {protocol} dataset; {dataset.root} is {dataset.kind}", field="protocol")
    if protocol == "nuscenes":
        if metrics != "clear" or exact_means or min_iou != 0.25 or classes is not None or min_score:
            raise ConfigError("metrics, min_iou, exact_means, min_score and classes are options of the KITTI protocol (the "
                              "devkit scores every nuScenes tracking class by its own rules)", field="metrics",
                              also=("min_iou", "exact_means", "min_score", "classes"))
        from ssda_core.evaluation.nuscenes_eval import evaluate_nuscenes_tracking, summary_table

        path = results / NUSCENES_RESULTS if results.is_dir() else results
        eval_set = split if split not in (None, "val") else ("mini_val" if dataset.version.endswith("mini") else "val")
        return "nuscenes", summary_table(evaluate_nuscenes_tracking(dataset, path, eval_set)), eval_set
    if not 0.0 < min_iou <= 1.0:
        raise ConfigError(f"min_iou must be in (0, 1], got {min_iou}", field="min_iou")
    if min_score:
        import tempfile

        from ssda_core.evaluation.postprocess import filter_results

        with tempfile.TemporaryDirectory(prefix="ssda-filtered-") as tmp:
            return evaluate_tracking(dataset, filter_results(results, Path(tmp), min_score, score_filter), split, protocol,
                                     metrics, classes, min_iou, exact_means)
    if metrics == "hota":
        if exact_means or min_iou != 0.25:
            raise ConfigError("min_iou and exact_means are options of metrics clear (HOTA averages its own 19 thresholds)",
                              field="min_iou", also=("exact_means", "metrics"))
        from ssda_core.evaluation.hota import HOTA_CLASSES, check_hota_classes, evaluate_hota

        return "hota", evaluate_hota(dataset, results, split, check_hota_classes(classes or HOTA_CLASSES)), None
    from ssda_core.evaluation.kitti_mot import EvalConfig, evaluate_results

    table = evaluate_results(dataset, results, split, classes or tuple(dataset.classes),
                             EvalConfig(min_iou=min_iou, reaverage=not exact_means))
    return "kitti", table, None
