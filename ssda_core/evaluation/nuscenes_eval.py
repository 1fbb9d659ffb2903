"""The official nuScenes tracking evaluation: the devkit's own ``TrackingEval`` (AMOTA, AMOTP,
MOTA, IDS, FRAG... per class; 40 recall thresholds; centre distance 2 m), run as a subprocess
in the devkit's environment.

Why a second environment: ``nuscenes-devkit`` pins ``numpy<2`` and ssda runs on numpy 2
(rerun-sdk requires it), so the two cannot share one. ``scripts/setup.sh`` creates
``.venv-nuscenes`` from ``scripts/requirements-nuscenes.txt`` (the devkit 1.2.0 with the
motmetrics 1.4.0 it is written against); ``SSDA_NUSCENES_PYTHON`` points at another
interpreter that has the devkit. The devkit's evaluation runs unchanged, from its own
command line (``python -m nuscenes.eval.tracking.evaluate``).
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from pathlib import Path

from ssda_core.errors import ConfigError, SsdaError

PROJECT_ROOT = Path(__file__).resolve().parents[2]
DEVKIT_ENV = PROJECT_ROOT / ".venv-nuscenes"
# The per-class numbers of the devkit's metrics_summary.json that the table shows.
CLASS_METRICS = ("amota", "amotp", "recall", "motar", "mota", "motp", "ids", "frag", "tp", "fp", "fn", "gt")


def devkit_python() -> Path:
    """The interpreter that has the nuScenes devkit; a one-line error saying how to get one."""
    env = os.environ.get("SSDA_NUSCENES_PYTHON")
    path = Path(env) if env else DEVKIT_ENV / "bin" / "python"
    if not path.is_file():
        raise ConfigError(f"the nuScenes devkit's environment is missing ({path}): run `make setup` "
                          "(it creates .venv-nuscenes), or set SSDA_NUSCENES_PYTHON to a Python with nuscenes-devkit")
    return path


def run_devkit(args: list[str], timeout: float | None = None) -> subprocess.CompletedProcess:
    """Run ``devkit-python ARGS``; its output is returned, not printed."""
    return subprocess.run([str(devkit_python()), *args], capture_output=True, text=True, timeout=timeout)


def evaluate_nuscenes_tracking(dataroot: str | Path, version: str, results: str | Path, eval_set: str,
                               output_dir: str | Path | None = None) -> dict:
    """Score a nuScenes tracking results JSON with the devkit's ``TrackingEval`` on ``eval_set``
    (a devkit split: ``val``, ``mini_val``, ``train``...). Returns the devkit's
    ``metrics_summary.json`` (``amota``, ``amotp``... overall; ``label_metrics``: per class).
    ``output_dir`` keeps the devkit's summary and details files (a temporary folder otherwise)."""
    results = Path(results)
    if not results.is_file():
        raise ConfigError(f"{results}: results file not found")
    with tempfile.TemporaryDirectory(prefix="ssda-nuscenes-eval-") as tmp:
        out = Path(output_dir) if output_dir is not None else Path(tmp)
        proc = run_devkit(["-m", "nuscenes.eval.tracking.evaluate", str(results), "--output_dir", str(out),
                           "--eval_set", eval_set, "--dataroot", str(dataroot), "--version", version,
                           "--render_curves", "0", "--verbose", "0"])
        if proc.returncode != 0:
            raise SsdaError(f"{results}: the nuScenes devkit's TrackingEval failed: {_last_error(proc.stderr)}")
        return json.loads((out / "metrics_summary.json").read_text())


def _last_error(stderr: str) -> str:
    """The devkit's exception line (an AssertionError's message says what is wrong)."""
    lines = [ln.strip() for ln in stderr.strip().splitlines() if ln.strip()]
    for ln in reversed(lines):
        if "Error" in ln or "error" in ln:
            return ln
    return lines[-1] if lines else "no output"


def summary_table(summary: dict) -> dict[str, dict[str, float]]:
    """Per class (and ``overall``) the headline numbers of a devkit summary."""
    table: dict[str, dict[str, float]] = {}
    labels = summary.get("label_metrics", {})
    classes = sorted({c for m in labels.values() for c in m})
    for c in classes:
        table[c] = {m: labels[m][c] for m in CLASS_METRICS if m in labels and c in labels[m]}
    table["overall"] = {m: summary[m] for m in CLASS_METRICS if m in summary}
    return table
