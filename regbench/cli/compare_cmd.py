"""``regbench compare``: paired differences with intervals and tests, and the regression gate."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    import pandas as pd

    from regbench.harness.stats.compare import Comparison

HELP = """Compare registrars record by record: within one run, or the same registrars across runs.

Records are paired by (dataset, pair, cell, preprocess, repeat). Per statistic it reports the paired
difference (side − baseline) with a bootstrap interval that resamples pairs (repeats of a pair stay
together), McNemar's exact test on success, the Wilcoxon signed-rank test on errors, and the
Holm-adjusted p-value over all the table's tests; `significant` means p_holm < 1 − ci. Records without
a partner on the other side are counted and named on stderr.

--baseline names a registrar (every other registrar of the same run is compared with it) or, with
several runs, a run folder (each registrar of the other runs against the same registrar of that run;
the default is the first run). A run is named by its folder's name, with parent folders where two are
named alike (a/RUN, b/RUN); --baseline takes that name or the folder as given.
Statistics (--metric, repeatable or comma-separated): success,
METRIC_median, METRIC_mean (e.g. rre_deg_median, rte_m_mean, time_s_median); default: success and the
medians of the metrics the success criterion reads.

[bold]Regression gate[/bold]: `compare OLD_RUN NEW_RUN --gate RULES` prints one PASS/FAIL line per rule
and registrar and exits 1 when a rule fails. RULES = RULE[,RULE…], RULE = STAT>MARGIN where higher is
better (success) or STAT<MARGIN where lower is better (errors); MARGIN is the allowed change new − old,
signed, in the statistic's unit, or with % relative to the old value. A rule fails only when the whole
interval of the change lies beyond the margin: the new run is significantly worse by more than that.
The gate first checks both runs and FAILs, one line per reason, when either is incomplete (interrupted,
failed, crashed, capped, still running or killed; fewer records than planned) or when they measure other
jobs (dataset and its options, pairs, points, seed, perturbation cells, repeats, preprocessing,
normalisation, or a registrar of OLD_RUN missing from NEW_RUN). --allow-incomplete / --allow-mismatch
let it go on; the reasons are then printed as warnings.

[bold]Examples[/bold]

  regbench compare results/latest --baseline icp
  regbench compare RUN --baseline identity --metric success,rre_deg_median
  regbench compare OLD_RUN NEW_RUN --format csv > diff.csv
  regbench compare OLD NEW --gate "success>-0.02,rre_deg_median<+10%"
"""

_SHOWN = (
    "run",
    "registrar",
    "baseline",
    "statistic",
    "n_pairs",
    "value_baseline",
    "value",
    "diff",
    "test",
    "p",
    "p_holm",
    "significant",
)


def compare_command(
    runs: Annotated[list[Path], typer.Argument(help="Run folders.", show_default=False)],
    baseline: Annotated[
        str | None, typer.Option(help="Registrar label, or (several runs) run folder, to compare against.")
    ] = None,
    metric: Annotated[
        list[str] | None, typer.Option(help="Statistics to compare (success, METRIC_median, METRIC_mean).")
    ] = None,
    ci: Annotated[
        float, typer.Option(help="Confidence level of the intervals (and 1 − the test level).")
    ] = 0.95,
    seed: Annotated[int, typer.Option(help="Seed of the bootstrap resamples.")] = 0,
    resamples: Annotated[int, typer.Option(help="Bootstrap resamples.")] = 2000,
    interval: Annotated[str, typer.Option(help="Interval method: bca or percentile.")] = "bca",
    success: Annotated[
        str | None, typer.Option(help="Success preset or rules; default: the runs' own.")
    ] = None,
    gate: Annotated[
        str | None, typer.Option(help='Regression gate on OLD_RUN NEW_RUN, e.g. "success>-0.02".')
    ] = None,
    fmt: Annotated[str | None, typer.Option("--format", "-f", help="Print csv instead of a table.")] = None,
    allow_incomplete: Annotated[
        bool,
        typer.Option(
            "--allow-incomplete", help="Gate even when a run is incomplete (the reason is still printed)."
        ),
    ] = False,
    allow_mismatch: Annotated[
        bool,
        typer.Option(
            "--allow-mismatch",
            help="Gate even when the runs measure other jobs (the reasons are still printed).",
        ),
    ] = False,
) -> None:
    from regbench.cli.console import err, escape
    from regbench.errors import ConfigError
    from regbench.harness import api

    if fmt not in (None, "csv"):
        raise ConfigError(f"--format {fmt!r} is not one compare writes", hint="csv, or leave it out")
    verdict = api.compare(
        runs,
        gate=gate,
        baseline=baseline,
        stats=[s for item in metric or [] for s in item.split(",") if s.strip()],
        success=success,
        level=ci,
        n_resamples=resamples,
        seed=seed,
        method=interval,
        allow_incomplete=allow_incomplete,
        allow_mismatch=allow_mismatch,
    )
    for line in verdict.warnings:
        err.print(f"[yellow]warning:[/yellow] {escape(line)}", highlight=False)
    for line in verdict.refusals:
        typer.echo(f"FAIL {line}")
    if verdict.comparison is None:
        err.print("the gate's rules were not evaluated: a run above is no fair comparison", highlight=False)
        raise typer.Exit(1)
    result = verdict.comparison
    for unpaired in result.unpaired:
        err.print(f"[yellow]warning:[/yellow] {escape(unpaired.describe())}", highlight=False)
    for note in result.notes:
        err.print(f"[yellow]note:[/yellow] {escape(note)}", highlight=False)
    if verdict.gate is not None:
        for outcome in verdict.gate:
            typer.echo(outcome.line)
        if not verdict.passed:
            raise typer.Exit(1)
        return
    if fmt == "csv":
        typer.echo(result.table.to_csv(index=False), nl=False)
        return
    _print_table(result)


def _print_table(result: Comparison) -> None:
    from rich.table import Table

    from regbench.cli.console import out

    table = result.table
    level = f"{100 * result.level:g}%"
    view = Table(
        title=f"paired comparison ({level} intervals; success: {result.success})", title_justify="left"
    )
    cols = [c for c in _SHOWN if c in table.columns]
    for c in cols:
        view.add_column(f"diff [{level} CI]" if c == "diff" else c, justify="left" if c in _TEXT else "right")
    for _, row in table.iterrows():
        view.add_row(*(_cell(row, c) for c in cols))
    if not out.is_terminal:  # piped or captured: don't squeeze the table into 80 columns
        out.width = max(out.width, 160)
    out.print(view)


_TEXT = ("run", "registrar", "baseline", "statistic", "test")


def _cell(row: pd.Series, column: str) -> str:
    value = row[column]
    rate = row["statistic"] == "success"
    if column in ("value", "value_baseline"):
        return "–" if value != value else (f"{100 * value:.1f}%" if rate else f"{value:.4g}")
    if column == "diff":
        if value != value:
            return "–"
        fmt = (lambda v: f"{100 * v:+.1f} pp") if rate else (lambda v: f"{v:+.4g}")
        return f"{fmt(value)} [{fmt(row['diff_lo'])}, {fmt(row['diff_hi'])}]"
    if column in ("p", "p_holm"):
        return "–" if value != value else f"{value:.3g}"
    if column == "significant":
        return "yes" if value else "no"
    return str(value)
