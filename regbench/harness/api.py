"""The library functions behind the CLI commands: ``run``, ``resume`` and ``report``.

Each is callable from Python; the CLI only parses flags, calls one of these and prints.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from regbench import __version__
from regbench.errors import ConfigError, RegbenchError
from regbench.harness.provenance import git_commit, machine, package_versions
from regbench.harness.render import RENDERERS
from regbench.harness.runfolder import (
    STORE,
    attach_run_log,
    create_run_dir,
    detach_run_log,
    read_run_json,
    update_latest,
    utc_now,
    write_run_json,
)
from regbench.harness.runner import Job, Outcome, PreparedRun, execute, prepare, setup_registrars
from regbench.harness.runspec import RunSpec
from regbench.harness.store import SCHEMA_VERSION, RecordStore
from regbench.harness.summaries import combine_runs, load_run, summarize, wide_table
from regbench.success import SuccessCriterion, parse_success
from regbench.types import Record

log = logging.getLogger("regbench")

#: Called once before the first job with (prepared run, number of jobs to run) and after each record.
StartCallback = Callable[[PreparedRun, int], None]
RecordCallback = Callable[[Job, Record], None]


class RunInterrupted(RegbenchError):
    """Ctrl-C during a run: every finished job is in the store; ``resume`` continues it."""

    def __init__(self, run_dir: Path) -> None:
        super().__init__(
            f"interrupted: the records written so far are in {run_dir}",
            hint=f"continue with: regbench run --resume {run_dir}",
        )
        self.run_dir = run_dir


class UnexpectedError(Exception):
    """A bug: carries the run folder whose run.log holds the traceback."""

    def __init__(self, exc: BaseException, run_dir: Path) -> None:
        super().__init__(f"{type(exc).__name__}: {exc}")
        self.run_dir = run_dir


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
    **fields: Any,
) -> RunResult:
    """Run a spec (or RunSpec fields given as keywords) into a fresh run folder under ``out_root``.

    Everything is validated before the folder is made, so a bad flag leaves nothing behind.
    """
    spec = spec or RunSpec(**fields)
    prepared = prepare(spec)
    setup_times = setup_registrars(prepared)  # a setup failure leaves no run folder behind
    run_dir = create_run_dir(Path(out_root), spec.label or prepared.dataset.name)
    info = run_info(prepared, argv)
    return _execute_in(run_dir, prepared, info, setup_times, on_start=on_start, on_record=on_record)


def resume(
    run_dir: Path | str,
    *,
    argv: Sequence[str] | None = None,
    on_start: StartCallback | None = None,
    on_record: RecordCallback | None = None,
) -> RunResult:
    """Continue an interrupted run: the same spec, only the jobs missing from its store."""
    run_dir = Path(run_dir)
    info = read_run_json(run_dir)
    if not (run_dir / STORE).is_file():
        raise ConfigError(f"{run_dir}: {STORE} is missing, nothing to resume")
    if info.get("schema_version") != SCHEMA_VERSION:
        raise ConfigError(
            f"{run_dir}: schema version {info.get('schema_version')}, expected {SCHEMA_VERSION}"
        )
    prepared = prepare(RunSpec.from_dict(info["spec"]))
    _check_resumable(run_dir, prepared, info)
    setup_times = setup_registrars(prepared)
    info.setdefault("resumes", []).append({"argv": list(argv or sys.argv), "at": utc_now()})
    return _execute_in(run_dir, prepared, info, setup_times, on_start=on_start, on_record=on_record)


def _check_resumable(run_dir: Path, prepared: PreparedRun, info: dict[str, Any]) -> None:
    """Refuse to mix records made under different inputs, registrar params or perturbation cells."""
    changed = []
    if prepared.input_hash != info["dataset"]["input_hash"]:
        changed.append("the dataset's inputs (input hash)")
    if _as_json(prepared.registrar_params()) != _as_json(info.get("registrars")):
        changed.append("the registrars' parameters")
    if [c.canonical() for c in prepared.cells] != info.get("cells"):
        changed.append("the perturbation cells")
    if changed:
        raise ConfigError(
            f"{run_dir}: {' and '.join(changed)} changed since the run started, so resuming would mix "
            "records",
            hint="start a new run instead of resuming",
        )
    if info.get("regbench_version") != __version__:
        log.warning(
            "%s was started with regbench %s, resumed with %s",
            run_dir,
            info.get("regbench_version"),
            __version__,
        )


def _as_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def run_info(prepared: PreparedRun, argv: Sequence[str] | None) -> dict[str, Any]:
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
        "repeats": spec.repeats,
        "n_jobs": len(prepared.jobs),
        "threads": prepared.threads,
        "device": spec.device,
        "devices": prepared.devices,
        "packages": package_versions(),
        "git": git_commit(),
        "machine": machine(),
        "started": utc_now(),
        "ended": None,
        "status": "running",
    }


def _execute_in(
    run_dir: Path,
    prepared: PreparedRun,
    info: dict[str, Any],
    setup_times: dict[str, float],
    *,
    on_start: StartCallback | None,
    on_record: RecordCallback | None,
) -> RunResult:
    handler = attach_run_log(run_dir)
    info["status"] = "running"
    write_run_json(run_dir, info)
    store = RecordStore(run_dir / STORE)
    try:
        log.info("run %s: %d jobs, %d already recorded", run_dir.name, len(prepared.jobs), len(store))
        done = store.keys()
        todo = sum(job.key not in done for job in prepared.jobs)
        if on_start:
            on_start(prepared, todo)
        try:
            outcome = execute(prepared, store, setup_times=setup_times, on_record=on_record)
        except KeyboardInterrupt:
            log.warning("interrupted; %d records in the store", len(store))
            info["status"] = "interrupted"
            raise RunInterrupted(run_dir) from None
        info["status"] = "complete"
        return RunResult(run_dir, outcome, *_finish(run_dir, store, prepared.criterion))
    except RegbenchError:
        info["status"] = "failed"
        raise
    except Exception as exc:
        log.exception("unexpected error")
        info["status"] = "crashed"
        raise UnexpectedError(exc, run_dir) from exc
    finally:
        if info["status"] != "complete":
            try:  # exports of what was recorded; the store itself is already safe
                _finish(run_dir, store, prepared.criterion)
            except Exception:
                log.exception("could not export the records of %s", run_dir)
        info["ended"] = utc_now()
        info["n_records"] = len(store)
        write_run_json(run_dir, info)
        store.close()
        update_latest(run_dir)
        detach_run_log(handler)


def _finish(
    run_dir: Path, store: RecordStore, criterion: SuccessCriterion
) -> tuple[pd.DataFrame, SuccessCriterion]:
    """Export records.csv and summary.{csv,md,tex} from the store."""
    wide = wide_table(store.records_frame(), store.metrics_frame())
    if wide.empty:
        return pd.DataFrame(), criterion
    summary = summarize(wide, criterion, strict=False)
    write_records_csv(run_dir / "records.csv", store)
    for fmt, render in RENDERERS.items():
        (run_dir / f"summary.{fmt}").write_text(render(summary))
    return summary, criterion


def write_records_csv(path: Path, store: RecordStore) -> None:
    """One row per record: keys, status, times, every metric; dict columns as JSON, transforms as 16
    comma-separated numbers (row-major)."""
    records = store.records_frame()
    wide = wide_table(records, store.metrics_frame())
    for name in ("registrar_params", "perturbation", "stage_times", "diagnostics", "meta"):
        wide[name] = wide[name].map(lambda d: json.dumps(d, sort_keys=True, default=str))
    for name in ("T_init", "T_est", "T_gt"):
        wide[name] = records[name].map(
            lambda T: None if T is None else ",".join(f"{v:.17g}" for v in T.ravel())
        )
    wide.to_csv(path, index=False)


def report(
    run_dirs: Sequence[Path | str], *, success: str | None = None, fmt: str = "md"
) -> tuple[str, pd.DataFrame]:
    """Re-render the summary of one or more runs from their stores, never re-running anything.

    ``success`` re-derives success under another preset or rule string; by default each run's own
    criterion is used (runs compared side by side must agree on it, else pass ``success``).
    Returns the rendered table and the summary DataFrame.
    """
    if fmt not in RENDERERS:
        raise ConfigError(f"unknown format {fmt!r}", hint=f"one of {', '.join(RENDERERS)}")
    if not run_dirs:
        raise ConfigError("no run folders given", hint="e.g. regbench report results/latest")
    runs = [load_run(Path(d)) for d in run_dirs]
    if success is None:
        own = {_run_success(r.info) for r in runs}
        if len(own) > 1:
            raise ConfigError(
                "the runs were scored under different success criteria",
                hint="pass --success to score them alike",
            )
        success = own.pop()
    criterion = parse_success(success)
    if len(runs) == 1:
        wide = wide_table(runs[0].records, runs[0].metrics)
        summary = summarize(wide, criterion) if not wide.empty else pd.DataFrame()
    else:
        summary = summarize(combine_runs(runs), criterion, by_run=True)
    return RENDERERS[fmt](summary), summary


def _run_success(info: dict[str, Any]) -> str:
    """The success spec a run was scored under (its flag, else its dataset's default)."""
    return str(info.get("success_spec") or "synthetic")
