"""The confidence-vs-correctness report: one self-contained HTML page, figures as inline SVG."""

from __future__ import annotations

import html
import math
from pathlib import Path

import numpy as np

from ssda_core.evaluation import COUNTED, ERROR_KINDS, KIND_NAMES, Judged
from ssda_viz.recording import CORRECT_RGB, INCORRECT_RGB


def _name(kind: str) -> str:
    """A kind's one name (:data:`ssda_core.evaluation.judgement.KIND_NAMES`), escaped for HTML."""
    return html.escape(KIND_NAMES[str(kind)])


# The judgement's colours, the same as the recording's.
CORRECT, INCORRECT = ("#{:02x}{:02x}{:02x}".format(*c) for c in (CORRECT_RGB, INCORRECT_RGB))


LOG_FLOOR = 1e-3  # the log axis's bottom: a share below it draws no bar


def _histogram_svg(figure_id: str, title: str, correct: np.ndarray, incorrect: np.ndarray, bins: int = 20) -> str:
    """Two normalised histograms (correct, incorrect) over [0, 1] on a log axis (shares 0.001
    to 1, ticks at each power of ten): both groups pile up near AC 1, and on a linear axis the
    incorrect group's tail, what the figure is for, is a row of invisible bars."""
    w, h, pad, left = 380, 200, 30, 46
    edges = np.linspace(0, 1, bins + 1)
    hc = np.histogram(correct, edges)[0].astype(float)
    hi = np.histogram(incorrect, edges)[0].astype(float)
    hc = hc / hc.sum() if hc.sum() else hc
    hi = hi / hi.sum() if hi.sum() else hi
    plot_h = h - pad - 20
    decades = -math.log10(LOG_FLOOR)

    def y_of(share: float) -> float:
        return (h - pad) - plot_h * (math.log10(max(share, LOG_FLOOR)) + decades) / decades

    bw = (w - left - pad) / bins
    parts = [f'<svg class="figure" data-figure="{figure_id}" width="{w}" height="{h + 24}" viewBox="0 0 {w} {h + 24}" xmlns="http://www.w3.org/2000/svg">',
             f'<text x="{w / 2}" y="14" text-anchor="middle" font-size="12">{html.escape(title)}</text>',
             f'<text x="10" y="{(h - pad) / 2 + 10:.0f}" font-size="10" text-anchor="middle" '
             f'transform="rotate(-90 10 {(h - pad) / 2 + 10:.0f})">share of its group (log)</text>']
    for e in range(int(decades) + 1):  # y ticks: 0.001, 0.01, 0.1, 1
        share = 10.0 ** -e
        y = y_of(share)
        parts.append(f'<line class="ytick" x1="{left - 4}" y1="{y:.1f}" x2="{w - pad}" y2="{y:.1f}" stroke="#e3e3e3"/>')
        parts.append(f'<text x="{left - 6}" y="{y + 3:.1f}" text-anchor="end" font-size="9">{share:g}</text>')
    for k in range(bins):
        for j, (vals, color) in enumerate(((hc, CORRECT), (hi, INCORRECT))):
            if vals[k] < LOG_FLOOR:
                continue
            top = y_of(vals[k])
            x = left + k * bw + j * bw / 2
            parts.append(f'<rect x="{x:.1f}" y="{top:.1f}" width="{bw / 2 - 0.5:.1f}" height="{h - pad - top:.1f}" fill="{color}"/>')
    parts.append(f'<line x1="{left}" y1="{h - pad}" x2="{w - pad}" y2="{h - pad}" stroke="#333"/>')
    parts.append(f'<line x1="{left}" y1="{h - pad}" x2="{left}" y2="{h - pad - plot_h}" stroke="#333"/>')
    for t in (0, 0.2, 0.4, 0.6, 0.8, 1):  # x ticks
        x = left + t * (w - left - pad)
        parts.append(f'<line class="xtick" x1="{x:.1f}" y1="{h - pad}" x2="{x:.1f}" y2="{h - pad + 4}" stroke="#333"/>')
        parts.append(f'<text x="{x:.1f}" y="{h - pad + 14}" text-anchor="middle" font-size="10">{t:g}</text>')
    parts.append(f'<text x="{(w + left) / 2}" y="{h - pad + 26}" text-anchor="middle" font-size="10">confidence ({html.escape(title.split(",")[0])})</text>')
    parts.append(f'<text x="{w - pad}" y="{h + 18}" text-anchor="end" font-size="10" fill="{CORRECT}">correct n={len(correct)}</text>')
    parts.append(f'<text x="{left}" y="{h + 18}" font-size="10" fill="{INCORRECT}">incorrect n={len(incorrect)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def _reliability_svg(figure_id: str, title: str, reliability: list[dict]) -> str:
    """Fraction correct per AC bin against the diagonal, both axes ticked at 0, 0.25 ... 1."""
    w, h, pad, left = 320, 230, 34, 46
    pw, ph = w - left - pad, h - 2 * pad
    parts = [f'<svg class="figure" data-figure="{figure_id}" width="{w}" height="{h}" viewBox="0 0 {w} {h}" xmlns="http://www.w3.org/2000/svg">',
             f'<text x="{w / 2}" y="14" text-anchor="middle" font-size="12">{html.escape(title)}</text>',
             f'<line x1="{left}" y1="{h - pad}" x2="{left + pw}" y2="{pad}" stroke="#bbb" stroke-dasharray="4"/>',
             f'<rect x="{left}" y="{pad}" width="{pw}" height="{ph}" fill="none" stroke="#333"/>']
    for t in (0, 0.25, 0.5, 0.75, 1):
        x, y = left + t * pw, h - pad - t * ph
        parts.append(f'<line class="xtick" x1="{x:.1f}" y1="{h - pad}" x2="{x:.1f}" y2="{h - pad + 4}" stroke="#333"/>')
        parts.append(f'<text x="{x:.1f}" y="{h - pad + 14}" text-anchor="middle" font-size="9">{t:g}</text>')
        parts.append(f'<line class="ytick" x1="{left - 4}" y1="{y:.1f}" x2="{left}" y2="{y:.1f}" stroke="#333"/>')
        parts.append(f'<text x="{left - 6}" y="{y + 3:.1f}" text-anchor="end" font-size="9">{t:g}</text>')
    pts = []
    for b in reliability:
        if b["fraction_correct"] is None:
            continue
        x = left + (b["low"] + b["high"]) / 2 * pw
        y = h - pad - b["fraction_correct"] * ph
        pts.append(f"{x:.1f},{y:.1f}")
        parts.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="{2 + min(6, math.log1p(b["n"])):.1f}" fill="#3367d6"/>')
    if pts:
        parts.append(f'<polyline points="{" ".join(pts)}" fill="none" stroke="#3367d6"/>')
    parts.append(f'<text x="{left + pw / 2}" y="{h - 4}" text-anchor="middle" font-size="10">AC bin, 0 to 1 (dot size: count)</text>')
    parts.append(f'<text x="12" y="{h / 2:.0f}" font-size="10" text-anchor="middle" transform="rotate(-90 12 {h / 2:.0f})">'
                 'fraction correct, 0 to 1</text>')
    parts.append("</svg>")
    return "".join(parts)


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def confident_errors(wrong: Judged, worst: int = 15, per_sequence: int = 3) -> np.ndarray:
    """Rows of ``wrong`` to show as the most confident association errors: by descending
    confidence, at most one per track and ``per_sequence`` per sequence, so that the table shows
    different cases rather than one sequence's ties at AC 1.000."""
    shown, tracks, per_seq = [], set(), {}
    for i in np.argsort(-wrong.confidence, kind="stable"):
        key, seq = (str(wrong.sequence[i]), int(wrong.track[i])), str(wrong.sequence[i])
        if key in tracks or per_seq.get(seq, 0) >= per_sequence:
            continue
        shown.append(int(i))
        tracks.add(key)
        per_seq[seq] = per_seq.get(seq, 0) + 1
        if len(shown) == worst:
            break
    return np.array(shown, np.int64)


def render_report(title: str, judged: dict[int, Judged], numbers: dict, worst: int = 15,
                  sequence_command: str = "ssda-viz sequence DATASET --detections SOURCE") -> str:
    """The page. ``sequence_command``: the start of the command that opens a row's frames in
    the debugger (e.g. ``ssda-viz sequence ../data --detections pointrcnn``); each row adds its
    ``--seq`` and ``--frames``."""
    """The HTML page (a string)."""
    ac = judged[1]
    classes = [c for c in numbers["ac"] if c != "all"]
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
           "<style>body{font-family:sans-serif;margin:24px;max-width:1200px}table{border-collapse:collapse;margin:8px 0}"
           "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}th{background:#f3f3f3}"
           ".row{display:flex;flex-wrap:wrap;gap:12px}</style></head><body>",
           f"<h1>{html.escape(title)}</h1>",
           "<p>Each association links a track's previous detection to the detection it is matched to now. Detections "
           "are assigned to ground-truth objects by 3D IoU &ge; 0.25 within a class; a detection with no object is a "
           "<b>false positive</b>, written object <b>-1</b>. Track ids are the tracker's (a track keeps its id while it "
           "lives; each class counts from its own million: the first class's tracks are 0, 1, ..., the second's "
           "1000000, 1000001, ..., the third's 2000000, ..., in the order of the dataset's classes). The judgement (one for the report, the recording, the window and every <code>--json</code>): "
           f"<b>{_name('correct')}</b> (the same object at both ends); <b>{_name('id_switch')}</b> (two different objects); "
           f"<b>{_name('truth_to_fp')}</b> (an object at one end, a false positive at the other); <b>{_name('fp_to_fp')}</b> "
           "(false positives at both ends: a detection error carried on, not an association between objects); and, without "
           f"an AC, <b>{_name('missed')}</b> (a live track whose object is detected but not matched to it). <i>Incorrect</i> "
           f"is every association that is not correct; the <i>association errors</i> are {_name('id_switch')} and "
           f"{_name('truth_to_fp')}.</p><p><b>AC</b>: the association confidence, from the ratio of the matched distance to its nearest "
           "competitors (1: unambiguous). <b>CAC</b> at k: the product of the k ACs between two detections of a track "
           "k associations apart, judged on those two. <b>AUROC</b>: the probability that a random correct association "
           "has a higher confidence than a random incorrect one (0.5: no separation, 1: perfect).</p>",
           "<h2>Numbers</h2><table><tr><th>confidence</th><th>class</th><th>mean correct</th><th>mean incorrect</th>"
           "<th>AUROC</th><th>n correct</th><th>n incorrect</th></tr>"]
    for k, groups in numbers["cac"].items():
        name = "AC" if k == "1" else f"CAC k={k}"
        for cls, s in groups.items():
            out.append(f"<tr><td>{name}</td><td>{cls}</td><td>{_fmt(s['mean_conf_correct'])}</td><td>{_fmt(s['mean_conf_incorrect'])}</td>"
                       f"<td>{_fmt(s['auroc'])}</td><td>{s['n_correct']}</td><td>{s['n_incorrect']}</td></tr>")
    out.append("</table>")
    all_ac = numbers["ac"]["all"]
    kinds = all_ac.get("kinds", {})
    missed = numbers.get("missed", {}).get("all", 0)
    counts = {**kinds, "missed": missed}
    out.append("<h2>Every association judged (AC, all classes)</h2><table><tr>" + "".join(f"<th>{_name(k)}</th>" for k in COUNTED)
               + "</tr><tr>" + "".join(f"<td>{counts.get(k, 0)}</td>" for k in COUNTED) + "</tr></table>")
    out.append("<h2>Does confidence separate? Correct associations against each kind of error</h2><table><tr><th>confidence</th>"
               "<th>class</th><th>against</th><th>n</th><th>mean correct</th><th>mean of these</th><th>AUROC</th></tr>")
    rows = [("AC", cls, numbers["ac"][cls]) for cls in [*classes, "all"]]
    rows += [(f"CAC k={k}", "all", groups["all"]) for k, groups in numbers["cac"].items() if k != "1"]
    for name, cls, summary in rows:
        for key, against in (("association_errors", "association errors"), ("carried_false_positives", "false positives carried on")):
            sep = summary.get(key)
            if sep is not None:
                out.append(f"<tr><td>{name}</td><td>{cls}</td><td>{against}</td><td>{sep['n']}</td><td>{_fmt(sep['mean_conf_correct'])}</td>"
                           f"<td>{_fmt(sep['mean_conf_these'])}</td><td>{_fmt(sep['auroc'])}</td></tr>")
    out.append("</table><p>The paper (Figure 3b) reports mean AC 0.80 against 0.39 with ground-truth boxes as detections "
               "and 0.40 against 0.16 with a detector.</p>")
    out.append("<h2>AC of correct and incorrect associations (the paper's Figure 3b)</h2><div class='row'>")
    for cls in [*classes, "all"]:
        j = ac if cls == "all" else ac.select(ac.class_name == cls)
        out.append(_histogram_svg(f"ac-{cls}", f"AC, {cls}", j.confidence[j.correct], j.confidence[~j.correct]))
    out.append("</div><h2>CAC over k frames (all classes)</h2><div class='row'>")
    for k, j in judged.items():
        out.append(_histogram_svg(f"cac-{k}", f"CAC, k = {k}", j.confidence[j.correct], j.confidence[~j.correct]))
    out.append("</div><h2>Reliability (fraction correct per AC bin)</h2><div class='row'>")
    for cls in [*classes, "all"]:
        out.append(_reliability_svg(f"reliability-{cls}", f"AC reliability, {cls}", numbers["ac"][cls]["reliability"]))
    out.append("</div>")
    wrong = ac.select(np.isin(ac.kind, ERROR_KINDS))
    order = confident_errors(wrong, worst)
    out.append(f"<h2>Most confident association errors ({_name('id_switch')}, {_name('truth_to_fp')})</h2><table><tr><th>AC</th>"
               "<th>kind</th><th>class</th><th>sequence</th><th>frame</th>"
               "<th>track</th><th>object before</th><th>object after</th><th>where to look</th></tr>")
    for i in order:
        out.append(f"<tr><td>{wrong.confidence[i]:.3f}</td><td>{_name(wrong.kind[i])}</td><td>{wrong.class_name[i]}</td>"
                   f"<td>{wrong.sequence[i]}</td><td>{wrong.frame[i]}</td>"
                   f"<td>{wrong.track[i]}</td><td>{wrong.object_before[i]}</td><td>{wrong.object_after[i]}</td>"
                   f"<td><code>{html.escape(sequence_command)} --seq {html.escape(str(wrong.sequence[i]))} --frames "
                   f"{max(0, int(wrong.frame[i]) - 10)}:{int(wrong.frame[i]) + 1}</code> (frame {wrong.frame[i]}: "
                   "/world/errors, /log/errors)</td></tr>")
    out.append("</table></body></html>")
    return "\n".join(out)


def write_report(path: str | Path, text: str) -> None:
    from ssda_core.io import write_text_atomic

    write_text_atomic(path, text)
