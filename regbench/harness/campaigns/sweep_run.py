"""Running a breakdown sweep: rounds of jobs chosen from the records so far, into one run folder.

Each round asks :func:`regbench.harness.stats.sweep.plan` for the next magnitude of every (registrar, curve),
runs those cells over all pairs × repeats, and records them in the run's store; the sweep ends when every
curve is finished or ``max_jobs`` is reached (what was left out is reported). Because the plan is re-derived
from the store, ``resume_sweep`` continues an interrupted sweep, and resuming under another success criterion
adds exactly the jobs that criterion's bisection needs.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from regbench.errors import ConfigError
from regbench.harness.campaigns.runs import run_info, started
from regbench.harness.report.exports import write_records_csv
from regbench.harness.report.render import RENDERERS
from regbench.harness.run import lifecycle
from regbench.harness.run.executors import Execution, Executor, warm_up
from regbench.harness.run.plan import Job, PreparedRun, pipeline_ids, plan_jobs, prepare
from regbench.harness.run.progress import SILENT, ProgressObserver, round_header
from regbench.harness.run.runfolder import STORE, SWEEP
from regbench.harness.run.session import RunLock, RunSession, check_resumable
from regbench.harness.run.store import RecordStore
from regbench.harness.spec.runspec import RunSpec
from regbench.harness.stats.intervals import CiSpec, ci_spec, saved_ci
from regbench.harness.stats.summaries import summarize, wide_table
from regbench.harness.stats.sweep import (
    Curve,
    SweepResult,
    SweepSpec,
    all_failed,
    breakdown_rows,
    magnitude_of,
    plan,
    rates_by_cell,
    success_table,
)
from regbench.perturb import PerturbationSpec

log = logging.getLogger("regbench")


def _cell_id(curve: Curve, m: float) -> str:
    return PerturbationSpec.parse(curve.cell(m)).canonical()


def _proposals(store: RecordStore, prepared: PreparedRun, sweep: SweepSpec) -> list[tuple[str, str]]:
    """The (label, cell) pairs to run next, given the records so far.

    A cell recorded for only some of its pairs × repeats (a sweep killed mid-round) comes first, alone:
    its rate over fewer pairs is not the rate the plan asked for, so no plan is made from it. Otherwise
    each curve's next magnitudes, planned from complete cells only — the same plan an uninterrupted sweep
    makes at this point.
    """
    records = store.records_frame()
    per_cell = len(prepared.dataset.pair_ids()) * prepared.spec.repeats
    counts = records.groupby(["registrar_label", "cell"]).size() if len(records) else {}
    complete = {key for key, n in dict(counts).items() if n >= per_cell}
    partial = [key for key in dict(counts) if key not in complete and key[0] in prepared.registrars]
    if partial:
        return sorted(partial)
    wide = wide_table(records, store.metrics_frame())
    table = success_table(wide, prepared.criterion) if not wide.empty else wide
    rates = rates_by_cell(table) if not wide.empty else {}
    wanted = []
    for label in prepared.registrars:
        for curve in sweep.curves():
            known, cells = {}, []
            for (lab, cell), rate in rates.items():
                m = magnitude_of(curve, cell) if lab == label and (lab, cell) in complete else None
                if m is not None:
                    known[m] = rate
                    cells.append(cell)
            if cells and all_failed(table, label, cells):  # it measured nothing: more would neither
                continue
            state = plan(
                sweep.grid(curve), known, adaptive=sweep.adaptive(curve), bisections=sweep.bisections
            )
            wanted += [(label, _cell_id(curve, m)) for m in state.proposals]
    return wanted


def _jobs(prepared: PreparedRun, wanted: Sequence[tuple[str, str]]) -> list[Job]:
    """The jobs of the (label, cell) pairs ``wanted``, each cell's together, planned by the runs' planner
    (so they carry the sweep's preprocessing pipeline like a run's jobs do)."""
    ds, pipelines = prepared.dataset, pipeline_ids(prepared)
    return [
        job
        for label, cell in wanted
        for job in plan_jobs(ds.name, ds.pair_ids(), [label], [cell], prepared.spec.repeats, pipelines)
    ]


def _one_pipeline(prepared: PreparedRun) -> None:
    """A sweep's success rates are per (registrar, magnitude): one preprocessing pipeline per sweep."""
    if len(prepared.pipelines) > 1:
        raise ConfigError(
            f"a sweep runs one preprocessing pipeline, got {len(prepared.pipelines)}: "
            + ", ".join(p or "none" for p in pipeline_ids(prepared)),
            hint="run one sweep per pipeline (--label tells them apart)",
        )


