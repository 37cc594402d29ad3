"""Render summary tables as CSV (full precision, for papers' own plotting), Markdown and LaTeX.

Markdown and LaTeX mark the best value of each metric column in bold (lowest error, highest success);
LaTeX uses booktabs rules.
"""

from __future__ import annotations

import math
from typing import Any

import pandas as pd

from regbench.harness.summaries import column_direction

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
    return [
        [format_value(v, c) for c, v in zip(summary.columns, row, strict=True)]
        for row in summary.itertuples(index=False)
    ]


def to_markdown(summary: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table; best values in **bold**; the success criterion as a caption."""
    cols = list(summary.columns)
    best = _best_rows(summary)
    lines = [
        "| " + " | ".join(cols) + " |",
        "| " + " | ".join("---:" if c not in _KEY_COLUMNS[:5] else "---" for c in cols) + " |",
    ]
    for i, cells in enumerate(_cells(summary)):
        shown = [f"**{v}**" if i in best.get(c, ()) else v for c, v in zip(cols, cells, strict=True)]
        lines.append("| " + " | ".join(shown) + " |")
    caption = summary.attrs.get("success")
    if caption:
        lines += ["", f"Success: {caption}."]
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
    """A booktabs ``tabular`` (best values in \\textbf); needs ``\\usepackage{booktabs}``."""
    cols = list(summary.columns)
    best = _best_rows(summary)
    align = "".join("l" if c in _KEY_COLUMNS[:5] else "r" for c in cols)
    lines = [
        f"\\begin{{tabular}}{{{align}}}",
        "\\toprule",
        " & ".join(tex_escape(c) for c in cols) + r" \\",
        "\\midrule",
    ]
    for i, cells in enumerate(_cells(summary)):
        shown = [tex_escape(v.replace("–", "--")) for v in cells]
        shown = [f"\\textbf{{{v}}}" if i in best.get(c, ()) else v for c, v in zip(cols, shown, strict=True)]
        lines.append(" & ".join(shown) + r" \\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    caption = summary.attrs.get("success")
    if caption:
        lines.insert(0, f"% success: {caption}")
    return "\n".join(lines) + "\n"


RENDERERS = {"csv": to_csv, "md": to_markdown, "tex": to_latex}

#: The bold marks of the tables, for renderers elsewhere (the HTML report).
best_rows = _best_rows
