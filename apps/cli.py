"""``ssda-viz``: the command line. Each command parses its options, calls one library function
and prints; the options are shared (:mod:`apps.options`).

Every error on bad input is one line on stderr and exit code 2 (no traceback).
"""

from __future__ import annotations

from pathlib import Path

import typer

from apps.entry import run
from apps.experiment import experiment_app
from apps.options import *  # noqa: F403 - the one shared option set (apps.options.__all__)
from apps.tables import format_hota_table, format_mot_table, format_nuscenes_table, format_summary

app = typer.Typer(name="ssda-viz", help="Self-supervised 3D data association (Wang et al., IROS 2020) with a Rerun visual "
                  "debugger.", no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False, rich_markup_mode=None)
eval_app = typer.Typer(help="Evaluate tracking results or embeddings.", no_args_is_help=True)
app.add_typer(eval_app, name="eval")
app.add_typer(experiment_app, name="experiment")

DatasetArg = typer.Argument(..., help="Dataset folder: KITTI tracking layout or the AV2 sample.", show_default=False)

@app.command()
def info(
    dataset: Path = DatasetArg,
    split: str | None = SplitOpt(None),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
) -> None:
    """Show what a dataset holds: sequences, frames, classes (and the tracker settings each gets), track ids, detection sources."""
    from ssda_core.data import dataset_summary, open_dataset
    from ssda_core.tracking import TrackerConfig

    ds = open_dataset(dataset)
    summary = {**dataset_summary(ds, split), "tracker_settings": TrackerConfig.default().describe(ds.classes)}
    emit(as_json, summary, format_summary(summary))


@app.command()
def simulate(
    legacy_out: Path | None = typer.Argument(None, help="Deprecated: give the folder with --out.", show_default=False, metavar="[OUT]"),
    out: Path | None = typer.Option(None, help="Output dataset folder."),
    fmt: ResultsFormat = typer.Option("kitti", "--format", help="kitti: the KITTI tracking layout (10 Hz). nuscenes: a v1.0-mini nuScenes dataset the official devkit opens (every frame a LIDAR_TOP sweep, every 5th a 2 Hz key frame with its annotations, detections/simulated.json; at most 10 scenes, named as the devkit's mini splits)."),
    sequences: int = typer.Option(4, help="Number of sequences."),
    frames: int = typer.Option(100, help="Frames per sequence (10 Hz)."),
    actors: int = typer.Option(20, help="Actors per sequence (moving and parked)."),
    seed: int = typer.Option(0, help="Random seed: the same seed gives byte-identical files."),
    classes: str = typer.Option("Car,Pedestrian,Cyclist", help=CLASS_HELP),
    overwrite: bool = OverwriteOpt(),
    as_json: bool = JsonOpt(),
) -> None:
    """Simulate a LiDAR world with a simulated detector; write it in the KITTI tracking layout or as nuScenes."""
    from ssda_core.pipelines import simulate_dataset
    from ssda_core.sim import SimConfig

    if legacy_out is not None:
        if out is not None:
            fail("give the output folder once: --out DIR")
        typer.echo("simulate OUT is deprecated and will go in the next release: use simulate --out OUT", err=True)
        out = legacy_out
    if out is None:
        fail("missing --out: the dataset folder to write")

    config = SimConfig(frames=frames, actors=actors, classes=parse_classes(classes))
    with progress_bar(sequences * frames, "simulating") as advance:
        simulate_dataset(out, fmt, sequences, config, seed, overwrite, on_frame=advance)
    emit(as_json, {"out": str(out), "format": fmt, "sequences": sequences, "frames": frames, "detections": "simulated"},
         f"wrote {sequences} sequences x {frames} frames to {out} ({fmt}; detections: simulated; splits.json: train/val/test)")


