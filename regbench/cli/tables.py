"""Rich tables for the console: a compact view of a summary (the files hold every column)."""

from __future__ import annotations

import pandas as pd
from rich.table import Table

from regbench.harness.render import format_value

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
    errors) follow ``success``."""
    extra = [c for c in summary.attrs.get("criterion_columns", ()) if c in summary.columns]
    shown = [c for c in CONSOLE_COLUMNS if c not in extra]
    at = shown.index("success") + 1
    cols = [c for c in (*shown[:at], *extra, *shown[at:]) if c in summary.columns]
    table = Table(title=title, title_justify="left")
    for c in cols:
        table.add_column(
            c, justify="left" if c in ("run", "registrar", "dataset", "cell", "preprocess") else "right"
        )
    for row in summary[cols].itertuples(index=False):
        table.add_row(*(format_value(v, c) for c, v in zip(cols, row, strict=True)))
    return table


def print_summary(summary: pd.DataFrame, *, title: str | None = None) -> None:
    """Print the summary to stdout (or say there is nothing to summarise)."""
    from regbench.cli.console import err, out

    if summary.empty:
        err.print("no records to summarise")
        return
    if not out.is_terminal:  # piped or captured: don't squeeze the table into 80 columns
        out.width = max(out.width, 160)
    out.print(summary_table(summary, title=title))


BREAKDOWN_COLUMNS = (
    "registrar",
    "axis",
    "breakdown",
    "unit",
    "finished",
    "monotone",
    "first_failure_median",
    "first_failure_iqr",
    "n_magnitudes",
)


def breakdown_text(breakdown: pd.DataFrame) -> str:
    """The breakdown table of a sweep as plain text (one row per registrar and curve)."""
    if breakdown.empty:
        return "no breakdown rows (the sweep has no records yet)\n"
    shown = breakdown[list(BREAKDOWN_COLUMNS)]
    return shown.to_string(index=False, float_format=lambda v: f"{v:.4g}") + "\n"
