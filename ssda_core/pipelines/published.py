"""Published results: where a run was made (:func:`provenance`), and the README / docs tables
regenerated from the stored results files under ``docs/results/`` (:func:`publish_tables`).

A generated block in a markdown file reads::

    <!-- generated from results/standard-10hz.json: claims -->
    ... (the table, written by ``ssda-viz experiment tables``) ...
    <!-- end generated -->

The path is relative to ``docs/``; the name after the colon is one of :data:`BLOCKS`. Nothing
else in the file is touched, and a test checks the files equal what the results generate.
"""

from __future__ import annotations

import json
import platform
import re
import subprocess
import time
from pathlib import Path

from ssda_core.errors import DataFormatError
from ssda_core.io import write_text_atomic

__all__ = ["BLOCKS", "provenance", "publish_tables", "render_block"]

# A block names one results file, or several joined by "+" (their claims judged as one family).
_BLOCK = re.compile(r"(<!-- generated from (?P<file>[\w./+-]+\.json): (?P<block>[\w-]+) -->\n)(?P<body>.*?)(<!-- end generated -->)", re.S)


def _cpuinfo(field: str) -> str | None:
    """The first ``field`` line's value in /proc/cpuinfo, or None (another OS, or no such line)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(field):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def _cpu_model() -> str:
    return _cpuinfo("model name") or platform.processor() or platform.machine()


def _commit(root: Path) -> tuple[str | None, bool]:
    """HEAD's hash and whether tracked files differ from it; (None, False) outside a git clone."""
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        if head.returncode:
            return None, False
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=30)
        return head.stdout.strip(), bool(dirty.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return None, False


# The instruction-set flags that decide which kernels BLAS, oneDNN and torch run (and so, in
# fp32, the rounding of a trained network).
_CPU_FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8")


def _cpu_flags() -> list[str]:
    have = set((_cpuinfo("flags") or "").split())
    return [f for f in _CPU_FLAGS if f in have]


def run_started() -> dict:
    """What a run records of itself when it begins (issue 43: a run that started before a
    commit recorded that commit when it ended): the commit and whether tracked files differ
    from it, the command line, the CPU's model and instruction-set flags, torch / numpy /
    Python versions and the start time.

    Returns:
        A JSON-ready dict, for :func:`provenance`'s ``started``.

    Example:
        >>> r = run_started()
        >>> {"commit", "uncommitted_changes", "command_line", "cpu", "cpu_flags", "started"} <= set(r)
        True
    """
    import shlex
    import sys

    import numpy
    import torch

    commit, dirty = _commit(Path(__file__).resolve().parents[2])
    return {"commit": commit, "uncommitted_changes": dirty, "command_line": shlex.join(["ssda-viz", *sys.argv[1:]]),
            "cpu": _cpu_model(), "cpu_flags": _cpu_flags(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "torch": torch.__version__, "numpy": numpy.__version__, "python": platform.python_version(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def provenance(compute, seeds: int, seconds: float, started: dict | None = None) -> dict:
    """What a results file records of the run that made it (issues 31, 43): :func:`run_started`'s
    record taken when the run began (here, now, where ``started`` is None), then the precision,
    device, threads, seeds, wall time and the end time.

    Args:
        compute: the run's :class:`ssda_core.embedding.compute.ComputePlan`.
        seeds: how many training seeds (0, 1, ... seeds - 1).
        seconds: the run's wall time.
        started: :func:`run_started` at the run's start.

    Returns:
        A JSON-ready dict.

    Example:
        >>> from ssda_core.embedding.compute import plan
        >>> p = provenance(plan("cpu", "fp32"), 2, 12.34)
        >>> p["precision"], p["seeds"], p["wall_seconds"]
        ('fp32', [0, 1], 12.3)
        >>> {"commit", "cpu", "torch", "uncommitted_changes", "started", "finished", "command_line"} <= set(p)
        True
    """
    import torch

    begun = run_started() if started is None else started
    return {**begun, "precision": compute.precision, "device": compute.device.type, "compute": compute.describe(),
            "cores": torch.get_num_threads(), "seeds": list(range(seeds)), "wall_seconds": round(float(seconds), 1),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def provenance_sentence(pv: dict, command: str) -> str:
    """An experiment results file's provenance block: the command, the commit (and whether the
    work tree had changes), the CPU, torch, the embedding's device and precision, the minutes."""
    commit = (pv.get("commit") or "unknown")[:12] + (" with uncommitted changes" if pv.get("uncommitted_changes") else "")
    if "started" not in pv:  # recorded when the run ended (files before issue 43)
        commit += " (as the run ended)"
    return (f"Made by `{command}` at commit {commit}, on {pv.get('cpu', '?')} ({pv.get('cpu_capability', '?')}, "
            f"{pv.get('cores', '?')} threads), torch {pv.get('torch', '?')}, embedding on {pv.get('compute', '?')}; "
            f"{pv.get('wall_seconds', float('nan')) / 60:.1f} minutes.\n")


def joint_claims(runs: dict[str, dict]) -> dict:
    """The claims of several ``experiment paper`` results files judged as one family (issue 43:
    the 2 Hz and 10 Hz runs corrected together), each named by its run's setting.

    Args:
        runs: file name -> its results.

    Returns:
        "SETTING: claim" -> the judged :class:`~ssda_core.evaluation.claims.Claim`.
    """
    from ssda_core.evaluation.claims import judge
    from ssda_core.pipelines.paper import stored_claims

    claims = {}
    for r in runs.values():
        claims.update(stored_claims(r.get("claims", {}), r.get("setting", "10hz").replace("hz", " Hz") + ": "))
    return judge(claims)


def joint_sections(results: dict) -> dict[str, str]:
    """The block of several runs' claims judged as one family (``claims-all-runs``): the claims
    the paper states, without box noise."""
    from ssda_core.evaluation.claims import claims_table

    stated = {n: c for n, c in joint_claims(results["runs"]).items() if not n.endswith("(noise)") and c.paper_effect is not None}
    return {"claims-all-runs": "\n".join(claims_table(stated)) + "\n"}


# What each kind of results file measures with (the verdicts are not among them: the tables
# judge every stored file again by the current rule). A file whose commit predates a change to
# one of these is stale: it may no longer describe the code.
MEASURED_WITH = {
    None: ("ssda_core/sim", "ssda_core/embedding", "ssda_core/tracking", "ssda_core/data", "ssda_core/pipelines/paper.py"),
    "uncertainty-by-detector": ("ssda_core/sim", "ssda_core/embedding", "ssda_core/tracking", "ssda_core/data",
                                "ssda_core/detection", "ssda_core/pipelines/uncertainty.py"),
    "hota-filters": ("ssda_core/tracking", "ssda_core/evaluation/hota.py", "studies/hota_score_threshold.py"),
    "detection-stages": ("ssda_core/detection", "studies/geometric_detector.py"),
    "detection-quality": ("ssda_core/detection", "studies/geometric_detector.py"),
    "detection-development": ("ssda_core/detection", "studies/geometric_detector.py"),
}


def stale_results(root: str | Path) -> list[str]:
    """The stored results files (``root/docs/results``) that may no longer describe the code:
    one line each, naming the file and why (its commit predates commits to the code it measures
    with, :data:`MEASURED_WITH`; or it records no commit). Empty outside a git clone.

    Args:
        root: the repository's root.

    Returns:
        The lines, in file order.

    Example:
        >>> import pathlib, json
        >>> root = pathlib.Path("stale"); (root / "docs" / "results").mkdir(parents=True, exist_ok=True)
        >>> _ = (root / "docs" / "results" / "h.json").write_text(json.dumps({"kind": "hota-filters"}))
        >>> stale_results(root)
        ['h.json: records no commit; it cannot be told whether it describes the code']
    """
    root = Path(root)
    out = []
    for path in sorted((root / "docs" / "results").glob("*.json")):
        try:
            results = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        commit = (results.get("provenance") or {}).get("commit")
        paths = MEASURED_WITH.get(results.get("kind"), MEASURED_WITH[None])
        if commit is None:
            out.append(f"{path.name}: records no commit; it cannot be told whether it describes the code")
            continue
        try:
            r = subprocess.run(["git", "-C", str(root), "rev-list", "--count", f"{commit}..HEAD", "--", *paths],
                               capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.SubprocessError):
            return []
        if r.returncode:
            out.append(f"{path.name}: its commit {commit[:12]} is not in this clone's history")
        elif int(r.stdout.strip() or 0):
            out.append(f"{path.name}: {int(r.stdout)} commits since its commit {commit[:12]} changed what it measures with "
                       f"({', '.join(paths)})")
    return out


def all_runs_table(root: str | Path, pattern: str = "standard-*.json") -> str:
    """``experiment tables --family all-runs``: the joint table (:func:`joint_sections`) of the
    stored results files of ``root/docs/results`` that ``pattern`` names.

    Args:
        root: the repository's root.
        pattern: the results files' names (a glob).

    Returns:
        The markdown table, the claims named "SETTING: claim".

    Example:
        >>> import pathlib, json
        >>> root = pathlib.Path("joint"); (root / "docs" / "results").mkdir(parents=True, exist_ok=True)
        >>> claim = {"effect": 5.0, "ci_low": 1.0, "ci_high": 9.0, "paper_effect": 1.0, "verdict": "", "se": 2.0,
        ...          "dof": 14.0, "seeds": 6, "groups": 12}
        >>> for setting in ("2hz", "10hz"):
        ...     _ = (root / "docs" / "results" / f"standard-{setting}.json").write_text(
        ...         json.dumps({"setting": setting, "claims": {"a vs b": claim}}))
        >>> print(all_runs_table(root).splitlines()[2].split(" | ")[0])
        | 10 Hz: a vs b
    """
    from ssda_core.io import read_json

    files = sorted((Path(root) / "docs" / "results").glob(pattern))
    if not files:
        raise DataFormatError(Path(root) / "docs" / "results", f"no results file named {pattern}")
    return joint_sections({"kind": "joint", "runs": {p.name: read_json(p) for p in files}})["claims-all-runs"]


def _sections(results: dict) -> dict[str, str]:
    if results.get("kind") == "joint":
        return joint_sections(results)
    if results.get("kind") == "hota-filters":
        return hota_sections(results)
    if results.get("kind") in ("detection-stages", "detection-quality", "detection-development"):
        return detection_sections(results)
    if results.get("kind") == "uncertainty-by-detector":
        from ssda_core.pipelines.uncertainty import uncertainty_sections

        return uncertainty_sections(results)
    from ssda_core.pipelines.paper import results_sections

    return results_sections(results)


# The blocks a results file generates: the paper experiment's
# (ssda_core.pipelines.paper.results_sections), the HOTA filter study's (hota_sections), the
# detector study's (detection_sections) and experiment uncertainty's (its uncertainty_sections).
BLOCKS = ("heading", "table1", "table2", "table3", "claims", "claims-headline", "claims-decided", "verdict-examples", "claims-all-runs", "pseudo-labels", "provenance",
          "hota-table", "hota-headline", "detection-stages", "detection-clustering", "detection-quality",
          "detection-development",
          "uncertainty-accuracy", "uncertainty-claims", "uncertainty-pseudo-labels")
_FILTER_NAMES = {"none": "every box", "box": "boxes scored >= threshold (online)",
                 "track-mean": "tracks whose mean score >= threshold (offline)"}


def hota_sections(r: dict) -> dict[str, str]:
    """The blocks of ``studies/hota_score_threshold.py``'s results: every tracker's output
    through each filter at the thresholds chosen on train (``hota-table``), and the online
    comparison the README leads with (``hota-headline``)."""
    classes = r["classes"]
    head = "| output | filter | " + " | ".join(f"{c} HOTA | DetA | AssA" for c in classes) + " |"
    lines = [head, "|---|---|" + "---|" * (3 * len(classes))]
    for name, rows in r["val"].items():
        for by, row in rows.items():
            cells = " | ".join(f"{100 * row[c]['HOTA']:.2f} | {100 * row[c]['DetA']:.2f} | {100 * row[c]['AssA']:.2f}" for c in classes)
            lines.append(f"| {name} | {_FILTER_NAMES[by]} | {cells} |")
    chosen = "; ".join(f"{by}: " + ", ".join(f"{c} {t:g}" for c, t in ts.items()) for by, ts in r["chosen"].items())
    table = "\n".join(lines) + f"\n\nThresholds chosen on train from ssda's output: {chosen}. " + _made(r) + "\n"
    lines = ["| output, online filter (each box's own score) | " + " | ".join(f"{c} HOTA" for c in classes) + " |",
             "|---|" + "---|" * len(classes)]
    for name, rows in r["val"].items():
        lines.append(f"| {name} | " + " | ".join(f"{100 * rows['box'][c]['HOTA']:.2f}" for c in classes) + " |")
    return {"hota-table": table, "hota-headline": "\n".join(lines) + "\n"}


def detection_sections(r: dict) -> dict[str, str]:
    """The blocks of ``studies/geometric_detector.py``: the stage choices on the simulated val
    split (``detection-stages``, ``detection-clustering``), the real labelled development sweeps
    (``detection-development``) or the quality scored once (``detection-quality``: recall /
    precision by data, detector, class, IoU and range)."""
    def found(q):
        return f"{100 * q['recall']:.1f} % ({q['found']}/{q['truth']})"

    if r["kind"] == "detection-development":
        lines = ["| detector | data | sweeps | Car recall 0-40 m | precision |", "|---|---|---|---|---|"]
        for row in r["rows"]:
            q = row["car_0_40"]
            lines.append(f"| {row['detector']} | {row['data']} | {row['sweeps']} | {found(q)} | {100 * q['precision']:.1f} % |")
        sources = ", ".join(f"{v['repository']}@{v['commit'][:8]}" for v in r["sources"].values())
        return {"detection-development": "\n".join(lines) + f"\n\nFrom {sources}. " + _made(r) + "\n"}

    if r["kind"] == "detection-stages":
        lines = ["| ground | bridge | box | Car recall 0-40 m | precision | ms ground | ms cluster | ms fit |",
                 "|---|---|---|---|---|---|---|---|"]
        for row in r["stages"]:
            q, ms = row["car_0_40"], row["ms"]
            lines.append(f"| {row['ground']} | {row['bridge']} | {row['box']} | {found(q)} | "
                         f"{100 * q['precision']:.1f} % | {ms['ground']:.1f} | {ms['cluster']:.1f} | {ms['fit']:.1f} |")
        stages = "\n".join(lines) + f"\n\n{r['sweeps']} sweeps. " + _made(r) + "\n"
        lines = ["| clustering | Car recall 0-40 m | precision | ms a sweep |", "|---|---|---|---|"]
        for row in r["clustering"]:
            q = row["car_0_40"]
            lines.append(f"| {row['name']} | {found(q)} | {100 * q['precision']:.1f} % | "
                         f"{row['ms']:,.0f} |")
        return {"detection-stages": stages, "detection-clustering": "\n".join(lines) + f"\n\n{r['clustering_sweeps']} sweeps.\n"}

    def cell(x):
        if not x["truth"] and not x["detections"]:
            return "-"
        rec = f"{100 * x['recall']:.0f}" if x["truth"] else "-"
        pre = f"{100 * x['precision']:.0f}" if x["detections"] else "-"
        return f"R {rec} / P {pre} ({x['truth']})"

    lines = ["| data | detector | class | IoU | 0-20 m | 20-40 m | 40+ m | 0-40 m |", "|---|---|---|---|---|---|---|---|"]
    for run in r["runs"]:
        for c, by_kind in run["quality"].items():
            for kind, cells in by_kind.items():
                lines.append(f"| {run['data']} | {run['detector']} | {c} | {kind} | "
                             + " | ".join(cell(cells[b]) for b in ("0-20", "20-40", "40+", "0-40")) + " |")
    return {"detection-quality": "\n".join(lines) + "\n\nR recall / P precision in %, (truth boxes). " + _made(r) + "\n"}


def _made(r: dict) -> str:
    pv = r.get("provenance") or {}
    return (f"Made by `{pv.get('command', '?')}` ({pv.get('wall_seconds', float('nan')) / 60:.1f} minutes, "
            f"{pv.get('finished', '?')[:10]}).")


def render_block(results: dict, block: str) -> str:
    """One generated block's text (ending in a newline) from a results file's content.

    Args:
        results: what the experiment's results.json holds.
        block: one of :data:`BLOCKS`.

    Returns:
        The markdown.

    Raises:
        KeyError: an unknown block.

    Example:
        >>> "heading" in BLOCKS
        True
    """
    return _sections(results)[block]


def publish_tables(root: str | Path, check: bool = False) -> list[Path]:
    """Regenerate every generated block of ``root``'s README.md and docs/*.md from the results
    files they name (``root/docs/<file>``).

    Args:
        root: the repository's root.
        check: only compare; write nothing.

    Returns:
        The markdown files whose blocks differed (and, unless ``check``, were rewritten).

    Raises:
        DataFormatError: a block names a results file that is missing or not JSON, or a block
            name not in :data:`BLOCKS`.

    Example:
        >>> import pathlib, json
        >>> root = pathlib.Path("pub"); (root / "docs" / "results").mkdir(parents=True, exist_ok=True)
        >>> run = {"profile": "quick", "seeds": 3, "test_choices": 900, "test_tracks": 45, "mean_candidates": 4.2}
        >>> _ = (root / "docs" / "results" / "r.json").write_text(json.dumps(run))
        >>> _ = (root / "README.md").write_text("# x\\n<!-- generated from results/r.json: heading -->\\n<!-- end generated -->\\n")
        >>> [p.name for p in publish_tables(root)], publish_tables(root, check=True)
        (['README.md'], [])
    """
    root = Path(root)
    changed = []
    cache: dict[str, dict] = {}
    for md in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        if not md.is_file():
            continue
        text = md.read_text()

        def fill(m: re.Match, md=md) -> str:
            name, block = m["file"], m["block"]
            if block not in BLOCKS:
                raise DataFormatError(md, f"generated block {block!r} is not one of {', '.join(BLOCKS)}")
            for one in name.split("+"):
                if one not in cache:
                    path = root / "docs" / one
                    try:
                        cache[one] = json.loads(path.read_text())
                    except (OSError, ValueError) as e:
                        raise DataFormatError(md, f"its block {block} names {one}, which cannot be read ({type(e).__name__})") from None
            results = cache[name] if "+" not in name else {"kind": "joint", "runs": {n: cache[n] for n in name.split("+")}}
            return m.group(1) + render_block(results, block) + m.group(5)

        new = _BLOCK.sub(fill, text)
        if new != text:
            changed.append(md)
            if not check:
                write_text_atomic(md, new)
    return changed
