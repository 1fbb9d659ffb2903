"""Atomic file writing and the association-record store."""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from ssda_core.errors import ConfigError, DataFormatError, MissingDataError, SsdaError


def give_umask_permissions(path: str | Path, directory: bool = False) -> None:
    """chmod ``path`` to what ``open`` / ``mkdir`` would have given it under the process's umask
    (``mkstemp`` and ``mkdtemp`` make 0600 / 0700, which the rename would otherwise keep)."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, (0o777 if directory else 0o666) & ~mask)


@contextmanager
def atomic_path(path: str | Path, suffix: str = ""):
    """Yield a temporary path beside ``path``; on success rename it onto ``path``, otherwise
    delete it. A reader never sees a half-written file under the final name."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or ".tmp", dir=path.parent)
    except OSError as e:
        raise SsdaError(f"{path}: cannot write ({e.strerror})") from None
    os.close(fd)
    try:
        give_umask_permissions(tmp)
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def output_folder(out: str | Path, overwrite: bool = False):
    """The one output policy of every command that writes a folder: refuse a non-empty ``out``
    unless ``overwrite``; yield a fresh ``OUT.partial-*`` folder beside it to build in; on
    success replace ``out`` with it whole, on any error or interrupt remove it, so that nothing
    half-written or stale is ever left under ``out``."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise ConfigError(f"{out}: exists and is not empty (use --overwrite to replace it)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f"{out.name}.partial-", dir=out.parent))
        give_umask_permissions(tmp, directory=True)
    except OSError as e:
        raise SsdaError(f"{out}: cannot write ({e.strerror})") from None
    try:
        yield tmp
        if out.is_dir():
            shutil.rmtree(out)
        elif out.exists():
            out.unlink()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_text(path: str | Path) -> str:
    """A text file's contents; bytes that are not UTF-8 are a typed error naming the file and
    line, not a UnicodeDecodeError traceback."""
    path = Path(path)
    data = path.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise DataFormatError(path, "not a text file (bytes that are not UTF-8)", data[: e.start].count(b"\n") + 1) from None


def read_json(path: str | Path, missing: str = "file not found"):
    """Parse a JSON file; a missing or malformed one raises a typed error naming the file (and line)."""
    import json

    path = Path(path)
    if not path.is_file():
        raise MissingDataError(path, missing)
    try:
        return json.loads(read_text(path))
    except json.JSONDecodeError as e:
        raise DataFormatError(path, f"invalid JSON: {e.msg}", e.lineno) from None


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