def run_sweep(
    spec: RunSpec,
    sweep: SweepSpec,
    *,
    out_root: Path | str = "results",
    argv: Sequence[str] | None = None,
    progress: ProgressObserver = SILENT,
    run_dir: Path | None = None,
    execution: Execution | None = None,
    ci: float = 0.95,
    ci_method: str = "bca",
) -> SweepResult:
    """Run a new sweep into a fresh folder under ``out_root`` (or into ``run_dir``, an empty folder made
    by the caller); everything is validated (and the workers started) before the run folder is made.
    One pool of workers (``execution``) runs every round. ``ci`` (0: none) and ``ci_method``: the
    intervals of the breakdown values and the summary, seeded with the run's seed. ``argv`` is the command
    line run.json records (default ``sys.argv``); ``progress`` is told each round's jobs and records."""
    spec = replace(spec, perturb=[""])
    intervals = ci_spec(ci, ci_method, seed=spec.seed)
    execution = execution or Execution()
    warm_up(execution, spec.methods, spec.variants)
    sweep.curves()  # validates axes / vary
    if spec.points is None and sweep.point_counts:
        spec = replace(spec, points=max(sweep.point_counts))
    prepared = prepare(spec, concurrency=execution.concurrency, in_process=execution.in_process)
    _one_pipeline(prepared)
    for curve in sweep.curves():
        sweep.grid(curve)
    per_cell = len(prepared.dataset.pair_ids()) * spec.repeats
    if sweep.max_jobs is not None and sweep.max_jobs < per_cell:
        raise ConfigError(
            f"--max-jobs {sweep.max_jobs} is fewer than the {per_cell} jobs of one magnitude "
            f"({per_cell // spec.repeats} pairs × {spec.repeats} repeats): the sweep would run nothing",
            hint=f"--max-jobs {per_cell} or more",
        )
    with started(prepared, execution) as executor:
        run_dir = lifecycle.new_folder(out_root, spec.label or f"sweep-{prepared.dataset.name}", run_dir)
        info = lifecycle.stamp_new(run_info(prepared, executor, execution, intervals), argv)
        info["sweep"] = asdict(sweep)
        return _loop(run_dir, prepared, sweep, info, executor, progress, ci=intervals)


def resume_sweep(
    run_dir: Path | str,
    *,
    success: str | None = None,
    max_jobs: int | None = None,
    argv: Sequence[str] | None = None,
    progress: ProgressObserver = SILENT,
    execution: Execution | None = None,
    ci: float | None = None,
    ci_method: str | None = None,
) -> SweepResult:
    """Continue a sweep from its store: first the rest of any partly recorded cell, then new rounds.

    ``success`` re-plans under another criterion (adding jobs); ``max_jobs`` replaces the saved cap (e.g.
    raises it to continue a ``capped`` sweep); ``execution`` and the intervals (``ci``, ``ci_method``)
    default to the sweep's own. The folder is locked before it is read. ``argv``, ``progress``: as
    :func:`run_sweep`.
    """
    with lifecycle.reopened(run_dir, SWEEP) as folder:
        run_dir, info = folder.run_dir, folder.info
        spec = RunSpec.from_dict({**info["spec"], **({"success": success} if success else {})})
        if max_jobs is not None:
            info["sweep"]["max_jobs"] = max_jobs
        sweep = SweepSpec(**info["sweep"])
        execution = execution or Execution.from_dict(info.get("execution"))
        warm_up(execution, spec.methods, spec.variants)
        prepared = prepare(
            replace(spec, perturb=[""]), concurrency=execution.concurrency, in_process=execution.in_process
        )
        _one_pipeline(prepared)
        check_resumable(run_dir, prepared, info, cells=False)
        _check_room(run_dir, prepared, sweep, given=max_jobs is not None)
        intervals = saved_ci(info, ci, ci_method)
        with started(prepared, execution) as executor:
            info["spec"] = spec.to_dict()
            info["ci"] = intervals.to_dict() if intervals else None
            info["success"], info["success_spec"] = prepared.criterion.describe(), prepared.criterion.name
            info["execution"] = execution.to_dict()
            lifecycle.note_resume(info, argv)
            return _loop(run_dir, prepared, sweep, info, executor, progress, lock=folder.lock, ci=intervals)


def _first_cell(jobs: Sequence[Job]) -> int:
    """How many of ``jobs`` the first (label, cell) holds: the least a round can run (whole cells, as
    :func:`_loop` keeps them)."""
    if not jobs:
        return 0
    first = (jobs[0].label, jobs[0].cell)
    return sum(1 for _ in itertools.takewhile(lambda j: (j.label, j.cell) == first, jobs))


