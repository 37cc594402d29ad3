"""Sweeps and studies killed (SIGKILL) inside their rounds resume to exactly what an uninterrupted one
records: the same job keys, each once, the same estimate per key, and ``complete``.

The kills are real SIGKILLs of real ``regbench`` processes, at seeded moments: the test-only hook
``REGBENCH_TEST_SIGKILL_AFTER_RECORDS=N`` (tests/cli/killhook, see conftest.kill_after_env) makes the
process kill itself right after its N-th record, so the moment is chosen, not raced for.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from regbench.harness.campaigns.study import run_study
from regbench.harness.campaigns.sweep_run import run_sweep
from regbench.harness.spec.runspec import RunSpec
from regbench.harness.stats.summaries import load_run
from regbench.harness.stats.sweep import SweepSpec

from .conftest import KILL_AFTER_ENV, kill_after_env, regbench_argv, run_dirs

PAIRS = 3  # records per (label, cell): a kill after a number of records not divisible by 3 splits a cell
SWEEP = ("--methods", "identity,icp", "--vary", "rotation", "--pairs", str(PAIRS), "--points", "300")
SWEEP += ("--seed", "5", "--threads", "1")
# In process: what these tests kill is the parent that writes the records; the resumes take the saved
# execution. Without a worker pool each of their 8 processes starts ~1.5 s sooner (no fork server, no
# Open3D import in it); a SIGKILLed parent with a pool is test_kill_workers.py's subject.
IN_PROCESS = ("--in-process",)
SWEEP += IN_PROCESS


def _regbench(cwd: Path, *args: str, kill_after: int | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", KILL_AFTER_ENV)}
    if kill_after is not None:
        env |= kill_after_env(kill_after)
    return subprocess.run(regbench_argv(*args), cwd=cwd, env=env, capture_output=True, text=True)


def _partial_cells(run_dir: Path) -> int:
    records = load_run(run_dir).records
    counts = records.groupby(["registrar_label", "cell"]).size()
    return int((counts < PAIRS).sum())


def _assert_same_records(resumed: Path, reference: Path) -> None:
    a = load_run(resumed).records.set_index("job_key")
    b = load_run(reference).records.set_index("job_key")
    assert a.index.is_unique and len(a) == len(b)
    assert set(a.index) == set(b.index)
    for key in b.index:
        assert a.loc[key, "status"] == b.loc[key, "status"], key
        if b.loc[key, "T_est"] is not None:  # the same job gives the same estimate (seeded, 1 thread)
            np.testing.assert_allclose(a.loc[key, "T_est"], b.loc[key, "T_est"], rtol=0, atol=1e-9)


@pytest.mark.slow
def test_a_sweep_killed_inside_its_rounds_resumes_to_the_uninterrupted_sweep(tmp_path: Path) -> None:
    spec = RunSpec(methods=["identity", "icp"], pairs=PAIRS, points=300, seed=5, threads=1)
    reference = run_sweep(spec, SweepSpec(vary=["rotation"]), out_root=tmp_path / "reference")
    total = len(load_run(reference.run_dir).records)

    # Three kills at seeded moments, none on a cell boundary: the records then do not fill whole cells of
    # 3, so at least one cell (a round interleaves its cells pair by pair: maybe two) is partly recorded.
    rng = np.random.default_rng(20)
    run_dir, recorded = None, [0]
    for _ in range(3):
        kill_after = int(rng.integers(2, 12))
        kill_after += (recorded[-1] + kill_after) % PAIRS == 0
        args = (
            ("sweep", *SWEEP, "--out", "killed") if run_dir is None else ("sweep", "--resume", str(run_dir))
        )
        res = _regbench(tmp_path, *args, kill_after=kill_after)
        assert res.returncode == -signal.SIGKILL, res.stderr
        (run_dir,) = run_dirs(tmp_path / "killed")
        recorded.append(len(load_run(run_dir).records))
        assert recorded[-1] == recorded[-2] + kill_after and _partial_cells(run_dir) >= 1
    assert json.loads((run_dir / "run.json").read_text())["status"] == "running"  # killed: no last word
    assert recorded[-1] < total

    res = _regbench(tmp_path, "report", str(run_dir))
    assert res.returncode == 0, res.stderr
    command = json.loads((run_dir / "run.json").read_text())["resume_command"]  # the folder's own, saved
    assert command.startswith("regbench sweep --resume ")
    assert "ended without closing it" in res.stderr and f"continue with: {command}" in res.stderr

    res = _regbench(tmp_path, "sweep", "--resume", str(run_dir))
    assert res.returncode == 0, res.stderr
    _assert_same_records(run_dir, reference.run_dir)
    info = json.loads((run_dir / "run.json").read_text())
    assert info["status"] == "complete" and info["n_records"] == total and len(info["resumes"]) == 3
    breakdown = pd.read_csv(run_dir / "breakdown.csv")
    pd.testing.assert_frame_equal(breakdown, pd.read_csv(reference.run_dir / "breakdown.csv"))


STUDY = """
name = "tiny"
[[runs]]
name = "grid"
methods = ["identity", "icp"]
[runs.dataset]
name = "synthetic"
pairs = 3
points = 300
seed = 4
[runs.run]
perturb = ["rotate=5", "rotate=40"]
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
threads = 1
[[tables]]
name = "rre"
run = "grid"
rows = ["registrar"]
columns = ["cell"]
values = ["rre_deg"]
[[tables]]
name = "breakdown"
sweep = "curve"
rows = ["registrar"]
columns = ["axis"]
values = ["breakdown"]
"""


@pytest.mark.slow
def test_a_killed_study_resumes_its_unfinished_runs_and_builds_its_tables(tmp_path: Path) -> None:
    study = tmp_path / "tiny.toml"
    study.write_text(STUDY)
    reference = run_study(study, out_root=tmp_path / "reference")

    # The run "grid" has 12 jobs: kill inside it, then (resumed) inside the sweep "curve".
    res = _regbench(tmp_path, "study", str(study), *IN_PROCESS, "--out", "killed", kill_after=7)
    assert res.returncode == -signal.SIGKILL, res.stderr
    (study_dir,) = run_dirs(tmp_path / "killed")
    res = _regbench(tmp_path, "study", str(study), "--resume", str(study_dir), kill_after=5 + 3)
    assert res.returncode == -signal.SIGKILL, res.stderr
    info = json.loads((study_dir / "run.json").read_text())
    assert info["status"] == "running" and set(info["runs"]) == {"grid", "curve"}
    assert json.loads((study_dir / info["runs"]["grid"] / "run.json").read_text())["status"] == "complete"

    res = _regbench(tmp_path, "study", str(study), "--resume", str(study_dir))
    assert res.returncode == 0, res.stderr
    info = json.loads((study_dir / "run.json").read_text())
    assert info["status"] == "complete" and len(info["resumes"]) == 2
    for name in ("grid", "curve"):
        _assert_same_records(study_dir / info["runs"][name], reference.run_dirs[name])
    for table in ("rre", "breakdown"):
        a = pd.read_csv(study_dir / "tables" / f"{table}.csv", index_col=0)
        b = pd.read_csv(reference.study_dir / "tables" / f"{table}.csv", index_col=0)
        pd.testing.assert_frame_equal(a, b)
