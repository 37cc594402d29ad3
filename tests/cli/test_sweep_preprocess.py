"""Sweeps and studies whose configs set ``[run] preprocess`` plan their jobs like runs do (one planner,
regbench.harness.run.plan.plan_jobs): they run, survive a SIGKILL inside a round, resume and finish with the
same records, field by field, as an uninterrupted one (bench/compare_stores.py's comparison).

The kills use the test-only hook of test_kill_resume.py (``REGBENCH_TEST_SIGKILL_AFTER_RECORDS``).
"""

from __future__ import annotations

import ast
import importlib.util
import json
import os
import signal
import subprocess
from pathlib import Path

import pytest

from regbench.harness.stats.summaries import load_run

from .conftest import KILL_AFTER_ENV, kill_after_env, regbench_argv, run_dirs

ROOT = Path(__file__).resolve().parents[2]
VOXEL = "voxel:size=0.02:on=both"  # the canonical id of voxel:size=0.02
SWEEP = ("--methods", "identity,icp", "--vary", "rotation", "--pairs", "3", "--points", "300")
SWEEP += ("--seed", "5", "--threads", "1", "--in-process", "--ci", "0", "-q")


def _regbench(cwd: Path, *args: str, kill_after: int | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", KILL_AFTER_ENV)}
    if kill_after is not None:
        env |= kill_after_env(kill_after)
    return subprocess.run(regbench_argv(*args), cwd=cwd, env=env, capture_output=True, text=True)


def _diff(a: Path, b: Path) -> list[str]:
    """bench/compare_stores.py's record-by-record, field-by-field differences of two run folders, but for
    the write order (``seq``): a resumed sweep writes the rest of its interrupted round beside the next
    magnitudes, so the same records come in another order."""
    spec = importlib.util.spec_from_file_location("compare_stores", ROOT / "bench" / "compare_stores.py")
    guard = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(guard)
    return guard.diff_stores(a / "records.sqlite", b / "records.sqlite", write_order=False)


def _only(folder: Path) -> Path:
    (run_dir,) = run_dirs(folder)
    return run_dir


@pytest.mark.slow
def test_a_sweep_with_a_preprocess_config_runs_is_killed_resumes_and_matches(tmp_path: Path) -> None:
    config = tmp_path / "voxel.toml"
    config.write_text('[run]\npreprocess = ["voxel:size=0.02"]\n')
    res = _regbench(tmp_path, "sweep", *SWEEP, "--config", str(config), "--out", "reference")
    assert res.returncode == 0, res.stderr
    reference = _only(tmp_path / "reference")
    records = load_run(reference).records
    assert set(records["preprocess"]) == {VOXEL} and set(records["status"]) == {"ok"}
    assert records["job_key"].str.contains(f"|{VOXEL}|", regex=False).all()
    assert records["cell"].nunique() > 3  # several rounds ran, each through the pipeline

    # Killed twice inside rounds (7 and 7 records: not a multiple of 3 pairs, so a cell is split).
    res = _regbench(tmp_path, "sweep", *SWEEP, "--config", str(config), "--out", "killed", kill_after=7)
    assert res.returncode == -signal.SIGKILL, res.stderr
    res = _regbench(tmp_path, "sweep", "--resume", str(_only(tmp_path / "killed")), kill_after=7)
    assert res.returncode == -signal.SIGKILL, res.stderr
    killed = _only(tmp_path / "killed")
    assert 0 < len(load_run(killed).records) < len(records)
    res = _regbench(tmp_path, "sweep", "--resume", str(killed), "-q")
    assert res.returncode == 0, res.stderr
    assert json.loads((killed / "run.json").read_text())["status"] == "complete"
    assert _diff(killed, reference) == []

    # The flag plans the same jobs as the config's key, and is read the same way.
    res = _regbench(tmp_path, "sweep", *SWEEP, "--preprocess", "voxel:size=0.02", "--out", "flag")
    assert res.returncode == 0, res.stderr
    assert _diff(_only(tmp_path / "flag"), reference) == []


@pytest.mark.parametrize(
    "args,message",
    [
        (("--preprocess", "none", "--preprocess", "voxel:size=0.02"), "a sweep runs one preprocessing"),
        (("--preprocess", "voxl:size=0.02"), "voxl"),
    ],
)
def test_sweep_preprocess_flag_is_checked_before_anything_runs(tmp_path: Path, args, message: str) -> None:
    """Several pipelines (a sweep's rates are per registrar and magnitude) or an unknown stage: a
    one-line error naming it, and no run folder."""
    res = _regbench(tmp_path, "sweep", *SWEEP, *args, "--out", "out")
    assert res.returncode != 0 and message in res.stderr, res.stderr
    assert "Traceback" not in res.stderr and not list(tmp_path.glob("out/*"))


def test_sweep_resume_refuses_a_new_preprocess(tmp_path: Path) -> None:
    res = _regbench(tmp_path, "sweep", "--resume", str(tmp_path), "--preprocess", "voxel:size=0.02")
    assert res.returncode != 0
    assert "--resume takes the sweep's saved settings; drop --preprocess" in res.stderr, res.stderr


STUDY = """
name = "tiny-pre"
[[runs]]
name = "grid"
methods = ["identity", "icp"]
[runs.dataset]
name = "synthetic"
pairs = 3
points = 300
seed = 4
[runs.run]
perturb = ["rotate=5"]
preprocess = ["none", "voxel:size=0.02"]
threads = 1
[[sweeps]]
name = "curve"
methods = ["icp"]
vary = ["rotation"]
[sweeps.dataset]
name = "synthetic"
pairs = 2
points = 300
seed = 4
[sweeps.run]
preprocess = ["voxel:size=0.02"]
threads = 1
[[tables]]
name = "rre"
run = "grid"
rows = ["registrar"]
columns = ["preprocess"]
values = ["rre_deg"]
[[tables]]
name = "breakdown"
sweep = "curve"
rows = ["registrar"]
columns = ["axis"]
values = ["breakdown"]
"""


@pytest.mark.slow
def test_a_study_whose_sweep_and_run_preprocess_is_killed_resumes_and_matches(tmp_path: Path) -> None:
    study = tmp_path / "tiny.toml"
    study.write_text(STUDY)
    common = ("--in-process", "--ci", "0", "-q")
    res = _regbench(tmp_path, "study", str(study), *common, "--out", "reference")
    assert res.returncode == 0, res.stderr
    reference = _only(tmp_path / "reference")
    ref_info = json.loads((reference / "run.json").read_text())
    sweep_records = load_run(reference / ref_info["runs"]["curve"]).records
    assert set(sweep_records["preprocess"]) == {VOXEL} and set(sweep_records["status"]) == {"ok"}

    # "grid" has 12 jobs (3 pairs × 2 methods × 2 pipelines): killed inside it, then inside "curve".
    res = _regbench(tmp_path, "study", str(study), *common, "--out", "killed", kill_after=7)
    assert res.returncode == -signal.SIGKILL, res.stderr
    killed = _only(tmp_path / "killed")
    res = _regbench(tmp_path, "study", str(study), "--resume", str(killed), "-q", kill_after=5 + 3)
    assert res.returncode == -signal.SIGKILL, res.stderr
    res = _regbench(tmp_path, "study", str(study), "--resume", str(killed), "-q")
    assert res.returncode == 0, res.stderr
    info = json.loads((killed / "run.json").read_text())
    assert info["status"] == "complete" and len(info["resumes"]) == 2
    for name in ("grid", "curve"):
        assert _diff(killed / info["runs"][name], reference / ref_info["runs"][name]) == [], name
    for table in ("rre", "breakdown"):
        assert (killed / "tables" / f"{table}.csv").read_text() == (
            reference / "tables" / f"{table}.csv"
        ).read_text()


def test_jobs_are_built_only_by_the_planner() -> None:
    """One planner for runs and sweeps: no module but plan.py constructs a Job, so no kind of run can
    build job keys that leave out a dimension (the preprocessing pipeline, say)."""
    builders = []
    for path in sorted((ROOT / "regbench").rglob("*.py")):
        calls = [n for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Call)]
        if any(getattr(c.func, "id", getattr(c.func, "attr", "")) == "Job" for c in calls):
            builders.append(str(path.relative_to(ROOT)))
    assert builders == ["regbench/harness/run/plan.py"]
