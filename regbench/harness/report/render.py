r"""Render summary tables as CSV (full precision, for papers' own plotting), Markdown and LaTeX.

Markdown and LaTeX mark the best value of each metric column in bold (lowest error, highest success);
LaTeX uses booktabs rules. A column ``c`` with interval bounds ``c_lo`` / ``c_hi`` keeps them as columns
in CSV; Markdown, LaTeX and the console fold them into ``c``'s cell, ``83.3% [70.8, 91.7]`` (LaTeX sets
the bounds in ``\scriptsize``), and name the interval method under the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from regbench.harness.stats.summaries import column_direction

_KEY_COLUMNS = ("run", "registrar", "dataset", "cell", "preprocess", "n", "n_ok")


def to_csv(summary: pd.DataFrame) -> str:
    """Full-precision CSV."""
    return summary.to_csv(index=False, float_format="%.10g")


def format_value(value: Any, column: str) -> str:
    """One summary cell as text, alike in every table (console, Markdown, LaTeX): a dash for a missing
    value, ``success`` and ``acc_*`` accuracies (fractions) as percentages, floats to 4 significant
    digits."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if column == "success" or column.startswith("acc_"):
        return f"{100 * value:.1f}%"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def interval_columns(summary: pd.DataFrame) -> list[str]:
    """The columns ``c`` that have both ``c_lo`` and ``c_hi``."""
    names = set(summary.columns)
    return [c for c in summary.columns if f"{c}_lo" in names and f"{c}_hi" in names]


def shown_columns(summary: pd.DataFrame) -> list[str]:
    """The columns of a folded table: all but the bounds of :func:`interval_columns`."""
    bounds = {f"{c}_{end}" for c in interval_columns(summary) for end in ("lo", "hi")}
    return [c for c in summary.columns if c not in bounds]


def format_bounds(lo: Any, hi: Any, column: str, digits: int = 3) -> str:
    """An interval as compact text, ``[70.8, 91.7]`` (fractions in percent, without the sign) or
    ``[0.0318, 1200]`` (``digits`` significant digits, no exponent); empty when a bound is missing."""
    if any(v is None or (isinstance(v, float) and math.isnan(v)) for v in (lo, hi)):
        return ""
    if column == "success" or column.startswith("acc_"):
        return f"[{100 * lo:.1f}, {100 * hi:.1f}]"
    return f"[{_short(lo, digits)}, {_short(hi, digits)}]"


def _short(value: float, digits: int) -> str:
    """``digits`` significant digits, positional (``1000``, ``0.000324``), exponent only far from 1."""
    if not math.isfinite(value) or value == 0 or 1e-5 <= abs(value) < 1e7:
        return np.format_float_positional(value, precision=digits, fractional=False, trim="-")
    return f"{value:.{digits}g}"


def _best_rows(summary: pd.DataFrame) -> dict[str, set[int]]:
    """Column → row positions holding its best value (only when there is more than one row)."""
    best: dict[str, set[int]] = {}
    if len(summary) < 2:
        return best
    for col in summary.columns:
        direction = column_direction(col)
        if direction is None or col in _KEY_COLUMNS:
            continue
        values = pd.to_numeric(summary[col], errors="coerce")
        if values.notna().sum() < 2:
            continue
        if values.nunique() < 2:  # a tie across every row marks nothing
            continue
        target = values.min() if direction == "lower" else values.max()
        best[col] = {i for i, v in enumerate(values) if v == target}
    return best


def _cells(summary: pd.DataFrame) -> list[list[str]]:
    """Each row's values of :func:`shown_columns` as text (bounds apart: :func:`_bounds`)."""
    cols = shown_columns(summary)
    return [
        [format_value(v, c) for c, v in zip(cols, row, strict=True)]
        for row in summary[cols].itertuples(index=False)
    ]


def _bounds(summary: pd.DataFrame) -> list[list[str]]:
    """Each row's interval text per column of :func:`shown_columns` (empty where it has none)."""
    folded = set(interval_columns(summary))
    return [
        [
            format_bounds(row[f"{c}_lo"], row[f"{c}_hi"], c) if c in folded else ""
            for c in shown_columns(summary)
        ]
        for _, row in summary.iterrows()
    ]


