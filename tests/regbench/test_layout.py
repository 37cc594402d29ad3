"""The import floors of docs/architecture.md, and the package mapping of methods/ and datasets/."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
THIRD_PARTY_CORE = {"numpy", "scipy", "pytest"}

# The floors are folders (docs/architecture.md): regbench/*.py is the core and plug-in API, regbench/harness/
# the harness, regbench/cli/ the face; methods/ and datasets/ are the plug-ins. Nothing is listed by hand, so
# a new module is held to the floor of the folder it is put in.
CORE_FILES = sorted((ROOT / "regbench").glob("*.py"))
HARNESS_FILES = sorted((ROOT / "regbench" / "harness").rglob("*.py"))
SUBPACKAGES = {p.name for p in (ROOT / "regbench").iterdir() if (p / "__init__.py").is_file()}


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


def core_allowed(name: str) -> bool:
    """The core imports the standard library, numpy, scipy and regbench's own top-level modules only."""
    top = name.split(".")
    if is_stdlib(name) or top[0] in THIRD_PARTY_CORE:
        return True
    return top[0] == "regbench" and (len(top) == 1 or top[1] not in SUBPACKAGES | {"methods", "datasets"})


def plugin_allowed(folder: str, other: str):
    def allowed(name: str) -> bool:
        top = name.split(".")
        if top[0] != "regbench" or len(top) == 1:
            return True
        if top[1] in (other, "harness", "cli"):
            return False
        return top[1] in (folder, "torchops") or top[1] not in SUBPACKAGES  # torchops: core-level torch

    return allowed


def harness_allowed(name: str) -> bool:
    top = name.split(".")
    return not (top[0] == "regbench" and len(top) > 1 and top[1] in ("methods", "datasets", "cli"))


def module_names(src: Path, package: str) -> dict[str, Path]:
    """Dotted module name → file for every ``*.py`` under ``src``, the folder of ``package``."""
    names = {}
    for path in sorted(src.rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join([package, *parts])] = path
    return names


