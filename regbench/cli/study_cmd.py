"""``regbench study FILE``: run a seed study's runs and build its paper-style tables."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from regbench.cli.ci_options import Ci, CiMethod
from regbench.cli.exec_options import (
    ExecutorName,
    InProcess,
    Jobs,
    MaxMemory,
    RecycleWorkers,
    Scheduler,
    Timeout,
)

HELP = """Run a study (several runs plus paper-style tables) from a TOML file.

Each run becomes an ordinary run folder inside the study folder (so `regbench report` and
`regbench run --resume` work on it); the tables are written to `tables/` as CSV, Markdown and LaTeX.
--resume STUDY_DIR continues an interrupted study: complete runs are kept, unfinished ones continued.

[bold]Examples[/bold]

  regbench study studies/tof.toml --quick
  regbench study studies/tof.toml --out paper-results
  regbench study studies/tof.toml --quick --resume results/latest
  regbench study studies/tof.toml --jobs 2 --timeout 600
  regbench study studies/tof.toml --quick --ci 0   # no bootstrap intervals

The execution flags (--jobs, --timeout, --max-memory, --recycle-workers, --in-process, --executor,
--scheduler) apply to every run of the study, as with `regbench run`; they never change what a job
records. With --resume they replace each unfinished run's saved execution.

--ci / --ci-method set the bootstrap intervals (over pairs, seeded with each run's seed) of every run's
summary and of the tables: a summary table's (`summary = true`) rates, means and medians, and each cell
of a `stat = "mean"` / `"median"` table (`count` and `p90` have none, and say so):
`<value>_lo` / `<value>_hi` columns in their CSV, `[lo, hi]` after each value in Markdown and LaTeX.
Default 95% BCa; with --resume, the study's own.
"""


def study_command(
    file: Annotated[Path, typer.Argument(help="The study file (studies/*.toml).", show_default=False)],
    quick: Annotated[bool, typer.Option(help="Use each run's small 'quick' profile.")] = False,
    out: Annotated[Path, typer.Option(help="Root folder of the study folder.")] = Path("results"),
    resume: Annotated[
        Path | None, typer.Option(help="Continue this study folder (same FILE and --quick).")
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars or chatter.")] = False,
    jobs: Jobs = None,
    timeout: Timeout = None,
    max_memory: MaxMemory = None,
    recycle_workers: RecycleWorkers = None,
    in_process: InProcess = False,
    executor: ExecutorName = None,
    scheduler: Scheduler = None,
    ci: Ci = None,
    ci_method: CiMethod = None,
) -> None:
    from regbench.cli.checks import check_out_folder, check_study_file
    from regbench.cli.console import err
    from regbench.cli.console import out as stdout
    from regbench.cli.exec_options import build_execution, given_flags
    from regbench.cli.progress import Progress
    from regbench.harness import api

    exec_flags = (jobs, timeout, max_memory, recycle_workers, in_process, executor, scheduler)
    execution = build_execution(*exec_flags) if given_flags(*exec_flags) else None
    check_study_file(file)
    check_out_folder(out)
    result = api.run_study(
        file,
        quick=quick,
        out_root=out,
        argv=sys.argv,
        progress=Progress(quiet),
        resume=resume,
        execution=execution,
        ci=ci,
        ci_method=ci_method,
    )
    for text in result.tables.values():
        stdout.file.write(text + "\n")
    if not quiet:
        err.print(f"study folder: {result.study_dir}", highlight=False)
