"""``ssda-viz``: the command line. Thin commands over ssda_core and ssda_viz.

Every error on bad input is one line on stderr and exit code 2 (no traceback).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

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
    split: Optional[str] = typer.Option(None, help="Named split or comma list of sequence ids; all by default."),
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
