"""``ssda-viz``: the command line. Thin commands over ssda_core and ssda_viz.

Every error on bad input is one line on stderr and exit code 2 (no traceback).
"""

from __future__ import annotations

import json
import math
import sys
from contextlib import nullcontext
from pathlib import Path

import typer
from typer._click.exceptions import NoArgsIsHelpError, UsageError

from ssda_core.errors import EngineError, SsdaError
from ssda_core.io import MACHINE_ERRNOS, OutputChangedError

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
experiment_app = typer.Typer(help="Run the paper's experiments on the built-in world.", no_args_is_help=True)
app.add_typer(experiment_app, name="experiment")

DatasetArg = typer.Argument(..., help="Dataset folder: KITTI tracking layout or the AV2 sample.", show_default=False)
DEVICE_HELP = ("Where the embedding runs: auto (a CUDA GPU if torch sees one, else the CPU), cpu or cuda. "
               "The precision follows the machine: bfloat16 only where it is native and measured faster.")


def DeviceOpt():  # noqa: N802 - a fresh typer option per command
    return typer.Option("auto", "--device", help=DEVICE_HELP)


def OverwriteOpt():  # noqa: N802
    return typer.Option(False, "--overwrite", help="Replace --out whole if it is not empty and this same command made it "
                        "(its .ssda-output.json says so); any other folder, an input of the command, the working or home "
                        "folder and anything above them are refused whatever the flags. The folder is built under "
                        "OUT.partial-* and renamed at the end: an interrupted run leaves nothing.")


def EngineOpt():  # noqa: N802
    return typer.Option("local", "--engine", help="local: every sequence in this process. ray: one Ray task per sequence, "
                        "on a local Ray started for the run or the cluster at --address; the same files either way "
                        "(needs the scale extra: pip install -e \".[scale]\").")


def WorkersOpt():  # noqa: N802
    return typer.Option(None, "--workers", help="With --engine ray: tasks in flight at once (and the CPUs of a local Ray). "
                        "Default: every CPU.", show_default=False)


def AddressOpt():  # noqa: N802
    return typer.Option(None, "--address", help="With --engine ray: an existing Ray cluster (auto, or ray://HOST:10001); "
                        "the dataset must be on storage every node sees.", show_default=False)


def engine_of(kind: str, workers: int | None, address: str | None):
    from ssda_core.engine import Engine

    return Engine(kind, workers, address)


def SweepsOpt():  # noqa: N802
    return typer.Option(1, "--sweeps", min=1, help="LiDAR sweeps a frame's points aggregate (nuScenes: the key frame's LIDAR_TOP sweep "
                        "and the ones before it, motion-compensated, as nuScenes detectors take 10; KITTI and AV2 frames are one sweep).")


def JsonOpt():  # noqa: N802
    return typer.Option(False, "--json", help="Print the result as one JSON object (for scripts) instead of a line.")


SPLIT_RULE = ("Named split (train, val, test, from the dataset's splits) or a comma list of sequence ids. "
              "One rule sets every default: commands that learn use train, commands that score against the truth "
              "use val, commands that only run or show use all sequences; test is scored only when named.")


def SplitOpt(default: str | None):  # noqa: N802
    """The option itself defaults to None; :func:`pick_split` applies the rule's default."""
    said = "all sequences" if default is None else f"{default} (all sequences where the dataset has no {default} split)"
    return typer.Option(None, help=f"{SPLIT_RULE} Here: {said}.")


def pick_split(ds, split: str | None, default: str | None) -> str | None:
    """``split`` as given, else the rule's ``default`` where the dataset names it, else all
    (the AV2 sample, or a folder without splits, has only "all"; said on stderr)."""
    if split is not None or default is None:
        return split
    if default in ds.splits:
        return default
    typer.echo(f"{ds.name}: no {default!r} split; using all its sequences", err=True)
    return None


def emit(as_json: bool, result: dict, text: str) -> None:
    """The command's result: one JSON object with --json, else the human line."""
    typer.echo(json.dumps(result, indent=1, default=str) if as_json else text)


def compute_plan(device: str):
    """The device and precision for ``--device`` (a one-line error for cuda without a GPU)."""
    from ssda_core.embedding.compute import plan

    return plan(device)


def fail(message: str) -> None:
    """Raise the one-line error of bad input (exit code 2)."""
    raise SsdaError(message)


