"""The real Rerun viewer, headless: what ``ssda-viz screenshot`` and the tests use to see a
recording's layout as a person sees it (the viewer's own screenshot call; a grab of the root
window of a virtual display is black).

The viewer binary is the one the ``rerun-sdk`` wheel ships (``rerun_cli``), started on
127.0.0.1 on a free port and stopped when the block ends.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ssda_core.errors import EngineError


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def headless_viewer(timeout_s: float = 30.0):
    """The real viewer, headless on loopback: yields (URL to stream to, connected ``ViewerClient``).
    Its temporary files go to a folder of its own, removed when the block ends (the viewer
    leaves an empty ``rerun-data-*`` folder in the system's otherwise).

    Raises:
        EngineError: it did not come up within ``timeout_s``.
    """
    import rerun_cli
    from rerun.experimental import ViewerClient

    binary = Path(rerun_cli.__file__).parent / "rerun"
    port = _free_port()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    with tempfile.TemporaryDirectory(prefix="ssda-viewer-") as scratch:
        # CI=true: no update check or first-run prompt from the viewer.
        env = {**os.environ, "CI": "true", "TMPDIR": scratch}
        proc = subprocess.Popen([str(binary), "--headless", "--bind", "127.0.0.1", "--port", str(port)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        try:
            client, deadline = None, time.monotonic() + timeout_s
            while client is None and time.monotonic() < deadline:
                try:
                    client = ViewerClient.connect(url)
                except Exception:  # not listening yet
                    time.sleep(0.5)
            if client is None:
                raise EngineError(f"the Rerun viewer ({binary}) did not come up on 127.0.0.1:{port} in {timeout_s:g} s")
            yield url, client
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def grab_screenshot(client, tries: int = 3, settle_s: float = 2.0) -> np.ndarray:
    """The viewer's screenshot as an (H, W, 3) image, taken again while it comes back blank
    (the viewer draws its first frames empty). The viewer writes it into a folder of its own
    first: the file the user asked for is written by :func:`write_image`, whose errors (a full
    disk) name it."""
    from PIL import Image

    image = None
    with tempfile.TemporaryDirectory(prefix="ssda-shot-") as folder:
        shot = Path(folder) / "shot.png"
        for _ in range(tries):
            time.sleep(settle_s)
            client.save_screenshot(str(shot))
            with Image.open(shot) as opened:
                image = np.asarray(opened.convert("RGB"))
            if image.astype(int).std() > 5:
                break
    return image


def write_image(image: np.ndarray, path: str | Path) -> Path:
    """``image`` written to ``path`` atomically: a PNG, or a JPEG (quality 85, 40 % of the PNG's
    size, for pictures kept in a repository) by its suffix."""
    import io

    from PIL import Image

    from ssda_core.io import atomic_path

    path = Path(path)
    buf = io.BytesIO()
    if path.suffix.lower() == ".png":
        Image.fromarray(image).save(buf, format="PNG")
    else:
        Image.fromarray(image).save(buf, format="JPEG", quality=85)
    with atomic_path(path, suffix=path.suffix) as tmp:
        tmp.write_bytes(buf.getbuffer())
    return path


def save_screenshot(client, path: str | Path, tries: int = 3, settle_s: float = 2.0) -> np.ndarray:
    """:func:`grab_screenshot`, written to ``path`` (:func:`write_image`). Returns the image."""
    image = grab_screenshot(client, tries, settle_s)
    write_image(image, path)
    return image


def screenshot(recording: str | Path, frame: int, out: str | Path) -> Path:
    """``ssda-viz screenshot``: a recording opened in the headless viewer with the layout it
    carries, paused at ``frame``, saved as a PNG (what docs/recording.md's pictures are).

    Args:
        recording: a ``.rrd`` file that ``sequence`` (or ``demo``) wrote.
        frame: the frame shown (the ``frame`` timeline): one the recording holds.
        out: the picture written: ``.png``, or ``.jpg`` (smaller).

    Returns:
        ``out``.

    Raises:
        MissingDataError: no such recording.
        DataFormatError: not a regular file, or not a whole Rerun recording (text, truncated,
            empty), or one with no frames.
        ConfigError: ``frame`` outside the recording's frames; ``out`` not a picture's name, an
            input or a folder.
        EngineError: the viewer missed its deadlines three times.
    """
    from ssda_core.errors import ConfigError, DataFormatError
    from ssda_core.io import check_input_file, check_output_file

    from .recording import recording_frames, recording_problem

    recording, out = Path(recording), Path(out)
    check_input_file(recording, "recording")  # missing: "recording not found"; a FIFO or folder: refused
    problem = recording_problem(recording)
    if problem is not None:
        raise DataFormatError(recording, problem)
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise ConfigError(f"out {out}: write a .png or .jpg file", field="out")
    check_output_file(out, [recording])
    frames = recording_frames(recording)
    if frames is None:
        raise DataFormatError(recording, "holds no frames on the 'frame' timeline (not a recording ssda-viz sequence wrote)")
    if not frames[0] <= frame <= frames[1]:
        raise ConfigError(f"frame {frame} is out of bounds: the recording holds frames {frames[0]}..{frames[1]}", field="frame")
    for attempt in range(3):
        try:
            with headless_viewer() as (_, client):
                client.open(str(recording.resolve()))
                client.set_time("frame", sequence=int(frame), play_state="paused")
                image = grab_screenshot(client, settle_s=4.0)
            return write_image(image, out)
        except TimeoutError:
            # The viewer's control calls have a deadline, which a loaded machine can miss while
            # it loads a large recording (seen once of two runs on a busy 2-core machine).
            if attempt == 2:
                raise EngineError(f"{recording}: the Rerun viewer did not answer in time, three times (is the machine "
                                  "busy?); nothing was written") from None
    return out
