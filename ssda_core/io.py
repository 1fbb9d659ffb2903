"""Atomic file writing and the association-record store."""

from __future__ import annotations

import errno
import os
import shutil
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path

from ssda_core.errors import ConfigError, DataFormatError, MissingDataError, SsdaError

MACHINE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO, errno.EFBIG})
"""Write errors of the machine, not of the input (a full disk, a quota, a read-only or failing
drive): the CLI says them in one line with exit code 1."""


def check_free_space(path: str | Path, need_bytes: int, what: str) -> None:
    """Refuse to start writing about ``need_bytes`` at ``path`` where its disk has less free.

    A long run would otherwise stop part-way, when the disk fills; this says so before the
    first byte. Raised as the OSError a full disk raises (ENOSPC), which the CLI says in one
    line with exit code 1.

    Args:
        path: where the output will be (it need not exist yet: its nearest existing folder's
            disk is asked).
        need_bytes: what the output will take.
        what: the output's name in the message ("the simulated world").

    Example:
        >>> import tempfile
        >>> check_free_space(tempfile.gettempdir() + "/new/out", 1, "a byte")  # fits: nothing happens
        >>> check_free_space(tempfile.gettempdir(), 10**18, "an exabyte")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        OSError: [Errno 28] an exabyte needs about 1000000000.0 GB and the disk has ... GB free: '...'
    """
    path = Path(path)
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if free < need_bytes:
        raise OSError(errno.ENOSPC, f"{what} needs about {size_text(need_bytes)} and the disk has "
                      f"{size_text(free)} free", str(path))


def size_text(n: int) -> str:
    """A size in bytes as a person reads it: GB with one decimal from 1 GB, else MB, kB or bytes.

    Example:
        >>> size_text(12_000_000_000), size_text(83_000_000), size_text(2_097_152), size_text(4096), size_text(12)
        ('12.0 GB', '83 MB', '2.1 MB', '4.1 kB', '12 bytes')
    """
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            value = n / scale
            return f"{value:.1f} {unit}" if unit == "GB" or value < 10 else f"{value:.0f} {unit}"
    return f"{n} bytes"


def named(error: OSError, path: str | Path) -> OSError:
    """``error`` with ``path`` as its file name where it has none (a write that ran out of disk
    inside a library says ENOSPC without saying where): the one line the CLI prints names it."""
    if error.filename is None and error.errno is not None:
        return OSError(error.errno, error.strerror or os.strerror(error.errno), str(path))
    return error


def give_umask_permissions(path: str | Path, directory: bool = False) -> None:
    """chmod ``path`` to what ``open`` / ``mkdir`` would have given it under the process's umask
    (``mkstemp`` and ``mkdtemp`` make 0600 / 0700, which the rename would otherwise keep)."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, (0o777 if directory else 0o666) & ~mask)


def short_write(path: str | Path, problem: str) -> OSError:
    """The error for a file a library wrote short without raising (Rerun's file sink and ffmpeg
    only log a full disk): ENOSPC where ``path``'s disk is (nearly) full, else EIO; both are the
    machine's, one line with exit code 1."""
    probe = Path(path).parent
    full = probe.exists() and shutil.disk_usage(probe).free < 2**20
    return OSError(errno.ENOSPC if full else errno.EIO, f"{os.strerror(errno.ENOSPC) if full else 'not written whole'} "
                   f"({problem})", str(path))


