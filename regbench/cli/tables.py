"""Rich tables for the console: a compact view of a summary (the files hold every column)."""

from __future__ import annotations

import pandas as pd
from rich.table import Table
from rich.text import Text

from regbench.harness.report.render import format_bounds, format_value, interval_columns

#: Summary columns shown on the console, when present.
CONSOLE_COLUMNS = (
    "run",
    "registrar",
    "dataset",
    "cell",
    "preprocess",
    "n",
    "n_ok",
    "success",
    "n_source_median",
    "n_target_median",
    "rre_deg_median",
    "rte_m_median",
    "rte_norm_median",
    "chamfer_m_median",
    "time_s_median",
)


def summary_table(summary: pd.DataFrame, *, title: str | None = None) -> Table:
    """The console table of a summary DataFrame; a criterion's own columns (``urr``'s accuracies and
    errors) follow ``success``; a value with an interval has it on a second line, ``[70.8, 91.7]``."""
    extra = [c for c in summary.attrs.get("criterion_columns", ()) if c in summary.columns]
    shown = [c for c in CONSOLE_COLUMNS if c not in extra]
    at = shown.index("success") + 1
    cols = [c for c in (*shown[:at], *extra, *shown[at:]) if c in summary.columns]
    table = Table(title=title, title_justify="left")
    for c in cols:
        table.add_column(
            c, justify="left" if c in ("run", "registrar", "dataset", "cell", "preprocess") else "right"
        )
    folded = set(interval_columns(summary))
    for _, row in summary.iterrows():
        table.add_row(*(_cell(row, c, folded) for c in cols))
    if folded and summary.attrs.get("ci"):
        table.caption = Text(f"[lo, hi] under each value: {summary.attrs['ci']}")
        table.caption_justify = "left"
    return table


def _cell(row: pd.Series, column: str, folded: set[str]) -> Text:
    """The value, and under it its interval (dim, 2 significant digits) where it has one."""
    text = Text(format_value(row[column], column))
    folds = column in folded
    bounds = format_bounds(row[f"{column}_lo"], row[f"{column}_hi"], column, digits=2) if folds else ""
    if bounds:
        text.append("\n" + bounds, style="dim")
    return text


def print_summary(summary: pd.DataFrame, *, title: str | None = None) -> None:
    """Print the summary to stdout (or say there is nothing to summarise)."""
    from regbench.cli.console import err, out

    if summary.empty:
        err.print("no records to summarise")
        return
    if not out.is_terminal:  # piped or captured: don't squeeze the table into 80 columns
        out.width = max(out.width, 200 if interval_columns(summary) else 160)
    out.print(summary_table(summary, title=title))


BREAKDOWN_COLUMNS = (
    "registrar",
    "axis",
    "breakdown",
    "breakdown_ci",
    "unit",
    "finished",
    "monotone",
    "first_failure_median",
    "first_failure_iqr",
    "n_magnitudes",
    "note",  # shown only when a row has one (failed jobs)
)


def breakdown_text(breakdown: pd.DataFrame) -> str:
    """The breakdown table of a sweep as plain text (one row per registrar and curve)."""
    if breakdown.empty:
        return "no breakdown rows (the sweep has no records yet)\n"
    shown = breakdown.copy()
    if "breakdown_lo" in shown.columns:  # the interval as one compact column, [lo, hi]
        shown["breakdown_ci"] = [
            format_bounds(lo, hi, "breakdown") or "–"
            for lo, hi in zip(shown["breakdown_lo"], shown["breakdown_hi"], strict=True)
        ]
    if "note" in shown.columns and not shown["note"].fillna("").astype(bool).any():
        shown = shown.drop(columns="note")
    shown = shown[[c for c in BREAKDOWN_COLUMNS if c in shown.columns]]
    return shown.to_string(index=False, float_format=lambda v: f"{v:.4g}") + "\n"


def warn_no_breakdown(breakdown: pd.DataFrame) -> None:
    """A warning line on stderr per curve whose every job failed (its row has no breakdown value)."""
    from regbench.cli.console import err, escape
    from regbench.harness.stats.sweep import NO_BREAKDOWN

    if breakdown.empty or "note" not in breakdown.columns:
        return
    for _, row in breakdown[breakdown["note"].fillna("").str.startswith(NO_BREAKDOWN)].iterrows():
        err.print(
            f"[yellow]warning:[/yellow] {escape(f'{row.registrar} {row.axis}: {row.note}')}", highlight=False
        )
