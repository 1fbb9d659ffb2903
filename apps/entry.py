"""Running the app as a program: every error a user can cause is one line on stderr (exit 2 for
bad input, 1 for the machine or a cluster), Ctrl-C exits 130, SIGTERM 143, SIGHUP 129, after
the partial outputs are cleaned up."""

from __future__ import annotations

import sys

import typer
from typer._click.exceptions import NoArgsIsHelpError, UsageError

from ssda_core.errors import EngineError, SsdaError
from ssda_core.io import MACHINE_ERRNOS, OutputChangedError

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


RERUN_LOG = "warn,re_log_encoding=off,re_sdk::recording_stream=off"
"""Rerun's log filter in the CLI (where RUST_LOG is not set): its warnings, less the file
sink's, whose failures the recording's own check reports (ssda_viz.recording.Recording)."""

# Settings whose flag is not their name with dashes.
FLAG_OF = {"fmt": "--format"}


def in_flags(error: SsdaError) -> str:
    """An error's line as the CLI says it: a :class:`~ssda_core.errors.ConfigError` about a
    setting (its ``field``, e.g. ``batch_size``) names the flag instead (``--batch-size``), and
    so do the other settings it names (``also``: the first whole-word mention of each).

    Example:
        >>> from ssda_core.errors import ConfigError
        >>> in_flags(ConfigError("batch_size must be 1..65,536, got 0", field="batch_size"))
        '--batch-size must be 1..65,536, got 0'
        >>> in_flags(ConfigError("address names a Ray cluster: use it with engine ray", field="address", also=("engine",)))
        '--address names a Ray cluster: use it with --engine ray'
    """
    import re

    text, field = str(error), getattr(error, "field", None)
    if field and text.startswith(field):
        text = flag_of(field) + text[len(field):]
    for name in getattr(error, "also", ()):
        text = re.sub(rf"(?<![\w-]){re.escape(name)}(?![\w-])", flag_of(name), text, count=1)
    return text


def flag_of(setting: str) -> str:
    """The command-line flag of a library setting: ``min_iou`` -> ``--min-iou``."""
    return FLAG_OF.get(setting, "--" + setting.replace("_", "-"))


def run(app: typer.Typer) -> None:
    """Run ``app`` and turn bad input into one line + exit 2 (see the module doc)."""
    import os
    import signal

    # Rerun's file sink logs a failed write (a full disk) and carries on; ssda checks every
    # recording whole before it keeps it and says so in its one line, so those log lines go.
    os.environ.setdefault("RUST_LOG", RERUN_LOG)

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
        # typer 0.29 words a bad choice "Invalid value for '--x': Value error, 'y' is not one of ...".
        message = e.format_message().replace(": Value error, ", ": ")
        typer.echo(f"error: {message} (see: {where} --help)", err=True)
        sys.exit(2)
    except typer.TyperException as e:
        typer.echo(f"error: {e.format_message()}", err=True)
        sys.exit(2)
    except typer.Abort:
        _interrupted()
    except SsdaError as e:
        typer.echo(f"error: {in_flags(e)}", err=True)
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