@contextmanager
def atomic_path(path: str | Path, suffix: str = "", verify=None):
    """Yield a temporary path beside ``path``, its name unique to this run; on success rename
    it onto ``path``, otherwise delete it. A reader never sees a half-written file under the
    final name.

    ``verify(tmp)``: for a file another library writes, called before the rename; it returns
    None, or what is wrong with the file (cut short, no footer), which is raised as
    :func:`short_write` says (the file is deleted, nothing is renamed)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or ".tmp", dir=path.parent)
    except OSError as e:
        if e.errno in MACHINE_ERRNOS:
            raise named(e, path) from None
        raise SsdaError(f"{path}: cannot write ({e.strerror})") from None
    os.close(fd)
    try:
        give_umask_permissions(tmp)
        yield Path(tmp)
        problem = verify(Path(tmp)) if verify is not None else None
        if problem is not None:
            raise short_write(path, problem)
        os.replace(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        if e.errno in MACHINE_ERRNOS:
            raise named(e, path) from None
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class _Discarded(Exception):
    pass


class PartialFile:
    """:func:`atomic_path` for a file written across many calls (a recording, a video):
    :attr:`path` is the partial file, a name of this run's own beside ``path``;
    :meth:`commit` checks it with ``verify`` and renames it (raising, the file deleted, where
    ``verify`` finds it wrong); :meth:`discard` deletes it. Either happens once."""

    def __init__(self, path: str | Path, suffix: str = "", verify=None):
        self._cm = atomic_path(path, suffix, verify)
        self.path = self._cm.__enter__()
        self._done = False

    def commit(self) -> None:
        if not self._done:
            self._done = True
            self._cm.__exit__(None, None, None)

    def discard(self) -> None:
        if not self._done:
            self._done = True
            self._cm.__exit__(_Discarded, _Discarded(), None)


MARKER = ".ssda-output.json"
"""The file every folder ssda writes carries: it names the command that made the folder, and
only a folder with it (or an empty one) is ever replaced."""


class OutputChangedError(Exception):
    """``--out`` appeared or changed while the run was writing: the run's output is kept in its
    partial folder, nothing at ``--out`` is touched. Not bad input: the CLI exits 1."""


def _resolved(path: Path) -> Path:
    return Path(os.path.realpath(path))


def _inside(child: Path, parent: Path) -> bool:
    """Whether resolved ``child`` is ``parent`` or below it."""
    return child == parent or parent in child.parents


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _within(child: Path, parent: Path) -> bool:
    """Whether resolved ``child`` is ``parent`` or below it, by the folders themselves (device
    and inode) as well as by path: a bind mount or a second mount of the same folder is the
    same folder under another name."""
    if _inside(child, parent):
        return True
    target = _identity(parent)
    if target is None:
        return False
    return any(_identity(p) == target for p in (child, *child.parents) if p.exists())


def check_output_path(out: str | Path, inputs=(), what: str = "output") -> Path:
    """Refuse an output path that could only destroy what is not ssda's: one that resolves
    (symbolic links followed) to ``/``, the home folder, the working folder or a folder above
    either, or to an input of the command, anything inside one or above one; or that is itself
    a symbolic link. Returns ``out`` resolved. Raises :class:`ConfigError` (one line).

    Example:
        >>> check_output_path("/")
        Traceback (most recent call last):
        ...
        ssda_core.errors.ConfigError: /: is the file system's root; refusing to write there
    """
    out = Path(out)
    if out.is_symlink():
        raise ConfigError(f"{out}: is a symbolic link; give the path it points to, or a new one")
    real = _resolved(out)
    if real == Path("/"):
        raise ConfigError(f"{out}: is the file system's root; refusing to write there")
    for name, place in (("your home folder", os.path.expanduser("~")), ("the working folder", os.getcwd())):
        place = _resolved(Path(place))
        if _within(place, real):
            where = "is" if place == real else "holds"
            raise ConfigError(f"{out}: {where} {name} ({place}); refusing to write there")
    for given in inputs:
        if given is None:
            continue
        source = _resolved(Path(given))
        if _within(real, source) or _within(source, real):
            same = real == source or (_identity(real) is not None and _identity(real) == _identity(source))
            where = "is" if same else ("is inside" if _within(real, source) else "holds")
            raise ConfigError(f"{out}: {where} an input of this command ({given}); choose an {what} elsewhere")
    return real


def check_output_file(path: str | Path, inputs=()) -> Path:
    """The rule for a single-file output: never an input or inside one, never a folder, never a
    protected place (:func:`check_output_path`). An existing file of its own is replaced
    atomically. Returns ``path`` (not resolved)."""
    path = Path(path)
    check_output_path(path, inputs, "output file")
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder; give a file name")
    if path.exists() and not path.is_file():
        raise ConfigError(f"{path}: is not a regular file (a device, FIFO or socket); give a file name")
    return path


def made_by(folder: str | Path) -> str | None:
    """The command named by ``folder``'s ssda marker, or None where it has none (or a damaged one)."""
    import json

    marker = Path(folder) / MARKER
    try:
        if marker.is_symlink() or not marker.is_file() or marker.stat().st_size > 4096:
            return None
        command = json.loads(marker.read_text()).get("command")
    except (OSError, ValueError, AttributeError):
        return None
    return command if isinstance(command, str) else None


