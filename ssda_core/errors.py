"""Typed errors. Every message is one line naming the file (and line) and the problem.

The CLI turns any :class:`SsdaError` into that one line on stderr and exit code 2.
"""

from __future__ import annotations

from pathlib import Path


class SsdaError(Exception):
    """Base of every error ssda raises on bad input."""


class DataFormatError(SsdaError):
    """A data file is malformed: wrong column count, NaN, non-positive size, truncated, ..."""

    def __init__(self, path: str | Path, problem: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        self.problem = problem
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {problem}")


class MissingDataError(SsdaError):
    """A file or folder that the dataset needs is absent."""

    def __init__(self, path: str | Path, problem: str = "not found"):
        self.path = str(path)
        super().__init__(f"{self.path}: {problem}")


class ConfigError(SsdaError):
    """A parameter or option has an impossible or unknown value. ``field``: the setting it is
    about, by its Python name (``batch_size``), when the message starts with it; ``also``: other
    settings the message names (each as a whole word, its first mention). The library speaks of
    settings, and the CLI writes the flags there instead (``--batch-size``)."""

    def __init__(self, message: str, field: str | None = None, also: tuple[str, ...] = ()):
        super().__init__(message)
        self.field = field
        self.also = tuple(also)


def last_error_line(text: str) -> str:
    """The line of another process's output (or a wrapped exception's text) that names its error:
    the last one mentioning an error, else the last line."""
    lines = [ln.strip() for ln in text.strip().splitlines() if ln.strip()]
    for ln in reversed(lines):
        if "Error" in ln or "error" in ln:
            return ln
    return lines[-1] if lines else "no output"


class EngineError(Exception):
    """Work on another process or machine failed past its retries (a Ray worker killed, a
    node lost). Not bad input: the CLI prints the one line and exits 1."""
