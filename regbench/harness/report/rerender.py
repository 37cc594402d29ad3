"""``regbench report``'s summary: one or more finished runs re-rendered from their stores, never re-run."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from regbench.errors import ConfigError
from regbench.harness.report.render import RENDERERS
from regbench.harness.stats.intervals import saved_ci
from regbench.harness.stats.summaries import SUMMARY_INPUTS, combine_runs, load_run, summarize, wide_table
from regbench.success import parse_success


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
    from regbench.harness.run.runfolder import distinct_runs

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