def _fingerprint(path: Path):
    """What a folder holds, as far as a change during a run would show: every entry's relative
    path, inode, size and modification time (None where ``path`` does not exist)."""
    try:
        top = path.lstat()
    except FileNotFoundError:
        return None
    entries = [("", top.st_ino, top.st_mode, top.st_size, top.st_mtime_ns)]
    if path.is_dir() and not path.is_symlink():
        for root, dirs, files in os.walk(path):
            for name in sorted(dirs + files):
                p = os.path.join(root, name)
                try:
                    st = os.lstat(p)
                except FileNotFoundError:
                    continue
                entries.append((os.path.relpath(p, path), st.st_ino, st.st_mode, st.st_size, st.st_mtime_ns))
            dirs.sort()
    return entries


@contextmanager
def output_folder(out: str | Path, overwrite: bool = False, command: str = "ssda", inputs=(),
                  replace_own: bool = False):
    """The one output policy of every command that writes a folder.

    Refuses (one line, :class:`ConfigError`) an ``out`` that :func:`check_output_path` refuses,
    a file, or a non-empty folder unless ``overwrite`` -- and even then a folder that holds no
    marker (:data:`MARKER`) of the same ``command``: ssda replaces only what it made.
    ``replace_own`` replaces such a folder without ``overwrite`` (the demo's rerun). Yields a
    fresh ``OUT.partial-*`` folder beside ``out``, marked, to build in. On success that folder
    takes ``out``'s place; on any error or interrupt it is removed. If ``out`` appeared or
    changed while the run was writing, nothing at ``out`` is touched: the partial folder is
    kept and :class:`OutputChangedError` says where it is.
    """
    import json

    out = Path(out)
    check_output_path(out, inputs)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a folder; give a folder")
    if out.is_dir() and any(out.iterdir()):
        owner = made_by(out)
        if owner != command:
            said = (f"was made by ssda-viz {owner}, not {command}" if owner is not None
                    else f"was not made by ssda (it has no {MARKER})")
            raise ConfigError(f"{out}: is not empty and {said}; refusing to replace it: remove it yourself or give another folder")
        if not (overwrite or replace_own):
            raise ConfigError(f"{out}: exists and is not empty (use overwrite to replace it)", also=("overwrite",))
    before = _fingerprint(out)
    tmp = None
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f"{out.name}.partial-", dir=out.parent))
        give_umask_permissions(tmp, directory=True)
        # No time in it: the same command and seed still give byte-identical folders.
        (tmp / MARKER).write_text(json.dumps({"command": command, "made_by": f"ssda-viz {command}"}) + "\n")
    except OSError as e:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        if e.errno in MACHINE_ERRNOS:  # the marker's write says no file name: the folder's is given
            raise named(e, out) from None
        raise SsdaError(f"{out}: cannot write ({e.strerror})") from None
    try:
        yield tmp
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if e.errno in MACHINE_ERRNOS:
            raise named(e, out) from None
        raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    import signal

    # The swap is a few renames: a signal half-way would leave the old output moved aside and
    # the new one not yet in place, so the signals that stop a run wait until it is done.
    stops = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    held = signal.pthread_sigmask(signal.SIG_BLOCK, stops)
    try:
        aside = _replace(out, tmp, before)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
    if aside is not None:
        shutil.rmtree(aside, ignore_errors=True)


def _replace(out: Path, tmp: Path, before) -> Path | None:
    """Put the finished ``tmp`` in ``out``'s place, unless ``out`` changed since ``before``;
    returns where the earlier ``out`` was moved aside (None where there was none), to remove."""
    kept = OutputChangedError(f"{out}: appeared or changed while this run was writing; nothing there was touched, "
                              f"and this run's output is kept in {tmp}")
    if _fingerprint(out) != before:
        raise kept
    aside = None
    if before is not None:
        # Moved aside first and removed only once the new folder is in place: what was at
        # ``out`` (checked above: empty, or this command's own) is never lost half-way.
        aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.rename(out, aside)
    try:
        # rename onto a missing or empty folder succeeds; onto one that a run beside this one
        # filled meanwhile it fails, and that folder stays as it is.
        os.rename(tmp, out)
    except OSError:
        if aside is not None:
            try:
                os.rename(aside, out)
            except OSError:
                raise OutputChangedError(f"{out}: appeared while this run was replacing it; the earlier output is "
                                         f"kept in {aside}, this run's in {tmp}") from None
        raise kept from None
    return aside


