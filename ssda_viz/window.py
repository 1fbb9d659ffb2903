"""A native Open3D window on one sequence (``ssda-viz view``): a frame slider, play / pause,
layer toggles (points, truth, detections, tracks, errors), and a track picked (Ctrl + click on
it in the 3D view, or from the list of the frame's tracks) showing its id, its AC history and
the judgement of each of its associations.

The frames are tracked (or read from a results folder) and judged once, up front, by the same
code as the recording (:mod:`ssda_viz.debugger`: the library's one judgement); points are
loaded when a frame is shown. ``screenshot`` renders one frame of the window's 3D view,
annotated as the headless renders are (legend, title, track ids), and returns without the event
loop, so a test runs it under Xvfb.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ssda_core.data import CLASSES, Boxes
from ssda_core.evaluation import KINDS, MISSED, FrameJudge, FrameJudgement
from ssda_core.tracking import TrackerConfig, replay_frames, track_frames

from .debugger import box_layers, error_boxes
from .render import BoxLayer, View, _stdout_to_stderr, annotate, fill_scene, write_png

LAYERS = ("points", "truth", "detections", "tracks", "errors")
PANEL_WIDTH = 330


@dataclass
class TrackHistory:
    """One track's associations: the frame of each, its AC (NaN for a results folder's steps)
    and its judgement (None without truth)."""

    frames: list[int] = field(default_factory=list)
    acs: list[float] = field(default_factory=list)
    kinds: list[str | None] = field(default_factory=list)

    def describe(self, track_id: int) -> str:
        if not self.frames:
            return f"track {track_id}: no association yet (born this frame)"
        counts = {k: self.kinds.count(k) for k in KINDS if self.kinds.count(k)}
        acs = [a for a in self.acs if np.isfinite(a)]
        ac_text = (f"AC min {min(acs):.2f}, mean {np.mean(acs):.2f}; last: " + ", ".join(f"{a:.2f}" for a in acs[-6:])) if acs else "no AC"
        judged = ", ".join(f"{k} {n}" for k, n in counts.items()) or "not judged (no truth)"
        return f"track {track_id}: {len(self.frames)} associations (frames {self.frames[0]}-{self.frames[-1]})\n{ac_text}\n{judged}"


@dataclass
class FrameView:
    """One frame as the window shows it; ``judged``: its associations judged (None without truth)."""

    index: int
    gt: Boxes | None
    detections: Boxes
    tracks: Boxes
    errors: Boxes
    judged: FrameJudgement | None = None


def collect(sequence, source: str, classes=CLASSES, frames: tuple[int, int] | None = None, results: Boxes | None = None,
            config: TrackerConfig | None = None, on_frame=None) -> tuple[list[FrameView], dict[int, TrackHistory]]:
    """Track (or read ``results``) and judge the frames of ``sequence``: per frame A..B-1 of
    ``frames`` its boxes and association errors, per track its history in them. As the
    recording, the sequence is tracked and judged from its first frame whatever A is;
    ``on_frame`` is called per frame tracked."""
    start, stop = frames if frames is not None else (0, sequence.num_frames)
    steps = replay_frames(sequence, source, results, classes) if results is not None else track_frames(sequence, source, config, classes)
    judge = FrameJudge()
    views, history = [], {}
    for step in steps:
        if step.index >= stop:
            break
        judged = judge.judge(step) if step.frame.gt is not None else None
        if step.index >= start:
            kind_of_track = {int(t): str(k) for t, k in zip(judged.track, judged.kind)} if judged is not None else {}
            if step.replayed:  # a results folder's steps: no AC
                for tid in (judged.track[judged.kind != MISSED] if judged is not None else ()):
                    h = history.setdefault(int(tid), TrackHistory())
                    h.frames.append(step.index), h.acs.append(float("nan")), h.kinds.append(kind_of_track[int(tid)])
            for record in step.output.records:
                for (row, _), ac in zip(record.matches, record.confidence):
                    tid = int(record.track_ids[row])
                    h = history.setdefault(tid, TrackHistory())
                    h.frames.append(step.index), h.acs.append(float(ac)), h.kinds.append(kind_of_track.get(tid))
            views.append(FrameView(step.index, step.frame.gt, step.detections, step.output.tracks, error_boxes(step, judged), judged))
        if on_frame is not None:
            on_frame()
    return views, history


def frame_layers(view: FrameView, classes, shown: dict[str, bool]) -> list[BoxLayer]:
    """The box layers of a frame that ``shown`` switches on, in the renders' colours."""
    return box_layers(view.gt, view.detections, view.tracks, view.errors, classes, shown)


