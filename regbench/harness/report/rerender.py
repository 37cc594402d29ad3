"""``regbench report``: one or more finished runs re-rendered from their stores, never re-run.

:func:`report` is the summary table; :func:`report_runs` is all of ``regbench report`` — the table, how
each unfinished run stands, a sweep folder's breakdown re-derived, and the ``--out`` files — so the CLI
only prints what it returns.
"""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from regbench.errors import ConfigError
from regbench.harness.report.render import RENDERERS
from regbench.harness.run.runfolder import distinct_runs, read_run_json, resume_command
from regbench.harness.stats.intervals import saved_ci
from regbench.harness.stats.summaries import SUMMARY_INPUTS, combine_runs, load_run, summarize, wide_table
from regbench.success import parse_success

if TYPE_CHECKING:
    from regbench.harness.stats.sweep import SweepResult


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


@dataclass
class Report:
    """What ``regbench report`` shows of its run folders.

    ``text`` is the summary in the asked format, ``summary`` its frame, ``runs`` the folders given, each
    once. ``states`` has one line for each run that is not complete, with its resume command
    (:func:`regbench.harness.run.state.run_state`). ``sweep`` is the breakdown of a single sweep folder,
    re-derived under the criterion; ``unfinished`` is a line about its curves that need magnitudes
    never run (None when there are none). ``written`` lists the files written under ``out``.
    """

    text: str
    summary: pd.DataFrame
    runs: list[Path]
    states: list[str] = field(default_factory=list)
    sweep: SweepResult | None = None
    unfinished: str | None = None
    written: list[Path] = field(default_factory=list)


def report_runs(
    run_dirs: Sequence[Path | str],
    *,
    success: str | None = None,
    fmt: str = "md",
    ci: float | None = None,
    ci_method: str | None = None,
    out: Path | str | None = None,
) -> Report:
    """All of ``regbench report`` on ``run_dirs`` (:class:`Report`); ``success``, ``fmt``, ``ci`` and
    ``ci_method`` as :func:`report`. With ``out`` (a folder the caller checked), writes summary.{csv,md,tex}
    there and, for one sweep folder, breakdown.csv, curves.csv and plots/. An OSError from writing there
    propagates for the caller to name ``out``. Nothing is written into the run folders."""
    from regbench.harness.report.sweep_report import is_sweep_folder, rescore_sweep
    from regbench.harness.run.state import run_state
    from regbench.harness.stats.sweep import NO_BREAKDOWN

    runs = [Path(d) for d in distinct_runs(run_dirs)]  # warns of a folder given twice, once
    text, summary = report(runs, success=success, fmt=fmt, ci=ci, ci_method=ci_method)
    result = Report(text, summary, runs)
    for run in runs:
        state = run_state(run) if (run / "run.json").is_file() else None
        if state:
            result.states.append(state)
    if out is not None:
        out = Path(out)
        for name, render in RENDERERS.items():
            (out / f"summary.{name}").write_text(render(summary))
            result.written.append(out / f"summary.{name}")
    if len(runs) == 1 and is_sweep_folder(runs[0]):
        sweep = rescore_sweep(runs[0], success=success, out=out, ci=ci, ci_method=ci_method)
        result.sweep = sweep
        breakdown = sweep.breakdown
        if not breakdown.empty:  # a curve whose every job failed has nothing more to run
            failed = breakdown["note"].fillna("").str.startswith(NO_BREAKDOWN)
            unfinished = int((~breakdown["finished"] & ~failed).sum())
            if unfinished:
                command = resume_command(runs[0], read_run_json(runs[0]))
                command += f" --success {shlex.quote(success)}" if success else ""
                result.unfinished = (
                    f"{unfinished} curve(s) unfinished under this criterion; `{command}` runs the "
                    "magnitudes they need"
                )
    return result
