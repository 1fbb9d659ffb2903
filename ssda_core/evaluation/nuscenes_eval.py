"""The official nuScenes tracking evaluation: the devkit's own ``TrackingEval`` (AMOTA, AMOTP,
MOTA, IDS, FRAG... per class; 40 recall thresholds; centre distance 2 m), run as a subprocess
in the devkit's environment.

Why a second environment: the reader uses the devkit installed beside numpy 2 without its pins
(:mod:`ssda_core.data.nuscenes`), but the official numbers should come from the devkit as its
authors pinned it (numpy<2, the motmetrics 1.4.0 it is written against, pandas<3).
``scripts/setup.sh`` creates ``.venv-nuscenes`` from ``scripts/requirements-nuscenes.txt``;
``SSDA_NUSCENES_PYTHON`` points at another interpreter that has the devkit. The devkit's
evaluation runs unchanged, from its own command line (``python -m nuscenes.eval.tracking.evaluate``).
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from pathlib import Path

from ssda_core.errors import ConfigError, SsdaError, last_error_line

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


def devkit_split_scenes(eval_set: str) -> list[str]:
    """The scene names of a devkit split (``val``, ``mini_val``...), from the devkit itself."""
    script = ("import json, sys\nfrom nuscenes.utils.splits import create_splits_scenes\n"
              "splits = create_splits_scenes()\nprint(json.dumps(splits.get(sys.argv[1])))")
    proc = run_devkit(["-c", script, eval_set])
    if proc.returncode != 0:
        raise SsdaError(f"the nuScenes devkit failed to list its splits: {last_error_line(proc.stderr)}")
    names = json.loads(proc.stdout)
    if names is None:
        raise ConfigError(f"split {eval_set!r} is not a split the nuScenes devkit knows (val, train, test, mini_val, mini_train...)", field="split")
    return names


def evaluate_nuscenes_tracking(dataset, results: str | Path, eval_set: str, output_dir: str | Path | None = None) -> dict:
    """Score a nuScenes tracking results JSON with the devkit's ``TrackingEval`` on ``eval_set``
    (a devkit split: ``val``, ``mini_val``, ``train``...) of ``dataset`` (a
    :class:`~ssda_core.data.nuscenes.NuScenesDataset`). Results of other scenes (a run over all of
    them) are left out first, since the devkit wants exactly the split's samples; a sample of
    the split with no entry is an error naming it. Returns the devkit's ``metrics_summary.json``
    (``amota``, ``amotp``... overall; ``label_metrics``: per class). ``output_dir`` keeps the
    devkit's summary and details files (a temporary folder otherwise)."""
    from ssda_core.data.nuscenes import read_results

    results = Path(results)
    data = read_results(results)
    boxes = data["results"]
    wanted = set(devkit_split_scenes(eval_set))
    scenes = [s for s in dataset.sequences() if s.name in wanted]
    if not scenes:
        raise ConfigError(f"{dataset.root}: none of the devkit's {eval_set!r} scenes is in this dataset")
    keep: dict[str, list] = {}
    for scene in scenes:
        for token in scene.sample_tokens:
            if token not in boxes:
                raise ConfigError(f"{results}: no entry for sample {token!r} (scene {scene.name}, in {eval_set}): "
                                  f"track the split's scenes")
            keep[token] = boxes[token]
    with tempfile.TemporaryDirectory(prefix="ssda-nuscenes-eval-") as tmp:
        out = Path(output_dir) if output_dir is not None else Path(tmp) / "metrics"
        subset = Path(tmp) / "results.json"
        subset.write_text(json.dumps({"meta": data.get("meta", {}), "results": keep}))
        proc = run_devkit(["-m", "nuscenes.eval.tracking.evaluate", str(subset), "--output_dir", str(out),
                           "--eval_set", eval_set, "--dataroot", str(dataset.root), "--version", dataset.version,
                           "--render_curves", "0", "--verbose", "0"])
        if proc.returncode != 0:
            raise SsdaError(f"{results}: the nuScenes devkit's TrackingEval failed: {last_error_line(proc.stderr)}")
        return json.loads((out / "metrics_summary.json").read_text())


def summary_table(summary: dict) -> dict[str, dict[str, float]]:
    """Per class (and ``overall``) the headline numbers of a devkit summary; None where the
    devkit has none (a class without truth in the split: its NaN)."""
    def number(v):
        return None if v is None or v != v else float(v)

    table: dict[str, dict[str, float | None]] = {}
    labels = summary.get("label_metrics", {})
    classes = sorted({c for m in labels.values() for c in m})
    for c in classes:
        table[c] = {m: number(labels[m][c]) for m in CLASS_METRICS if m in labels and c in labels[m]}
    table["overall"] = {m: number(summary[m]) for m in CLASS_METRICS if m in summary}
    return table
