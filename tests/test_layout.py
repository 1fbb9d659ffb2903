"""The house: ssda_core's packages import only the ones below them, and never the layers above."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "ssda_core"
ORDER = ["errors", "check", "io", "data", "engine", "tracking", "sim", "evaluation", "embedding", "pipelines"]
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
    assert PACKAGES == ["data", "tracking", "sim", "evaluation", "embedding", "pipelines"]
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


def test_the_docstring_examples_run():
    """Every ``>>>`` example in the library's docstrings runs and prints what it says (kornia's
    practice: the examples are tests)."""
    import doctest
    import importlib

    modules = sorted(p for p in CORE.rglob("*.py") if ">>>" in p.read_text())
    assert modules, "no docstring examples found"
    for path in modules:
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS)
        assert result.failed == 0 and result.attempted > 0, (name, result)
