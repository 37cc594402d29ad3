"""One lifecycle for run, sweep and study folders (regbench.harness.run.lifecycle) and one progress observer.

Before it, the start and the resume of a folder were written five times in three modules and had drifted
apart: a sweep's or a study's resume recorded no command line (``argv or []``) where a run's recorded
``sys.argv``, the resume command was built in six places (one of them calling a study folder a run), and a
study's sweeps showed no progress. These tests hold the whole class: every kind, both ways in, read back.
"""

from __future__ import annotations

import ast
import json
import shutil
import sys
from pathlib import Path

import pytest

from regbench.errors import ConfigError
from regbench.harness.api import resume, run
from regbench.harness.campaigns.study import run_study
from regbench.harness.campaigns.sweep_run import resume_sweep, run_sweep
from regbench.harness.run.runfolder import KINDS, kind_of, read_run_json, resume_command
from regbench.harness.run.state import run_state
from regbench.harness.spec.runspec import RunSpec
from regbench.harness.stats.sweep import SweepSpec

ROOT = Path(__file__).resolve().parents[2]
SPEC = RunSpec(methods=["identity"], pairs=2, points=200)
SWEEP = SweepSpec(vary=["rotation"])
STUDY_TOML = """
name = "tiny"
[[runs]]
name = "one"
methods = ["identity"]
[runs.dataset]
pairs = 2
points = 200
[[sweeps]]
name = "breakdown"
methods = ["identity"]
vary = ["rotation"]
[sweeps.dataset]
pairs = 2
points = 200
[[tables]]
name = "t"
run = "one"
rows = ["registrar"]
values = ["rre_deg"]
"""


def _study_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(STUDY_TOML)
    return path


def _start(kind: str, tmp_path: Path, argv: list[str] | None) -> Path:
    """A new, complete folder of ``kind`` under ``tmp_path/results``."""
    out = tmp_path / "results"
    if kind == "run":
        return run(SPEC, out_root=out, argv=argv, ci=0).run_dir
    if kind == "sweep":
        return run_sweep(SPEC, SWEEP, out_root=out, argv=argv, ci=0).run_dir
    return run_study(_study_file(tmp_path), out_root=out, argv=argv, ci=0).study_dir


def _resume(kind: str, folder: Path, tmp_path: Path, argv: list[str] | None) -> None:
    if kind == "run":
        resume(folder, argv=argv)
    elif kind == "sweep":
        resume_sweep(folder, argv=argv)
    else:
        run_study(_study_file(tmp_path), resume=folder, argv=argv)


