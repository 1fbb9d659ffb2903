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

from ssda_core.errors import EngineError, MissingDataError


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def headless_viewer(timeout_s: float = 30.0):
    """The real viewer, headless on loopback: yields (URL to stream to, connected ``ViewerClient``).

    Raises:
        EngineError: it did not come up within ``timeout_s``.
    """
    import rerun_cli
    from rerun.experimental import ViewerClient

    binary = Path(rerun_cli.__file__).parent / "rerun"
    port = _free_port()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    # CI=true: no update check or first-run prompt from the viewer.
    proc = subprocess.Popen([str(binary), "--headless", "--bind", "127.0.0.1", "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, "CI": "true"})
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


def save_screenshot(client, path: str | Path, tries: int = 3, settle_s: float = 2.0) -> np.ndarray:
    """The viewer's screenshot, written to ``path`` (atomically), taken again while it comes
    back blank (the viewer draws its first frames empty). Returns the (H, W, 3) image."""
    from PIL import Image

    from ssda_core.io import atomic_path

    image = None
    with atomic_path(path, suffix=".png") as tmp:
        for _ in range(tries):
            time.sleep(settle_s)
            client.save_screenshot(str(tmp))
            image = np.asarray(Image.open(tmp).convert("RGB"))
            if image.astype(int).std() > 5:
                break
    return image


def screenshot(recording: str | Path, frame: int, out: str | Path) -> Path:
    """``ssda-viz screenshot``: a recording opened in the headless viewer with the layout it
    carries, paused at ``frame``, saved as a PNG (what docs/recording.md's pictures are).

    Args:
        recording: a ``.rrd`` file.
        frame: the frame shown (the ``frame`` timeline).
        out: the picture written: ``.png``, or ``.jpg`` (smaller).

    Returns:
        ``out``.

    Raises:
        MissingDataError: no such recording.
        EngineError: the viewer missed its deadlines three times.
    """
    from PIL import Image

    from ssda_core.errors import ConfigError
    from ssda_core.io import atomic_path

    recording, out = Path(recording), Path(out)
    if not recording.is_file():
        raise MissingDataError(recording, "recording not found")
    if out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise ConfigError(f"out {out}: write a .png or .jpg file", field="out")
    for attempt in range(3):
        try:
            with headless_viewer() as (_, client):
                client.open(str(recording.resolve()))
                client.set_time("frame", sequence=int(frame), play_state="paused")
                if out.suffix.lower() == ".png":
                    save_screenshot(client, out, settle_s=4.0)
                else:  # a JPEG, 40 % of the PNG's size, for pictures kept in a repository
                    with tempfile.TemporaryDirectory() as folder:
                        image = save_screenshot(client, Path(folder) / "shot.png", settle_s=4.0)
                    with atomic_path(out, suffix=out.suffix) as tmp:
                        Image.fromarray(image).save(tmp, format="JPEG", quality=85)
            return out
        except TimeoutError:
            # The viewer's control calls have a deadline, which a loaded machine can miss while
            # it loads a large recording (seen once of two runs on a busy 2-core machine).
            if attempt == 2:
                raise EngineError(f"{recording}: the Rerun viewer did not answer in time, three times (is the machine "
                                  "busy?); nothing was written") from None
    return out
