"""The library functions behind the CLI commands: ``run``, ``resume`` and ``report``.

Each is callable from Python; the CLI only parses flags, calls one of these and prints.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from regbench import __version__
from regbench.errors import ConfigError
from regbench.harness.execute import Outcome
from regbench.harness.executors import Execution, Executor, open_executor, warm_up
from regbench.harness.intervals import CiSpec, ci_spec, saved_ci
from regbench.harness.plan import Job, PreparedRun, check_setups, prepare
from regbench.harness.provenance import git_commit, machine, package_versions
from regbench.harness.render import RENDERERS
from regbench.harness.runfolder import create_run_dir, read_run_json, utc_now
from regbench.harness.runspec import RunSpec
from regbench.harness.session import (
    RunInterrupted,
    RunLock,
    RunSession,
    UnexpectedError,
    check_resumable,
    lock_holder,
)
from regbench.harness.store import JSON_COLUMNS, MATRIX_COLUMNS, SCHEMA_VERSION, RecordStore
from regbench.harness.summaries import SUMMARY_INPUTS, combine_runs, load_run, summarize, wide_table
from regbench.harness.watchdog import ISOLATE
from regbench.success import SuccessCriterion, parse_success
from regbench.types import Record

__all__ = ["RunInterrupted", "RunResult", "UnexpectedError", "report", "resume", "run", "run_state"]

log = logging.getLogger("regbench")

#: Called once before the first job with (prepared run, number of jobs to run) and after each record.
StartCallback = Callable[[PreparedRun, int], None]
RecordCallback = Callable[[Job, Record], None]


@dataclass
class RunResult:
    """What a run leaves: its folder, counts and the summary table."""

    run_dir: Path
    outcome: Outcome
    summary: pd.DataFrame
    criterion: SuccessCriterion


def run(
    spec: RunSpec | None = None,
    *,
    out_root: Path | str = "results",
    argv: Sequence[str] | None = None,
    on_start: StartCallback | None = None,
    on_record: RecordCallback | None = None,
    run_dir: Path | None = None,
    execution: Execution | None = None,
    ci: float = 0.95,
    ci_method: str = "bca",
    **fields: Any,
) -> RunResult:
    """Run a spec (or RunSpec fields given as keywords) into a fresh run folder under ``out_root`` (or
    into ``run_dir``, an empty folder made by the caller, e.g. a study).

    ``ci`` is the level of the summary's bootstrap intervals (0: none) and ``ci_method`` their method
    (bca | percentile); they are seeded with the run's seed and recorded in run.json (``ci``).

    ``execution`` says how the jobs run (default: one isolated worker process; see
    :mod:`regbench.harness.executors`). Everything is validated and every registrar's ``setup`` has run
    before the folder is made, so a bad flag leaves nothing behind; a registrar whose setup failed gets
    ``failed`` records (when every one failed, nothing runs and no folder is made).
    """
    spec = spec or RunSpec(**fields)
    intervals = ci_spec(ci, ci_method, seed=spec.seed)
    execution = execution or Execution()
    warm_up(execution, spec.methods, spec.variants)
    prepared = prepare(spec, concurrency=execution.concurrency, in_process=execution.in_process)
    with started(prepared, execution) as executor:
        run_dir = run_dir or create_run_dir(Path(out_root), spec.label or prepared.dataset.name)
        info = run_info(prepared, argv, executor, execution, intervals)
        return _execute_in(
            run_dir, prepared, info, executor, on_start=on_start, on_record=on_record, ci=intervals
        )


@contextmanager
def started(prepared: PreparedRun, execution: Execution) -> Iterator[Executor]:
    """The executor of ``execution``, started (setups run), closed (workers reaped) however the body ends.

    A registrar whose ``setup`` failed gets ``failed`` records and a warning; when every one failed,
    ConfigError (nothing could be measured, so no folder is made)."""
    executor = open_executor(prepared, execution)
    try:
        executor.start()
        check_setups(prepared)
        yield executor
    finally:
        executor.close()


def resume(
    run_dir: Path | str,
    *,
    argv: Sequence[str] | None = None,
    on_start: StartCallback | None = None,
    on_record: RecordCallback | None = None,
    execution: Execution | None = None,
    ci: float | None = None,
    ci_method: str | None = None,
) -> RunResult:
    """Continue an interrupted run: the same spec, only the jobs missing from its store.

    ``execution`` defaults to the run's own (saved in run.json), and so do the summary's intervals
    (``ci``, ``ci_method``); the folder is locked first, so a second resume of the same folder refuses
    at once.
    """
    run_dir = Path(run_dir)
    info = read_run_json(run_dir)
    for kind in ("sweep", "study"):
        if kind in info:
            raise ConfigError(
                f"{run_dir} is a {kind} folder",
                hint=f"continue it with `regbench {kind} … --resume {run_dir}`",
            )
    lock = RunLock(run_dir)
    try:
        info = read_run_json(run_dir)  # as the last writer left it
        execution = execution or Execution.from_dict(info.get("execution"))
        spec = RunSpec.from_dict(info["spec"])
        warm_up(execution, spec.methods, spec.variants)
        prepared = prepare(spec, concurrency=execution.concurrency, in_process=execution.in_process)
        check_resumable(run_dir, prepared, info, cells=True)
        intervals = saved_ci(info, ci, ci_method)
        with started(prepared, execution) as executor:
            info.setdefault("resumes", []).append({"argv": list(argv or sys.argv), "at": utc_now()})
            info["execution"] = execution.to_dict()
            info["ci"] = intervals.to_dict() if intervals else None
            return _execute_in(
                run_dir,
                prepared,
                info,
                executor,
                on_start=on_start,
                on_record=on_record,
                lock=lock,
                ci=intervals,
            )
    finally:
        lock.release()


def run_info(
    prepared: PreparedRun,
    argv: Sequence[str] | None,
    executor: Executor,
    execution: Execution,
    ci: CiSpec | None = None,
) -> dict[str, Any]:
    """run.json of a new run (its executor started: the cores its workers pinned are known); ``ci``: how
    its summary's intervals are computed (None: none)."""
    spec = prepared.spec
    return {
        "schema_version": SCHEMA_VERSION,
        "regbench_version": __version__,
        "argv": list(argv if argv is not None else sys.argv),
        "spec": spec.to_dict(),
        "registrars": prepared.registrar_params(),
        "dataset": prepared.dataset.describe(),
        "cells": [c.canonical() for c in prepared.cells],
        "success": prepared.criterion.describe(),
        "success_spec": prepared.criterion.name,
        "seed": spec.seed,
        "ci": ci.to_dict() if ci else None,
        "repeats": spec.repeats,
        "n_jobs": len(prepared.jobs),
        "threads": prepared.threads,
        "pinned_cores": executor.pinned_cores,
        "execution": execution.to_dict(),
        "device": spec.device,
        "devices": prepared.devices,
        "packages": package_versions(),
        "git": git_commit(),
        "machine": machine(),
        "started": utc_now(),
        "ended": None,
        "status": "running",
    }