def _check_room(run_dir: Path, prepared: PreparedRun, sweep: SweepSpec, *, given: bool) -> None:
    """Refuse a resume whose cap leaves no room for the next round's first cell (it would run nothing
    and exit as if it had continued), saying how many jobs are recorded and what the next round needs."""
    if sweep.max_jobs is None:
        return
    with RecordStore(run_dir / STORE, readonly=True) as store:
        done = store.keys()
        jobs = [job for job in _jobs(prepared, _proposals(store, prepared, sweep)) if job.key not in done]
    if not jobs:
        return
    need = _first_cell(jobs)
    if sweep.max_jobs - len(done) >= need:
        return
    cap = f"--max-jobs {sweep.max_jobs}" + ("" if given else " (saved with the sweep)")
    raise ConfigError(
        f"{run_dir}: {cap} leaves no room: {len(done)} jobs are recorded and the next magnitude needs "
        f"{need} more, so the resume would run nothing",
        hint=f"continue with a larger cap, e.g. --max-jobs {len(done) + len(jobs)} for the next round",
    )


def _loop(
    run_dir: Path,
    prepared: PreparedRun,
    sweep: SweepSpec,
    info: dict[str, Any],
    executor: Executor,
    progress: ProgressObserver,
    *,
    lock: RunLock | None = None,
    ci: CiSpec | None = None,
) -> SweepResult:
    cells: dict[str, PerturbationSpec] = {}
    left_out = 0

    def exports(session: RunSession) -> None:
        _outputs(run_dir, session.store, prepared, sweep, left_out, ci)

    def on_close(session: RunSession) -> None:
        records = session.store.records_frame()
        info["cells"] = sorted(set(records["cell"])) if len(records) else []
        info["left_out_jobs"] = left_out

    with lifecycle.session(run_dir, info, exports=exports, on_close=on_close, lock=lock) as session:
        store = session.store
        for round_no in range(1, 10_000):
            session.check_stop()
            wanted = _proposals(store, prepared, sweep)
            done = store.keys()
            jobs = [job for job in _jobs(prepared, wanted) if job.key not in done]
            if not jobs:
                if wanted:  # e.g. cells whose every pair was skipped: no rate, and nothing left to run
                    log.warning("sweep: no success rate for %s; their curves stay unfinished", wanted)
                break
            if sweep.max_jobs is not None:
                room = sweep.max_jobs - len(store)
                if room < len(jobs):
                    # Whole cells only: a partly run cell would give a rate over fewer pairs.
                    keep: list[Job] = []
                    for _, group in itertools.groupby(jobs, key=lambda j: (j.label, j.cell)):
                        part = list(group)
                        if len(keep) + len(part) > max(0, room):
                            break
                        keep += part
                    left_out = len(jobs) - len(keep)
                    jobs = keep
                    if not jobs:
                        break
            for _, cell in wanted:
                cells.setdefault(cell, PerturbationSpec.parse(cell))
            step = replace(prepared, cells=list(cells.values()), jobs=jobs)
            progress.begin(len(jobs), round_header(round_no, len(jobs)))
            try:
                executor.run(step, store, on_record=progress.advance, stop=session.stop)
            finally:
                progress.end()
            if left_out:
                break
        if left_out:
            log.warning(
                "--max-jobs %d reached: %d planned jobs were left out; the breakdown values of "
                "unfinished curves are blank (resume with a larger --max-jobs)",
                sweep.max_jobs,
                left_out,
            )
        session.status = "complete" if not left_out else "capped"
        return _outputs(run_dir, store, prepared, sweep, left_out, ci)


def _outputs(
    run_dir: Path,
    store: RecordStore,
    prepared: PreparedRun,
    sweep: SweepSpec,
    left_out: int,
    ci: CiSpec | None,
) -> SweepResult:
    """breakdown.csv, curves.csv, the ordinary summaries and the plots."""
    from regbench.harness.report.plots import plot_point_counts, plot_success_curves

    wide = wide_table(store.records_frame(), store.metrics_frame())
    table = success_table(wide, prepared.criterion)
    breakdown, curves = breakdown_rows(
        table, list(prepared.registrars), sweep.curves(), sweep.grid, sweep.adaptive, sweep.bisections, ci
    )
    breakdown.to_csv(run_dir / "breakdown.csv", index=False, float_format="%.10g")
    curves.to_csv(run_dir / "curves.csv", index=False, float_format="%.10g")
    summary = summarize(wide, prepared.criterion, strict=False, ci=ci)
    for fmt, render in RENDERERS.items():
        (run_dir / f"summary.{fmt}").write_text(render(summary))
    write_records_csv(run_dir / "records.csv", store)
    plots = run_dir / "plots"
    if not curves.empty:
        plot_success_curves(curves, plots, title=prepared.criterion.describe())
    if "points" in sweep.vary:
        plot_point_counts(wide, plots)
    return SweepResult(run_dir, breakdown, curves, left_out)
