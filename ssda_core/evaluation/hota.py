"""HOTA on KITTI with TrackEval, as the KITTI tracking benchmark computes it.

The benchmark ranks trackers by HOTA (Luiten et al., IJCV 2021) on 2D image boxes, for Car and
Pedestrian only, through TrackEval's ``Kitti2DBox`` dataset: DontCare regions, Van as Car's and
Person as Pedestrian's distractor class, truncation > 0 / occlusion > 2 / boxes under 25 px
ignored. This module does not re-implement any of it: it writes the dataset's labels and a
results folder in the layout TrackEval reads (a temporary folder: ``gt/label_02``, a seqmap,
``trackers/ssda/data``) and runs TrackEval's own ``Evaluator`` on them.

Results files are the 18-column KITTI tracking results (``DIR/<Class>/SSSS.txt`` or
``DIR/SSSS.txt``) that ``track`` writes, whose 2D box column is the matched detection's.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import tempfile
from pathlib import Path

import numpy as np

from ssda_core.data.kitti import KittiObjects, format_object_rows
from ssda_core.errors import ConfigError, MissingDataError
from ssda_core.evaluation.kitti_mot import RESULTS_ID_STRIDE, results_rows

HOTA_CLASSES = ("Car", "Pedestrian")  # what TrackEval's KITTI 2D box evaluation (and the benchmark) ranks
# Summaries of the HOTA family: each is TrackEval's mean over the 19 localisation thresholds
# alpha = 0.05 ... 0.95, as its summary tables print them.
HOTA_METRICS = ("HOTA", "DetA", "AssA", "DetRe", "DetPr", "AssRe", "AssPr", "LocA")


def _trackeval():
    try:
        import trackeval
    except ImportError as err:
        raise ConfigError('HOTA needs TrackEval: pip install -e ".[eval]" (make setup installs it)') from err
    return trackeval


def check_hota_classes(classes) -> tuple[str, ...]:
    """The classes as TrackEval's KITTI evaluation names them; a one-line error for any other."""
    out = []
    for cls in classes:
        match = [c for c in HOTA_CLASSES if c.lower() == cls.lower()]
        if not match:
            raise ConfigError(f"metrics hota evaluates {' and '.join(HOTA_CLASSES)} only (as the KITTI benchmark "
                              f"and TrackEval's KITTI 2D box evaluation do), not {cls}", field="metrics")
        out.append(match[0])
    return tuple(out)


def _results_rows(results_dir: Path, classes, sequence) -> KittiObjects:
    # A tracker may number each class from 1: class k's ids are offset by k x the stride.
    parts = [dataclasses.replace(rows, track_ids=rows.track_ids + k * RESULTS_ID_STRIDE)
             for k, rows in enumerate(results_rows(results_dir, cls, sequence) for cls in classes)]
    return KittiObjects(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                           for f in dataclasses.fields(KittiObjects)})


def evaluate_hota(dataset, results_dir: str | Path, split: str | None = "val", classes=HOTA_CLASSES) -> dict[str, dict[str, float]]:
    """HOTA, DetA, AssA, DetRe, DetPr, AssRe, AssPr, LocA (each 0-1) of a results folder against
    a KITTI-format dataset's labels, over the split's sequences: class name -> metric -> value."""
    trackeval = _trackeval()
    classes = check_hota_classes(classes)
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise MissingDataError(results_dir, "results folder not found")
    sequences = dataset.sequences(split)
    with tempfile.TemporaryDirectory(prefix="ssda-hota-") as tmp:
        gt, trk = Path(tmp) / "gt", Path(tmp) / "trackers" / "ssda" / "data"
        (gt / "label_02").mkdir(parents=True)
        trk.mkdir(parents=True)
        seqmap = []
        for seq in sequences:
            if seq.labels is None:
                raise MissingDataError(seq.label_path, "label file not found (evaluation needs ground truth)")
            # Both written by ssda's own writer from what its parsers read: TrackEval's reader
            # sniffs the delimiter and wants the one-space layout of the KITTI files.
            (gt / "label_02" / f"{seq.name}.txt").write_text(format_object_rows(seq.labels, with_score=False))
            (trk / f"{seq.name}.txt").write_text(format_object_rows(_results_rows(results_dir, classes, seq), with_score=True))
            seqmap.append(f"{seq.name} empty 000000 {seq.num_frames:06d}\n")
        (gt / "evaluate_tracking.seqmap.ssda").write_text("".join(seqmap))
        quiet = {"PRINT_CONFIG": False}
        evaluator = trackeval.Evaluator({**quiet, "USE_PARALLEL": False, "PRINT_RESULTS": False, "TIME_PROGRESS": False,
                                         "OUTPUT_SUMMARY": False, "OUTPUT_DETAILED": False, "PLOT_CURVES": False,
                                         "LOG_ON_ERROR": None, "BREAK_ON_ERROR": True})
        data = trackeval.datasets.Kitti2DBox({**quiet, "GT_FOLDER": str(gt), "TRACKERS_FOLDER": str(trk.parent.parent),
                                              "OUTPUT_FOLDER": str(Path(tmp) / "out"), "TRACKERS_TO_EVAL": ["ssda"],
                                              "CLASSES_TO_EVAL": [c.lower() for c in classes], "SPLIT_TO_EVAL": "ssda"})
        with contextlib.redirect_stdout(io.StringIO()):  # TrackEval prints its progress
            res, _ = evaluator.evaluate([data], [trackeval.metrics.HOTA()])
    combined = res["Kitti2DBox"]["ssda"]["COMBINED_SEQ"]
    return {cls: {m: float(np.mean(combined[cls.lower()]["HOTA"][m])) for m in HOTA_METRICS} for cls in classes}