class SequenceWindow:
    """The window (needs a display: a real one, or Xvfb for ``screenshot``)."""

    def __init__(self, sequence, views: list[FrameView], history: dict[int, TrackHistory], classes, title: str,
                 width: int = 1280, height: int = 800):
        import open3d as o3d

        gui, rendering = o3d.visualization.gui, o3d.visualization.rendering
        self._o3d, self.sequence, self.views, self.history, self.classes = o3d, sequence, views, history, tuple(classes)
        self.app = gui.Application.instance
        with _stdout_to_stderr():  # Filament prints its backend lines on stdout
            self.app.initialize()
            self.window = self.app.create_window(title, width, height)
        self.view = View(kind="bev", width=width - PANEL_WIDTH, height=height)
        self.scene = gui.SceneWidget()
        self.scene.scene = rendering.Open3DScene(self.window.renderer)
        em = self.window.theme.font_size
        panel = gui.Vert(0.4 * em, gui.Margins(em, em, em, em))
        self.frame_label = gui.Label("")
        self.slider = gui.Slider(gui.Slider.INT)
        self.slider.set_limits(0, max(len(views) - 1, 0))
        self.slider.set_on_value_changed(lambda v: self.show(int(v)))
        self.play_button = gui.Button("play")
        self.play_button.set_on_clicked(self.toggle_play)
        self.playing = False
        self.toggles = {}
        panel.add_child(self.frame_label)
        panel.add_child(self.slider)
        panel.add_child(self.play_button)
        for name in LAYERS:
            box = gui.Checkbox(name)
            box.checked = True
            box.set_on_checked(lambda _checked: self.show(self.current))
            self.toggles[name] = box
            panel.add_child(box)
        panel.add_child(gui.Label("tracks of this frame (pick one):"))
        self.track_list = gui.ListView()
        self.track_list.set_max_visible_items(8)
        self.track_list.set_on_selection_changed(lambda value, _double: self.pick(value))
        panel.add_child(self.track_list)
        self.info = gui.Label("")
        panel.add_child(self.info)
        self.panel = panel
        self.window.add_child(self.scene)
        self.window.add_child(panel)
        self.window.set_on_layout(self._layout)
        self.window.set_on_tick_event(self._tick)
        self.scene.set_on_mouse(self._mouse)
        self.current = 0
        self._ticks = 0
        self.show(0)

    def _layout(self, ctx) -> None:
        r = self.window.content_rect
        self.scene.frame = self._o3d.visualization.gui.Rect(r.x, r.y, r.width - PANEL_WIDTH, r.height)
        self.panel.frame = self._o3d.visualization.gui.Rect(r.get_right() - PANEL_WIDTH, r.y, PANEL_WIDTH, r.height)

    def shown(self) -> dict[str, bool]:
        return {name: box.checked for name, box in self.toggles.items()}

    def show(self, k: int) -> None:
        """Show the k-th collected frame."""
        self.current = k = int(np.clip(k, 0, len(self.views) - 1))
        v = self.views[k]
        shown = self.shown()
        points = self.sequence[v.index].points if shown["points"] else None
        fill_scene(self.scene.scene, points, frame_layers(v, self.classes, shown))
        fov, centre, eye, up = self.view.camera()
        camera = self.scene.scene.camera
        camera.set_projection(fov, self.view.width / self.view.height, 0.1, 1000.0,
                              self._o3d.visualization.rendering.Camera.FovType.Vertical)
        camera.look_at(list(centre), list(eye), list(up))
        self.slider.int_value = k
        self.frame_label.text = f"{self.sequence.name} frame {v.index} ({k + 1} / {len(self.views)})"
        self.track_list.set_items([f"track {i}" for i in v.tracks.track_ids])
        self.window.post_redraw()

    def track_at(self, x: float, y: float, radius: float = 20.0) -> int | None:
        """The track of the shown frame whose centre is drawn nearest the 3D view's pixel (x, y)
        (within ``radius`` pixels), through the view's camera as it is now (turned or not)."""
        tracks = self.views[self.current].tracks
        if not len(tracks):
            return None
        camera = self.scene.scene.camera
        m = np.asarray(camera.get_projection_matrix()) @ np.asarray(camera.get_view_matrix())
        p = np.c_[tracks.params[:, :3], np.ones(len(tracks))] @ m.T
        w, h = self.view.width, self.view.height
        px = np.c_[(p[:, 0] / p[:, 3] + 1) / 2 * w, (1 - p[:, 1] / p[:, 3]) / 2 * h]
        d = np.hypot(px[:, 0] - x, px[:, 1] - y)
        k = int(np.argmin(d))
        return int(tracks.track_ids[k]) if d[k] <= radius and p[k, 3] > 0 else None

    def _mouse(self, event):
        """Ctrl + click on a track picks it (a plain drag still turns the view)."""
        gui = self._o3d.visualization.gui
        if event.type == gui.MouseEvent.Type.BUTTON_DOWN and event.is_modifier_down(gui.KeyModifier.CTRL):
            tid = self.track_at(event.x - self.scene.frame.x, event.y - self.scene.frame.y)
            if tid is not None:
                self.pick(f"track {tid}")
            return gui.Widget.EventCallbackResult.HANDLED
        return gui.Widget.EventCallbackResult.IGNORED

    def pick(self, value: str) -> str:
        """Select a track (``"track <id>"``): its id, AC history and judgement in the panel."""
        tid = int(value.split()[1])
        self.info.text = self.history.get(tid, TrackHistory()).describe(tid)
        return self.info.text

    def toggle_play(self) -> None:
        self.playing = not self.playing
        self.play_button.text = "pause" if self.playing else "play"

    def _tick(self) -> bool:
        self._ticks += 1
        if self.playing and self._ticks % 6 == 0:  # about 10 frames a second at 60 ticks
            self.show((self.current + 1) % len(self.views))
            return True
        return False

    def screenshot(self, path: str | Path, k: int) -> np.ndarray:
        """Render the window's 3D view at the k-th frame, annotated (legend, title, ids), to a PNG."""
        self.show(k)
        with _stdout_to_stderr():
            self.app.run_one_tick()
            image = np.asarray(self.app.render_to_image(self.scene.scene, self.view.width, self.view.height)).copy()
        v = self.views[self.current]
        image = annotate(image, self.view, frame_layers(v, self.classes, self.shown()),
                         f"{self.sequence.name} frame {v.index}" + ("" if v.gt is not None else " (no truth)"))
        write_png(path, image)
        return image

    def run(self) -> None:
        self.app.run()

    def close(self) -> None:
        """Close the window and let the application finish: the event loop returns once no window
        is left (without it the process hangs or crashes at exit, measured under Xvfb)."""
        self.window.close()
        with _stdout_to_stderr():
            self.app.run()
