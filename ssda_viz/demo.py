"""The demo: :func:`ssda_core.pipelines.demo.run_demo_pipeline`, then its report, its Rerun
recording of the last test sequence (tracked with the trained embedding's hard negatives) with
headless renders, and a summary that says what was found."""

from __future__ import annotations

import json
import time
from pathlib import Path

from ssda_core.embedding import AssociationModel, crop_embedder
from ssda_core.io import output_folder, write_text_atomic
from ssda_core.pipelines import (
    DemoConfig,
    Progress,
    Stage,
    effect_words,
    no_progress,
    run_demo_pipeline,
)
from ssda_core.sim import with_whole_sweeps
from ssda_core.tracking import LearnedAssociation
from ssda_viz.debugger import RenderOptions, record_sequence
from ssda_viz.recording import rerun_command
from ssda_viz.report import render_report, write_report

ASSOCIATIONS = ("motion", "motion + score", "motion + score + appearance")


def run_demo(out: str | Path, config: DemoConfig = DemoConfig(), compute=None, render_every: int = 20,
             stage: Stage = lambda _t: None, progress: Progress = no_progress, overwrite: bool = False) -> tuple[str, dict]:
    """Run the demo into ``out``; returns the summary (also written to ``out``/summary.md) and
    its numbers (also ``out``/summary.json). Built under ``OUT.partial-*`` and renamed at the
    end (:func:`ssda_core.io.output_folder`); an earlier demo at ``out`` (its marker names
    ``demo``) is replaced, any other non-empty folder refused, ``overwrite`` or not."""
    out = Path(out)
    with output_folder(out, overwrite, "demo", replace_own=True) as tmp:
        return _run_demo(out, tmp, config, compute, render_every, stage, progress)


def _run_demo(out: Path, tmp: Path, config: DemoConfig, compute, render_every: int, stage: Stage,
              progress: Progress) -> tuple[str, dict]:
    """The demo built in ``tmp``; what it prints and records names ``out``, where it will be."""
    start = time.perf_counter()
    r = run_demo_pipeline(tmp, config, compute, stage, progress)
    stage("writing the confidence-vs-correctness report")
    write_report(tmp / "report.html", render_report("Association confidence vs correctness: the demo's test split", r.judged, r.numbers,
                                                    sequence_command=f"ssda-viz sequence {out / 'data'} --detections simulated"))
    stage("recording the last test sequence for the Rerun debugger, with renders, tracked with the appearance model it trained")
    seq = with_whole_sweeps(r.dataset.sequence(r.dataset.split_ids("test")[-1]), r.data)
    # The recording tracks as the demo's appearance arm does: on the association score fitted on
    # val with the trained embedding's appearance term.
    appearance = LearnedAssociation(AssociationModel.load(tmp / "association_appearance.json"),
                                    crop_embedder(r.model, compute=r.compute))
    with progress(seq.num_frames, "recording") as advance:
        rec = record_sequence(seq, "simulated", tmp / "demo.rrd", properties={"dataset": str(out / "data"),
                              "association": "motion + score + appearance"}, classes=("Car",), point_stride=2,
                              render=RenderOptions(tmp / "renders", render_every, "bev"), on_frame=advance, embedding=r.model,
                              compute=r.compute, association=appearance)
    a = r.numbers["ac"]["all"]
    lines = ["# ssda demo", "",
             f"SOT accuracy (Car, test split, {r.sot_choices} choices of {r.sot_tracks} tracks): trained "
             f"{r.sot['trained']:.2f} %, random-init {r.sot['random-init']:.2f} %, random choice {r.sot['random-choice']:.2f} %.",
             f"Trained minus random-init: {effect_words(r.sot_effect, 'points')} "
             "(95 % interval, paired, bootstrap over the test tracks; one seed).", "",
             f"Tracking the test split ({_sequences(r.test_sequences)} at {1 / r.dataset.frame_period:g} Hz, where motion alone makes "
             f"{_per_100(r.tracking)} ID switches per 100 Car truth tracks; association scores fitted on val):", "",
             "| class | association | AMOTA | sAMOTA | ID switches |", "|---|---|---|---|---|"]
    for row in ASSOCIATIONS:
        m = r.tracking[row]
        lines.append(f"| Car | {row} | {m['AMOTA']:.2f} | {m['sAMOTA']:.2f} | {m['IDS']:.0f} |")
    lines += ["", f"Appearance minus motion-only AMOTA: {effect_words(r.tracking_effect, 'points')} "
              f"(95 % interval over the test split's {_sequences(r.test_sequences)})."
              + (" Motion alone made no ID switch here, so appearance had nothing to fix; the paper's 2 Hz key "
                 "frames (--setting 2hz) are where it does." if r.tracking["motion"]["IDS"] == 0 else ""), "",
              f"Confidence: mean AC {a['mean_conf_correct']:.3f} for correct vs "
              f"{(a['mean_conf_incorrect'] or float('nan')):.3f} for incorrect associations, AUROC {a['auroc'] or float('nan'):.3f}.", "",
              f"Files: {out / 'demo.rrd'} (Car, tracked with the appearance model; open with: "
              f"{rerun_command(out / 'demo.rrd')}), {out / 'report.html'}, "
              f"{len(rec.renders)} renders and a contact sheet in {out / 'renders'}, dataset {out / 'data'}.",
              f"Embedding on {r.compute.describe()}. Run time: {time.perf_counter() - start:.0f} s."]
    text = "\n".join(lines) + "\n"
    numbers = {"sot_accuracy": r.sot, "sot_choices": r.sot_choices, "sot_tracks": r.sot_tracks,
               "trained_minus_random_init": r.sot_effect.to_json(), "tracking_car": {k: r.tracking[k] for k in ASSOCIATIONS},
               "appearance_minus_motion_amota": r.tracking_effect.to_json() if r.tracking_effect else None,
               "frame_rate_hz": round(1 / r.dataset.frame_period, 6), "motion_ids_per_100_truth_tracks": r.tracking["motion_ids_per_100_tracks"],
               "mean_ac_correct": a["mean_conf_correct"], "mean_ac_incorrect": a["mean_conf_incorrect"], "auroc": a["auroc"],
               "recording": str(out / "demo.rrd"), "open": rerun_command(out / "demo.rrd"), "report": str(out / "report.html"),
               "compute": r.compute.describe(), "seconds": round(time.perf_counter() - start, 1)}
    write_text_atomic(tmp / "summary.md", text)
    write_text_atomic(tmp / "summary.json", json.dumps(numbers, indent=1) + "\n")
    return text, numbers


def _per_100(table: dict) -> str:
    v = table["motion_ids_per_100_tracks"]
    return "no" if v is None else f"{v:.1f}"


def _sequences(n: int) -> str:
    return f"{n} sequence" + ("" if n == 1 else "s")
