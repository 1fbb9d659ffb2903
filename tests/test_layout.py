"""The house: ssda_core's packages import only the ones below them, and never the layers above."""

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "ssda_core"
ORDER = ["errors", "check", "io", "data", "detection", "engine", "tracking", "sim", "evaluation", "embedding", "pipelines"]
PACKAGES = [p for p in ORDER if (CORE / p).is_dir()]  # errors, check, io and engine are single modules


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module, node.lineno
        elif isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno


def test_each_package_imports_only_the_packages_below_it():
    wrong = []
    for path in CORE.rglob("*.py"):
        rel = path.relative_to(CORE)
        own = rel.parts[0].removesuffix(".py") if rel.parts[0] != "__init__.py" else None
        for module, line in _imports(path):
            top = module.split(".")[0]
            if top in ("rerun", "ssda_viz", "apps"):
                wrong.append(f"{rel}:{line} imports {module}")
            if own is None or top != "ssda_core" or module == "ssda_core":
                continue
            other = module.split(".")[1]
            if ORDER.index(other) > ORDER.index(own):
                wrong.append(f"{rel}:{line} ({own}) imports {module}, a package above it")
    assert not wrong, "\n".join(wrong)


def test_every_package_says_what_it_is_and_what_it_exports():
    assert PACKAGES == ["data", "detection", "tracking", "sim", "evaluation", "embedding", "pipelines"]
    for pkg in PACKAGES:
        init = CORE / pkg / "__init__.py"
        tree = ast.parse(init.read_text())
        assert ast.get_docstring(tree), f"{init} has no docstring"
        names = [n for n in tree.body if isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "__all__" for t in n.targets)]
        assert names, f"{init} has no __all__"


def test_the_environment_is_the_locked_one():
    """What set-up installed is requirements.lock, version for version, and `pip check` names
    only the nuScenes devkit's three pins that ssda leaves unmet on purpose."""
    import re
    import subprocess
    import sys
    from importlib.metadata import distributions

    lock = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if line and not line.startswith("#"):
            name, version = line.split(" ", 1)[0].split("==")
            lock[name] = version
    assert re.search(r"--hash=sha256:[0-9a-f]{64}", (ROOT / "requirements.lock").read_text())
    installed = {re.sub(r"[-_.]+", "-", d.metadata["Name"]).lower(): d.version for d in distributions()}
    differ = {n: (v, installed.get(n)) for n, v in lock.items() if installed.get(n) != v and n != "wheel"}
    assert not differ, f"installed versions differ from requirements.lock (run make setup): {differ}"
    for pinned in ("typer", "torch", "numpy", "rerun-sdk", "open3d", "ray"):
        assert pinned in lock
    r = subprocess.run([sys.executable, "-m", "pip", "check"], capture_output=True, text=True)
    problems = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert problems and all(ln.startswith("nuscenes-devkit 1.2.0 ") for ln in problems), problems
    assert {re.search(r"(opencv-python-headless|numpy<2|Shapely~=2\.0\.3)", ln).group(1) for ln in problems} == {
        "opencv-python-headless", "numpy<2", "Shapely~=2.0.3"}