def interval_note(summary: pd.DataFrame) -> str | None:
    """``Intervals: 95% BCa bootstrap over pairs (…).`` when the table has intervals."""
    described = summary.attrs.get("ci")
    if not described or not interval_columns(summary):
        return None
    return f"Intervals: {described}, as [lo, hi] after each value."


@dataclass
class Grid:
    """A table as text, the one shape every Markdown and LaTeX table of regbench is written from.

    ``header`` names the columns and ``align`` holds ``l`` or ``r`` for each. ``rows`` holds each row's
    cell texts, and ``bounds`` the interval text after each cell (``""``: none). ``bold`` holds, for each
    row, the positions of the cells set in bold (a column's best value).
    """

    header: list[str]
    align: str
    rows: list[list[str]]
    bounds: list[list[str]]
    bold: list[set[int]]


def grid_markdown(grid: Grid) -> list[str]:
    """A GitHub-flavoured Markdown table: bold cells in ``**``, each interval after its cell."""
    lines = [
        "| " + " | ".join(grid.header) + " |",
        "| " + " | ".join("---" if a == "l" else "---:" for a in grid.align) + " |",
    ]
    for cells, bounds, bold in zip(grid.rows, grid.bounds, grid.bold, strict=True):
        shown = [f"**{v}**" if j in bold else v for j, v in enumerate(cells)]
        shown = [f"{v} {b}" if b else v for v, b in zip(shown, bounds, strict=True)]
        lines.append("| " + " | ".join(shown) + " |")
    return lines


def grid_latex(grid: Grid) -> list[str]:
    """A booktabs ``tabular``: bold cells in ``\\textbf``, intervals in ``\\scriptsize`` after them,
    en dashes as ``--``; needs ``\\usepackage{booktabs}``."""
    lines = [
        f"\\begin{{tabular}}{{{grid.align}}}",
        "\\toprule",
        " & ".join(tex_escape(c) for c in grid.header) + r" \\",
        "\\midrule",
    ]
    for cells, bounds, bold in zip(grid.rows, grid.bounds, grid.bold, strict=True):
        shown = [tex_escape(v.replace("–", "--")) for v in cells]
        shown = [f"\\textbf{{{v}}}" if j in bold else v for j, v in enumerate(shown)]
        shown = [_tex_with_bounds(v, b) for v, b in zip(shown, bounds, strict=True)]
        lines.append(" & ".join(shown) + r" \\")
    return [*lines, "\\bottomrule", "\\end{tabular}"]


def _summary_grid(summary: pd.DataFrame) -> Grid:
    cols = shown_columns(summary)
    best = _best_rows(summary)
    return Grid(
        header=cols,
        align="".join("l" if c in _KEY_COLUMNS[:5] else "r" for c in cols),
        rows=_cells(summary),
        bounds=_bounds(summary),
        bold=[{j for j, c in enumerate(cols) if i in best.get(c, ())} for i in range(len(summary))],
    )


def to_markdown(summary: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table; best values in **bold**, each followed by its interval where
    it has one; the success criterion and the interval method as a caption."""
    lines = grid_markdown(_summary_grid(summary))
    caption = summary.attrs.get("success")
    if caption:
        lines += ["", f"Success: {caption}."]
    note = interval_note(summary)
    if note:
        lines += ["", note]
    return "\n".join(lines) + "\n"


_TEX_ESCAPES = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def tex_escape(text: str) -> str:
    """Escape LaTeX special characters."""
    return "".join(_TEX_ESCAPES.get(ch, ch) for ch in text)


def to_latex(summary: pd.DataFrame) -> str:
    """A booktabs ``tabular`` (best values in \\textbf, intervals in \\scriptsize after them); needs
    ``\\usepackage{booktabs}``."""
    lines = grid_latex(_summary_grid(summary))
    note = interval_note(summary)
    if note:
        lines.insert(0, f"% {note}")
    caption = summary.attrs.get("success")
    if caption:
        lines.insert(0, f"% success: {caption}")
    return "\n".join(lines) + "\n"


def _tex_with_bounds(value: str, bounds: str) -> str:
    return f"{value} {{\\scriptsize {tex_escape(bounds)}}}" if bounds else value


RENDERERS = {"csv": to_csv, "md": to_markdown, "tex": to_latex}

#: The bold marks of the tables, for renderers elsewhere (the HTML report).
best_rows = _best_rows