MAX_TEXT_BYTES = 256 * 2**20
"""The largest text file ssda reads (labels, detections, results, calibration): a KITTI results
file of 1,000 frames of 200 boxes is about 30 MB."""
MAX_JSON_BYTES = 2**30
"""The largest JSON file ssda reads (nuScenes tables and results: a real detector's val results
are a few hundred MB)."""


def check_input_file(path: str | Path, what: str = "file", max_bytes: int | None = None) -> Path:
    """``path`` if it is a regular file of at most ``max_bytes``; checked by ``stat`` before it is
    opened, so a FIFO or device never blocks a read and a huge file never fills memory.

    Raises:
        MissingDataError: it does not exist.
        DataFormatError: a folder, FIFO, device or socket, or over ``max_bytes``.
    """
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise MissingDataError(path, f"{what} not found") from None
    except OSError as e:
        raise MissingDataError(path, f"cannot read the {what} ({e.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise DataFormatError(path, f"is a folder, expected a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise DataFormatError(path, "is not a regular file (a FIFO, device or socket); refused unread")
    if max_bytes is not None and st.st_size > max_bytes:
        raise DataFormatError(path, f"{st.st_size / 2**20:.0f} MiB, over the {max_bytes / 2**20:.0f} MiB a {what} may have; "
                              "refused unread")
    return path


def optional_input_file(path: str | Path, what: str = "file", max_bytes: int | None = None) -> Path | None:
    """``path`` checked as :func:`check_input_file` does where anything has that name (a FIFO,
    a folder or a broken link named ``splits.json`` is refused, not passed over), None where
    nothing has."""
    path = Path(path)
    if not os.path.lexists(path):
        return None
    return check_input_file(path, what, max_bytes)


def file_in_root(root: str | Path, relative, where: str | Path, record: str) -> Path:
    """``root / relative`` for a path that a dataset's own table names, refused (a one-line
    :class:`DataFormatError` naming the table ``where`` and ``record``) unless it is a relative
    path that stays inside ``root`` once resolved: a table never makes ssda read elsewhere."""
    if not isinstance(relative, str) or not relative:
        raise DataFormatError(where, f"{record}: filename must be a non-empty string, got {relative!r}")
    if os.path.isabs(relative):
        raise DataFormatError(where, f"{record}: filename {relative!r} is absolute; it must be relative to the dataset root")
    path = Path(root) / relative
    if not _inside(_resolved(path), _resolved(Path(root))):
        raise DataFormatError(where, f"{record}: filename {relative!r} leads outside the dataset root {root}")
    return path


def read_text(path: str | Path, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """A text file's contents; bytes that are not UTF-8 are a typed error naming the file and
    line, not a UnicodeDecodeError traceback. The file is checked by :func:`check_input_file`
    first (a regular file of at most ``max_bytes``)."""
    path = check_input_file(path, "text file", max_bytes)
    data = path.read_bytes()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise DataFormatError(path, "not a text file (bytes that are not UTF-8)", data[: e.start].count(b"\n") + 1) from None


def read_json(path: str | Path, missing: str = "file not found"):
    """Parse a JSON file; a missing or malformed one raises a typed error naming the file (and line)."""
    import json

    path = Path(path)
    if not path.exists():
        raise MissingDataError(path, missing)
    try:
        return json.loads(read_text(path, MAX_JSON_BYTES))
    except json.JSONDecodeError as e:
        raise DataFormatError(path, f"invalid JSON: {e.msg}", e.lineno) from None
    except RecursionError:
        raise DataFormatError(path, "JSON nested deeper than the parser's limit (about 1,000 levels)") from None


def save_array(path: str | Path, array) -> None:
    """``np.save`` through Python's file write: numpy's own writes a real file with ``fwrite``,
    whose short write on a full disk is an OSError without an errno (a traceback, not the
    one-line ENOSPC)."""
    import io

    import numpy as np

    buf = io.BytesIO()
    np.save(buf, array)
    Path(path).write_bytes(buf.getbuffer())


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