def _known(name: str, files: dict[str, Path]) -> str | None:
    """The longest prefix of ``name`` that is a module of the package (None: outside it)."""
    while name and name not in files:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(src: Path, package: str) -> dict[str, set[str]]:
    """Module → the modules of ``package`` it imports, from every import statement anywhere in the file:
    at the top, inside functions (lazy) and under ``if TYPE_CHECKING:`` (``ast.walk`` visits them all).

    ``from pkg import name`` is an edge to ``pkg.name`` when that is a module, else to ``pkg``. The
    implicit import of a module's parent packages is not an edge (every module would depend on
    ``regbench/__init__``), as in import-linter's graph.
    """
    files = module_names(src, package)
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        targets: set[str | None] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets.update(_known(a.name, files) for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    targets.add(sub if sub in files else _known(node.module, files))
        graph[name] = {t for t in targets if t and t != name}
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted: the cycles."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(found)


def test_the_floor_folders_exist() -> None:
    assert CORE_FILES and HARNESS_FILES
    assert {"harness", "cli"} <= SUBPACKAGES


def test_core_imports_only_numpy_scipy_and_core() -> None:
    bad = {p.name: floor_violations(p, core_allowed) for p in CORE_FILES}
    assert not {k: v for k, v in bad.items() if v}


@pytest.mark.parametrize("folder,other", [("methods", "datasets"), ("datasets", "methods")])
def test_plugins_import_core_but_never_each_other_or_the_harness(folder: str, other: str) -> None:
    allowed = plugin_allowed(folder, other)
    bad = {str(p.relative_to(ROOT)): floor_violations(p, allowed) for p in module_files(folder)}
    assert not {k: v for k, v in bad.items() if v}


def cleaning_allowed(name: str) -> bool:
    """regbench/cleaning/ is core-level with torch: the core's imports, torch, torchops and itself."""
    top = name.split(".")
    own = top[:2] in (["regbench", "cleaning"], ["regbench", "torchops"])
    return core_allowed(name) or top[0] == "torch" or own


def test_cleaning_imports_only_the_core_numpy_scipy_and_torch() -> None:
    files = module_files("regbench/cleaning")
    assert files
    bad = {str(p.relative_to(ROOT)): floor_violations(p, cleaning_allowed) for p in files}
    assert not {k: v for k, v in bad.items() if v}
    offender = ROOT / "regbench" / "cleaning" / "ground.py"
    assert cleaning_allowed("regbench.types") and not cleaning_allowed("regbench.harness.run.store")
    assert offender.is_file()


def test_harness_names_no_concrete_plugin_and_never_the_cli() -> None:
    bad = {str(p.relative_to(ROOT)): floor_violations(p, harness_allowed) for p in HARNESS_FILES}
    assert not {k: v for k, v in bad.items() if v}


@pytest.mark.parametrize(
    "folder,line,allowed",
    [
        ("regbench", "from regbench.harness.run.store import RecordStore", core_allowed),
        ("regbench", "import open3d", core_allowed),
        ("regbench", "from regbench.cli.main import app", core_allowed),
        ("methods", "from regbench.harness.runner import Job", plugin_allowed("methods", "datasets")),
        ("methods", "from regbench.datasets.synthetic import X", plugin_allowed("methods", "datasets")),
        ("datasets", "from regbench.methods.icp import X", plugin_allowed("datasets", "methods")),
        ("harness", "from regbench.methods.icp import X", harness_allowed),
        ("harness", "from regbench.cli import main", harness_allowed),
    ],
)
def test_the_floor_rules_catch_an_upward_import(tmp_path: Path, folder: str, line: str, allowed) -> None:
    """A module in a lower folder that imports a higher one is reported (the rules above can fail)."""
    path = tmp_path / "offender.py"
    path.write_text(f"{line}\n")
    assert floor_violations(path, allowed)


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


def test_torchops_imports_only_the_core_numpy_scipy_and_torch() -> None:
    """regbench/torchops/ (the torch helpers plug-ins and regbench.cleaning share) is core-level too."""

    def allowed(name: str) -> bool:
        return core_allowed(name) or name.split(".")[0] == "torch" or name.startswith("regbench.torchops")

    files = module_files("regbench/torchops")
    assert files
    bad = {str(p.relative_to(ROOT)): floor_violations(p, allowed) for p in files}
    assert not {k: v for k, v in bad.items() if v}


def test_no_import_cycles_inside_regbench() -> None:
    """No two modules under regbench/ (core, harness, cli, cleaning, torchops) import each other, directly
    or through others, counting lazy imports inside functions and ``if TYPE_CHECKING:`` ones."""
    graph = import_graph(ROOT / "regbench", "regbench")
    assert "regbench.harness.run.executors.local" in graph and graph["regbench.harness.api"]
    assert import_cycles(graph) == []


PLANTED_CIRCLES = {
    "top-level": {"a.py": "from pkg.b import x\n", "b.py": "import pkg.a\nx = 1\n"},
    "lazy": {"a.py": "def f():\n    from pkg import b\n", "b.py": "from pkg.a import f\n"},
    "type-checking": {
        "a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.b import B\n",
        "b.py": "from pkg.a import A\n",
    },
    "through-three": {"a.py": "import pkg.b\n", "b.py": "import pkg.c\n", "c.py": "from pkg import a\n"},
    "package-and-child": {
        "sub/__init__.py": "def open_it():\n    from pkg.sub.child import C\n",
        "sub/child.py": "from pkg.sub import open_it\n",
    },
}


@pytest.mark.parametrize("kind", sorted(PLANTED_CIRCLES))
def test_the_cycle_check_catches_a_planted_circle(tmp_path: Path, kind: str) -> None:
    """Each kind of circle planted in a tmp package is found, with exactly its modules; the same tree
    with the closing import removed has none (so the check is not reporting every tree)."""
    files = {"__init__.py": "", **PLANTED_CIRCLES[kind]}
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
        if "/" in rel:  # a subpackage needs its __init__.py to count as one
            (tmp_path / rel).parent.joinpath("__init__.py").touch()
    cycles = import_cycles(import_graph(tmp_path, "pkg"))
    names = {"pkg." + r.removesuffix(".py").removesuffix("/__init__").replace("/", ".") for r in files}
    assert cycles == [sorted(names - {"pkg.__init__"})]
    last = list(PLANTED_CIRCLES[kind])[-1]
    (tmp_path / last).write_text("x = 1\n")  # the import that closed the circle is gone
    assert import_cycles(import_graph(tmp_path, "pkg")) == []


# The harness's rooms (docs/architecture.md, "The harness's rooms"), bottom to top. A room imports only the
# rooms on the layers below it; rooms on one layer are siblings and never import each other. ``api`` (the
# public facade) may import any room and no harness module imports it; only the CLI (and users, and
# ``regbench/__init__``'s lazy names) do. Counted over every import: top-level, lazy and TYPE_CHECKING.
ROOM_LAYERS: tuple[tuple[str, ...], ...] = (
    ("spec",),
    ("run",),
    ("stats",),
    ("report",),
    ("campaigns", "train"),
)
HARNESS = "regbench.harness"
FACADE = f"{HARNESS}.api"


def room_of(module: str, package: str = HARNESS) -> str | None:
    """The room of a harness module (``api`` for the facade; None for the package itself or a module
    outside the harness)."""
    if not module.startswith(package + "."):
        return None
    return module[len(package) + 1 :].split(".")[0]


def room_violations(
    graph: dict[str, set[str]], layers=ROOM_LAYERS, package: str = HARNESS
) -> list[tuple[str, str, str]]:
    """(importer, imported, why) for every import that breaks the rooms' order: upward or between sibling
    rooms, a harness module importing the facade, anything but the CLI (or the top package's lazy names)
    importing it; and every harness module that sits in no room."""
    level = {room: i for i, rooms in enumerate(layers) for room in rooms}
    facade, top = f"{package}.api", package.rpartition(".")[0]
    found = []
    for module, targets in sorted(graph.items()):
        here = room_of(module, package)
        if here is None:  # outside the harness (or its __init__)
            face = module == top or module.startswith(f"{top}.cli.")
            if facade in targets and not face:
                found.append((module, facade, "only the CLI imports the facade"))
            continue
        if module == facade:
            continue  # the facade imports any room
        if here not in level:
            found.append((module, "", "a harness module outside every room"))
            continue
        for target in sorted(targets):
            there = room_of(target, package)
            if there is None or there == here:
                continue
            if target == facade:
                found.append((module, target, "nothing in the harness imports the facade"))
            elif there not in level:
                found.append((module, target, "imports a module outside every room"))
            elif level[there] == level[here]:
                found.append((module, target, f"sibling rooms {here} and {there}"))
            elif level[there] > level[here]:
                found.append((module, target, f"upward: {here} imports {there}"))
    return found


def test_every_harness_room_is_a_layer_and_every_module_in_a_room() -> None:
    harness = ROOT / "regbench" / "harness"
    rooms = {p.name for p in harness.iterdir() if (p / "__init__.py").is_file()}
    assert rooms == {room for layer in ROOM_LAYERS for room in layer}
    flat = {p.name for p in harness.glob("*.py")}
    assert flat == {"__init__.py", "api.py"}  # a new module goes into a room


def test_the_harness_rooms_import_only_downward() -> None:
    graph = import_graph(ROOT / "regbench", "regbench")
    assert graph[FACADE] and "regbench.harness.run.plan" in graph["regbench.harness.campaigns.runs"]
    assert room_violations(graph) == []


def test_only_the_cli_imports_the_facade() -> None:
    graph = import_graph(ROOT / "regbench", "regbench")
    importers = {m for m, targets in graph.items() if FACADE in targets}
    assert importers and all(m.startswith("regbench.cli.") or m == "regbench" for m in importers), importers


@pytest.mark.parametrize(
    "importer,imported,why",
    [
        ("spec.registry", "run.plan", "upward"),
        ("run.plan", "stats.summaries", "upward"),
        ("stats.summaries", "report.render", "upward"),
        ("report.html_report", "campaigns.sweep_run", "upward"),
        ("campaigns.study", "train.train", "sibling"),
        ("train.train", "campaigns.runs", "sibling"),
        ("campaigns.sweep_run", "api", "facade"),
        ("flat", "spec.registry", "outside every room"),
        ("report.show", "flat", "outside every room"),
    ],
)
def test_the_room_rule_catches_a_planted_import(importer: str, imported: str, why: str) -> None:
    """On a synthetic graph: the planted edge is reported with its reason, the graph without it is clean
    (a downward import, the facade importing any room and the CLI importing the facade are fine)."""
    _check_planted(importer, imported, why)


def test_the_facade_rule_catches_a_plugin_importing_it() -> None:
    """Outside the harness only the CLI and the top package may import the facade."""
    graph = {"pkg.harness.api": {"pkg.harness.run.plan"}, "pkg.methods.icp": {"pkg.harness.api"}}
    assert room_violations(graph, package="pkg.harness") == [
        ("pkg.methods.icp", "pkg.harness.api", "only the CLI imports the facade")
    ]


def _check_planted(importer: str, imported: str, why: str) -> None:
    h = "pkg.harness"
    base = {
        f"{h}.api": {f"{h}.campaigns.runs", f"{h}.train.train", f"{h}.spec.registry"},
        f"{h}.campaigns.runs": {f"{h}.report.render", f"{h}.run.plan"},
        f"{h}.report.render": {f"{h}.stats.summaries"},
        f"{h}.stats.summaries": {f"{h}.run.store"},
        f"{h}.run.plan": {f"{h}.spec.registry"},
        "pkg.cli.main": {f"{h}.api", f"{h}.run.plan"},
        "pkg": {f"{h}.api"},
    }
    assert room_violations(base, package=h) == []
    planted = {k: set(v) for k, v in base.items()}
    planted.setdefault(f"{h}.{importer}", set()).add(f"{h}.{imported}")
    found = room_violations(planted, package=h)
    assert found and all(why in reason for _, _, reason in found), found
    assert {f"{h}.{importer}"} <= {a for a, _, _ in found}


@pytest.mark.parametrize(
    "kind,text",
    [
        ("lazy", "\n\ndef _planted():\n    from regbench.harness.campaigns.study import load_study\n"),
        (
            "type-checking",
            "\nfrom typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n"
            "    from regbench.harness.run.plan import Job\n",
        ),
    ],
)
def test_the_room_and_cycle_checks_catch_an_upward_import_planted_in_a_copy(
    tmp_path: Path, kind: str, text: str
) -> None:
    """A copy of the real harness with one planted import in spec/registry.py (which run/plan.py imports,
    so it also closes a circle): the room rule and the cycle check both report it; the untouched copy is
    clean."""
    import shutil

    copy = tmp_path / "regbench"
    shutil.copytree(ROOT / "regbench", copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert room_violations(import_graph(copy, "regbench")) == []
    assert import_cycles(import_graph(copy, "regbench")) == []
    registry = copy / "harness" / "spec" / "registry.py"
    registry.write_text(registry.read_text() + text)
    graph = import_graph(copy, "regbench")
    assert [(a, why.split(":")[0]) for a, _, why in room_violations(graph)] == [
        ("regbench.harness.spec.registry", "upward")
    ]
    cycles = import_cycles(graph)
    assert len(cycles) == 1 and {"regbench.harness.spec.registry", "regbench.harness.run.plan"} <= set(
        cycles[0]
    )