@app.command()
def detect(
    dataset: Path = typer.Argument(..., help="A KITTI-layout dataset folder with point clouds (training/velodyne), such as simulate writes, a nuScenes dataset (its key frames' LIDAR_TOP sweeps), a folder of raw sweeps (KITTI raw velodyne_points/*.bin, .pcd files, an AV2 log's sensors/lidar/*.feather; every folder of sweeps a sequence), or an annotated AV2 log (its frames with a sweep).", show_default=False),
    out: Path | None = typer.Option(None, help="Output folder. KITTI layout: default DATASET/detections/geometric, so that later commands read it as --detections geometric. nuScenes: a detection results JSON, default DATAROOT/detections/geometric.json. Raw sweeps or an AV2 log: required; it becomes a KITTI-layout dataset (the sweeps, an identity calibration, detections/geometric) that every other command reads.", show_default=False),
    split: str | None = SplitOpt(None),
    ground: GroundRemoval = typer.Option("grid", help="Ground removal: grid (the lowest point of each 2 m cell and its neighbours) or plane (a RANSAC plane)."),
    clustering: Clustering = typer.Option("grid", help="Clustering: grid (connected bird's-eye cells, fast) or dbscan (open3d's; seconds a sweep)."),
    fov_deg: float = typer.Option(360.0, help="Keep boxes whose centre is within this many degrees ahead (90: a front camera's field, where KITTI labels); all points still shape them."),
    frame_rate: float | None = typer.Option(None, "--frame-rate", help="Sweeps a second of a raw sweep folder (default 10, KITTI's), written into the dataset --out becomes.", show_default=False),
    overwrite: bool = OverwriteOpt(),
    as_json: bool = JsonOpt(),
) -> None:
    """Detect Cars, Pedestrians and Cyclists in LiDAR sweeps with no labels and no trained model (ground removed, clusters boxed, classes from size priors, scores in 0-1)."""
    from ssda_core.detection import GeometricConfig
    from ssda_core.pipelines import detect_dataset, sweeps_to_detect

    config = GeometricConfig(ground=ground, clustering=clustering, fov_deg=fov_deg)
    with progress_bar(sweeps_to_detect(dataset, split, frame_rate), "detecting") as advance:
        summary = detect_dataset(dataset, out, split, config, overwrite, on_frame=advance, frame_rate=frame_rate)
    boxes = ", ".join(f"{c} {n}" for c, n in summary["boxes"].items())
    emit(as_json, summary, f"wrote {sum(summary['boxes'].values())} boxes ({boxes}) for {summary['frames']} sweeps of "
         f"{summary['sequences']} sequences to {summary['out']} ({summary['sweeps_per_second']:.1f} sweeps/s; "
         f"{summary['dropped_clusters']} clusters of no class dropped)")


