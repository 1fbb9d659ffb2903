"""``ssda-viz experiment``: the paper's experiment, the uncertainty ablation by detector and
the published tables (a command group of :mod:`apps.cli`). Each command parses its options,
calls one library function and prints.
"""

from __future__ import annotations

from pathlib import Path

import typer

from apps.options import (
    AddressOpt,
    Device,
    DeviceOpt,
    EngineKind,
    InsecureRayOpt,
    OverwriteOpt,
    Precision,
    PrecisionOpt,
    Profile,
    RayHostOpt,
    SettingOpt,
    WorkersOpt,
    WorldSetting,
    compute_plan,
    emit,
    engine_of,
)

experiment_app = typer.Typer(help="Run the paper's experiments on the built-in world.", no_args_is_help=True)


def SeedsOpt():  # noqa: N802 - a fresh typer option per command
    return typer.Option(None, help="Seeds; the profile's default (quick 3, standard 6, full 3).")


def ResultsJsonOpt():  # noqa: N802
    return typer.Option(False, "--json", help="Print results.json instead of the tables.")


def KeepWorldOpt():  # noqa: N802
    return typer.Option(False, "--keep-world", help="Keep the simulated world in OUT/data after the run (removed otherwise: the seed makes it again).")


def _run(experiment, out: Path, profile, seeds, setting, device, precision, overwrite, engine, workers, address,
         ray_host, insecure_ray, as_json: bool, keep_world: bool) -> None:
    """Both experiments' one call: the library's run, its tables (or results.json) printed."""
    where = engine_of(engine, workers, address, ray_host, insecure_ray)
    results = experiment(out, profile, seeds, log=lambda m: typer.echo(m, err=True), compute=compute_plan(device, precision),
                         overwrite=overwrite, engine=where, setting=setting, keep_world=keep_world)
    emit(as_json, results, (out / "results.md").read_text()
         + f"\nwrote {out / 'results.md'} and {out / 'results.json'} ({results['seconds']:.0f} s)")


@experiment_app.command("paper")
def experiment_paper(
    out: Path = typer.Option(..., help="Output folder: results.md, results.json, pseudo-labels, checkpoints, tracking results (and with --keep-world the world, data/: the points near its boxes)."),
    profile: Profile = typer.Option("quick", help="smoke (seconds, for tests), quick (15-30 minutes on two cores, by CPU), standard (the paper's design with 6 seeds and 100+ test tracks: 40 minutes at either setting on a 2-core AMD EPYC with AVX-512, float32; docs/embedding.md) or full (the paper's 1024-d network and training length; meant for a GPU)."),
    seeds: int | None = SeedsOpt(),
    setting: WorldSetting = SettingOpt("10hz"),
    device: Device = DeviceOpt(),
    precision: Precision = PrecisionOpt(),
    overwrite: bool = OverwriteOpt(),
    engine: EngineKind = typer.Option("local", help="local, or ray: the per-sequence stages (pseudo-labels, tracking) as one Ray task per sequence, the same numbers; training and SOT scoring stay in this process."),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    ray_host: str = RayHostOpt(), insecure_ray: bool = InsecureRayOpt(),
    as_json: bool = ResultsJsonOpt(),
    keep_world: bool = KeepWorldOpt(),
) -> None:
    """The paper's Tables 1-3 on the built-in world, and every claim as an effect with a 95 % interval and a verdict."""
    from ssda_core.pipelines import run_paper_experiment

    _run(run_paper_experiment, out, profile, seeds, setting, device, precision, overwrite, engine, workers, address,
         ray_host, insecure_ray, as_json, keep_world)


@experiment_app.command("uncertainty")
def experiment_uncertainty(
    out: Path = typer.Option(..., help="Output folder: results.md, results.json, pseudo-labels, checkpoints (and with --keep-world the world, data/, with both detection sources)."),
    profile: Profile = typer.Option("quick", help="The world and training size, as for experiment paper: smoke (seconds, for tests), quick (3 seeds: 10.5 minutes on a 2-core AMD EPYC in float32), standard (6 seeds, 118 test tracks: 25.7 minutes there) or full."),
    seeds: int | None = SeedsOpt(),
    setting: WorldSetting = SettingOpt("10hz"),
    device: Device = DeviceOpt(),
    precision: Precision = PrecisionOpt(),
    overwrite: bool = OverwriteOpt(),
    engine: EngineKind = typer.Option("local", help="local, or ray: the pseudo-labels' tracking as one Ray task per sequence, the same numbers."),
    workers: int | None = WorkersOpt(),
    address: str | None = AddressOpt(),
    ray_host: str = RayHostOpt(), insecure_ray: bool = InsecureRayOpt(),
    as_json: bool = ResultsJsonOpt(),
    keep_world: bool = KeepWorldOpt(),
) -> None:
    """Does confidence weighting matter more when the detector has no labels behind it? The self regime trained without weighting, with CAC weighting and with oracle weights, on the simulated detector's boxes and on the label-free geometric detector's (detect), on one simulated world; each gain and their difference with a 95 % interval."""
    from ssda_core.pipelines import run_uncertainty_experiment

    _run(run_uncertainty_experiment, out, profile, seeds, setting, device, precision, overwrite, engine, workers, address,
         ray_host, insecure_ray, as_json, keep_world)


@experiment_app.command("tables")
def experiment_tables(
    root: Path = typer.Option(Path("."), help="The repository: README.md and docs/*.md, their blocks generated from docs/results/*.json."),
    check: bool = typer.Option(False, "--check", help="Write nothing; exit 1 if a generated block differs from what its results file generates."),
    family: str = typer.Option("run", "--family", help="run: rewrite the blocks, each run's claims judged as a family of their own. all-runs: instead print the claims of the stored standard runs (docs/results/standard-*.json, both settings) judged as one family."),
) -> None:
    """Regenerate the README's and docs' published result tables from the stored results files (docs/results/)."""
    from ssda_core.pipelines import publish_tables

    if family not in ("run", "all-runs"):
        raise typer.BadParameter(f"must be run or all-runs, got {family!r}", param_hint="--family")
    if family == "all-runs":
        from ssda_core.pipelines import all_runs_table

        typer.echo(all_runs_table(root), nl=False)
        return
    from ssda_core.pipelines import stale_results

    changed = publish_tables(root, check)
    typer.echo("\n".join(f"{'differs' if check else 'rewrote'}: {p}" for p in changed) or "every generated block is up to date")
    for line in stale_results(root):  # said, not failed: re-running a stored profile takes up to an hour
        typer.echo(f"stale: {line}")
    raise typer.Exit(1 if check and changed else 0)
