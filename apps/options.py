"""The options every command shares and what turns them into typed values: one definition of
each flag (engine, workers, address, json, sweeps, split, classes, device, overwrite), the parsers
of the flags' text, the one progress bar, and the one-line error of bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Literal

import typer

from ssda_core.errors import SsdaError

__all__ = ["AddressOpt", "InsecureRayOpt", "RayHostOpt", "by_node", "association_options", "Associations", "CLASS_HELP", "ClassesOpt", "compute_plan",
           "CropBox", "Device", "DeviceOpt", "emit", "engine_of", "EngineKind", "EngineOpt", "fail",
           "JsonOpt", "load_checkpoint", "Matching", "Metrics", "OverwriteOpt", "parse_classes",
           "parse_frames", "parse_size", "parse_min_score", "pick_split", "Profile", "progress_bar", "RenderView", "Coordinates",
           "Precision", "PrecisionOpt",
           "require_source", "ResultsFormat", "ScoreFilter", "ScoreMode", "SettingOpt", "WorldSetting", "shown_sequence", "spawn_viewer", "SplitOpt",
           "ssda_version", "stage_printer", "GroundRemoval", "Clustering", "SweepsOpt", "tracker_config", "WorkersOpt"]

# The choices of the flags that take one (typer checks them: a bad one is one line, exit 2).
RenderView = Literal["bev", "chase"]
Coordinates = Literal["ego", "world"]  # ssda_viz.recording.COORDINATES
Matching = Literal["greedy", "hungarian"]
Metrics = Literal["clear", "hota"]
Associations = Literal["tracker", "gt"]
CropBox = Literal["auto", "rts", "track", "detection", "smoothed"]  # ssda_core.embedding.pseudo_labels.CROP_BOXES
Profile = Literal["smoke", "quick", "standard", "full"]  # ssda_core.pipelines.paper.PROFILES
EngineKind = Literal["local", "ray"]  # ssda_core.engine.ENGINES
Device = Literal["auto", "cpu", "cuda"]  # ssda_core.embedding.compute.DEVICES
Precision = Literal["auto", "fp32", "bf16"]  # ssda_core.embedding.compute.PRECISIONS
ScoreMode = Literal["track-mean", "detection"]  # ssda_core.pipelines.track.SCORE_MODES
ScoreFilter = Literal["box", "track-mean"]  # ssda_core.evaluation.postprocess.SCORE_FILTERS
WorldSetting = Literal["10hz", "2hz"]  # ssda_core.pipelines.paper.SETTINGS
GroundRemoval = Literal["grid", "plane"]  # ssda_core.detection.GeometricConfig.ground
Clustering = Literal["grid", "dbscan"]  # ssda_core.detection.GeometricConfig.clustering
ResultsFormat = Literal["kitti", "nuscenes"]  # ssda_core.pipelines.track.RESULTS_FORMATS

DEVICE_HELP = ("Where the embedding runs: auto (a CUDA GPU if torch sees one, else the CPU), cpu or cuda "
               "(--precision says in what precision).")


def DeviceOpt():  # noqa: N802 - a fresh typer option per command
    return typer.Option("auto", "--device", help=DEVICE_HELP)


def SettingOpt(default: str):  # noqa: N802 - a fresh typer option per command
    return typer.Option(default, help="The world's time base: 10hz (KITTI's, every sweep a frame) or 2hz (the paper's nuScenes "
                        "key frames: every 5th sweep a frame aggregating the 5 since the last; motion alone makes ID switches there).")


def PrecisionOpt():  # noqa: N802 - a fresh typer option per command
    return typer.Option("auto", "--precision", help="The embedding's matmul precision: auto (bfloat16 only where it is "
                        "native and measured faster), fp32 (repeats a run on a machine of the same CPU kind; across CPU kinds training differs) or bf16.")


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


def RayHostOpt():  # noqa: N802
    return typer.Option("127.0.0.1", "--ray-host", help="With --engine ray and no --address: where the Ray that ssda starts listens. "
                        "Default: loopback only (Ray runs whatever code its clients send); this machine's network address opens "
                        "it to that network (Ray then listens on every interface; docs/scale.md).")


def InsecureRayOpt():  # noqa: N802
    return typer.Option(False, "--insecure-ray", help="With --address: join the cluster even where it accepts clients without "
                        "a token (started with RAY_AUTH_MODE=disabled); refused otherwise.")


def by_node(nodes: list[str]) -> dict[str, int]:
    """How many sequences ran on each node (``--json``'s sequences_by_node), from the node of
    each sequence (``nodes`` of map_sequences)."""
    from collections import Counter

    return dict(sorted(Counter(nodes).items()))


def engine_of(kind: str, workers: int | None, address: str | None, ray_host: str = "127.0.0.1", insecure_ray: bool = False):
    from ssda_core.engine import Engine

    return Engine(kind, workers, address, ray_host, insecure_ray)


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


def stage_printer():
    """Numbered stage lines with the seconds since the start, on stderr (the demo's)."""
    import itertools
    import time

    start, step = time.perf_counter(), itertools.count(1)
    return lambda text: typer.echo(f"[{next(step)}] {text} ({time.perf_counter() - start:.0f} s)", err=True)


def load_checkpoint(path: Path):
    """An embedding checkpoint (torch is imported only here: the other commands start fast)."""
    from ssda_core.embedding import load_model

    return load_model(path)


def compute_plan(device: str, precision: str = "auto"):
    """The device and precision for ``--device`` and ``--precision`` (a one-line error for cuda
    without a GPU)."""
    from ssda_core.embedding import plan

    return plan(device, precision)


def fail(message: str) -> None:
    """Raise the one-line error of bad input (exit code 2)."""
    raise SsdaError(message)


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
    from ssda_core.data import CLASSES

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


def progress_bar(total: int, description: str):
    """The one progress bar (rich, on stderr, only on a terminal); yields ``advance(loss=None)``,
    which steps it by one and, given a loss, shows it."""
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
            TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[loss]}"),
            TimeRemainingColumn(), console=console, transient=False, disable=not console.is_terminal,
        ) as progress:
            task = progress.add_task(description, total=total, loss="")

            def advance(loss: float | None = None) -> None:
                progress.update(task, advance=1, **({} if loss is None else {"loss": f"loss {loss:.4f}"}))

            yield advance

    return bar()


