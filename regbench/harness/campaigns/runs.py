"""A plain run folder's lifecycle: ``run`` into a fresh folder, ``resume`` an interrupted one.

Both validate everything and run every registrar's ``setup`` before the folder is made, go through the one
:class:`regbench.harness.run.session.RunSession`, and export records.csv and the summaries at the end
(:mod:`regbench.harness.report.exports`). Sweeps and studies reuse ``started`` and ``run_info``.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from regbench import __version__
from regbench.errors import ConfigError
from regbench.harness.report.exports import export_run
from regbench.harness.run.execute import Outcome
from regbench.harness.run.executors import Execution, Executor, open_executor, warm_up
from regbench.harness.run.plan import Job, PreparedRun, check_setups, prepare
from regbench.harness.run.provenance import git_commit, machine, package_versions
from regbench.harness.run.runfolder import create_run_dir, read_run_json, utc_now
from regbench.harness.run.session import RunLock, RunSession, check_resumable
from regbench.harness.run.store import SCHEMA_VERSION
from regbench.harness.spec.runspec import RunSpec
from regbench.harness.stats.intervals import CiSpec, ci_spec, saved_ci
from regbench.success import SuccessCriterion
from regbench.types import Record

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
    :mod:`regbench.harness.run.executors`). Everything is validated and every registrar's ``setup`` has run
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
        export_run(run_dir, session.store, prepared.criterion, ci)

    session = RunSession(run_dir, info, resume_command=resume_command(run_dir), exports=exports, lock=lock)
    with session:
        store = session.store
        log.info("run %s: %d jobs, %d already recorded", run_dir.name, len(prepared.jobs), len(store))
        # check_setups warned on the console before the folder existed; run.log keeps the reason too.
        for failure in prepared.setup_failures.values():
            log.info("%s; its jobs are recorded as failed", failure.message)
        done = store.keys()
        if on_start:
            on_start(prepared, sum(job.key not in done for job in prepared.jobs))
        outcome = executor.run(prepared, store, on_record=on_record, stop=session.stop)
        return RunResult(run_dir, outcome, *export_run(run_dir, store, prepared.criterion, ci))
