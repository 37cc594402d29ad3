"""``regbench report``: re-render and compare finished runs from their stores, never re-running."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from regbench.cli.ci_options import Ci, CiMethod

HELP = """Re-render the summary of one or more run folders from their stores.

A run that is not complete (interrupted, crashed, capped, killed) is said so above the table, with its
jobs planned vs recorded and the --resume command that continues it. A folder without run.json needs
--success (its criterion is unknown).

Success is re-derived from the stored errors, so a run can be re-scored under another preset without
re-running. Several runs are put side by side (a `run` column). For a sweep folder the breakdown
table is re-derived too (and, with --out, breakdown.csv, curves.csv and plots/ are written there); a
curve whose crossing under the new criterion needs magnitudes that were never run is shown unfinished:
`regbench sweep --resume RUN --success …` runs them.

[bold]Examples[/bold]

  regbench report results/latest
  regbench report results/latest --success 3dmatch
  regbench report results/latest --ci 0         # no intervals
  regbench report RUN_A RUN_B --format tex > table.tex
  regbench report results/latest --out paper/   # summary.{csv,md,tex}
  regbench report SWEEP_RUN --success "rre_deg<2,rte_norm<0.01" --out strict/
  regbench report results/latest --html page/   # open page/index.html

--html DIR writes one static page, DIR/index.html, with its pictures under DIR/img/: provenance, the
summary tables (click a column to sort), a sweep's breakdown table, curves and bars, the per-pair records
with a filter, and the `regbench show` renders the run folder holds (RUN/show/).
"""


def report_command(
    runs: Annotated[list[Path], typer.Argument(help="Run folders.", show_default=False)],
    success: Annotated[
        str | None, typer.Option(help="Success preset or rules; default: the run's own.")
    ] = None,
    fmt: Annotated[
        str | None,
        typer.Option(
            "--format", "-f", help="Print this format to stdout: md, csv or tex (default: a console table)."
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Also write summary.{csv,md,tex} into this folder.")
    ] = None,
    html: Annotated[
        Path | None,
        typer.Option(help="Also write a static HTML page into this folder (index.html and img/)."),
    ] = None,
    ci: Ci = None,
    ci_method: CiMethod = None,
) -> None:
    from regbench.cli.checks import make_out_folder, write_error
    from regbench.cli.ci_options import check_ci
    from regbench.cli.console import err, escape
    from regbench.cli.console import out as stdout
    from regbench.cli.tables import breakdown_text, print_summary, warn_no_breakdown
    from regbench.harness import api
    from regbench.harness.report.render import RENDERERS

    check_ci(ci, ci_method)
    summaries = tuple(f"summary.{name}" for name in RENDERERS)
    if out is not None:
        make_out_folder(out, "--out", names=(*summaries, "breakdown.csv", "curves.csv"), folders=("plots",))
    if html is not None:
        make_out_folder(html, "--html", names=("index.html",), folders=("img",))
    try:
        result = api.report_runs(runs, success=success, fmt=fmt or "md", ci=ci, ci_method=ci_method, out=out)
    except OSError as exc:
        if out is None:  # nothing written: not a path of ours
            raise
        raise write_error("--out", out, exc) from None
    for state in result.states:  # on top of the table, on stderr so that --format output stays one table
        err.print(f"[yellow]{escape(state)}[/yellow]", highlight=False)
    if fmt is None:
        print_summary(result.summary, title=f"success: {result.summary.attrs.get('success', '')}")
    else:
        stdout.file.write(result.text)
    if result.sweep is not None:
        if fmt is None:  # a machine-readable format stays one table; the files hold the breakdown
            stdout.file.write(breakdown_text(result.sweep.breakdown))
        warn_no_breakdown(result.sweep.breakdown)
        if result.unfinished:
            err.print(f"[yellow]note:[/yellow] {escape(result.unfinished)}", highlight=False)
    if html is not None:
        try:
            page = api.write_html_report(runs, html, success=success, ci=ci, ci_method=ci_method)
        except OSError as exc:
            raise write_error("--html", html, exc) from None
        err.print(f"html report: {page}", highlight=False)
