"""The tables the evaluation commands print."""

from __future__ import annotations


def format_mot_table(table: dict[str, dict[str, float]]) -> str:
    cols = ("sAMOTA", "AMOTA", "AMOTP", "MOTA", "MOTP", "IDS", "FRAG", "FP", "FN")
    lines = ["| class | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for cls, m in table.items():
        cells = [f"{m[c]:.0f}" if c in ("IDS", "FRAG", "FP", "FN") else f"{m[c]:.2f}" for c in cols]
        lines.append(f"| {cls} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_nuscenes_table(table: dict[str, dict[str, float]], eval_set: str) -> str:
    cols = ("amota", "amotp", "recall", "mota", "ids", "frag", "fp", "fn", "gt")
    lines = [f"nuScenes tracking ({eval_set}; the devkit's TrackingEval; AMOTP in metres, '-' where the split has none)",
             f"{'class':<12}" + "".join(f"{c.upper():>9}" for c in cols)]
    for name, row in table.items():
        cells = []
        for c in cols:
            v = row.get(c)
            cells.append(f"{'-':>9}" if v is None else (f"{int(v):>9d}" if c in ("ids", "frag", "fp", "fn", "gt") else f"{v:>9.4f}"))
        lines.append(f"{name:<12}" + "".join(cells))
    return "\n".join(lines)


def format_hota_table(table: dict[str, dict[str, float]]) -> str:
    from ssda_core.evaluation import HOTA_METRICS

    lines = ["| class | " + " | ".join(HOTA_METRICS) + " |", "|---" * (len(HOTA_METRICS) + 1) + "|"]
    for cls, m in table.items():
        lines.append(f"| {cls} | " + " | ".join(f"{100 * m[c]:.2f}" for c in HOTA_METRICS) + " |")
    return "\n".join(lines)


def format_summary(summary: dict) -> str:
    """``info``'s table of a dataset summary (:func:`ssda_core.data.summary.dataset_summary`)."""
    lines = [f"dataset     {summary['dataset']} ({summary['kind']})",
             f"sequences   {summary['sequences']}  ({', '.join(str(i) for i in summary['sequence_ids'])})",
             f"frames      {summary['frames']}", f"track ids   {summary['track_ids']}",
             f"points      {'yes' if summary['has_points'] else 'no'}",
             "classes     " + ("none" if not summary["classes"] else "")]
    lines += [f"  {name:<16} {c['boxes']:>8} boxes {c['track_ids']:>6} tracks" for name, c in summary["classes"].items()]
    if summary.get("tracker_settings"):
        lines.append("tracker     the shipped settings each class gets (fit-covariance fits its own)")
        lines += [f"  {name:<16} {how}" for name, how in summary["tracker_settings"].items()]
    if summary["other_categories"]:
        lines.append("other       labelled, outside the class set (counted here; not tracked or scored)")
        lines += [f"  {name:<16} {c['boxes']:>8} boxes {c['track_ids']:>6} tracks" for name, c in summary["other_categories"].items()]
    lines.append("detections  " + ("none" if not summary["detections"] else ""))
    held = summary.get("detection_sequences", {})
    lines += [f"  {source}: " + ", ".join(f"{k} {v}" for k, v in counts.items())
              + (f" (in {held[source]} of the {summary['sequences']} sequences)" if held.get(source, summary["sequences"]) < summary["sequences"] else "")
              for source, counts in summary["detections"].items()]
    lines += [f"  {source}: also folders outside the dataset's classes (not read): {', '.join(folders)}"
              for source, folders in summary.get("other_class_folders", {}).items()]
    lines.append("splits      " + "; ".join(f"{k}: {len(v)}" for k, v in summary["splits"].items()))
    return "\n".join(lines)
