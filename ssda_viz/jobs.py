"""The debugger's commands as jobs (``sequence``, ``report``): what the CLI calls once, with its
options as values, after parsing them; the results as a JSON object and the lines it prints."""

from __future__ import annotations

import os
import shlex
from contextlib import nullcontext
from pathlib import Path

from ssda_core.errors import ConfigError
from ssda_core.evaluation import describe_counts
from ssda_core.io import check_output_file, output_folder

from .debugger import RecordSummary, RenderOptions, record_sequence
from .recording import rerun_command


def has_display() -> bool:
    """Whether a window can open here (X11 or Wayland named in the environment)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def display_answers() -> bool:
    """Whether the X server ``DISPLAY`` names accepts a client (Xlib's own ``XOpenDisplay``, the
    call the window's GLFW makes, which otherwise aborts the process in C++). Under Wayland, or
    where Xlib is not installed, the environment's word is taken."""
    import ctypes
    import ctypes.util

    if not os.environ.get("DISPLAY"):
        return bool(os.environ.get("WAYLAND_DISPLAY"))
    name = ctypes.util.find_library("X11")
    if name is None:
        return True
    xlib = ctypes.CDLL(name)
    xlib.XOpenDisplay.restype = ctypes.c_void_p
    xlib.XOpenDisplay.argtypes = [ctypes.c_char_p]
    xlib.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = xlib.XOpenDisplay(None)
    if not handle:
        return bool(os.environ.get("WAYLAND_DISPLAY"))
    xlib.XCloseDisplay(handle)
    return True


def check_record_options(spawn: bool, results, compare, association, covariance, matching) -> None:
    """The combinations of ``sequence``'s options that cannot work, refused before any work."""
    if spawn and not has_display():
        raise ConfigError("--spawn: no display here (DISPLAY is not set); write the file and open it where there is one: "
                          "rerun FILE.rrd")
    if compare is not None and results is None:
        raise ConfigError("--compare DIR2 needs --results DIR (the first of the two results folders)")
    if results is not None and (association is not None or covariance is not None or matching is not None):
        raise ConfigError("--results records a results folder: --association, --covariance and --matching do not apply")


def record_job(sequence, source: str, path: Path, frames: tuple[int, int], *, render: Path | None = None,
               render_every: int = 10, view: str = "bev", video: Path | None = None, size: tuple[int, int] = (1024, 768),
               overwrite: bool = False,
               inputs=(), on_frame=None, **record) -> RecordSummary:
    """``sequence``: record ``sequence`` to ``path`` (:func:`~ssda_viz.debugger.record_sequence`,
    ``record`` its other arguments), the renders (with ``render``) in a folder that follows the
    output policy (built aside and renamed at the end; a non-empty one refused unless
    ``overwrite`` and made by ``sequence``; never one of ``inputs``), the ``video`` beside them or
    inside that folder. Returns the summary with the paths where the files are at the end."""
    if render_every < 1 or record.get("point_stride", 1) < 1:
        raise ConfigError("--render-every and --point-stride must be at least 1")
    check_output_file(path, inputs)
    if video is not None and render is None:
        raise ConfigError("--video needs --render DIR (the PNGs the video is made of)")
    if video is not None and video.suffix.lower() != ".mp4":
        raise ConfigError(f"--video {video}: write an .mp4 file")
    inside = video is not None and render is not None and video.resolve().is_relative_to(render.resolve())
    if video is not None and not inside:
        check_output_file(video, [*inputs, path])
    with output_folder(render, overwrite, "sequence", [*inputs, path]) if render is not None else nullcontext() as render_tmp:
        # A video inside the renders' folder is built there too, and moves with it.
        video_at = render_tmp / video.resolve().relative_to(render.resolve()) if inside else video
        options = RenderOptions(render_tmp, render_every, view, video=video_at, size=size) if render is not None else None
        summary = record_sequence(sequence, source, path, frames, render=options, on_frame=on_frame, **record)
    if render is not None:  # the paths where the renders are now
        summary.renders = [render / p.name for p in summary.renders]
        summary.contact_sheet = summary.contact_sheet and render / summary.contact_sheet.name
        summary.video = video
    return summary


def recording_result(summary: RecordSummary, sequence, results: Path | None = None,
                     compare: Path | None = None) -> tuple[dict, list[str]]:
    """What ``sequence`` prints: (its ``--json`` object, its lines)."""
    size = os.path.getsize(summary.path)
    judged = sequence.gt is not None  # without truth there is nothing to judge: no error counts, not zero
    as_json = {"path": str(summary.path), "frames": summary.frames, "bytes": size, "judged": judged,
               "points": bool(sequence.has_points), "association_errors": summary.errors if judged else None,
               "judgement": summary.judgement if judged else None, "results": str(results) if results else None,
               "compare": None if compare is None else {"results": str(compare), "judgement": summary.compare_judgement,
                                                         "differing_frames": summary.differing_frames},
               "renders": [str(r) for r in summary.renders], "panels": summary.panels,
               "contact_sheet": summary.contact_sheet and str(summary.contact_sheet),
               "video": summary.video and str(summary.video), "open": rerun_command(summary.path)}
    judgement = describe_counts(summary.judgement) if judged else "no ground truth: associations not judged"
    lines = [f"wrote {summary.path} ({summary.frames} frames, {size / 1e6:.1f} MB, "
             f"{size / max(summary.frames, 1) / 1e6:.2f} MB/frame; {judgement})"]
    if compare is not None and judged:
        differ = summary.differing_frames
        frames_text = ", ".join(map(str, differ[:30])) + (" ..." if len(differ) > 30 else "")
        lines.append(f"A = {results}: {describe_counts(summary.judgement)}")
        lines.append(f"B = {compare}: {describe_counts(summary.compare_judgement)}")
        lines.append(f"A and B are judged differently in {len(differ)} frames"
                     + (f": {frames_text} (each kind that differs, with its tracks: log/compare)" if differ else ""))
    if not sequence.has_points:
        lines.append("no point clouds in this sequence: the recording holds boxes only (no points, crops or hard negatives)")
    if summary.contact_sheet is not None:
        lines.append(f"renders: {len(summary.renders)} PNGs in {Path(summary.contact_sheet).parent}, contact sheet "
                     f"{summary.contact_sheet}" + (f", video {summary.video}" if summary.video else ""))
    lines.append(f"open it with: {rerun_command(summary.path)}")
    return as_json, lines


def report_job(dataset, detections: str, split: str | None, classes, out: Path, engine, on_sequence=None) -> dict:
    """``report``: judge every association of ``split`` (:func:`~ssda_core.evaluation.judgement.judge_sequences`)
    and write the HTML page to ``out``; returns the numbers (:func:`~ssda_core.evaluation.judgement.report_numbers`)."""
    from ssda_core.engine import sequence_jobs
    from ssda_core.evaluation import judge_sequences, report_numbers

    from .report import render_report, write_report

    check_output_file(out, [getattr(dataset, "root", None)])
    if any(s.gt is None for s in dataset.sequences(split)):
        raise ConfigError(f"{dataset.root}: the report needs ground truth, and a sequence of the split has none")
    missed: list = []
    judged = judge_sequences(sequence_jobs(dataset, split, engine), detections, classes=classes, on_sequence=on_sequence,
                             missed=missed, engine=engine)
    numbers = report_numbers(judged, classes, missed)
    title = f"Association confidence vs correctness: {dataset.name}, detections {detections}, split {split or 'all'}"
    command = f"ssda-viz sequence {shlex.quote(str(dataset.root))} --detections {shlex.quote(detections)}"
    write_report(out, render_report(title, judged, numbers, sequence_command=command))
    return numbers


REPORT_KEYS = ("mean_conf_correct", "mean_conf_incorrect", "auroc", "n_correct", "n_incorrect", "kinds",
               "association_errors", "carried_false_positives")


def report_result(numbers: dict, out: Path) -> tuple[dict, str]:
    """What ``report`` prints: (its ``--json`` object: class|all -> numbers, its line)."""
    as_json = {c: {**{k: v[k] for k in REPORT_KEYS}, "missed": numbers["missed"].get(c, 0)} for c, v in numbers["ac"].items()}
    a = numbers["ac"]["all"]
    e, fp = a["association_errors"], a["carried_false_positives"]
    nan = float("nan")
    line = (f"AC: correct {a['mean_conf_correct'] or nan:.3f} vs incorrect {a['mean_conf_incorrect'] or nan:.3f}, "
            f"AUROC {a['auroc'] or nan:.3f} ({a['n_correct']} correct, {a['n_incorrect']} incorrect: "
            f"{e['n']} association errors, AUROC {e['auroc'] or nan:.3f}; {fp['n']} false positives carried on, "
            f"AUROC {fp['auroc'] or nan:.3f}; {numbers['missed']['all']} missed matches); wrote {out}")
    return as_json, line


def view_job(sequence, source: str, classes, frames: tuple[int, int], results=None, screenshot: Path | None = None,
             frame: int = 0, width: int = 1280, height: int = 800, inputs=(), on_frame=None) -> str | None:
    """``view``: track and judge ``sequence`` (:func:`~ssda_viz.window.collect`), open the window
    on frames A..B-1 and run it; with ``screenshot``, render frame ``frame`` of them (an index
    from 0) to that PNG and return the line to print instead."""
    from .window import PANEL_WIDTH, SequenceWindow, collect

    if not has_display():
        raise ConfigError("view needs a display (DISPLAY is not set); on a server: xvfb-run -a ssda-viz view ... "
                          "--screenshot FILE.png, or record it: ssda-viz sequence ...")
    if not display_answers():
        raise ConfigError(f"view needs a display: no X server answers at DISPLAY={os.environ['DISPLAY']}; on a server: "
                          "xvfb-run -a ssda-viz view ... --screenshot FILE.png, or record it: ssda-viz sequence ...")
    if width <= PANEL_WIDTH + 64 or height < 64:
        raise ConfigError(f"--width must be more than {PANEL_WIDTH + 64} and --height at least 64 pixels")
    if screenshot is not None:
        check_output_file(screenshot, inputs)
    start, stop = frames
    if not 0 <= frame < stop - start:
        raise ConfigError(f"--frame {frame} is out of bounds: the window shows {stop - start} frames (0..{stop - start - 1})")
    views, history = collect(sequence, source, classes, frames, results, on_frame=on_frame)
    window = SequenceWindow(sequence, views, history, classes, f"ssda view: {sequence.name}", width, height)
    if screenshot is None:
        window.run()
        return None
    window.screenshot(screenshot, frame)
    window.close()
    return f"wrote {screenshot} (frame {views[frame].index})"