def test_every_module_and_path_the_docs_and_code_name_exists():
    """A dotted ``ssda_core.…`` name or a repository path in the docs, pyproject.toml, docstrings or
    comments resolves: to a module and its attributes, or to a file. (They drifted when the
    packages moved: the old mot_eval module and tracking_kernels file were still named.)"""
    import importlib
    import re

    texts = [ROOT / "README.md", ROOT / "CONTRIBUTING.md", ROOT / "pyproject.toml", *sorted((ROOT / "docs").glob("*.md"))]
    for folder in ("ssda_core", "ssda_viz", "apps", "tests", "bench", "scripts", "studies"):
        texts += sorted((ROOT / folder).rglob("*.py"))
    dotted = re.compile(r"\bssda_core(?:\.[A-Za-z_][A-Za-z0-9_]*)+")
    path = re.compile(r"(?<![\w/.])(?:ssda_core|ssda_viz|apps|tests|bench|scripts|studies|docs)/[\w/.-]*\w\.(?:py|md|sh|json|txt|lock)\b")
    wrong = []
    for text_path in texts:
        text = text_path.read_text()
        for name in sorted(set(dotted.findall(text))):
            parts = name.split(".")
            for i in range(len(parts), 0, -1):  # the longest importable prefix, then attributes
                try:
                    obj = importlib.import_module(".".join(parts[:i]))
                except ImportError:
                    continue
                for attr in parts[i:]:
                    obj = getattr(obj, attr, None)
                break
            if obj is None:
                wrong.append(f"{text_path.relative_to(ROOT)}: {name}")
        for p in sorted(set(path.findall(text))):
            if not (ROOT / p).exists():
                wrong.append(f"{text_path.relative_to(ROOT)}: {p}")
    assert not wrong, "\n".join(wrong)