@app.command()
def info(
    dataset: Path = DatasetArg,
    split: str | None = SplitOpt(None),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
) -> None:
    """Show what a dataset holds: sequences, frames, classes, track ids, detection sources."""
    from ssda_core.data.datasets import open_dataset
    from ssda_core.data.summary import dataset_summary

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
    if summary["other_categories"]:
        typer.echo("other       labelled, outside the class set (counted here; not tracked or scored)")
        for name, c in summary["other_categories"].items():
            typer.echo(f"  {name:<16} {c['boxes']:>8} boxes {c['track_ids']:>6} tracks")
    typer.echo("detections  " + ("none" if not summary["detections"] else ""))
    for source, counts in summary["detections"].items():
        typer.echo(f"  {source}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    for source, folders in summary.get("other_class_folders", {}).items():
        typer.echo(f"  {source}: also folders of classes ssda does not know (not read): {', '.join(folders)}")
    typer.echo("splits      " + "; ".join(f"{k}: {len(v)}" for k, v in summary["splits"].items()))


def require_source(ds, dataset: Path, source: str, allow_gt: bool = True) -> None:
    """Fail (one line, exit 2) unless ``source`` is one of the dataset's detection sources (or gt)."""
    if allow_gt and source == "gt":
        return
    if source not in ds.detection_sources:
        fail(f"{dataset}: no detection source {source!r}; available: {', '.join(ds.detection_sources) or 'none'}"
             + (" (or gt)" if allow_gt else ""))


CLASS_HELP = ("Comma list of classes of the dataset's class set (KITTI, AV2 and the built-in world: Car, Pedestrian, "
              "Cyclist; nuScenes: car, truck, bus, trailer, motorcycle, bicycle, pedestrian). Default: all of them.")


def ClassesOpt():  # noqa: N802
    return typer.Option(None, help=CLASS_HELP, show_default=False)


def parse_min_score(text: str, classes: tuple[str, ...]) -> dict[str, float]:
    """``--min-score``: one number for every class, or ``Class=number`` pairs."""
    try:
        return dict.fromkeys(classes, _finite(float(text)))
    except ValueError:
        pass
    out = {}
    for part in text.split(","):
        name, sep, value = part.partition("=")
        match = [c for c in classes if c.lower() == name.strip().lower()]
        if not sep or not match:
            fail(f"--min-score: expected a number or Class=number pairs of {', '.join(classes)}, got {part.strip()!r}")
        try:
            out[match[0]] = _finite(float(value))
        except ValueError:
            fail(f"--min-score: {match[0]}'s threshold must be a finite number, got {value.strip()!r}")
    return out


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError(value)
    return value


def parse_classes(text: str | None, dataset=None) -> tuple[str, ...]:
    """``--classes`` against the dataset's class set (KITTI's and the simulator's: Car,
    Pedestrian, Cyclist; nuScenes: car, truck, bus, trailer, motorcycle, bicycle, pedestrian);
    None: all of the dataset's classes. Names match whatever their case."""
    from ssda_core.data.boxes import CLASSES

    known = tuple(getattr(dataset, "classes", CLASSES))
    if text is None:
        return known
    out = []
    for part in text.split(","):
        name = part.strip()
        if not name:
            continue
        match = [c for c in known if c.lower() == name.lower()]
        if not match:
            fail(f"--classes: unknown class {name!r}; this dataset's classes: {', '.join(known)}")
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
        console = Console(stderr=True)
        # Only on a terminal: piped stderr keeps to the result line (and an error's one line).
        with Progress(
            TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            console=console, transient=False, disable=not console.is_terminal,
        ) as progress:
            task = progress.add_task(description, total=total)
            yield lambda: progress.advance(task)

    return bar()


@app.command()
def simulate(
    legacy_out: Path | None = typer.Argument(None, help="Deprecated: give the folder with --out.", show_default=False, metavar="[OUT]"),
    out: Path | None = typer.Option(None, help="Output dataset folder."),
    fmt: str = typer.Option("kitti", "--format", help="kitti: the KITTI tracking layout (10 Hz). nuscenes: a v1.0-mini nuScenes "
                            "dataset the official devkit opens (every frame a LIDAR_TOP sweep, every 5th a 2 Hz key frame with "
                            "its annotations, detections/simulated.json; at most 10 scenes, named as the devkit's mini splits)."),
    sequences: int = typer.Option(4, help="Number of sequences."),
    frames: int = typer.Option(100, help="Frames per sequence (10 Hz)."),
    actors: int = typer.Option(20, help="Actors per sequence (moving and parked)."),
    seed: int = typer.Option(0, help="Random seed: the same seed gives byte-identical files."),
    classes: str = typer.Option("Car,Pedestrian,Cyclist", help=CLASS_HELP),
    overwrite: bool = OverwriteOpt(),
    as_json: bool = JsonOpt(),
) -> None:
    """Simulate a LiDAR world with a simulated detector; write it in the KITTI tracking layout or as nuScenes."""
    from ssda_core.sim.world import SimConfig, write_dataset

    if fmt not in ("kitti", "nuscenes"):
        fail(f"--format must be kitti or nuscenes, got {fmt!r}")
    if legacy_out is not None:
        if out is not None:
            fail("give the output folder once: --out DIR")
        typer.echo("simulate OUT is deprecated and will go in the next release: use simulate --out OUT", err=True)
        out = legacy_out
    if out is None:
        fail("missing --out: the dataset folder to write")

    config = SimConfig(frames=frames, actors=actors, classes=parse_classes(classes))
    if fmt == "nuscenes":
        from ssda_core.sim.nuscenes_format import scene_names, write_nuscenes_dataset

        scene_names(sequences)  # the limit, before any work
        with _progress(sequences * frames, "simulating") as advance:
            write_nuscenes_dataset(out, sequences, config, seed, overwrite, on_frame=advance)
    else:
        with _progress(sequences * frames, "simulating") as advance:
            write_dataset(out, sequences, config, seed, overwrite, on_frame=advance)
    emit(as_json, {"out": str(out), "format": fmt, "sequences": sequences, "frames": frames, "detections": "simulated"},
         f"wrote {sequences} sequences x {frames} frames to {out} ({fmt}; detections: simulated; splits.json: train/val/test)")


def parse_frames(text: str | None, n: int) -> tuple[int, int]:
    """``A:B`` (B exclusive; either may be empty) -> (start, stop) within [0, n]."""
    if text is None:
        return 0, n
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        a = int(parts[0]) if parts[0] else 0
        b = int(parts[1]) if parts[1] else n
    except ValueError:
        fail(f"--frames: expected A:B, got {text!r}")
    if a >= b and 0 <= a <= n and 0 <= b <= n:
        fail(f"--frames {text}: empty range; A must be below B (B is exclusive)")
    if not 0 <= a < b <= n:
        fail(f"--frames {text}: out of bounds; the sequence has frames 0..{n - 1} (B is exclusive)")
    return a, b


def sim_length(sim_frames: int | None, frames: str | None) -> int:
    """Frames of the built-in simulated sequence: ``--sim-frames``, else the end of ``--frames A:B``, else 60."""
    if sim_frames is not None:
        if not 1 <= sim_frames <= MAX_SIM_FRAMES:
            fail(f"--sim-frames must be 1..{MAX_SIM_FRAMES}, got {sim_frames}")
        return sim_frames
    end = frames.split(":")[-1].strip() if frames and ":" in frames else ""
    if end.isdigit() and 1 <= int(end) <= MAX_SIM_FRAMES:
        return int(end)
    return 60


MAX_SIM_FRAMES = 100_000  # about three hours of a 10 Hz sensor


def shown_sequence(dataset: Path | None, seq: str | None, detections: str | None, sim_frames: int | None,
                   frames: str | None, sweeps: int):
    """(dataset or None, sequence, detection source) that ``sequence`` and ``view`` show: DATASET's
    sequence SEQ (its first by default) and source (its first, else gt); with no DATASET the
    built-in simulated sequence (seed 0, detections 'simulated' by default)."""
    if dataset is None:
        if sweeps != 1:
            fail(f"--sweeps {sweeps}: the built-in simulated sequence has one sweep a frame (--sweeps is for a nuScenes DATASET)")
        from ssda_core.sim.world import SimConfig, SimulatedSequence

        source = detections or "simulated"
        if source not in ("simulated", "gt"):
            fail(f"the built-in sequence has detections 'simulated' (or gt), not {source!r}")
        return None, SimulatedSequence(SimConfig(frames=sim_length(sim_frames, frames)), seed=0), source
    from ssda_core.data.datasets import open_dataset

    ds = open_dataset(dataset, sweeps=sweeps)
    s = ds.sequence(seq if seq is not None else ds.sequence_ids[0])
    source = detections or (ds.detection_sources[0] if ds.detection_sources else "gt")
    require_source(ds, dataset, source)
    return ds, s, source


@app.command()
def sequence(
    dataset: Path | None = typer.Argument(None, help="Dataset folder; none: a short simulated sequence (seed 0) made in memory.", show_default=False),
    seq: str | None = typer.Option(None, help="Sequence id; the dataset's first by default."),
    detections: str | None = typer.Option(None, help="Detection source, or 'gt'; the dataset's first source (else gt) by default."),
    checkpoint: Path | None = typer.Option(None, help="Embedding checkpoint (from train): log anchor / positive / hardest-negative "
                                           "crops, and the appearance of an --association model that uses it."),
    classes: str | None = ClassesOpt(),
    covariance: Path | None = typer.Option(None, help="Tracker config JSON from fit-covariance, as for track."),
    matching: str | None = typer.Option(None, help="Override the matching of every class: greedy or hungarian."),
    association: Path | None = typer.Option(None, help="Association model from fit-association: track on it, as track does."),
    results: Path | None = typer.Option(None, help="Record this KITTI-format results folder (ssda's or any tracker's: "
                                        "<Class>/SSSS.txt or SSSS.txt) judged against the truth, instead of tracking."),
    compare: Path | None = typer.Option(None, help="With --results: a second results folder, recorded beside the first "
                                        "(world/compare) and judged the same way; the frames where their association "
                                        "errors differ are listed (log/compare, and printed)."),
    frames: str | None = typer.Option(None, help="Record frames A:B (B exclusive), e.g. 20:30; all by default. The "
                                      "sequence is still tracked and judged from frame 0, so the window shows what the "
                                      "full run does in it."),
    out: Path | None = typer.Option(None, help="Recording to write; default ssda_<dataset>_<seq>.rrd."),
    render: Path | None = typer.Option(None, help="Also write headless Open3D PNG renders (and a contact sheet) here."),
    render_every: int = typer.Option(10, help="Render every N-th frame."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace the --render folder whole if it is not empty and an "
                                   "earlier sequence --render made it (refused otherwise, and always for an input or a "
                                   "folder above one); it is built under DIR.partial-* and renamed at the end."),
    video: Path | None = typer.Option(None, help="With --render, also write the renders as an MP4 video (H.264), "
                                      "at 10 / --render-every frames a second."),
    view: str = typer.Option("bev", help="Render view: bev or chase."),
    point_stride: int = typer.Option(1, help="Log every N-th LiDAR point (smaller recordings)."),
    sim_frames: int | None = typer.Option(None, help="Frames of the built-in simulated sequence (no DATASET); default: the end of --frames, else 60. It is simulated as it is recorded, never held whole.", show_default=False),
    spawn: bool = typer.Option(False, "--spawn", help="Start the Rerun viewer and stream the recording into it live, as the file is written (needs a display)."),
    device: str = DeviceOpt(),
    as_json: bool = JsonOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Track a sequence and write a Rerun recording to debug it frame by frame."""
    import os

    from ssda_core.evaluation.judgement import describe_counts
    from ssda_viz.debugger import RenderOptions, record_sequence

    if view not in ("bev", "chase"):
        fail(f"--view must be bev or chase, got {view!r}")
    if render_every < 1 or point_stride < 1:
        fail("--render-every and --point-stride must be at least 1")
    if spawn and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        fail("--spawn: no display here (DISPLAY is not set); write the file and open it where there is one: rerun FILE.rrd")
    if compare is not None and results is None:
        fail("--compare DIR2 needs --results DIR (the first of the two results folders)")
    if results is not None and (association is not None or covariance is not None or matching is not None):
        fail("--results records a results folder: --association, --covariance and --matching do not apply")
    model, compute = None, None
    if checkpoint is not None:
        from ssda_core.embedding.train import load_model

        model, compute = load_model(checkpoint), compute_plan(device)
    learned = None
    if association is not None:
        from ssda_core.tracking.tracker import LearnedAssociation

        learned = LearnedAssociation(*_association_options(association, checkpoint, device))
    ds, s, source = shown_sequence(dataset, seq, detections, sim_frames, frames, sweeps)
    name = "sim" if ds is None else ds.name
    class_names = parse_classes(classes, ds)
    config = _tracker_config(covariance, matching, class_names)
    start, stop = parse_frames(frames, s.num_frames)
    tracks = others = None
    if results is not None:
        from ssda_core.evaluation.kitti_mot import results_boxes

        tracks = results_boxes(results, s, class_names)
        others = results_boxes(compare, s, class_names) if compare is not None else None
    path = out or Path(f"ssda_{name}_{s.name}.rrd")
    from ssda_core.io import check_output_file, output_folder

    inputs = [dataset, checkpoint, covariance, association, results, compare]
    check_output_file(path, inputs)
    if video is not None and render is None:
        fail("--video needs --render DIR (the PNGs the video is made of)")
    if video is not None and video.suffix.lower() != ".mp4":
        fail(f"--video {video}: write an .mp4 file")
    inside = video is not None and render is not None and video.resolve().is_relative_to(render.resolve())
    if video is not None and not inside:
        check_output_file(video, [*inputs, path])
    viewer_url = _spawn_viewer() if spawn else None
    # The renders' folder follows the output policy: built aside, renamed at the end, a
    # non-empty one refused unless --overwrite and made by sequence, never an input.
    with output_folder(render, overwrite, "sequence", [*inputs, path]) if render is not None else nullcontext() as render_tmp:
        # A video inside the renders' folder is built there too, and moves with it.
        video_at = render_tmp / video.resolve().relative_to(render.resolve()) if inside else video
        render_opts = RenderOptions(render_tmp, render_every, view, video=video_at) if render is not None else None
        # Tracked (and judged) from frame 0 whatever A is, so a window shows what the full run does there.
        with _progress(stop, "recording" if start == 0 else f"tracking from frame 0, recording {start}:{stop}") as advance:
            summary = record_sequence(
                s, source, path, (start, stop), {"dataset": str(dataset or "built-in simulation (seed 0)"), "ssda_version": _version()},
                config=config, classes=class_names, point_stride=point_stride, render=render_opts, on_frame=advance,
                embedding=model, viewer_url=viewer_url, compute=compute, association=learned, results=tracks, compare=others,
            )
    if render is not None:  # the paths where the renders are now
        summary.renders = [render / p.name for p in summary.renders]
        summary.contact_sheet = summary.contact_sheet and render / summary.contact_sheet.name
        summary.video = video
    from ssda_viz.recording import rerun_command

    size = os.path.getsize(summary.path)
    judged = s.gt is not None  # without truth there is nothing to judge: no error counts, not zero
    if as_json:
        emit(True, {"path": str(summary.path), "frames": summary.frames, "bytes": size, "judged": judged,
                    "points": bool(s.has_points), "association_errors": summary.errors if judged else None,
                    "judgement": summary.judgement if judged else None, "results": str(results) if results else None,
                    "compare": None if compare is None else {"results": str(compare), "judgement": summary.compare_judgement,
                                                              "differing_frames": summary.differing_frames},
                    "renders": [str(r) for r in summary.renders],
                    "contact_sheet": summary.contact_sheet and str(summary.contact_sheet),
                    "video": summary.video and str(summary.video), "open": rerun_command(summary.path)}, "")
        return
    judgement = describe_counts(summary.judgement) if judged else "no ground truth: associations not judged"
    typer.echo(f"wrote {summary.path} ({summary.frames} frames, {size / 1e6:.1f} MB, {size / max(summary.frames, 1) / 1e6:.2f} MB/frame; "
               f"{judgement})")
    if compare is not None and judged:
        frames_text = ", ".join(map(str, summary.differing_frames[:30])) + (" ..." if len(summary.differing_frames) > 30 else "")
        typer.echo(f"A = {results}, B = {compare}: association errors differ in {len(summary.differing_frames)} frames"
                   + (f": {frames_text} (log/compare)" if summary.differing_frames else ""))
    if not s.has_points:
        typer.echo("no point clouds in this sequence: the recording holds boxes only (no points, crops or hard negatives)")
    if summary.contact_sheet is not None:
        typer.echo(f"renders: {len(summary.renders)} PNGs in {render}, contact sheet {summary.contact_sheet}"
                   + (f", video {summary.video}" if summary.video else ""))
    typer.echo(f"open it with: {rerun_command(summary.path)}")


@app.command()
def view(
    dataset: Path | None = typer.Argument(None, help="Dataset folder; none: a short simulated sequence (seed 0) made in memory.", show_default=False),
    seq: str | None = typer.Option(None, help="Sequence id; the dataset's first by default."),
    detections: str | None = typer.Option(None, help="Detection source, or 'gt'; the dataset's first source (else gt) by default."),
    results: Path | None = typer.Option(None, help="Show this KITTI-format results folder (any tracker's) instead of tracking."),
    classes: str | None = ClassesOpt(),
    frames: str | None = typer.Option(None, help="Show frames A:B (B exclusive); all by default. Tracked and judged "
                                      "from frame 0 whatever A is, as the recording."),
    sim_frames: int | None = typer.Option(None, help="Frames of the built-in simulated sequence (no DATASET); default: the end of --frames, else 60. It is simulated as it is recorded, never held whole.", show_default=False),
    screenshot: Path | None = typer.Option(None, help="Render one frame of the window's 3D view (annotated) to this PNG and exit."),
    frame: int = typer.Option(0, help="With --screenshot: which frame (an index into --frames, from 0)."),
    width: int = typer.Option(1280, help="Window width in pixels (the 3D view is this minus the 330-pixel panel)."),
    height: int = typer.Option(800, help="Window height in pixels."),
    sweeps: int = SweepsOpt(),
) -> None:
    """Open a native Open3D window on a sequence: frame slider, play / pause, layer toggles (points, truth,
    detections, tracks, errors), and each track's id, AC history and judgement (pick it in the list). Needs a
    display (DISPLAY); with --screenshot it runs on a virtual one too (xvfb-run)."""
    import os

    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        fail("view needs a display (DISPLAY is not set); on a server: xvfb-run -a ssda-viz view ... --screenshot FILE.png, "
             "or record it: ssda-viz sequence ...")
    if width <= 330 + 64 or height < 64:
        fail(f"--width must be more than {330 + 64} and --height at least 64 pixels")
    if screenshot is not None:
        from ssda_core.io import check_output_file

        check_output_file(screenshot, [dataset, results])
    ds, s, source = shown_sequence(dataset, seq, detections, sim_frames, frames, sweeps)
    class_names = parse_classes(classes, ds)
    start, stop = parse_frames(frames, s.num_frames)
    if not 0 <= frame < stop - start:
        fail(f"--frame {frame} is out of bounds: the window shows {stop - start} frames (0..{stop - start - 1})")
    tracks = None
    if results is not None:
        from ssda_core.evaluation.kitti_mot import results_boxes

        tracks = results_boxes(results, s, class_names)
    from ssda_viz.window import SequenceWindow, collect

    with _progress(stop, "tracking and judging") as advance:
        views, history = collect(s, source, class_names, (start, stop), tracks, on_frame=advance)
    window = SequenceWindow(s, views, history, class_names, f"ssda view: {s.name}", width, height)
    if screenshot is not None:
        window.screenshot(screenshot, frame)
        window.close()
        typer.echo(f"wrote {screenshot} (frame {views[frame].index})")
        return
    window.run()


def _spawn_viewer(port: int = 9876) -> str:
    """Start the viewer that ships with rerun-sdk (the venv's, not whatever is on PATH) and
    return the URL to stream to."""
    import sys

    import rerun as rr

    local = Path(sys.executable).parent / "rerun"
    rr.spawn(port=port, connect=False, executable_path=str(local) if local.exists() else None)
    return f"rerun+http://127.0.0.1:{port}/proxy"


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ssda")
    except PackageNotFoundError:
        return "unknown"


@app.command()
def track(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source under DATASET/detections/, or 'gt' for ground-truth boxes."),
    out: Path = typer.Option(..., help="Output folder: <Class>/SSSS.txt results (nuScenes: tracking_results.json) and records/SSSS.npz."),
    split: str | None = SplitOpt(None),
    fmt: str | None = typer.Option(None, "--format", help="Results format: kitti (18-column files per class and sequence) or "
                                   "nuscenes (one tracking results JSON, as the devkit's evaluation reads). Default: the dataset's.",
                                   show_default=False),
    classes: str | None = ClassesOpt(),
    covariance: Path | None = typer.Option(None, help="Tracker config JSON from fit-covariance; the shipped KITTI/PointRCNN fit by default."),
    matching: str | None = typer.Option(None, help="Override the matching of every class: greedy or hungarian."),
    association: Path | None = typer.Option(None, help="Association model from fit-association: match on it (the Mahalanobis gate kept)."),
    checkpoint: Path | None = typer.Option(None, help="Embedding checkpoint, for an association model that uses appearance."),
    scores: str = typer.Option(
        "track-mean",
        help="Score column: 'track-mean' (each box gets its track's mean detection score, which is what the KITTI "
        "evaluation ranks by, written so that the evaluation's re-averaging cannot change it) or 'detection' "
        "(each box's own detection score, as AB3DMOT writes).",
    ),
    min_score: str | None = typer.Option(
        None, help="Drop written boxes whose score is below this: one number for every class, or per class, e.g. "
        "Car=3,Pedestrian=3 (with track-mean scores whole tracks go). For HOTA, which counts every box; the 3D MOT "
        "metrics rank by score themselves and want every track. Choose it on train (docs/evaluation.md)."),
    overwrite: bool = OverwriteOpt(),
    device: str = DeviceOpt(),
    engine: str = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    as_json: bool = JsonOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Track detections with the probabilistic Kalman tracker; write KITTI (or nuScenes) results and association records."""
    from ssda_core.data.datasets import open_dataset
    from ssda_core.pipelines.track import SCORE_MODES, track_dataset

    if scores not in SCORE_MODES:
        fail(f"--scores must be {' or '.join(SCORE_MODES)}, got {scores!r}")
    ds = open_dataset(dataset, sweeps=sweeps)
    require_source(ds, dataset, detections)
    native = "nuscenes" if ds.kind == "nuscenes" else "kitti"
    if fmt is not None and fmt not in ("kitti", "nuscenes"):
        fail(f"--format must be kitti or nuscenes, got {fmt!r}")
    if fmt is not None and fmt != native:
        fail(f"--format {fmt}: a {ds.kind} dataset's results are written as {native} (the format needs the dataset's "
             + ("calibration" if fmt == "kitti" else "sample tokens and ego poses") + ")")
    class_names = parse_classes(classes, ds)
    thresholds = parse_min_score(min_score, class_names) if min_score else None
    where = engine_of(engine, workers, address)
    config = _tracker_config(covariance, matching, class_names)
    sequences = ds.sequences(split)
    total = sum(s.num_frames for s in sequences)
    model, embedder = _association_options(association, checkpoint, device)
    with _progress(total, "tracking") as advance:
        counts = track_dataset(ds, detections, out, split, class_names, config, on_frame=advance,
                               association_model=model, embedder=embedder, scores=scores, overwrite=overwrite,
                               min_score=thresholds, engine=where, fmt=native, inputs=(covariance, association, checkpoint))
    emit(as_json, {"out": str(out), "sequences": len(sequences), "track_boxes": counts},
         f"wrote {sum(counts.values())} track boxes ({', '.join(f'{k} {v}' for k, v in counts.items())}) "
         f"for {len(sequences)} sequences to {out}")


@app.command("fit-covariance")
def fit_covariance(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source under DATASET/detections/."),
    split: str | None = SplitOpt("train"),
    out: Path = typer.Option(..., help="Output JSON (tracker config with P0, Q, R per class)."),
    classes: str | None = ClassesOpt(),
    engine: str = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    as_json: bool = JsonOpt(),
) -> None:
    """Estimate the tracker's per-class P0, Q, R from ground truth and detections (Chiu et al.)."""
    from ssda_core.data.base import frame_period
    from ssda_core.data.datasets import open_dataset
    from ssda_core.engine import sequence_jobs
    from ssda_core.io import check_output_file, write_text_atomic
    from ssda_core.tracking.covariance import fit_covariances

    check_output_file(out, [dataset])
    where = engine_of(engine, workers, address)
    ds = open_dataset(dataset)
    require_source(ds, dataset, detections, allow_gt=False)
    split = pick_split(ds, split, "train")
    dt = frame_period(ds.sequences(split))
    config, counts = fit_covariances(sequence_jobs(ds, split, where), detections, parse_classes(classes, ds), dt=dt, engine=where)
    payload = {"source": {"dataset": str(dataset), "detections": detections, "split": split, "frame_period_s": dt, "counts": counts},
               "classes": config.to_json()}
    write_text_atomic(out, json.dumps(payload, indent=1) + "\n")
    emit(as_json, {"out": str(out), "counts": counts},
         f"wrote {out}: " + ", ".join(f"{c} ({v['matched_detections']} matched detections)" for c, v in counts.items()))


@app.command("pseudo-label")
def pseudo_label(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source, or 'gt' for ground-truth boxes."),
    associations: str = typer.Option("tracker", help="tracker (self-/weakly supervised) or gt (the oracle)."),
    split: str | None = SplitOpt("train"),
    out: Path = typer.Option(..., help="Output folder for the shards."),
    classes: str | None = ClassesOpt(),
    min_points: int = typer.Option(20, help="Crops with fewer raw points are not used for training."),
    min_score: float | None = typer.Option(None, help="Keep only detections scored at least this high (before tracking). Default: all."),
    crop_box: str = typer.Option("auto", help="Cut each crop from: the detections' boxes smoothed along the whole track by the tracker's "
                                 "Kalman filter, forwards and backwards (rts); the tracker's box after each update (track); the detector's box "
                                 "(detection); a line fit over 3 frames either side (smoothed). auto: rts for a detector, detection for "
                                 "--detections gt (truth boxes are exact). With --associations gt all are the detection."),
    overwrite: bool = OverwriteOpt(),
    engine: str = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    as_json: bool = JsonOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Make pseudo-labels: tracks, per-frame association confidences and aligned crops, one shard per sequence."""
    from ssda_core.data.datasets import open_dataset
    from ssda_core.embedding.pseudo_labels import check_options, write_pseudo_labels

    where = engine_of(engine, workers, address)
    check_options(associations, crop_box)
    ds = open_dataset(dataset, sweeps=sweeps)
    require_source(ds, dataset, detections)
    split = pick_split(ds, split, "train")
    seqs = ds.sequences(split)
    with _progress(len(seqs), "pseudo-labelling sequences") as advance:
        summary = write_pseudo_labels(ds, detections, associations, out, split, parse_classes(classes, ds), min_points=min_points, on_sequence=advance, min_score=min_score, crop_box=crop_box, overwrite=overwrite, engine=where)
    emit(as_json, {"out": str(out), "detections": summary["detections"], "tracks": sum(s["tracks"] for s in summary["shards"]),
                   "dropped": summary["dropped"]},
         f"wrote {summary['detections']} detections of {sum(s['tracks'] for s in summary['shards'])} tracks to {out}; "
         f"{summary['dropped']} crops have fewer than {min_points} points and are not used for training")


@app.command("train")
def train_cmd(
    pseudo: Path = typer.Argument(..., help="Pseudo-label folder from pseudo-label.", show_default=False),
    out: Path = typer.Option(..., help="Checkpoint to write (after every epoch, atomically)."),
    epochs: int = typer.Option(10, help="Epochs."),
    batch_size: int = typer.Option(64, help="Triplets per batch."),
    lr: float = typer.Option(2e-5, help="Adam learning rate."),
    batches_per_epoch: int | None = typer.Option(None, help="Batches per epoch; default usable anchors / batch size."),
    no_uncertainty: bool = typer.Option(False, "--no-uncertainty", help="Weight every triplet 1 instead of its CAC."),
    no_hard_negatives: bool = typer.Option(False, "--no-hard-negatives", help="A random negative instead of the hardest."),
    seed: int = typer.Option(0, help="Random seed."),
    resume: bool = typer.Option(False, "--resume", help="Continue from OUT if it exists."),
    min_track_length: int | None = typer.Option(
        None, help="Anchors only from tracks of at least this many detections (short tracks are mostly the detector's "
                   "false positives); every detection can still be a negative. Default: 3."),
    update_batchnorm: bool = typer.Option(False, "--update-batchnorm",
                                          help="Update BatchNorm statistics from the training batches (default: keep them at their evaluation values)."),
    device: str = DeviceOpt(),
    engine: str = EngineOpt(),
    workers: int | None = typer.Option(None, help="With --engine ray: Ray Train workers (DistributedDataParallel; each reads "
                                       "every N-th sequence's shard; the batch is split across them). Default 1."),
    address: str | None = AddressOpt(),
    as_json: bool = JsonOpt(),
) -> None:
    """Train the PointNet embedding with the CAC-weighted cosine triplet loss (on several workers with --engine ray)."""
    from ssda_core.embedding.pseudo_labels import load_pseudo_labels
    from ssda_core.embedding.train import TrainConfig, TripletIndex, train
    from ssda_core.io import check_output_file

    check_output_file(out, [pseudo])
    compute = compute_plan(device)
    summary, shards = load_pseudo_labels(pseudo)
    cfg = TrainConfig(epochs=epochs, batch_size=batch_size, lr=lr, uncertainty=not no_uncertainty,
                      hard_negatives=not no_hard_negatives, seed=seed, min_points=summary.get("min_points", 20),
                      batches_per_epoch=batches_per_epoch, freeze_batchnorm=not update_batchnorm,
                      **({} if min_track_length is None else {"min_track_length": min_track_length}))
    where = engine_of(engine, workers, address)
    if where.kind == "ray":
        from ssda_core.embedding.train_ray import train_on_ray

        losses = train_on_ray(pseudo, out, cfg, where, resume=resume, device=device, shards=len(shards))
        emit(as_json, {"out": str(out), "epochs": len(losses), "losses": losses, "compute": compute.describe(),
                       "workers": where.workers or 1},
             f"wrote {out}: {len(losses)} epochs on {where.workers or 1} Ray Train workers ({compute.describe()}), "
             "loss per epoch " + ", ".join(f"{x:.4f}" for x in losses))
        return
    index = TripletIndex(shards, cfg.min_points, cfg.max_gap, cfg.min_track_length)
    if len(index.anchors) == 0:
        fail(f"{pseudo}: no usable track (no track with two usable detections and a negative in the frame)")
    n_batches = batches_per_epoch or max(1, len(index.anchors) // batch_size)
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    with Progress(TextColumn("training"), BarColumn(), MofNCompleteColumn(), TextColumn("loss {task.fields[loss]:.4f}"),
                  TimeRemainingColumn(), console=console, disable=not console.is_terminal) as progress:
        task = progress.add_task("train", total=epochs * n_batches, loss=0.0)
        losses = train(index, out, cfg, resume=resume, on_batch=lambda loss: progress.update(task, advance=1, loss=loss),
                       compute=compute)
    emit(as_json, {"out": str(out), "epochs": len(losses), "losses": losses, "compute": compute.describe()},
         f"wrote {out}: {len(losses)} epochs on {compute.describe()}, loss per epoch " + ", ".join(f"{x:.4f}" for x in losses))


@eval_app.command("sot")
def eval_sot(
    dataset: Path = DatasetArg,
    checkpoint: str = typer.Option(..., help="A checkpoint, or random-init (an untrained network, seeded) or random-choice."),
    split: str | None = SplitOpt("val"),
    classes: str | None = ClassesOpt(),
    noise: bool = typer.Option(False, "--noise", help="Perturb the candidate boxes (+-10 % of size, +-5 degrees)."),
    frames: str | None = typer.Option(None, help="Frame range A:B of every sequence (B exclusive)."),
    seed: int = typer.Option(0, help="Random seed (crops, noise, random baselines)."),
    as_json: bool = typer.Option(False, "--json", help="Print accuracy, choices and mean_candidates as JSON."),
    device: str = DeviceOpt(),
    engine: str = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Single-object association accuracy of an embedding on ground-truth tracks."""
    import torch

    from ssda_core.data.datasets import open_dataset
    from ssda_core.embedding.model import PointNetEmbedding
    from ssda_core.embedding.sot import evaluate_sot
    from ssda_core.embedding.train import load_model
    from ssda_core.engine import sequence_jobs

    if checkpoint == "random-choice":
        scorer = "random-choice"
    elif checkpoint == "random-init":
        torch.manual_seed(seed)
        scorer = PointNetEmbedding()
    else:
        scorer = load_model(checkpoint)  # before the dataset: a bad checkpoint fails fast
    ds = open_dataset(dataset, sweeps=sweeps)
    split = pick_split(ds, split, "val")
    seqs = ds.sequences(split)
    rng = None
    if frames is not None:
        rng = parse_frames(frames, min(s.num_frames for s in seqs))
    where = engine_of(engine, workers, address)
    result = evaluate_sot(sequence_jobs(ds, split, where), scorer, parse_classes(classes, ds), noise, seed, rng,
                          compute=compute_plan(device), engine=where)
    if as_json:
        typer.echo(json.dumps(result.to_json()))
    else:
        typer.echo(f"accuracy {result.accuracy:.2f} % over {result.choices} choices ({result.mean_candidates:.2f} candidates each)")


@experiment_app.command("paper")
def experiment_paper(
    out: Path = typer.Option(..., help="Output folder: results.md, results.json, data, pseudo-labels, checkpoints."),
    profile: str = typer.Option("quick", help="smoke (seconds, for tests), quick (at most 20 minutes on two cores), "
                                "standard (the paper's design with 6 seeds and 100+ test tracks, at most 90 minutes on two cores) "
                                "or full (the paper's 1024-d network and training length; meant for a GPU)."),
    seeds: int | None = typer.Option(None, help="Seeds; the profile's default (quick 3, standard 6, full 3)."),
    device: str = DeviceOpt(),
    overwrite: bool = OverwriteOpt(),
    engine: str = typer.Option("local", help="local, or ray: the per-sequence stages (pseudo-labels, tracking) as one Ray task "
                               "per sequence, the same numbers; training and SOT scoring stay in this process."),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    as_json: bool = typer.Option(False, "--json", help="Print results.json instead of the tables."),
) -> None:
    """The paper's Tables 1-3 on the built-in world, and every claim as an effect with a 95 % interval and a verdict."""
    from ssda_core.pipelines.paper import run_paper_experiment

    where = engine_of(engine, workers, address)
    results = run_paper_experiment(out, profile, seeds, log=lambda m: typer.echo(m, err=True), device=device,
                                   overwrite=overwrite, engine=where)
    if as_json:
        typer.echo(json.dumps(results, indent=1))
        return
    typer.echo((out / "results.md").read_text())
    typer.echo(f"wrote {out / 'results.md'} and {out / 'results.json'} ({results['seconds']:.0f} s)")


def _tracker_config(covariance: Path | None, matching: str | None, class_names):
    """The tracker's settings from ``--covariance`` and ``--matching`` (track and sequence)."""
    from ssda_core.tracking.tracker import TrackerConfig

    config = TrackerConfig.load(covariance) if covariance else TrackerConfig.default()
    if matching is not None:
        if matching not in ("greedy", "hungarian"):
            fail(f"--matching must be greedy or hungarian, got {matching!r}")
        config = config.with_overrides(matching=matching)
    for c in class_names:
        config.for_class(c)
    return config


def _association_options(association: Path | None, checkpoint: Path | None, device: str = "auto"):
    """(association model or None, crop embedder or None) from the CLI options."""
    if association is None:
        if checkpoint is not None:
            fail("--checkpoint needs --association (an association model that uses appearance)")
        return None, None
    from ssda_core.embedding.association import AssociationModel, crop_embedder

    model = AssociationModel.load(association)
    embedder = None
    if model.uses_appearance:
        if checkpoint is None:
            fail(f"{association}: this association model uses appearance; pass --checkpoint")
        from ssda_core.embedding.train import load_model

        embedder = crop_embedder(load_model(checkpoint), compute=compute_plan(device))
    return model, embedder


@app.command("fit-association")
def fit_association_cmd(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source (or gt)."),
    checkpoint: Path | None = typer.Option(None, help="Embedding checkpoint: adds the appearance terms (a, log a)."),
    split: str | None = SplitOpt("train"),
    out: Path = typer.Option(..., help="Output JSON."),
    classes: str | None = ClassesOpt(),
    device: str = DeviceOpt(),
    as_json: bool = JsonOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Fit the logistic association score on (m, a, d, log m, log a, log d) from a labelled split."""
    from ssda_core.data.datasets import open_dataset
    from ssda_core.embedding.association import crop_embedder, fit_association, save_model
    from ssda_core.io import check_output_file

    check_output_file(out, [dataset, checkpoint])
    ds = open_dataset(dataset, sweeps=sweeps)
    require_source(ds, dataset, detections)
    embedder = None
    if checkpoint is not None:
        from ssda_core.embedding.train import load_model

        embedder = crop_embedder(load_model(checkpoint), compute=compute_plan(device))
    split = pick_split(ds, split, "train")
    model, info = fit_association(ds.sequences(split), detections, classes=parse_classes(classes, ds), embedder=embedder)
    save_model(out, model, info)
    emit(as_json, {"out": str(out), "features": list(model.names), **info},
         f"wrote {out}: features {', '.join(model.names)}; {info['pairs']} pairs ({info['positive']} positive), "
         f"train accuracy {100 * info['train_accuracy']:.1f} %")


@eval_app.command("mot")
def eval_mot(
    dataset: Path = DatasetArg,
    results: Path = typer.Option(..., help="Results folder: <Class>/SSSS.txt (or SSSS.txt) in the 18-column KITTI format; "
                                 "with --protocol nuscenes a tracking results JSON (or a track output folder holding one)."),
    split: str | None = SplitOpt("val"),
    protocol: str | None = typer.Option(None, help="kitti: ssda's KITTI evaluation (--metrics). nuscenes: the nuScenes devkit's "
                                        "own TrackingEval (AMOTA, AMOTP, MOTA, IDS, FRAG... per class; 40 recall thresholds, centre "
                                        "distance 2 m), in its own environment, on the devkit split named by --split (default val; "
                                        "mini_val for v1.0-mini). Default: the dataset's.", show_default=False),
    classes: str | None = typer.Option(None, help=CLASS_HELP + " Default: all three with --metrics clear; Car,Pedestrian "
                                       "with --metrics hota."),
    metrics: str = typer.Option(
        "clear", help="clear: KITTI 3D MOT (3D IoU, 40 recall thresholds, as AB3DMOT scores it). hota: HOTA, DetA, AssA, "
        "DetRe, DetPr, AssRe, AssPr, LocA (%) by TrackEval's own KITTI 2D box evaluation, as the KITTI benchmark ranks "
        "trackers (Car and Pedestrian only; the results' 2D boxes)."),
    min_iou: float = typer.Option(0.25, help="3D IoU a match needs (0.25, 0.5, 0.7); --metrics clear only."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object: class -> metric -> value."),
    exact_means: bool = typer.Option(
        False, "--exact-means",
        help="Average each track's scores once. By default every threshold's pass re-averages the previous "
        "pass's means as the published evaluation does, which can drop the track that defines a threshold; "
        "use this to compare outputs written with per-detection scores like for like.",
    ),
) -> None:
    """Evaluate tracking results: KITTI 3D MOT (sAMOTA, AMOTA, AMOTP, MOTA, MOTP, IDS, FRAG, FP, FN) or HOTA; nuScenes
    tracking (AMOTA, AMOTP, ... by the official devkit)."""
    from ssda_core.data.datasets import open_dataset

    ds = open_dataset(dataset)
    native = "nuscenes" if ds.kind == "nuscenes" else "kitti"
    protocol = protocol or native
    if protocol not in ("kitti", "nuscenes"):
        fail(f"--protocol must be kitti or nuscenes, got {protocol!r}")
    if protocol != native:
        fail(f"--protocol {protocol} needs a {protocol} dataset; {dataset} is {ds.kind}")
    if protocol == "nuscenes":
        if metrics != "clear" or exact_means or min_iou != 0.25 or classes is not None:
            fail("--metrics, --min-iou, --exact-means and --classes are options of the KITTI protocol (the devkit scores every "
                 "nuScenes tracking class by its own rules)")
        from ssda_core.evaluation.nuscenes_eval import evaluate_nuscenes_tracking, summary_table
        from ssda_core.pipelines.track import NUSCENES_RESULTS

        path = results / NUSCENES_RESULTS if results.is_dir() else results
        eval_set = split if split not in (None, "val") else ("mini_val" if ds.version.endswith("mini") else "val")
        table = summary_table(evaluate_nuscenes_tracking(ds, path, eval_set))
        emit(as_json, table, format_nuscenes_table(table, eval_set))
        return
    if metrics not in ("clear", "hota"):
        fail(f"--metrics must be clear or hota, got {metrics!r}")
    if not 0.0 < min_iou <= 1.0:
        fail(f"--min-iou must be in (0, 1], got {min_iou}")
    if metrics == "hota":
        if exact_means or min_iou != 0.25:
            fail("--min-iou and --exact-means are options of --metrics clear (HOTA averages its own 19 thresholds)")
        from ssda_core.evaluation.hota import HOTA_CLASSES, check_hota_classes, evaluate_hota

        chosen = check_hota_classes(parse_classes(classes) if classes else HOTA_CLASSES)
        table = evaluate_hota(ds, results, pick_split(ds, split, "val"), chosen)
        emit(as_json, table, format_hota_table(table))
        return
    from ssda_core.evaluation.kitti_mot import EvalConfig, evaluate_results

    table = evaluate_results(ds, results, pick_split(ds, split, "val"), parse_classes(classes, ds),
                             EvalConfig(min_iou=min_iou, reaverage=not exact_means))
    emit(as_json, table, format_mot_table(table))


@app.command()
def report(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source, or 'gt' for ground-truth boxes as detections."),
    split: str | None = SplitOpt("val"),
    out: Path = typer.Option(Path("report.html"), help="The HTML page to write (self-contained)."),
    classes: str | None = ClassesOpt(),
    as_json: bool = typer.Option(False, "--json", help="Print the numbers as JSON: class|all -> mean_conf_correct, ..., "
                                 "kinds (counts of correct, id_switch, truth_to_fp, fp_to_fp), association_errors and "
                                 "carried_false_positives (mean AC of each against the correct ones, AUROC), missed."),
    engine: str = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
) -> None:
    """Confidence vs correctness: judge every association against ground truth (correct, ID switch, object <-> false
    positive, false positive carried on, missed match); write an HTML report."""
    from ssda_core.data.datasets import open_dataset
    from ssda_core.engine import sequence_jobs
    from ssda_core.evaluation.judgement import judge_sequences, report_numbers
    from ssda_core.io import check_output_file
    from ssda_viz.report import render_report, write_report

    check_output_file(out, [dataset])
    where = engine_of(engine, workers, address)
    ds = open_dataset(dataset)
    require_source(ds, dataset, detections)
    class_names = parse_classes(classes, ds)
    split = pick_split(ds, split, "val")
    seqs = ds.sequences(split)
    if any(s.gt is None for s in seqs):
        fail(f"{dataset}: the report needs ground truth, and a sequence of the split has none")
    with _progress(len(seqs), "judging sequences") as advance:
        missed: list = []
        judged = judge_sequences(sequence_jobs(ds, split, where), detections, classes=class_names, on_sequence=advance,
                                 missed=missed, engine=where)
    numbers = report_numbers(judged, class_names, missed)
    title = f"Association confidence vs correctness: {ds.name}, detections {detections}, split {split or 'all'}"
    write_report(out, render_report(title, judged, numbers))
    if as_json:
        keys = ("mean_conf_correct", "mean_conf_incorrect", "auroc", "n_correct", "n_incorrect", "kinds",
                "association_errors", "carried_false_positives")
        typer.echo(json.dumps({c: {**{k: v[k] for k in keys}, "missed": numbers["missed"].get(c, 0)}
                               for c, v in numbers["ac"].items()}, indent=2))
    else:
        a = numbers["ac"]["all"]
        e, fp = a["association_errors"], a["carried_false_positives"]
        typer.echo(f"AC: correct {a['mean_conf_correct']:.3f} vs incorrect {a['mean_conf_incorrect'] or float('nan'):.3f}, "
                   f"AUROC {a['auroc'] or float('nan'):.3f} ({a['n_correct']} correct, {a['n_incorrect']} incorrect: "
                   f"{e['n']} association errors, AUROC {e['auroc'] or float('nan'):.3f}; {fp['n']} false positives carried on, "
                   f"AUROC {fp['auroc'] or float('nan'):.3f}; {numbers['missed']['all']} missed matches); wrote {out}")


@app.command()
def demo(
    out: Path = typer.Option(Path("demo-out"), help="Output folder; an earlier demo there (its .ssda-output.json names "
                             "demo) is replaced, any other non-empty folder refused."),
    sequences: int = typer.Option(10, help="Simulated sequences (train / val / test by splits.json: 6 / 2 / 2 of 10)."),
    frames: int = typer.Option(60, help="Frames per simulated sequence."),
    seed: int = typer.Option(0, help="Random seed."),
    render_every: int = typer.Option(20, help="Render every N-th frame of the recorded sequence."),
    device: str = DeviceOpt(),
    overwrite: bool = OverwriteOpt(),
    as_json: bool = JsonOpt(),
) -> None:
    """The whole method on the built-in world: simulate, pseudo-label, train, fit the association,
    track with appearance, evaluate, report and record; says what it found, with intervals."""
    import time

    from ssda_core.pipelines.demo import DemoConfig
    from ssda_viz.demo import run_demo

    config = DemoConfig(sequences=sequences, frames=frames, seed=seed)
    start = time.perf_counter()
    step = iter(range(1, 100))

    def stage(text: str) -> None:
        typer.echo(f"[{next(step)}] {text} ({time.perf_counter() - start:.0f} s)", err=True)

    text, numbers = run_demo(out, config, device, render_every, stage, _progress, overwrite=overwrite)
    emit(as_json, numbers, text)


def format_mot_table(table: dict[str, dict[str, float]]) -> str:
    cols = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG", "FP", "FN")
    lines = ["| class | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for cls, m in table.items():
        cells = [f"{m[c]:.0f}" if c in ("IDS", "FRAG", "FP", "FN") else f"{m[c]:.2f}" for c in cols]
        lines.append(f"| {cls} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_nuscenes_table(table: dict[str, dict[str, float]], eval_set: str) -> str:
    cols = ("amota", "amotp", "recall", "mota", "ids", "frag", "fp", "fn", "gt")
    lines = [f"nuScenes tracking ({eval_set}; the devkit's TrackingEval; AMOTP in metres, '-' where the split has none)",
             f"{'class':<12}" + "".join(f"{c.upper():>9}" for c in cols)]
    for name, row in table.items():
        cells = []
        for c in cols:
            v = row.get(c)
            cells.append(f"{'-':>9}" if v is None else (f"{int(v):>9d}" if c in ("ids", "frag", "fp", "fn", "gt") else f"{v:>9.4f}"))
        lines.append(f"{name:<12}" + "".join(cells))
    return "\n".join(lines)


def format_hota_table(table: dict[str, dict[str, float]]) -> str:
    from ssda_core.evaluation.hota import HOTA_METRICS

    lines = ["| class | " + " | ".join(HOTA_METRICS) + " |", "|---" * (len(HOTA_METRICS) + 1) + "|"]
    for cls, m in table.items():
        lines.append(f"| {cls} | " + " | ".join(f"{100 * m[c]:.2f}" for c in HOTA_METRICS) + " |")
    return "\n".join(lines)


_signalled: list[int] = []  # SIGTERM / SIGHUP received: they unwind as Ctrl-C does, then exit 128 + N


def _on_terminate(signum, _frame) -> None:
    """SIGTERM (kill, timeout, batch schedulers) and SIGHUP (a closed terminal): unwind exactly as
    Ctrl-C does, so every partial output is removed, and exit 143 / 129 at the end. A second
    such signal during the clean-up is ignored."""
    import signal

    _signalled.append(signum)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    raise KeyboardInterrupt


def _interrupted(hard: bool = False) -> None:
    """The one line and exit code of an interrupt: 130 for Ctrl-C, 128 + N for signal N
    (``hard``: without the interpreter's finalisation, :func:`_exit_now`)."""
    import signal

    code = 128 + _signalled[0] if _signalled else 130
    typer.echo(f"terminated ({signal.Signals(_signalled[0]).name})" if _signalled else "interrupted", err=True)
    if hard:
        _exit_now(code)
    sys.exit(code)


def main() -> None:
    """Console-script entry point: runs the app and turns bad input into one line + exit 2."""
    import signal

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _on_terminate)
    try:
        # Outside standalone mode typer returns, instead of raising, the exit code of a
        # typer.Exit -- and turns Ctrl-C into Exit(130): honour it, or Ctrl-C would exit 0.
        code = app(standalone_mode=False)
        if code == 130:
            raise KeyboardInterrupt
        if isinstance(code, int) and code:
            sys.exit(code)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except NoArgsIsHelpError as e:  # a bare command: its help, and the usage error's code
        e.show()
        sys.exit(e.exit_code)
    except UsageError as e:  # an unknown command or option, a missing argument, a bad number
        where = e.ctx.command_path if e.ctx is not None else "ssda-viz"
        typer.echo(f"error: {e.format_message()} (see: {where} --help)", err=True)
        sys.exit(2)
    except typer.TyperException as e:
        typer.echo(f"error: {e.format_message()}", err=True)
        sys.exit(2)
    except typer.Abort:
        _interrupted()
    except SsdaError as e:
        typer.echo(f"error: {e}", err=True)
        sys.exit(2)
    except (EngineError, OutputChangedError) as e:
        typer.echo(f"error: {e}", err=True)
        sys.exit(1)
    except OSError as e:
        if e.errno not in MACHINE_ERRNOS:
            raise
        # The machine, not the input: a full disk, a quota, a read-only or failing drive.
        # Every partial output was removed on the way here.
        typer.echo(f"error: {e.filename or 'writing'}: {e.strerror} (nothing half-written was kept)", err=True)
        sys.exit(1)
    except MemoryError:
        typer.echo("error: out of memory (nothing half-written was kept); try fewer sequences, frames or a smaller batch",
                   err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        _interrupted()
    except Exception as e:
        # Ctrl-C inside a C extension's import or call can surface as another exception
        # caused by the KeyboardInterrupt (open3d raises "ImportError: initialization failed").
        if _caused_by_interrupt(e):
            _interrupted(hard=True)
        raise


def _exit_now(code: int) -> None:
    """Exit without the interpreter's finalisation: a C extension interrupted half-way through
    its initialisation (open3d) fails there and turns the exit code into 1. Outputs are
    already cleaned up by then (the partial folders' context managers have run)."""
    import os

    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _caused_by_interrupt(error: BaseException) -> bool:
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False


if __name__ == "__main__":
    main()