@pytest.mark.parametrize("kind", ["run", "sweep", "study"])
@pytest.mark.parametrize("given", [True, False], ids=["argv-given", "argv-not-given"])
def test_every_kind_records_its_command_line_the_same_way_new_and_resumed(
    kind: str, given: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The command line given, or this process's own when none is: at the start and in each resume."""
    monkeypatch.setattr(sys, "argv", ["regbench", kind, "--from-sys-argv"])
    first = ["regbench", kind, "--first"] if given else None
    folder = _start(kind, tmp_path, first)
    again = ["regbench", kind, "--resume", str(folder)] if given else None
    _resume(kind, folder, tmp_path, again)
    info = read_run_json(folder)
    assert info["argv"] == (first or sys.argv)
    assert [r["argv"] for r in info["resumes"]] == [again or sys.argv]
    assert info["status"] == "complete" and kind_of(info).name == kind
    assert (
        info["resume_command"]
        == f"regbench {kind} "
        + (f"{tmp_path / 'tiny.toml'} " if kind == "study" else "")
        + f"--resume {folder}"
    )


@pytest.mark.parametrize(
    ("folder_kind", "resumed_as"),
    [(a, b) for a in ("run", "sweep", "study") for b in ("run", "sweep", "study") if a != b],
)
def test_resuming_a_folder_as_another_kind_names_the_command_that_continues_it(
    folder_kind: str, resumed_as: str, tmp_path: Path
) -> None:
    folder = _start(folder_kind, tmp_path, ["regbench"])
    before = (folder / "run.json").read_text()
    with pytest.raises(ConfigError) as caught:
        _resume(resumed_as, folder, tmp_path, ["regbench"])
    assert f"is a {folder_kind} folder" in str(caught.value)
    # The hint is the folder's own resume command, as its run.json keeps it.
    assert caught.value.hint == f"continue it with `{read_run_json(folder)['resume_command']}`"
    assert (folder / "run.json").read_text() == before  # refused before anything was written
    assert not (folder / "run.lock").exists() or not _locked(folder)


def _locked(folder: Path) -> bool:
    from regbench.harness.run.session import lock_holder

    return lock_holder(folder) is not None


@pytest.mark.parametrize("kind", ["run", "sweep", "study"])
def test_the_resume_command_is_run_json_s_and_names_a_moved_folder_where_it_is_now(
    kind: str, tmp_path: Path
) -> None:
    folder = _start(kind, tmp_path, ["regbench"])
    info = read_run_json(folder)
    assert resume_command(folder, info) == info["resume_command"]  # read back, not rebuilt
    moved = shutil.copytree(folder, tmp_path / "elsewhere" / "my run")  # a name that needs quoting
    command = resume_command(moved, read_run_json(moved))
    assert command.endswith(f"--resume '{moved}'") and command.startswith(f"regbench {kind} ")
    if kind == "run":  # report's line on an unfinished run names the moved folder too
        interrupted = {**read_run_json(moved), "status": "interrupted"}
        (moved / "run.json").write_text(json.dumps(interrupted))
        assert run_state(moved).endswith(f"continue with: {command}")


def test_the_kinds_are_told_apart_by_run_json_alone() -> None:
    assert [k.name for k in KINDS] == ["run", "sweep", "study"]
    assert kind_of({}).name == "run"
    assert kind_of({"sweep": {}}).name == "sweep"
    assert kind_of({"study": "s"}).name == "study"


class Recorder:
    """A progress observer that writes down what it is told."""

    def __init__(self) -> None:
        self.events: list[tuple] = []

    def section(self, title: str) -> None:
        self.events.append(("section", title))

    def begin(self, total: int, header: str) -> None:
        self.events.append(("begin", total, header))

    def advance(self, job, record) -> None:
        self.events.append(("advance", job.label))

    def end(self) -> None:
        self.events.append(("end",))


def test_a_study_tells_one_observer_about_its_runs_and_its_sweeps_rounds(tmp_path: Path) -> None:
    recorder = Recorder()
    result = run_study(_study_file(tmp_path), out_root=tmp_path / "results", progress=recorder, ci=0)
    events = recorder.events
    titles = [e[1] for e in events if e[0] == "section"]
    assert titles == ["run one", "sweep breakdown"]
    sweep_part = events[events.index(("section", "sweep breakdown")) :]
    rounds = [e for e in sweep_part if e[0] == "begin"]
    assert len(rounds) >= 2 and rounds[0][2].startswith("round 1: ")  # a sweep's rounds each get a bar
    # Every begin is closed by an end, and the advances between them are that bar's jobs.
    for folder in result.run_dirs.values():
        assert read_run_json(folder)["n_records"] > 0
    open_bar, counted, total = None, 0, 0
    for event in events:
        if event[0] == "begin":
            assert open_bar is None
            open_bar, counted = event[1], 0
        elif event[0] == "advance":
            counted += 1
            total += 1
        elif event[0] == "end":
            assert counted == open_bar
            open_bar = None
    assert open_bar is None
    assert total == sum(read_run_json(f)["n_records"] for f in result.run_dirs.values())


def test_regbench_study_shows_its_sweeps_rounds(tmp_path: Path, cli) -> None:
    _study_file(tmp_path)
    done = cli("study", "tiny.toml", "--out", "results", "--ci", "0")
    assert done.returncode == 0, done.stderr
    assert "sweep breakdown" in done.stderr and "round 1: " in done.stderr
    assert "run one" in done.stderr and "jobs to run" in done.stderr


# -- the structure: what only the lifecycle may do --------------------------------------------------------

#: The calls that open, lock or finish a run folder, and the modules allowed to make them: the lifecycle,
#: the session it builds (which takes a lock when given none) and the definitions themselves.
FOLDER_CALLS = {"RunSession", "RunLock", "create_run_dir"}
ALLOWED = {
    "regbench/harness/run/lifecycle.py",
    "regbench/harness/run/session.py",
    "regbench/harness/run/runfolder.py",
}
#: run.json keys only the lifecycle writes.
LIFECYCLE_KEYS = {"resumes", "started", "argv"}


def lifecycle_breaches(path: Path, rel: str) -> list[str]:
    """What ``path`` does that only the lifecycle may: a folder call, a write of a lifecycle key, or a
    ``--resume`` command built in a string."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call):
            name = getattr(node.func, "id", None) or getattr(node.func, "attr", None)
            if name in FOLDER_CALLS and rel not in ALLOWED:
                found.append(f"{rel}:{node.lineno} calls {name}")
            if name in {"setdefault", "append"} and node.args and _is_key(node.args[0]):
                found.append(f"{rel}:{node.lineno} writes {node.args[0].value!r}")  # type: ignore[attr-defined]
        if isinstance(node, ast.Assign):
            for target in node.targets:
                if isinstance(target, ast.Subscript) and _is_key(target.slice):
                    found.append(f"{rel}:{node.lineno} writes {target.slice.value!r}")  # type: ignore[attr-defined]
        if isinstance(node, ast.JoinedStr) and rel not in ALLOWED:
            text = "".join(v.value for v in node.values if isinstance(v, ast.Constant))
            if "--resume" in text and text.lstrip("`").startswith("regbench "):
                found.append(f"{rel}:{node.lineno} builds a resume command")
        resume_flag = isinstance(node, ast.List | ast.Tuple) and any(
            isinstance(e, ast.Constant) and e.value == "--resume" for e in node.elts
        )
        if resume_flag and rel not in ALLOWED:  # a command built as a list, e.g. shlex.join([...])
            found.append(f"{rel}:{node.lineno} builds a resume command")
    return [f for f in found if not (rel == "regbench/harness/run/lifecycle.py" and "writes" in f)]


def _is_key(node: ast.AST) -> bool:
    return isinstance(node, ast.Constant) and node.value in LIFECYCLE_KEYS


def test_only_the_lifecycle_opens_reopens_and_finishes_run_folders() -> None:
    # The training folder (regbench train) is a checkpoint, not a run folder: its own resume is its own.
    files = [p for p in (ROOT / "regbench" / "harness").rglob("*.py") if "train" not in p.parts]
    breaches = [b for p in files for b in lifecycle_breaches(p, p.relative_to(ROOT).as_posix())]
    assert breaches == []


@pytest.mark.parametrize(
    "planted",
    [
        "d = create_run_dir(root, 'x')\n",
        "s = RunSession(d, info, resume_command='c')\n",
        "info.setdefault('resumes', []).append(1)\n",
        "info['started'] = now\n",
        "c = f'regbench run --resume {d}'\n",
        "c = shlex.join(['regbench', 'sweep', '--resume', str(d)])\n",
    ],
)
def test_the_lifecycle_rule_catches_a_planted_breach(planted: str, tmp_path: Path) -> None:
    path = tmp_path / "planted.py"
    path.write_text(planted)
    assert len(lifecycle_breaches(path, "regbench/harness/campaigns/planted.py")) == 1


def test_every_lazy_name_of_regbench_and_of_the_facade_resolves() -> None:
    """``regbench.NAME`` for each name the package promises, and each name of ``api.__all__``."""
    import regbench
    from regbench.harness import api

    for name in regbench._LAZY:
        assert callable(getattr(regbench, name)), name
    for name in api.__all__:
        assert getattr(api, name) is not None, name
    assert regbench.run_study is run_study and regbench.compare is api.compare