def parse_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` -> (width, height), each 160..4096.

    Example:
        >>> parse_size("1024x768")
        (1024, 768)
    """
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        fail(f"--render-size: expected WIDTHxHEIGHT, e.g. 1024x768, got {text!r}")
    if not (160 <= width <= 4096 and 160 <= height <= 4096):
        fail(f"--render-size {text}: width and height must be 160..4096 pixels")
    return width, height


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
        from ssda_core.sim import SimConfig, SimulatedSequence

        source = detections or "simulated"
        if source not in ("simulated", "gt"):
            fail(f"the built-in sequence has detections 'simulated' (or gt), not {source!r}")
        return None, SimulatedSequence(SimConfig(frames=sim_length(sim_frames, frames)), seed=0), source
    from ssda_core.data import open_dataset
    from ssda_core.sim import with_whole_sweeps

    ds = open_dataset(dataset, sweeps=sweeps)
    # A world that keeps only the points near its boxes (experiment, demo) is shown whole.
    s = with_whole_sweeps(ds.sequence(seq if seq is not None else ds.sequence_ids[0]), dataset)
    source = detections or (ds.detection_sources[0] if ds.detection_sources else "gt")
    require_source(ds, dataset, source)
    return ds, s, source


def spawn_viewer(port: int = 9876) -> str:
    """Start the viewer that ships with rerun-sdk (the venv's, not whatever is on PATH) and
    return the URL to stream to."""
    import sys

    import rerun as rr

    local = Path(sys.executable).parent / "rerun"
    rr.spawn(port=port, connect=False, executable_path=str(local) if local.exists() else None)
    return f"rerun+http://127.0.0.1:{port}/proxy"


def ssda_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ssda")
    except PackageNotFoundError:
        return "unknown"


def tracker_config(covariance: Path | None, matching: str | None, class_names):
    """The tracker's settings from ``--covariance`` and ``--matching`` (track and sequence)."""
    from ssda_core.tracking import TrackerConfig

    config = TrackerConfig.load(covariance) if covariance else TrackerConfig.default()
    if matching is not None:
        config = config.with_overrides(matching=matching)
    for c in class_names:
        config.for_class(c)
    return config


def association_options(association: Path | None, checkpoint: Path | None, device: str = "auto", precision: str = "auto"):
    """(association model or None, crop embedder or None) from the CLI options."""
    if association is None:
        if checkpoint is not None:
            fail("--checkpoint needs --association (an association model that uses appearance)")
        return None, None
    from ssda_core.embedding import AssociationModel, crop_embedder

    model = AssociationModel.load(association)
    embedder = None
    if model.uses_appearance:
        if checkpoint is None:
            fail(f"{association}: this association model uses appearance; pass --checkpoint")
        from ssda_core.embedding import load_model

        embedder = crop_embedder(load_model(checkpoint), compute=compute_plan(device, precision))
    return model, embedder
