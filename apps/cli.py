"""``ssda-viz``: the command line. Thin commands over ssda_core and ssda_viz.

Every error on bad input is one line on stderr and exit code 2 (no traceback).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click
import typer

from ssda_core.errors import SsdaError

app = typer.Typer(
    name="ssda-viz",
    help="Self-supervised 3D data association (Wang et al., IROS 2020) with a Rerun visual debugger.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
eval_app = typer.Typer(help="Evaluate tracking results or embeddings.", no_args_is_help=True)
app.add_typer(eval_app, name="eval")

DatasetArg = typer.Argument(..., help="Dataset folder: KITTI tracking layout or the AV2 sample.", show_default=False)


def fail(message: str) -> None:
    """Raise the one-line error of bad input (exit code 2)."""
    raise SsdaError(message)


@app.command()
def info(
    dataset: Path = DatasetArg,
    split: str | None = typer.Option(None, help="Named split or comma list of sequence ids; all by default."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
) -> None:
    """Show what a dataset holds: sequences, frames, classes, track ids, detection sources."""
    from ssda_core.datasets import open_dataset
    from ssda_core.summary import dataset_summary

    summary = dataset_summary(open_dataset(dataset), split)
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
        return
    typer.echo(f"dataset     {summary['dataset']} ({summary['kind']})")
    typer.echo(f"sequences   {summary['sequences']}  ({', '.join(str(i) for i in summary['sequence_ids'])})")
    typer.echo(f"frames      {summary['frames']}")
    typer.echo(f"track ids   {summary['track_ids']}")
    typer.echo(f"points      {'yes' if summary['has_points'] else 'no'}")
    typer.echo("classes     " + ("none" if not summary["classes"] else ""))
    for name, c in summary["classes"].items():
        typer.echo(f"  {name:<16} {c['boxes']:>8} boxes {c['track_ids']:>6} tracks")
    typer.echo("detections  " + ("none" if not summary["detections"] else ""))
    for source, counts in summary["detections"].items():
        typer.echo(f"  {source}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    typer.echo("splits      " + "; ".join(f"{k}: {len(v)}" for k, v in summary["splits"].items()))


CLASS_HELP = "Comma list of classes (Car, Pedestrian, Cyclist)."


def parse_classes(text: str) -> tuple[str, ...]:
    from ssda_core.boxes import CLASSES

    out = []
    for part in text.split(","):
        name = part.strip()
        if not name:
            continue
        match = [c for c in CLASSES if c.lower() == name.lower()]
        if not match:
            fail(f"--classes: unknown class {name!r}; known: {', '.join(CLASSES)}")
        out.append(match[0])
    if not out:
        fail("--classes: no class given")
    return tuple(out)


def _progress(total: int, description: str):
    """A rich progress bar on stderr; yields a callable that advances it by one."""
    from contextlib import contextmanager

    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    @contextmanager
    def bar():
        with Progress(
            TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            console=Console(stderr=True), transient=False,
        ) as progress:
            task = progress.add_task(description, total=total)
            yield lambda: progress.advance(task)

    return bar()


@app.command()
def simulate(
    out: Path = typer.Argument(..., help="Output dataset folder (KITTI tracking layout).", show_default=False),
    sequences: int = typer.Option(4, help="Number of sequences."),
    frames: int = typer.Option(100, help="Frames per sequence (10 Hz)."),
    actors: int = typer.Option(20, help="Actors per sequence (moving and parked)."),
    seed: int = typer.Option(0, help="Random seed: the same seed gives byte-identical files."),
    classes: str = typer.Option("Car,Pedestrian,Cyclist", help=CLASS_HELP),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace OUT if it exists and is not empty."),
) -> None:
    """Simulate a LiDAR world with a simulated detector; write it in the KITTI tracking layout."""
    from ssda_core.sim import SimConfig, write_dataset

    if sequences < 1:
        fail(f"--sequences must be at least 1, got {sequences}")
    config = SimConfig(frames=frames, actors=actors, classes=parse_classes(classes))
    with _progress(sequences * frames, "simulating") as advance:
        write_dataset(out, sequences, config, seed, overwrite, on_frame=advance)
    typer.echo(f"wrote {sequences} sequences x {frames} frames to {out} (detections: simulated; splits.json: train/val/test)")


@app.command()
def track(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source under DATASET/detections/, or 'gt' for ground-truth boxes."),
    out: Path = typer.Option(..., help="Output folder: <Class>/SSSS.txt results and records/SSSS.npz."),
    split: str | None = typer.Option(None, help="Named split or comma list of sequence ids; all by default."),
    classes: str = typer.Option("Car,Pedestrian,Cyclist", help=CLASS_HELP),
    covariance: Path | None = typer.Option(None, help="Tracker config JSON from fit-covariance; the shipped KITTI/PointRCNN fit by default."),
    matching: str | None = typer.Option(None, help="Override the matching of every class: greedy or hungarian."),
) -> None:
    """Track detections with the probabilistic Kalman tracker; write KITTI results and association records."""
    from ssda_core.datasets import open_dataset
    from ssda_core.pipeline import track_dataset
    from ssda_core.tracking import TrackerConfig

    ds = open_dataset(dataset)
    if detections != "gt" and detections not in ds.detection_sources:
        fail(f"{dataset}: no detection source {detections!r}; available: {', '.join(ds.detection_sources) or 'none'} (or gt)")
    config = TrackerConfig.load(covariance) if covariance else TrackerConfig.default()
    if matching is not None:
        if matching not in ("greedy", "hungarian"):
            fail(f"--matching must be greedy or hungarian, got {matching!r}")
        config = config.with_overrides(matching=matching)
    class_names = parse_classes(classes)
    for c in class_names:
        config.for_class(c)
    sequences = ds.sequences(split)
    total = sum(s.num_frames for s in sequences)
    with _progress(total, "tracking") as advance:
        counts = track_dataset(ds, detections, out, split, class_names, config, on_frame=advance)
    typer.echo(f"wrote {sum(counts.values())} track boxes ({', '.join(f'{k} {v}' for k, v in counts.items())}) "
               f"for {len(sequences)} sequences to {out}")


@app.command("fit-covariance")
def fit_covariance(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source under DATASET/detections/."),
    split: str = typer.Option("train", help="Split to fit on (never the evaluation split)."),
    out: Path = typer.Option(..., help="Output JSON (tracker config with P0, Q, R per class)."),
    classes: str = typer.Option("Car,Pedestrian,Cyclist", help=CLASS_HELP),
) -> None:
    """Estimate the tracker's per-class P0, Q, R from ground truth and detections (Chiu et al.)."""
    from ssda_core.covariance import fit_covariances
    from ssda_core.datasets import open_dataset
    from ssda_core.io import write_text_atomic

    ds = open_dataset(dataset)
    if detections not in ds.detection_sources:
        fail(f"{dataset}: no detection source {detections!r}; available: {', '.join(ds.detection_sources) or 'none'}")
    config, counts = fit_covariances(ds.sequences(split), detections, parse_classes(classes))
    payload = {"source": {"dataset": str(dataset), "detections": detections, "split": split, "counts": counts},
               "classes": config.to_json()}
    write_text_atomic(out, json.dumps(payload, indent=1) + "\n")
    typer.echo(f"wrote {out}: " + ", ".join(f"{c} ({v['matched_detections']} matched detections)" for c, v in counts.items()))