def test_the_library_names_settings_and_the_cli_names_flags():
    """No ssda_core error message names a command-line flag, at its start or anywhere in it: it
    names the setting (ConfigError.field, .also) and the CLI writes the flag (apps.entry.in_flags)."""
    import re

    errors = ("ConfigError", "DataFormatError", "MissingDataError", "EngineError", "check_range",
              "check_positive_finite", "check_seed")
    flagged = []
    for path in sorted(CORE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", None)) in errors:
                text = "".join(c.value for a in node.args for c in ast.walk(a)
                               if isinstance(c, ast.Constant) and isinstance(c.value, str))
                text = re.sub(r"`[^`]*`", "", text)  # a shell command quoted whole, e.g. pip's flags
                if re.search(r"(^|[\s(\[])--[a-z]", text):
                    flagged.append(f"{path.relative_to(ROOT)}:{node.lineno}: {text[:80]}")
    assert not flagged, "\n".join(flagged)


def test_every_public_function_has_args_returns_and_an_example():
    """kornia's docstring form on each package's public face: a function documents its
    arguments (Args:), what it returns (Returns: / Yields:, unless it returns None) and shows
    itself in an Example with ``>>>`` (run by the next test); a class says what it is in its
    own words (not the dataclass's generated signature, nor an inherited docstring)."""
    import importlib
    import inspect

    missing = []
    for pkg in PUBLIC:
        module = importlib.import_module(f"ssda_core.{pkg}")
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.isclass(obj):
                own = obj.__dict__.get("__doc__") or ""
                if not own.strip() or own.startswith(f"{name}("):
                    missing.append(f"{pkg}.{name}: no docstring of its own")
            elif inspect.isfunction(obj):
                doc = inspect.getdoc(obj) or ""
                signature = inspect.signature(obj)
                needs = ["Example:", ">>>"]
                if signature.parameters:
                    needs.append("Args:")
                if signature.return_annotation not in (None, "None"):
                    needs.append("Yields:" if "Yields:" in doc else "Returns:")
                missing += [f"{pkg}.{name}: no {n}" for n in needs if n not in doc]
    assert not missing, "\n".join(missing)


EXAMPLE_MODULES = sorted(".".join(p.relative_to(ROOT).with_suffix("").parts)
                         for folder in (CORE, ROOT / "ssda_viz", ROOT / "apps") for p in folder.rglob("*.py")
                         if ">>>" in p.read_text())


def test_there_are_docstring_examples():
    assert len(EXAMPLE_MODULES) > 20, EXAMPLE_MODULES


@pytest.mark.parametrize("name", EXAMPLE_MODULES)
def test_the_docstring_examples_run(name, tmp_path, monkeypatch):
    """Every ``>>>`` example in the library's docstrings runs and prints what it says (kornia's
    practice: the examples are tests), one module per test so that the workers share them. They
    run in the test's own folder, their ``tempfile.mkdtemp()`` folders inside it, so that pytest
    removes what they write (earlier runs had left 359 folders, 2.3 GB, in /tmp, and folders in
    the checkout)."""
    import doctest
    import importlib
    import tempfile

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
    assert result.failed == 0 and result.attempted > 0, (name, result)


# The public face of each package, listed on purpose: a name added or dropped is a decision
# (kornia's guard). The CLI and ssda_viz import ssda_core only through these.
PUBLIC = {
    'data': ['Av2Dataset', 'Boxes', 'CLASSES', 'Dataset', 'DatasetReader', 'FRAME_PERIOD_S', 'Frame', 'KittiSequence', 'KittiTrackingDataset', 'NuScenesDataset', 'READERS', 'RawSweepsDataset', 'Sequence', 'box_corners', 'crop_and_align', 'dataset_summary', 'frame_detections', 'iou3d_matrix', 'open_dataset', 'point_box_labels', 'register_reader', 'resolve_split'] ,
    'detection': ['CLASS_PRIORS', 'Detection', 'GeometricConfig', 'detect_points'] ,
    'tracking': ['AssociationCost', 'AssociationRecord', 'COSTS', 'ClassTrackerConfig', 'FrameOutput', 'FrameStep', 'LearnedAssociation', 'MahalanobisCost', 'SequenceOutput', 'Tracker', 'TrackerConfig', 'association_confidence', 'cost_by_name', 'cumulative_confidence', 'fit_covariances', 'greedy_match', 'load_records', 'register_cost', 'replay_frames', 'resolve_score_thresholds', 'save_records', 'track_frames', 'track_sequence', 'write_covariances'] ,
    'sim': ['DETECTION_SOURCE', 'DetectorModel', 'SIM_CLASSES', 'SimConfig', 'SimulatedSequence', 'SimulatedSequenceSource', 'fit_detector_model', 'split_ids', 'with_whole_sweeps', 'write_dataset'] ,
    'evaluation': ['AssociationHardness', 'COUNTED', 'Claim', 'DetectionCounts', 'ERROR_KINDS', 'ErrorCurve', 'EvalConfig', 'FrameJudge', 'FrameJudgement', 'HOTA_METRICS', 'Interval', 'Judged', 'KINDS', 'KIND_NAMES', 'MISSED', 'PooledCurves', 'SCORE_FILTERS', 'VERDICTS', 'assign_to_truth', 'association_hardness', 'auroc', 'claim', 'describe_counts', 'detection_quality', 'evaluate_class', 'evaluate_results', 'filter_results', 'judge', 'judge_sequence', 'judge_sequences', 'paired_bootstrap', 'paired_interval', 'report_numbers', 'resampled_interval', 'result_curves', 'results_boxes', 'signed', 'track_mean_score', 'verdict_of'] ,
    'embedding': ['AssociationModel', 'ComputePlan', 'EmbeddingConfig', 'FastEmbedding', 'PointNetEmbedding', 'SotResult', 'TrainConfig', 'TripletIndex', 'collect_trials', 'crop_embedder', 'evaluate_sot', 'fit_association', 'load_model', 'load_pseudo_labels', 'plan', 'save_model', 'score_trials', 'scorer_from', 'triplet_loss', 'write_pseudo_labels'] ,
    'pipelines': ['DemoConfig', 'PROFILES', 'Progress', 'Stage', 'all_runs_table', 'detect_dataset', 'effect_words', 'evaluate_tracking', 'no_progress', 'provenance', 'publish_tables', 'run_demo_pipeline', 'run_paper_experiment', 'run_uncertainty_experiment', 'score_thresholds', 'simulate_dataset', 'stale_results', 'sweeps_to_detect', 'threshold_note', 'track_dataset', 'train_embedding'] ,
}


def test_each_package_exports_exactly_its_listed_public_face():
    import importlib

    for pkg, names in PUBLIC.items():
        module = importlib.import_module(f"ssda_core.{pkg}")
        assert sorted(module.__all__) == names, pkg
        for name in names:
            assert getattr(module, name) is not None, f"ssda_core.{pkg}.{name}"


def test_the_cli_and_the_debugger_import_ssda_core_through_its_packages():
    """apps/ and ssda_viz/ name ssda_core.<package> (or its top-level modules: errors, io, check,
    engine), never a module inside a package."""
    inside = []
    for folder in ("apps", "ssda_viz"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.ImportFrom) and (node.module or "").count(".") >= 2 and node.module.startswith("ssda_core."):
                    inside.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.module}")
    assert not inside, "\n".join(inside)