def resume_command(run_dir: Path) -> str:
    return f"regbench run --resume {run_dir}"


def _execute_in(
    run_dir: Path,
    prepared: PreparedRun,
    info: dict[str, Any],
    executor: Executor,
    *,
    on_start: StartCallback | None,
    on_record: RecordCallback | None,
    lock: RunLock | None = None,
    ci: CiSpec | None = None,
) -> RunResult:
    def exports(session: RunSession) -> None:
        _finish(run_dir, session.store, prepared.criterion, ci)

    session = RunSession(run_dir, info, resume_command=resume_command(run_dir), exports=exports, lock=lock)
    with session:
        store = session.store
        log.info("run %s: %d jobs, %d already recorded", run_dir.name, len(prepared.jobs), len(store))
        done = store.keys()
        if on_start:
            on_start(prepared, sum(job.key not in done for job in prepared.jobs))
        outcome = executor.run(prepared, store, on_record=on_record, stop=session.stop)
        return RunResult(run_dir, outcome, *_finish(run_dir, store, prepared.criterion, ci))


def _finish(
    run_dir: Path, store: RecordStore, criterion: SuccessCriterion, ci: CiSpec | None
) -> tuple[pd.DataFrame, SuccessCriterion]:
    """Export records.csv and summary.{csv,md,tex} from the store (read once for both)."""
    records, metrics = store.records_frame(decode=False), store.metrics_frame()
    if records.empty:
        return pd.DataFrame(), criterion
    wide = wide_table(records, metrics)
    summary = summarize(wide, criterion, strict=False, ci=ci)
    _write_records_csv(run_dir / "records.csv", records, wide)
    for fmt, render in RENDERERS.items():
        (run_dir / f"summary.{fmt}").write_text(render(summary))
    return summary, criterion


def write_records_csv(path: Path, store: RecordStore) -> None:
    """One row per record: keys, status, times, every metric; dict columns as JSON, transforms as 16
    comma-separated numbers (row-major)."""
    records = store.records_frame(decode=False)
    _write_records_csv(path, records, wide_table(records, store.metrics_frame()))


def _write_records_csv(path: Path, records: pd.DataFrame, wide: pd.DataFrame) -> None:
    """records.csv from the undecoded records (``records_frame(decode=False)``) and their wide table.

    Vectorised: dict columns are the stored JSON text as it is (the store writes it with sorted keys;
    NULL as ``{}``), transforms are parsed in one go and printed with ``%.17g`` (one format call per
    transform; the printing is most of the export's time: ~1 µs a number).
    """
    wide = wide.copy()
    for name in JSON_COLUMNS:
        wide[name] = records[name].where(records[name].notna(), "{}")
    for name in MATRIX_COLUMNS:
        wide[name] = _matrix_text(records[name])
    wide.to_csv(path, index=False)