@app.command()
def sequence(
    dataset: Path | None = typer.Argument(None, help="Dataset folder; none: a short simulated sequence (seed 0) made in memory.", show_default=False),
    seq: str | None = typer.Option(None, help="Sequence id; the dataset's first by default."),
    detections: str | None = typer.Option(None, help="Detection source, or 'gt'; the dataset's first source (else gt) by default."),
    checkpoint: Path | None = typer.Option(None, help="Embedding checkpoint (from train): log anchor / positive / hardest-negative crops, and the appearance of an --association model that uses it."),
    classes: str | None = ClassesOpt(),
    covariance: Path | None = typer.Option(None, help="Tracker config JSON from fit-covariance, as for track."),
    matching: Matching | None = typer.Option(None, help="Override the matching of every class."),
    association: Path | None = typer.Option(None, help="Association model from fit-association: track on it, as track does."),
    results: Path | None = typer.Option(None, help="Record this KITTI-format results folder (ssda's or any tracker's: <Class>/SSSS.txt or SSSS.txt) judged against the truth, instead of tracking."),
    compare: Path | None = typer.Option(None, help="With --results: a second results folder, recorded beside the first (world/compare) and judged the same way; the frames where the two judgements differ are listed kind by kind (log/compare), both sides' counts printed."),
    frames: str | None = typer.Option(None, help="Record frames A:B (B exclusive), e.g. 20:30; all by default. The sequence is still tracked and judged from frame 0, so the window shows what the full run does in it."),
    out: Path | None = typer.Option(None, help="Recording to write; default ssda_<dataset>_<seq>.rrd."),
    render: Path | None = typer.Option(None, help="Also write headless PNG renders (and a contact sheet) here."),
    render_every: int = typer.Option(10, help="Render every N-th frame, and every frame with an association error."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace the --render folder whole if it is not empty and an earlier sequence --render made it (refused otherwise, and always for an input or a folder above one); it is built under DIR.partial-* and renamed at the end."),
    video: Path | None = typer.Option(None, help="With --render, also write the renders as an MP4 video (H.264), at 10 / --render-every frames a second."),
    view: RenderView = typer.Option("bev", help="Render view: bird's-eye (drawn as the nuScenes devkit draws a tracking frame) or chase camera (Open3D)."),
    render_size: str = typer.Option("1024x768", help="Render size WIDTHxHEIGHT in pixels (160..4096 each)."),
    coordinates: Coordinates = typer.Option("ego", help="ego: every frame in the LiDAR's coordinates (the ego still, the world moving). world: the world still and the ego moving, by the dataset's ego poses (from the first frame recorded)."),
    point_stride: int = typer.Option(1, help="Log every N-th LiDAR point (smaller recordings)."),
    sim_frames: int | None = typer.Option(None, help="Frames of the built-in simulated sequence (no DATASET); default: the end of --frames, else 60. It is simulated as it is recorded, never held whole.", show_default=False),
    spawn: bool = typer.Option(False, "--spawn", help="Start the Rerun viewer and stream the recording into it live, as the file is written (needs a display)."),
    device: Device = DeviceOpt(),
    precision: Precision = PrecisionOpt(),
    as_json: bool = JsonOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Track a sequence and write a Rerun recording to debug it frame by frame."""
    from ssda_core.evaluation import results_boxes
    from ssda_core.tracking import LearnedAssociation
    from ssda_viz.jobs import check_record_options, record_job, recording_result

    check_record_options(spawn, results, compare, association, covariance, matching)
    model = load_checkpoint(checkpoint) if checkpoint is not None else None
    learned = LearnedAssociation(*association_options(association, checkpoint, device, precision)) if association is not None else None
    ds, s, source = shown_sequence(dataset, seq, detections, sim_frames, frames, sweeps)
    class_names = parse_classes(classes, ds)
    config = tracker_config(covariance, matching, class_names)
    start, stop = parse_frames(frames, s.num_frames)
    tracks = results_boxes(results, s, class_names) if results is not None else None
    others = results_boxes(compare, s, class_names) if compare is not None else None
    path = out or Path(f"ssda_{'sim' if ds is None else ds.name}_{s.name}.rrd")
    # Tracked (and judged) from frame 0 whatever A is, so a window shows what the full run does there.
    with progress_bar(stop, "recording" if start == 0 else f"tracking from frame 0, recording {start}:{stop}") as advance:
        summary = record_job(
            s, source, path, (start, stop), render=render, render_every=render_every, view=view, video=video, size=parse_size(render_size),
            overwrite=overwrite, inputs=[dataset, checkpoint, covariance, association, results, compare], on_frame=advance,
            properties={"dataset": str(dataset or "built-in simulation (seed 0)"), "ssda_version": ssda_version()},
            config=config, classes=class_names, point_stride=point_stride, embedding=model,
            viewer_url=spawn_viewer() if spawn else None, compute=compute_plan(device, precision) if model is not None else None,
            association=learned, results=tracks, compare=others, world=coordinates == "world")
    as_json_result, lines = recording_result(summary, s, results, compare)
    emit(as_json, as_json_result, "\n".join(lines))


@app.command()
def view(
    dataset: Path | None = typer.Argument(None, help="Dataset folder; none: a short simulated sequence (seed 0) made in memory.", show_default=False),
    seq: str | None = typer.Option(None, help="Sequence id; the dataset's first by default."),
    detections: str | None = typer.Option(None, help="Detection source, or 'gt'; the dataset's first source (else gt) by default."),
    results: Path | None = typer.Option(None, help="Show this KITTI-format results folder (any tracker's) instead of tracking."),
    classes: str | None = ClassesOpt(),
    frames: str | None = typer.Option(None, help="Show frames A:B (B exclusive); all by default. Tracked and judged from frame 0 whatever A is, as the recording."),
    sim_frames: int | None = typer.Option(None, help="Frames of the built-in simulated sequence (no DATASET); default: the end of --frames, else 60. It is simulated as it is recorded, never held whole.", show_default=False),
    screenshot: Path | None = typer.Option(None, help="Render one frame of the window's 3D view (annotated) to this PNG and exit."),
    frame: int = typer.Option(0, help="With --screenshot: which frame (an index into --frames, from 0)."),
    width: int = typer.Option(1280, help="Window width in pixels (the 3D view is this minus the 330-pixel panel)."), height: int = typer.Option(800, help="Window height in pixels."),
    sweeps: int = SweepsOpt(),
) -> None:
    """Open a native Open3D window on a sequence: frame slider, play / pause, layer toggles (points, truth,
    detections, tracks, errors), and each track's id, AC history and judgement (pick it in the list). Needs a
    display (DISPLAY); with --screenshot it runs on a virtual one too (xvfb-run)."""
    from ssda_core.evaluation import results_boxes
    from ssda_viz.jobs import view_job

    ds, s, source = shown_sequence(dataset, seq, detections, sim_frames, frames, sweeps)
    class_names = parse_classes(classes, ds)
    start, stop = parse_frames(frames, s.num_frames)
    tracks = results_boxes(results, s, class_names) if results is not None else None
    with progress_bar(stop, "tracking and judging") as advance:
        line = view_job(s, source, class_names, (start, stop), tracks, screenshot, frame, width, height,
                        [dataset, results], on_frame=advance)
    if line is not None:
        typer.echo(line)


@app.command()
def track(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source under DATASET/detections/, or 'gt' for ground-truth boxes."),
    out: Path = typer.Option(..., help="Output folder: <Class>/SSSS.txt results (nuScenes: tracking_results.json)."),
    split: str | None = SplitOpt(None),
    fmt: ResultsFormat | None = typer.Option(None, "--format", help="Results format: kitti (18-column files per class and sequence) or nuscenes (one tracking results JSON, as the devkit's evaluation reads). Default: the dataset's.", show_default=False),
    frame_rate: float | None = typer.Option(None, "--frame-rate", help="Frames a second of a KITTI-layout folder (default its dataset.json's, else KITTI's 10): the tracker scales its process noise to the period. nuScenes and AV2 use their timestamps.", show_default=False),
    records: bool = typer.Option(False, "--records", help="Also write records/SSSS.npz: every frame's Mahalanobis and association matrices, matches and confidences (on dense data larger and slower to write than the results; sequence and report compute their own)."),
    classes: str | None = ClassesOpt(),
    covariance: Path | None = typer.Option(None, help="Tracker config JSON from fit-covariance; the shipped KITTI/PointRCNN fit by default."),
    matching: Matching | None = typer.Option(None, help="Override the matching of every class."),
    association: Path | None = typer.Option(None, help="Association model from fit-association: match on it (the Mahalanobis gate kept)."),
    checkpoint: Path | None = typer.Option(None, help="Embedding checkpoint, for an association model that uses appearance."),
    scores: ScoreMode = typer.Option("track-mean", help="Score column: 'track-mean' (each box gets its track's mean detection score, which is what the KITTI evaluation ranks by, written so that the evaluation's re-averaging cannot change it) or 'detection' (each box's own detection score, as AB3DMOT writes)."),
    min_score: str | None = typer.Option(None, help="Drop written boxes whose score is below this: one number for every class, or per class, e.g. Car=3,Pedestrian=3 (with track-mean scores whole tracks go). For HOTA, which counts every box; the 3D MOT metrics rank by score themselves and want every track. Choose it on train (docs/evaluation.md)."),
    overwrite: bool = OverwriteOpt(),
    device: Device = DeviceOpt(),
    precision: Precision = PrecisionOpt(),
    engine: EngineKind = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    ray_host: str = RayHostOpt(), insecure_ray: bool = InsecureRayOpt(),
    as_json: bool = JsonOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Track detections with the probabilistic Kalman tracker; write KITTI (or nuScenes) results (and, with --records, the association records)."""
    from ssda_core.data import open_dataset
    from ssda_core.pipelines import score_thresholds, threshold_note, track_dataset

    ds = open_dataset(dataset, sweeps=sweeps, frame_rate=frame_rate)
    require_source(ds, dataset, detections)
    class_names = parse_classes(classes, ds)
    thresholds = parse_min_score(min_score, class_names) if min_score else None
    where = engine_of(engine, workers, address, ray_host, insecure_ray)
    config, confirm = score_thresholds(ds, detections, split, given := tracker_config(covariance, matching, class_names), class_names)
    sequences = ds.sequences(split)
    total = sum(s.num_frames for s in sequences)
    model, embedder = association_options(association, checkpoint, device, precision)
    with progress_bar(total, "tracking") as advance:
        counts = track_dataset(ds, detections, out, split, class_names, config, on_frame=advance,
                               association_model=model, embedder=embedder, scores=scores, overwrite=overwrite,
                               min_score=thresholds, engine=where, fmt=fmt, inputs=(covariance, association, checkpoint), records=records, nodes=(nodes := []))
    settings = given.describe(class_names)
    borrowed = "; ".join(f"{c} takes {how}" for c, how in settings.items() if how != "its own")
    emit(as_json, {"out": str(out), "sequences": len(sequences), "track_boxes": counts, "tracker_settings": settings,
                   "score_thresholds": confirm, "frame_period_s": getattr(ds, "frame_period", None), "sequences_by_node": by_node(nodes)},
         f"wrote {sum(counts.values())} track boxes ({', '.join(f'{k} {v}' for k, v in counts.items())}) "
         f"for {len(sequences)} sequences to {out}" + (f" (tracker settings: {borrowed})" if borrowed else "")
         + (f"\nnote: {note}" if (note := threshold_note(confirm)) else ""))


@app.command("fit-covariance")
def fit_covariance(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source under DATASET/detections/."),
    split: str | None = SplitOpt("train"),
    out: Path = typer.Option(..., help="Output JSON (tracker config with P0, Q, R per class)."),
    classes: str | None = ClassesOpt(),
    engine: EngineKind = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    ray_host: str = RayHostOpt(), insecure_ray: bool = InsecureRayOpt(),
    as_json: bool = JsonOpt(),
) -> None:
    """Estimate the tracker's per-class P0, Q, R from ground truth and detections (Chiu et al.)."""
    from ssda_core.data import open_dataset
    from ssda_core.tracking import write_covariances

    ds = open_dataset(dataset)
    require_source(ds, dataset, detections, allow_gt=False)
    split = pick_split(ds, split, "train")
    counts = write_covariances(ds, detections, split, parse_classes(classes, ds), out, engine_of(engine, workers, address, ray_host, insecure_ray))
    emit(as_json, {"out": str(out), "counts": counts},
         f"wrote {out}: " + ", ".join(f"{c} ({v['matched_detections']} matched detections)" for c, v in counts.items()))


@app.command("pseudo-label")
def pseudo_label(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source, or 'gt' for ground-truth boxes."),
    associations: Associations = typer.Option("tracker", help="tracker (self-/weakly supervised) or gt (the oracle)."),
    split: str | None = SplitOpt("train"),
    out: Path = typer.Option(..., help="Output folder for the shards."),
    classes: str | None = ClassesOpt(),
    min_points: int = typer.Option(20, help="Crops with fewer raw points are not used for training."),
    min_score: float | None = typer.Option(None, help="Keep only detections scored at least this high (before tracking). Default: all."),
    crop_box: CropBox = typer.Option("auto", help="Cut each crop from: the detections' boxes smoothed along the whole track by the tracker's Kalman filter, forwards and backwards (rts); the tracker's box after each update (track); the detector's box (detection); a line fit over 3 frames either side (smoothed). auto: rts for a detector, detection for --detections gt (truth boxes are exact). With --associations gt all are the detection."),
    overwrite: bool = OverwriteOpt(),
    engine: EngineKind = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    ray_host: str = RayHostOpt(), insecure_ray: bool = InsecureRayOpt(),
    as_json: bool = JsonOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Make pseudo-labels: tracks, per-frame association confidences and aligned crops, one shard per sequence."""
    from ssda_core.data import open_dataset
    from ssda_core.embedding import write_pseudo_labels

    where = engine_of(engine, workers, address, ray_host, insecure_ray)
    ds = open_dataset(dataset, sweeps=sweeps)
    require_source(ds, dataset, detections)
    split = pick_split(ds, split, "train")
    seqs = ds.sequences(split)
    with progress_bar(len(seqs), "pseudo-labelling sequences") as advance:
        summary = write_pseudo_labels(ds, detections, associations, out, split, parse_classes(classes, ds), min_points=min_points, on_sequence=advance, min_score=min_score, crop_box=crop_box, overwrite=overwrite, engine=where, nodes=(nodes := []))
    emit(as_json, {"out": str(out), "detections": summary["detections"], "tracks": sum(s["tracks"] for s in summary["shards"]),
                   "dropped": summary["dropped"], "sequences_by_node": by_node(nodes)},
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
    min_track_length: int | None = typer.Option(None, help="Anchors only from tracks of at least this many detections (short tracks are mostly the detector's false positives); every detection can still be a negative. Default: 3."),
    update_batchnorm: bool = typer.Option(False, "--update-batchnorm",
                                          help="Update BatchNorm statistics from the training batches (default: keep them at their evaluation values)."),
    device: Device = DeviceOpt(),
    precision: Precision = PrecisionOpt(),
    engine: EngineKind = EngineOpt(),
    workers: int | None = typer.Option(None, help="With --engine ray: Ray Train workers (DistributedDataParallel; each reads every N-th sequence's shard; the batch is split across them). Default 1."),
    address: str | None = AddressOpt(),
    ray_host: str = RayHostOpt(), insecure_ray: bool = InsecureRayOpt(),
    as_json: bool = JsonOpt(),
) -> None:
    """Train the PointNet embedding with the CAC-weighted cosine triplet loss (on several workers with --engine ray)."""
    from ssda_core.pipelines import train_embedding

    settings = dict(epochs=epochs, batch_size=batch_size, lr=lr, uncertainty=not no_uncertainty, seed=seed,
                    hard_negatives=not no_hard_negatives, batches_per_epoch=batches_per_epoch,
                    freeze_batchnorm=not update_batchnorm,
                    **({} if min_track_length is None else {"min_track_length": min_track_length}))
    result = train_embedding(pseudo, out, settings, compute_plan(device, precision), engine_of(engine, workers, address, ray_host, insecure_ray), resume, progress_bar)
    emit(as_json, result.to_json(), result.describe())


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
    device: Device = DeviceOpt(),
    precision: Precision = PrecisionOpt(),
    engine: EngineKind = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    ray_host: str = RayHostOpt(), insecure_ray: bool = InsecureRayOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Single-object association accuracy of an embedding on ground-truth tracks."""
    from ssda_core.data import open_dataset
    from ssda_core.embedding import evaluate_sot, scorer_from
    from ssda_core.engine import sequence_jobs

    scorer = scorer_from(checkpoint, seed)  # before the dataset: a bad checkpoint fails fast
    ds = open_dataset(dataset, sweeps=sweeps)
    split = pick_split(ds, split, "val")
    rng = parse_frames(frames, min(s.num_frames for s in ds.sequences(split))) if frames is not None else None
    where = engine_of(engine, workers, address, ray_host, insecure_ray)
    result = evaluate_sot(sequence_jobs(ds, split, where), scorer, parse_classes(classes, ds), noise, seed, rng,
                          compute=compute_plan(device, precision), engine=where)
    emit(as_json, result.to_json(), f"accuracy {result.accuracy:.2f} % over {result.choices} choices "
         f"({result.mean_candidates:.2f} candidates each)")


@app.command("fit-association")
def fit_association_cmd(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source (or gt)."),
    checkpoint: Path | None = typer.Option(None, help="Embedding checkpoint: adds the appearance terms (a, log a)."),
    split: str | None = SplitOpt("train"),
    out: Path = typer.Option(..., help="Output JSON."),
    classes: str | None = ClassesOpt(),
    device: Device = DeviceOpt(),
    precision: Precision = PrecisionOpt(),
    as_json: bool = JsonOpt(),
    sweeps: int = SweepsOpt(),
) -> None:
    """Fit the logistic association score on (m, a, d, log m, log a, log d) from a labelled split."""
    from ssda_core.data import open_dataset
    from ssda_core.embedding import crop_embedder, fit_association, save_model
    from ssda_core.io import check_output_file

    check_output_file(out, [dataset, checkpoint])
    ds = open_dataset(dataset, sweeps=sweeps)
    require_source(ds, dataset, detections)
    embedder = crop_embedder(load_checkpoint(checkpoint), compute=compute_plan(device, precision)) if checkpoint is not None else None
    split = pick_split(ds, split, "train")
    model, info = fit_association(ds.sequences(split), detections, classes=parse_classes(classes, ds), embedder=embedder)
    save_model(out, model, info)
    emit(as_json, {"out": str(out), "features": list(model.names), **info},
         f"wrote {out}: features {', '.join(model.names)}; {info['pairs']} pairs ({info['positive']} positive), "
         f"train accuracy {100 * info['train_accuracy']:.1f} %")


@app.command()
def screenshot(recording: Path = typer.Argument(..., help="A .rrd recording (sequence writes them).", show_default=False),
               frame: int = typer.Option(0, help="The frame shown."), out: Path = typer.Option(..., help="PNG (or .jpg) to write.")) -> None:
    """Open a recording in the real Rerun viewer, headless, with the layout it carries, and save it at a frame as a PNG."""
    from ssda_viz.viewer import screenshot as save

    typer.echo(f"wrote {save(recording, frame, out)}")


@eval_app.command("mot")
def eval_mot(
    dataset: Path = DatasetArg,
    results: Path = typer.Option(..., help="Results folder: <Class>/SSSS.txt (or SSSS.txt) in the 18-column KITTI format; with --protocol nuscenes a tracking results JSON (or a track output folder holding one)."),
    split: str | None = SplitOpt("val"),
    protocol: ResultsFormat | None = typer.Option(None, help="kitti: ssda's KITTI evaluation (--metrics). nuscenes: the nuScenes devkit's own TrackingEval (AMOTA, AMOTP, MOTA, IDS, FRAG... per class; 40 recall thresholds, centre distance 2 m), in its own environment, on the devkit split named by --split (default val; mini_val for v1.0-mini). Default: the dataset's.", show_default=False),
    classes: str | None = typer.Option(None, help=CLASS_HELP + " Default: all three with --metrics clear; Car,Pedestrian with --metrics hota."),
    metrics: Metrics = typer.Option("clear", help="clear: KITTI 3D MOT (3D IoU, 40 recall thresholds, as AB3DMOT scores it). hota: HOTA, DetA, AssA, DetRe, DetPr, AssRe, AssPr, LocA (%) by TrackEval's own KITTI 2D box evaluation, as the KITTI benchmark ranks trackers (Car and Pedestrian only; the results' 2D boxes)."),
    min_iou: float = typer.Option(0.25, help="3D IoU a match needs (0.25, 0.5, 0.7); --metrics clear only."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object: class -> metric -> value."),
    exact_means: bool = typer.Option(False, "--exact-means", help="Average each track's scores once. By default every threshold's pass re-averages the previous pass's means as the published evaluation does, which can drop the track that defines a threshold; use this to compare outputs written with per-detection scores like for like."),
    min_score: str | None = typer.Option(None, help="Drop boxes scored below this before scoring, the same post-processing for every tracker's output: one number, or Class=number pairs; choose it on train (docs/evaluation.md)."),
    score_filter: ScoreFilter = typer.Option("box", help="With --min-score: box (each box's own score: online) or track-mean (each track's mean score: offline, it uses the track's future boxes)."),
) -> None:
    """Evaluate tracking results: KITTI 3D MOT (sAMOTA, AMOTA, AMOTP, MOTA, MOTP, IDS, FRAG, FP, FN) or HOTA; nuScenes
    tracking (AMOTA, AMOTP, ... by the official devkit)."""
    from ssda_core.data import open_dataset
    from ssda_core.pipelines import evaluate_tracking

    ds = open_dataset(dataset)
    if ds.kind != "nuscenes":  # the devkit names its own splits
        split = pick_split(ds, split, "val")
    # (A nuScenes dataset takes no --classes: the devkit scores every class; evaluate_tracking says so.)
    chosen = None if not classes else (() if ds.kind == "nuscenes" else parse_classes(classes, ds if metrics == "clear" else None))
    thresholds = parse_min_score(min_score, chosen or tuple(ds.classes)) if min_score else None
    kind, table, eval_set = evaluate_tracking(ds, results, split, protocol, metrics, chosen, min_iou, exact_means, thresholds, score_filter)
    text = {"nuscenes": lambda: format_nuscenes_table(table, eval_set), "hota": lambda: format_hota_table(table),
            "kitti": lambda: format_mot_table(table)}[kind]()
    emit(as_json, table, text)


@app.command()
def report(
    dataset: Path = DatasetArg,
    detections: str = typer.Option(..., help="Detection source, or 'gt' for ground-truth boxes as detections."),
    split: str | None = SplitOpt("val"),
    out: Path = typer.Option(Path("report.html"), help="The HTML page to write (self-contained)."),
    classes: str | None = ClassesOpt(),
    as_json: bool = typer.Option(False, "--json", help="Print the numbers as JSON: class|all -> mean_conf_correct, ..., kinds (counts of correct, id_switch, truth_to_fp, fp_to_fp), association_errors and carried_false_positives (mean AC of each against the correct ones, AUROC), missed."),
    engine: EngineKind = EngineOpt(),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    ray_host: str = RayHostOpt(), insecure_ray: bool = InsecureRayOpt(),
) -> None:
    """Confidence vs correctness: judge every association against ground truth (correct, ID switch, object <-> false
    positive, false positive carried on, missed match); write an HTML report."""
    from ssda_core.data import open_dataset
    from ssda_viz.jobs import report_job, report_result

    ds = open_dataset(dataset)
    require_source(ds, dataset, detections)
    split = pick_split(ds, split, "val")
    with progress_bar(len(ds.sequences(split)), "judging sequences") as advance:
        numbers = report_job(ds, detections, split, parse_classes(classes, ds), out, engine_of(engine, workers, address, ray_host, insecure_ray), advance)
    as_json_result, line = report_result(numbers, out)
    emit(as_json, as_json_result, line)


@app.command()
def demo(
    out: Path = typer.Option(Path("demo-out"), help="Output folder; an earlier demo there (its .ssda-output.json names demo) is replaced, any other non-empty folder refused."),
    sequences: int = typer.Option(20, help="Simulated sequences (train / val / test by splits.json: 12 / 4 / 4 of 20)."),
    frames: int = typer.Option(30, help="Frames written per simulated sequence (3 s scenes at 10hz, 15 s at 2hz key frames)."),
    setting: WorldSetting = SettingOpt("10hz"),
    seed: int = typer.Option(0, help="Random seed."),
    render_every: int = typer.Option(10, help="Render every N-th frame of the recorded sequence."),
    device: Device = DeviceOpt(), precision: Precision = PrecisionOpt(),
    overwrite: bool = OverwriteOpt(),
    as_json: bool = JsonOpt(),
) -> None:
    """The whole method on the built-in world: simulate, pseudo-label, train, fit the association,
    track with appearance, evaluate, report and record; says what it found, with intervals."""
    from ssda_core.pipelines import DemoConfig
    from ssda_viz.demo import run_demo

    text, numbers = run_demo(out, DemoConfig(sequences=sequences, frames=frames, seed=seed, setting=setting), compute_plan(device, precision), render_every, stage_printer(), progress_bar, overwrite=overwrite)
    emit(as_json, numbers, text)


def main() -> None:
    """Console-script entry point (``ssda-viz``; ``python -m apps`` too)."""
    run(app)
