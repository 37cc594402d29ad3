"""A plain run folder's lifecycle: ``run`` into a fresh folder, ``resume`` an interrupted one.

Both validate everything and run every registrar's ``setup`` before the folder is made, open, reopen and
finish the folder through :mod:`regbench.harness.run.lifecycle` (the one lifecycle of runs, sweeps and
studies), tell a :class:`~regbench.harness.run.progress.ProgressObserver` what they run, and export
records.csv and the summaries at the end (:mod:`regbench.harness.report.exports`). Sweeps and studies reuse
``started`` and ``run_info``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from regbench import __version__
from regbench.harness.report.exports import export_run
from regbench.harness.run import lifecycle
from regbench.harness.run.execute import Outcome
from regbench.harness.run.executors import Execution, Executor, open_executor, warm_up
from regbench.harness.run.plan import PreparedRun, check_setups, prepare
from regbench.harness.run.progress import SILENT, ProgressObserver, run_header
from regbench.harness.run.provenance import git_commit, machine, package_versions
from regbench.harness.run.runfolder import RUN
from regbench.harness.run.session import RunLock, RunSession, check_resumable
from regbench.harness.run.store import SCHEMA_VERSION
from regbench.harness.spec.runspec import RunSpec
from regbench.harness.stats.intervals import CiSpec, ci_spec, saved_ci
from regbench.success import SuccessCriterion

log = logging.getLogger("regbench")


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
    progress: ProgressObserver = SILENT,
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

    ``argv`` is the command line run.json records (default ``sys.argv``); ``progress`` is told the jobs
    and each record. ``execution`` says how the jobs run (default: one isolated worker process; see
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
        run_dir = lifecycle.new_folder(out_root, spec.label or prepared.dataset.name, run_dir)
        info = lifecycle.stamp_new(run_info(prepared, executor, execution, intervals), argv)
        return _execute_in(run_dir, prepared, info, executor, progress=progress, ci=intervals)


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
    progress: ProgressObserver = SILENT,
    execution: Execution | None = None,
    ci: float | None = None,
    ci_method: str | None = None,
) -> RunResult:
    """Continue an interrupted run: the same spec, only the jobs missing from its store.

    ``execution`` defaults to the run's own (saved in run.json), and so do the summary's intervals
    (``ci``, ``ci_method``); the folder is locked first, so a second resume of the same folder refuses
    at once. ``argv`` and ``progress``: as :func:`run`.
    """
    with lifecycle.reopened(run_dir, RUN) as folder:
        info = folder.info
        execution = execution or Execution.from_dict(info.get("execution"))
        spec = RunSpec.from_dict(info["spec"])
        warm_up(execution, spec.methods, spec.variants)
        prepared = prepare(spec, concurrency=execution.concurrency, in_process=execution.in_process)
        check_resumable(folder.run_dir, prepared, info, cells=True)
        intervals = saved_ci(info, ci, ci_method)
        with started(prepared, execution) as executor:
            lifecycle.note_resume(info, argv)
            info["execution"] = execution.to_dict()
            info["ci"] = intervals.to_dict() if intervals else None
            return _execute_in(
                folder.run_dir, prepared, info, executor, progress=progress, lock=folder.lock, ci=intervals
            )


def run_info(
    prepared: PreparedRun,
    executor: Executor,
    execution: Execution,
    ci: CiSpec | None = None,
) -> dict[str, Any]:
    """run.json of a new run or sweep (its executor started: the cores its workers pinned are known);
    ``ci``: how its summary's intervals are computed (None: none). The command line, start time and status
    are :func:`regbench.harness.run.lifecycle.stamp_new`'s."""
    spec = prepared.spec
    return {
        "schema_version": SCHEMA_VERSION,
        "regbench_version": __version__,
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
    }


def _execute_in(
    run_dir: Path,
    prepared: PreparedRun,
    info: dict[str, Any],
    executor: Executor,
    *,
    progress: ProgressObserver,
    lock: RunLock | None = None,
    ci: CiSpec | None = None,
) -> RunResult:
    def exports(session: RunSession) -> None:
        export_run(run_dir, session.store, prepared.criterion, ci)

    with lifecycle.session(run_dir, info, exports=exports, lock=lock) as session:
        store = session.store
        log.info("run %s: %d jobs, %d already recorded", run_dir.name, len(prepared.jobs), len(store))
        # check_setups warned on the console before the folder existed; run.log keeps the reason too.
        for failure in prepared.setup_failures.values():
            log.info("%s; its jobs are recorded as failed", failure.message)
        done = store.keys()
        todo = sum(job.key not in done for job in prepared.jobs)
        progress.begin(todo, run_header(todo, len(prepared.jobs), prepared.threads))
        try:
            outcome = executor.run(prepared, store, on_record=progress.advance, stop=session.stop)
        finally:
            progress.end()
        return RunResult(run_dir, outcome, *export_run(run_dir, store, prepared.criterion, ci))
