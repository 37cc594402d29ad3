"""A sweep folder re-scored from its store alone: breakdown values and curves under any criterion."""

from __future__ import annotations

from pathlib import Path

from regbench.errors import ConfigError
from regbench.harness.run.runfolder import read_run_json
from regbench.harness.stats.intervals import saved_ci
from regbench.harness.stats.summaries import wide_table
from regbench.harness.stats.sweep import SweepResult, SweepSpec, breakdown_rows, success_table


def is_sweep_folder(run_dir: Path | str) -> bool:
    """True for a folder written by ``regbench sweep`` (its run.json has the sweep settings)."""
    path = Path(run_dir) / "run.json"
    return path.is_file() and "sweep" in read_run_json(Path(run_dir))


def rescore_sweep(
    run_dir: Path | str,
    *,
    success: str | None = None,
    out: Path | str | None = None,
    ci: float | None = None,
    ci_method: str | None = None,
) -> SweepResult:
    """Breakdown values and curves of a sweep folder under ``success`` (default: its own criterion), from
    its store alone: nothing runs and the folder is not changed.

    Under another criterion a curve's 50% crossing may lie between magnitudes that were never run; such a
    curve is reported unfinished (blank breakdown) — ``regbench sweep --resume RUN_DIR --success …`` runs
    what it needs. With ``out``, writes breakdown.csv, curves.csv and plots/ there. The breakdown
    intervals follow ``ci`` / ``ci_method``, by default the sweep's own.
    """
    from regbench.harness.report.plots import plot_point_counts, plot_success_curves
    from regbench.harness.stats.summaries import load_run
    from regbench.success import parse_success

    run = load_run(Path(run_dir))
    if "sweep" not in run.info:
        raise ConfigError(f"{run_dir} is not a sweep folder", hint="report runs with `regbench report`")
    sweep = SweepSpec(**run.info["sweep"])
    criterion = parse_success(success or str(run.info.get("success_spec") or "synthetic"))
    wide = wide_table(run.records, run.metrics)
    labels = list(run.info.get("registrars") or dict.fromkeys(run.records["registrar_label"]))
    table = success_table(wide, criterion) if not wide.empty else wide
    intervals = saved_ci(run.info, ci, ci_method)
    breakdown, curves = breakdown_rows(
        table, labels, sweep.curves(), sweep.grid, sweep.adaptive, sweep.bisections, intervals
    )
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        breakdown.to_csv(out / "breakdown.csv", index=False, float_format="%.10g")
        curves.to_csv(out / "curves.csv", index=False, float_format="%.10g")
        if not curves.empty:
            plot_success_curves(curves, out / "plots", title=criterion.describe())
        if "points" in sweep.vary:
            plot_point_counts(wide, out / "plots")
    return SweepResult(Path(run_dir), breakdown, curves, 0)