def test_the_published_tables_are_what_their_results_files_generate():
    """Issue 31: every table in the README and docs/ that results live in is a generated block
    of a stored results file (docs/results/*.json, with where and how it was made), and equals
    what ``ssda-viz experiment tables`` generates from it now."""
    import json

    from ssda_core.pipelines.published import publish_tables

    assert publish_tables(ROOT, check=True) == []
    texts = {p.name: p.read_text() for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]}
    named = {m for t in texts.values() for m in re.findall(r"<!-- generated from (results/[\w./-]+\.json): ", t)}
    stored = {f"results/{p.name}" for p in (ROOT / "docs" / "results").glob("*.json")}
    assert named == stored and named, (named, stored)  # no results file unused, none missing
    for name in stored:
        results = json.loads((ROOT / "docs" / name).read_text())
        assert results.get("provenance", {}).get("wall_seconds"), name
    assert "<!-- generated from results/hota-kitti-val.json: hota-headline -->" in texts["README.md"]


def test_a_hand_edited_verdict_sentence_fails_the_check(tmp_path):
    """Issue 43: the README's sentence of what a run decides is generated with its table; an
    edit by hand (a verdict the numbers do not give) is found by ``experiment tables --check``."""
    import shutil

    from conftest import cli

    copy = tmp_path / "repo"
    (copy / "docs").mkdir(parents=True)
    shutil.copytree(ROOT / "docs" / "results", copy / "docs" / "results")
    shutil.copy(ROOT / "README.md", copy / "README.md")
    assert cli("experiment", "tables", "--root", copy, "--check").returncode == 0
    text = (copy / "README.md").read_text()
    decided = text.index("<!-- generated from results/standard-2hz.json: claims-decided -->")
    edited = text[:decided] + text[decided:].replace("same sign, size unclear", "reproduced", 1)
    assert edited != text
    (copy / "README.md").write_text(edited)
    r = cli("experiment", "tables", "--root", copy, "--check")
    assert r.returncode == 1 and "README.md" in r.stdout + r.stderr, (r.stdout, r.stderr)


def test_a_results_file_older_than_the_code_it_measures_with_is_named_stale(tmp_path):
    """Issue 43: ``experiment tables`` says which stored files predate a change to what they measure with."""
    import json
    import subprocess

    from ssda_core.pipelines.published import stale_results

    def git(*args):
        return subprocess.run(["git", "-C", str(tmp_path), *args], capture_output=True, text=True, check=True).stdout.strip()

    git("init", "-q")
    git("config", "user.email", "t@example.invalid")
    git("config", "user.name", "t")
    (tmp_path / "ssda_core" / "detection").mkdir(parents=True)
    (tmp_path / "ssda_core" / "detection" / "geometric.py").write_text("a = 1\n")
    (tmp_path / "docs" / "results").mkdir(parents=True)
    git("add", "-A")
    git("commit", "-qm", "one")
    made_at = git("rev-parse", "HEAD")
    results = tmp_path / "docs" / "results" / "d.json"
    results.write_text(json.dumps({"kind": "detection-quality", "provenance": {"commit": made_at}}))
    (tmp_path / "docs" / "results" / "h.json").write_text(json.dumps({"kind": "hota-filters"}))
    assert stale_results(tmp_path) == ["h.json: records no commit; it cannot be told whether it describes the code"]
    (tmp_path / "ssda_core" / "detection" / "geometric.py").write_text("a = 2\n")
    git("commit", "-qam", "two")
    assert stale_results(tmp_path)[0].startswith(f"d.json: 1 commits since its commit {made_at[:12]} changed")
