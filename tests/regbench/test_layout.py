"""The import floors of DESIGN.md, and the package mapping of methods/ and datasets/."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CORE = {"types", "geometry", "errors", "metrics", "perturb", "success", "registrar", "dataset", "testing"}
# Every other module of regbench/ is harness, so a new module is held to the floors without being listed.
HARNESS = {p.stem for p in (ROOT / "regbench").glob("*.py")} - CORE - {"__init__"}
THIRD_PARTY_CORE = {"numpy", "scipy", "pytest"}


def imports_of(path: Path) -> set[str]:
    """Module names a file imports (the project writes only absolute imports; a test checks that)."""
    tree = ast.parse(path.read_text())
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def module_files(folder: str) -> list[Path]:
    return sorted((ROOT / folder).rglob("*.py"))


def floor_violations(path: Path, allowed) -> list[str]:
    return [name for name in imports_of(path) if not allowed(name)]


def is_stdlib(name: str) -> bool:
    return name.split(".")[0] in sys.stdlib_module_names


def test_core_imports_only_numpy_scipy_and_core() -> None:
    def allowed(name: str) -> bool:
        top = name.split(".")
        if is_stdlib(name) or top[0] in THIRD_PARTY_CORE:
            return True
        return top[0] == "regbench" and (len(top) == 1 or top[1] in CORE or top[1] == "__version__")

    bad = {p.name: floor_violations(p, allowed) for p in (ROOT / "regbench").glob("*.py") if p.stem in CORE}
    assert not {k: v for k, v in bad.items() if v}


@pytest.mark.parametrize("folder,other", [("methods", "datasets"), ("datasets", "methods")])
def test_plugins_import_core_but_never_each_other_or_the_harness(folder: str, other: str) -> None:
    def allowed(name: str) -> bool:
        top = name.split(".")
        if top[0] != "regbench" or len(top) == 1:
            return True
        if top[1] == other or top[1] in HARNESS or top[1] == "cli":
            return False
        return top[1] in CORE or top[1] == folder

    bad = {str(p.relative_to(ROOT)): floor_violations(p, allowed) for p in module_files(folder)}
    assert not {k: v for k, v in bad.items() if v}


def test_harness_names_no_concrete_plugin_and_never_the_cli() -> None:
    def allowed(name: str) -> bool:
        top = name.split(".")
        return not (top[0] == "regbench" and len(top) > 1 and top[1] in ("methods", "datasets", "cli"))

    bad = {
        p.name: floor_violations(p, allowed) for p in (ROOT / "regbench").glob("*.py") if p.stem in HARNESS
    }
    assert not {k: v for k, v in bad.items() if v}


def test_no_relative_imports_in_the_packages() -> None:
    for folder in ("regbench", "methods", "datasets"):
        for p in module_files(folder):
            tree = ast.parse(p.read_text())
            assert not any(isinstance(n, ast.ImportFrom) and n.level for n in ast.walk(tree)), p


def test_nothing_outside_the_cli_imports_it() -> None:
    for folder in ("regbench", "methods", "datasets"):
        for p in module_files(folder):
            if "cli" in p.relative_to(ROOT).parts:
                continue
            assert not any(n.startswith("regbench.cli") for n in imports_of(p)), p


def test_top_level_methods_and_datasets_are_not_importable(tmp_path) -> None:
    """From outside the repository only the regbench.* names exist (no shadowing of `datasets`)."""
    code = (
        "import importlib, sys\n"
        "for name in ('datasets', 'methods'):\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except ImportError:\n"
        "        pass\n"
        "    else:\n"
        "        sys.exit(f'top-level {name} is importable')\n"
        "import regbench.datasets, regbench.methods, regbench.methods.icp, regbench.datasets.synthetic\n"
        "print('ok')\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr + res.stdout
    assert res.stdout.strip() == "ok"