_MATRIX_FORMAT = ",".join(["%.17g"] * 16)


def _matrix_text(column: pd.Series) -> pd.Series:
    """Stored transforms (JSON, 16 numbers) as ``%.17g`` comma-separated text; None where NULL."""
    out = pd.Series(None, index=column.index, dtype=object)
    present = column.notna().to_numpy()
    if present.any():
        values = np.array(json.loads("[" + ",".join(column[present]) + "]"), dtype=np.float64)
        out[present] = [_MATRIX_FORMAT % tuple(row) for row in values.reshape(-1, 16).tolist()]
    return out


def report(
    run_dirs: Sequence[Path | str],
    *,
    success: str | None = None,
    fmt: str = "md",
    ci: float | None = None,
    ci_method: str | None = None,
) -> tuple[str, pd.DataFrame]:
    """Re-render the summary of one or more runs from their stores, never re-running anything.

    ``success`` re-derives success under another preset or rule string; by default each run's own
    criterion is used (runs compared side by side must agree on it, else pass ``success``).
    ``ci`` / ``ci_method``: the intervals' level (0: none) and method; by default the (first) run's
    recorded ones, else 0.95 and bca; seeded with its seed, so a report repeats the run's own summary.
    Returns the rendered table and the summary DataFrame.
    """
    if fmt not in RENDERERS:
        raise ConfigError(f"unknown format {fmt!r}", hint=f"one of {', '.join(RENDERERS)}")
    if not run_dirs:
        raise ConfigError("no run folders given", hint="e.g. regbench report results/latest")
    from regbench.harness.runfolder import distinct_runs

    # each run once (results/latest and its target are one run); a summary reads only these columns
    runs = [load_run(d, SUMMARY_INPUTS) for d in distinct_runs(run_dirs)]
    if success is None:
        unknown = [str(r.run_dir) for r in runs if not r.info]
        if unknown:
            raise ConfigError(
                f"{unknown[0]}: run.json is missing, so the success criterion the run was scored under "
                "is unknown",
                hint="pass --success PRESET or rules, e.g. --success synthetic",
            )
        own = {_run_success(r.info) for r in runs}
        if len(own) > 1:
            raise ConfigError(
                "the runs were scored under different success criteria",
                hint="pass --success to score them alike",
            )
        success = own.pop()
    criterion = parse_success(success)
    intervals = saved_ci(runs[0].info, ci, ci_method)
    if len(runs) == 1:
        wide = wide_table(runs[0].records, runs[0].metrics)
        summary = summarize(wide, criterion, ci=intervals) if not wide.empty else pd.DataFrame()
    else:
        summary = summarize(combine_runs(runs), criterion, by_run=True, ci=intervals)
    return RENDERERS[fmt](summary), summary


def _run_success(info: dict[str, Any]) -> str:
    """The success spec a run was scored under (its flag, else its dataset's default)."""
    return str(info.get("success_spec") or "synthetic")


def run_state(run_dir: Path | str) -> str | None:
    """One line saying how a run folder that is not complete stands (None when it is complete).

    Jobs planned vs recorded (a sweep plans as it goes: recorded and left out), and the command that
    continues it; a folder whose run.json still says ``running`` is either being written now (its lock
    is held) or was left by a process that ended without closing it (killed).
    """
    run_dir = Path(run_dir)
    info = read_run_json(run_dir)
    status = info.get("status", "complete")
    if status == "complete":
        return None
    with RecordStore(run_dir / "records.sqlite", readonly=True) as store:
        recorded = len(store)
    kind = "sweep" if "sweep" in info else "run"
    if kind == "sweep":
        counts = f"{recorded} jobs recorded so far (a sweep plans its rounds from them)"
        if status == "capped":
            counts = f"{recorded} jobs recorded, {info.get('left_out_jobs', '?')} planned jobs left out"
    else:
        counts = f"{recorded} of {info.get('n_jobs', '?')} planned jobs recorded"
    command = f"regbench {kind} --resume {run_dir}"
    if status == "capped":
        cap = info["sweep"].get("max_jobs")
        return f"capped: --max-jobs {cap} reached; {counts}; continue with: {command} --max-jobs N"
    if status == "running":
        pid = lock_holder(run_dir)
        if pid is not None:
            return f"running: being written by regbench process {pid or '?'} now; {counts}"
        status = "stopped (its process ended without closing it, e.g. killed)"
    elif status == "crashed" and isinstance(info.get("crash"), dict):  # its in-process watchdog's word
        crash = info["crash"]
        status += f" (its process died while running {crash.get('label')} on pair {crash.get('pair')})"
        command += f" {ISOLATE}"  # in a worker process, such a crash is that job's failed record
    elif status == "crashed":
        status += f" (the traceback is in {run_dir / 'run.log'})"
    return f"incomplete run, {status}: {counts}; continue with: {command}"
