"""Sweeps that cannot measure: every job of a registrar failing gives no breakdown (and says so), and a
resume whose ``--max-jobs`` leaves no room says why instead of running nothing and exiting 0."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
from pathlib import Path

import pandas as pd
import pytest

from regbench.cli.main import main
from regbench.harness.run.store import RecordStore
from regbench.harness.stats.sweep import Curve, breakdown_rows

from .conftest import run_dirs
from .test_workers import bad_plugins  # noqa: F401  (the fixture)

SWEEP = ("sweep", "--vary", "rotation", "--pairs", "2", "--points", "300", "--seed", "3", "--threads", "1")

#: (bad registrar, executor flags, the error its records carry)
FAILING = {
    "raises-in-process": ("bad-raises", ("--in-process",), "RuntimeError: deliberately broken"),
    "raises-in-workers": ("bad-raises", (), "RuntimeError: deliberately broken"),
    "exits-in-workers": ("bad-os-exit", (), "WorkerDied: worker exited with exit code 1"),
}


@pytest.mark.usefixtures("bad_plugins")
@pytest.mark.parametrize("case", list(FAILING))
def test_a_registrar_whose_every_job_fails_has_no_breakdown_and_the_sweep_says_so(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad, flags, error = FAILING[case]
    assert main([*SWEEP, "--methods", f"{bad},identity", *flags, "--quiet", "--out", "results"]) == 0
    out, err = capsys.readouterr()
    (run_dir,) = run_dirs(tmp_path / "results")
    note = f"no breakdown: every job failed ({error}"
    assert f"warning: {bad} rotation: {note}" in err
    row = next(line for line in out.splitlines() if line.strip().startswith(bad))
    assert "NaN" in row and "False" in row and note in row  # the printed table says it too

    breakdown = pd.read_csv(run_dir / "breakdown.csv", keep_default_na=False).set_index("registrar")
    assert breakdown.loc[bad, "breakdown"] == "" and not breakdown.loc[bad, "finished"]
    assert breakdown.loc[bad, "note"].startswith(note)
    assert breakdown.loc[bad, "first_failure_median"] == ""  # no per-pair failure was measured either
    assert breakdown.loc["identity", "finished"] and breakdown.loc["identity", "note"] == ""
    assert float(breakdown.loc["identity", "breakdown"]) > 0
    # Planning stopped after the first magnitude: 2 pairs, not the 8 rounds of bisection towards 0°.
    with RecordStore(run_dir / "records.sqlite", readonly=True) as store:
        records = store.records_frame(["registrar_label", "status"])
    mine = records[records["registrar_label"] == bad]
    assert len(mine) == 2 and (mine["status"] == "failed").all()

    assert main(["report", str(run_dir)]) == 0
    err = capsys.readouterr().err
    assert f"warning: {bad} rotation: {note}" in err
    assert "unfinished under this criterion" not in err  # a resume would have nothing to run for it


def test_a_breakdown_from_partly_failed_jobs_says_how_many_failed() -> None:
    curve = Curve("rotation")
    grid = (0.5, 1, 2, 4)
    rows = []
    for m, pair in itertools.product(grid, ("p0", "p1")):
        failed = m == 1 and pair == "p1"
        rows.append(
            {
                "registrar_label": "icp",
                "cell": curve.cell(m),
                "pair_id": pair,
                "success": m < 2 and not failed,
                "status": "failed" if failed else "ok",
                "error_type": "RuntimeError" if failed else None,
                "error_message": "boom" if failed else None,
            }
        )
    table = pd.DataFrame(rows)
    found, _ = breakdown_rows(table, ["icp"], [curve], lambda c: grid, lambda c: False)
    assert found.loc[0, "note"] == "1 of 8 jobs failed (counted as misses)"
    assert found.loc[0, "breakdown"] == 2 and found.loc[0, "finished"]  # 50% at 1 is no failure yet
    every = table.assign(status="failed", success=False, error_type="RuntimeError", error_message="boom")
    every.loc[3, ["error_type", "error_message"]] = ("ValueError", "bad input")
    found, _ = breakdown_rows(every, ["icp"], [curve], lambda c: grid, lambda c: False)
    assert math.isnan(found.loc[0, "breakdown"]) and not found.loc[0, "finished"]
    assert found.loc[0, "note"] == "no breakdown: every job failed (RuntimeError: boom; and 1 other error)"


CAPPED = ("sweep", "--methods", "identity", "--vary", "rotation", "--pairs", "2", "--points", "300")
CAPPED += ("--in-process", "--quiet")


def _info(run_dir: Path) -> dict:
    return json.loads((run_dir / "run.json").read_text())


@pytest.mark.parametrize("cap", [None, "6", "7"], ids=["saved-cap", "same-cap", "cap-below-a-magnitude"])
def test_resuming_a_capped_sweep_without_room_says_why_and_changes_nothing(
    cap: str | None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main([*CAPPED, "--out", "results", "--max-jobs", "6"]) == 0
    (run_dir,) = run_dirs(tmp_path / "results")
    assert _info(run_dir)["status"] == "capped" and _info(run_dir)["n_records"] == 6
    before = (run_dir / "run.json").read_bytes()
    capsys.readouterr()

    assert main(["sweep", "--resume", str(run_dir), "--quiet", *(["--max-jobs", cap] if cap else [])]) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    shown = f"--max-jobs {cap or 6}" + ("" if cap else " (saved with the sweep)")
    assert line.startswith(f"error: {run_dir}: {shown} leaves no room: 6 jobs are recorded"), line
    assert "the next magnitude needs 2 more" in line and "--max-jobs 8" in line
    assert (run_dir / "run.json").read_bytes() == before  # refused before the folder was touched

    assert main(["sweep", "--resume", str(run_dir), "--quiet", "--max-jobs", "8"]) == 0
    assert _info(run_dir)["n_records"] == 8 and _info(run_dir)["sweep"]["max_jobs"] == 8


def test_a_fresh_sweep_whose_cap_is_below_one_magnitude_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main([*CAPPED, "--out", "results", "--max-jobs", "1"]) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "--max-jobs 1 is fewer than the 2 jobs of one magnitude (2 pairs × 1 repeats)" in line
    assert not (tmp_path / "results").exists()


def test_an_interrupted_capped_sweep_resumes_up_to_its_saved_cap(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The saved cap still holds when it leaves room; a resume with nothing left to run says so."""
    monkeypatch.chdir(tmp_path)
    calls, add = itertools.count(1), RecordStore.add

    def add_then_ctrl_c(self: RecordStore, record) -> None:
        add(self, record)
        if next(calls) == 3:
            os.kill(os.getpid(), signal.SIGINT)

    with monkeypatch.context() as m:
        m.setattr(RecordStore, "add", add_then_ctrl_c)
        assert main([*CAPPED, "--out", "results", "--max-jobs", "6"]) == 130
    (run_dir,) = run_dirs(tmp_path / "results")
    assert _info(run_dir)["status"] == "interrupted" and _info(run_dir)["n_records"] == 3
    assert main(["sweep", "--resume", str(run_dir), "--quiet"]) == 0
    assert _info(run_dir)["status"] == "capped" and _info(run_dir)["n_records"] == 6

    assert main([*CAPPED, "--out", "done"]) == 0
    (done,) = run_dirs(tmp_path / "done")
    capsys.readouterr()
    assert main(["sweep", "--resume", str(done)]) == 0
    assert "nothing left to run: the sweep's plan is done" in capsys.readouterr().err
