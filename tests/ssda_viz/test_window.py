"""The native Open3D window, run for real on a virtual display (Xvfb, installed by the set-up)."""

import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import run_cli
from PIL import Image

from ssda_viz import recording as R
from ssda_viz.render import DETECTION_RGB, TRUTH_RGB

XVFB = shutil.which("xvfb-run")
needs_xvfb = pytest.mark.skipif(XVFB is None, reason="xvfb-run is not installed (make test installs Debian's xvfb as root)")


def _xvfb(*args, timeout=240):
    return subprocess.run([XVFB, "-a", "-s", "-screen 0 1600x1000x24", *args], capture_output=True, text=True, timeout=timeout)


@needs_xvfb
def test_screenshot_of_the_window(tmp_path):
    """`view --screenshot`: the window's 3D view at a frame, with the legend (truth, detections,
    tracks, errors in their colours), the frame in the title; only its own line on stdout."""
    shot = tmp_path / "view.png"
    r = _xvfb(sys.executable, "-c", "from apps.cli import main; main()", "view", "--sim-frames", "12", "--screenshot", str(shot),
              "--frame", "9")
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.strip() == f"wrote {shot} (frame 9)"
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape == (800, 1280 - 330, 3)
    # The legend in drawing order: detections, tracks, errors, and the truth last (drawn over the tracks).
    for k, rgb in ((0, DETECTION_RGB), (2, R.INCORRECT_RGB), (3, TRUTH_RGB)):
        assert tuple(img[5 + 14 * k + 4, 10]) == rgb, k
    assert (img[2:16, -90:] > 200).all(axis=2).sum() > 20  # the title
    assert img[100:, :].std() > 10  # the scene, not a blank image


@needs_xvfb
def test_toggles_and_picking_a_track(tmp_path):
    """Switching the tracks layer off removes their colours from the view; picking a track shows
    its id, its AC history and the judgement of its associations."""
    script = textwrap.dedent(f"""
        import numpy as np
        from ssda_core.sim.world import SimConfig, SimulatedSequence
        from ssda_viz.window import SequenceWindow, collect
        seq = SimulatedSequence(SimConfig(frames=10, actors=25), seed=2)
        views, history = collect(seq, "simulated")
        w = SequenceWindow(seq, views, history, ("Car", "Pedestrian", "Cyclist"), "test")
        on = w.screenshot(r"{tmp_path / 'on.png'}", 8)
        for name in ("points", "truth", "detections", "errors"):
            w.toggles[name].checked = False
        only_tracks = w.screenshot(r"{tmp_path / 'tracks.png'}", 8)
        w.toggles["tracks"].checked = False
        nothing = w.screenshot(r"{tmp_path / 'off.png'}", 8)
        tid = int(views[8].tracks.track_ids[0])
        print("PICK", w.pick(f"track {{tid}}").replace("\\n", " | "))
        # Clicking where a track is drawn finds it: its centre through the bird's-eye camera.
        col, row = w.view.project_bev(views[8].tracks.params[:1, :2])[0]
        print("CLICK", tid, w.track_at(col, row), w.track_at(-500, -500))
        print("LIT", int((only_tracks[60:].max(2) > 60).sum()), int((nothing[60:].max(2) > 60).sum()))
        w.close()
    """)
    r = _xvfb(sys.executable, "-c", script)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = dict(line.split(" ", 1) for line in r.stdout.splitlines() if line.startswith(("PICK", "LIT", "CLICK")))
    wanted, clicked, nowhere = lines["CLICK"].split()
    assert clicked == wanted and nowhere == "None"
    lit_tracks, lit_none = map(int, lines["LIT"].split())
    assert lit_tracks > 200 and lit_none == 0
    assert lines["PICK"].startswith("track ") and "associations" in lines["PICK"] and "correct" in lines["PICK"]


def test_view_without_a_display_says_how(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = run_cli("view", "--sim-frames", "3", env=env)
    assert r.returncode == 2 and "view needs a display" in r.stderr and "xvfb-run" in r.stderr
