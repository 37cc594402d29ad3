"""Interrupt a run with SIGINT half way, resume it, and get what an uninterrupted run gets."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import pandas as pd

from regbench.harness.summaries import load_run

from .conftest import regbench_argv, run_dirs

ARGS = (
    "run",
    "--methods",
    "identity,icp",
    "--pairs",
    "30",
    "--points",
    "12000",
    "--seed",
    "3",
    "--threads",
    "2",
)
N_JOBS = 60


def count_records(store: Path) -> int:
    try:
        with sqlite3.connect(store, timeout=1) as db:
            return int(db.execute("SELECT COUNT(*) FROM records").fetchone()[0])
    except sqlite3.OperationalError:
        return 0


def env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def without_times(summary: pd.DataFrame) -> pd.DataFrame:
    return summary.drop(columns=[c for c in summary.columns if c.startswith("time")])


def test_sigint_then_resume_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    out_a, out_b = tmp_path / "a", tmp_path / "b"
    proc = subprocess.Popen(
        regbench_argv(*ARGS, "--out", str(out_a)),
        cwd=tmp_path,
        env=env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    store = None
    while time.monotonic() < deadline:
        dirs = run_dirs(out_a) if out_a.exists() else []
        store = dirs[0] / "records.sqlite" if dirs else None
        if store is not None and store.exists() and count_records(store) >= N_JOBS // 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    run_dir = store.parent
    assert f"regbench run --resume {run_dir}" in stderr
    done = count_records(store)
    assert N_JOBS // 3 <= done < N_JOBS

    res = subprocess.run(
        regbench_argv("run", "--resume", str(run_dir)),
        cwd=tmp_path,
        env=env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    assert f"{N_JOBS - done} jobs to run" in res.stderr

    full = subprocess.run(
        regbench_argv(*ARGS, "--out", str(out_b)),
        cwd=tmp_path,
        env=env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert full.returncode == 0, full.stderr

    resumed, reference = load_run(run_dir), load_run(run_dirs(out_b)[0])
    keys = resumed.records["job_key"]
    assert len(keys) == N_JOBS and keys.is_unique
    assert set(keys) == set(reference.records["job_key"])
    a = without_times(pd.read_csv(run_dir / "summary.csv"))
    b = without_times(pd.read_csv(run_dirs(out_b)[0] / "summary.csv"))
    pd.testing.assert_frame_equal(a, b, rtol=1e-6, atol=1e-9)
    info = resumed.info
    assert info["status"] == "complete" and len(info["resumes"]) == 1


def test_resume_refuses_flags_and_bad_folders(tmp_path: Path) -> None:
    res = subprocess.run(
        regbench_argv("run", "--resume", str(tmp_path), "--pairs", "3"),
        cwd=tmp_path,
        env=env(),
        capture_output=True,
        text=True,
    )
    assert res.returncode == 1 and "--pairs" in res.stderr
    res = subprocess.run(
        regbench_argv("run", "--resume", str(tmp_path)),
        cwd=tmp_path,
        env=env(),
        capture_output=True,
        text=True,
    )
    assert res.returncode == 1 and "run.json" in res.stderr