@eval_app.command("mot")
def eval_mot(
    dataset: Path = DatasetArg,
    results: Path = typer.Option(..., help="Results folder: <Class>/SSSS.txt (or SSSS.txt) in the 18-column KITTI format."),
    split: str = typer.Option("val", help="Named split or comma list of sequence ids."),
    classes: str = typer.Option("Car,Pedestrian,Cyclist", help=CLASS_HELP),
    min_iou: float = typer.Option(0.25, help="3D IoU a match needs (0.25, 0.5, 0.7)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object: class -> metric -> value."),
) -> None:
    """Evaluate KITTI 3D MOT results (sAMOTA, AMOTA, AMOTP, MOTA, MOTP, IDS, FRAG, FP, FN)."""
    from ssda_core.datasets import open_dataset
    from ssda_core.mot_eval import EvalConfig, evaluate_results

    if not 0.0 < min_iou <= 1.0:
        fail(f"--min-iou must be in (0, 1], got {min_iou}")
    table = evaluate_results(open_dataset(dataset), results, split, parse_classes(classes), EvalConfig(min_iou=min_iou))
    if as_json:
        typer.echo(json.dumps(table, indent=2))
        return
    typer.echo(format_mot_table(table))


@app.command()
def demo(
    out: Path = typer.Option(Path("demo-out"), help="Output folder."),
    data: Path | None = typer.Option(
        None, help="KITTI tracking dataset with PointRCNN detections; default $SSDA_SHARED_DATA/kitti-tracking or ../shared/data/kitti-tracking."
    ),
) -> None:
    """Run the most complete pipeline so far: track KITTI val (PointRCNN) and evaluate 3D MOT."""
    import os
    import time

    from ssda_core.datasets import open_dataset
    from ssda_core.io import write_text_atomic
    from ssda_core.mot_eval import evaluate_results
    from ssda_core.pipeline import track_dataset

    if data is None:
        shared = Path(os.environ.get("SSDA_SHARED_DATA", Path.cwd().parent / "shared" / "data"))
        data = shared / "kitti-tracking"
    if not (data / "training").is_dir():
        fail(f"{data}: no KITTI tracking dataset here; pass --data (the built-in simulator is not part of ssda yet)")
    ds = open_dataset(data)
    sequences = ds.sequences("val")
    start = time.perf_counter()
    typer.echo(f"[1/2] tracking {len(sequences)} val sequences of {data} (PointRCNN detections)", err=True)
    with _progress(sum(s.num_frames for s in sequences), "tracking") as advance:
        track_dataset(ds, "pointrcnn", out / "tracks", "val", on_frame=advance)
    typer.echo("[2/2] evaluating KITTI 3D MOT (IoU 0.25, 40 recall thresholds)", err=True)
    table = evaluate_results(ds, out / "tracks", "val")
    text = format_mot_table(table)
    write_text_atomic(out / "mot_val.md", text + "\n")
    write_text_atomic(out / "mot_val.json", json.dumps(table, indent=2) + "\n")
    typer.echo(text)
    typer.echo(f"tracks: {out / 'tracks'}  metrics: {out / 'mot_val.md'}, {out / 'mot_val.json'}  ({time.perf_counter() - start:.0f} s)")


def format_mot_table(table: dict[str, dict[str, float]]) -> str:
    cols = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG", "FP", "FN")
    lines = ["| class | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for cls, m in table.items():
        cells = [f"{m[c]:.0f}" if c in ("IDS", "FRAG", "FP", "FN") else f"{m[c]:.2f}" for c in cols]
        lines.append(f"| {cls} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    """Console-script entry point: runs the app and turns bad input into one line + exit 2."""
    try:
        app(standalone_mode=False)
    except click.exceptions.Exit as e:
        sys.exit(e.exit_code)
    except click.ClickException as e:
        e.show()
        sys.exit(e.exit_code)
    except click.exceptions.Abort:
        typer.echo("aborted", err=True)
        sys.exit(130)
    except SsdaError as e:
        typer.echo(f"error: {e}", err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
