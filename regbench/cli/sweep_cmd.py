"""``regbench sweep``: breakdown sweeps — how far a perturbation can go before each method fails."""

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
from regbench.cli.run_cmd import PREPROCESS_HELP, DatasetOption

HELP = """Sweep a perturbation until each registrar stops succeeding, and report breakdown values.

Per axis (--axes rx,ry,rz,tx,ty,tz, both signs) or per quantity (--vary rotation|translation|noise|
outliers|points|overlap): a coarse doubling grid with early stop, then 6 bisection steps at the 50%
success crossing, over K pairs × S repeats per magnitude; each breakdown value gets a bootstrap interval
over the pairs (--ci, 0 for none). Writes breakdown.csv, curves.csv and plots/
into the run folder; --resume continues (or re-plans under another --success, or goes on under a
larger --max-jobs).

[bold]Examples[/bold]

  regbench sweep -m icp,cpd --axes rx,ry,rz,tx,ty,tz --points 2000 --pairs 4
  regbench sweep -m icp,cpd --vary points --points 1000,2000,5000
  regbench sweep --vary rotation --normalize unit-cube --success surfside
  regbench sweep --resume results/latest --success 3dmatch
"""


def sweep_command(
    methods: Annotated[
        str | None, typer.Option("--methods", "-m", help="Registrar labels, comma-separated.")
    ] = None,
    dataset: Annotated[str | None, typer.Option("--dataset", "-d", help="NAME or NAME:PATH.")] = None,
    dataset_option: DatasetOption = None,
    axes: Annotated[str | None, typer.Option(help="Per-axis curves, both signs: rx,ry,rz,tx,ty,tz.")] = None,
    vary: Annotated[
        str | None,
        typer.Option(
            help="rotation, translation (random axis / direction), noise, outliers, points, overlap."
        ),
    ] = None,
    pairs: Annotated[int | None, typer.Option(help="K: pairs per magnitude.")] = None,
    points: Annotated[
        str | None,
        typer.Option(
            help="Points per cloud; with --vary points, the counts to compare, e.g. 1000,2000,5000."
        ),
    ] = None,
    repeats: Annotated[int | None, typer.Option(help="S: repeats per pair and magnitude.")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed.")] = None,
    success: Annotated[
        str | None, typer.Option(help="Success preset or rules the adaptive steps use.")
    ] = None,
    normalize: Annotated[str | None, typer.Option(help="unit-cube (Surfside) or unit-sphere.")] = None,
    param: Annotated[list[str] | None, typer.Option(help="LABEL.KEY=VALUE, repeatable.")] = None,
    config: Annotated[Path | None, typer.Option(help="Run config (TOML); flags override it.")] = None,
    preprocess: Annotated[
        list[str] | None, typer.Option(help=PREPROCESS_HELP + " One pipeline per sweep.")
    ] = None,
    max_jobs: Annotated[
        int | None, typer.Option(help="Cap on the number of jobs; says what it left out.")
    ] = None,
    bisections: Annotated[
        int | None,
        typer.Option(help="Bisection steps at each curve's 50% crossing (default 6; fewer is faster)."),
    ] = None,
    threads: Annotated[int | None, typer.Option(help="Threads per job.")] = None,
    pin_cores: Annotated[
        bool, typer.Option("--pin-cores", help="Pin to --threads cores no other regbench process holds.")
    ] = False,
    label: Annotated[str | None, typer.Option(help="Run-folder label.")] = None,
    jobs: Jobs = None,
    timeout: Timeout = None,
    max_memory: MaxMemory = None,
    recycle_workers: RecycleWorkers = None,
    in_process: InProcess = False,
    executor: ExecutorName = None,
    scheduler: Scheduler = None,
    out: Annotated[Path, typer.Option(help="Root folder of run folders.")] = Path("results"),
    resume: Annotated[Path | None, typer.Option(help="Continue a sweep folder.")] = None,
    ci: Ci = None,
    ci_method: CiMethod = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress or chatter.")] = False,
) -> None:
    from regbench.cli.checks import check_out_folder, check_run_folder
    from regbench.cli.ci_options import check_ci
    from regbench.cli.console import err
    from regbench.cli.console import out as stdout
    from regbench.cli.exec_options import build_execution, given_flags
    from regbench.cli.progress import Progress
    from regbench.cli.run_cmd import build_spec
    from regbench.cli.tables import breakdown_text, warn_no_breakdown
    from regbench.errors import ConfigError
    from regbench.harness import api
    from regbench.harness.spec.runspec import parse_ints, split_list
    from regbench.harness.stats.sweep import SweepSpec

    check_ci(ci, ci_method)
    progress = Progress(quiet)
    exec_flags = (jobs, timeout, max_memory, recycle_workers, in_process, executor, scheduler)
    execution = build_execution(*exec_flags)

    if resume is not None:
        saved = {
            "--methods": methods,
            "--dataset": dataset,
            "--dataset-option": dataset_option,
            "--axes": axes,
            "--vary": vary,
            "--pairs": pairs,
            "--points": points,
            "--repeats": repeats,
            "--normalize": normalize,
            "--config": config,
            "--preprocess": preprocess,
            "--threads": threads,
            "--pin-cores": pin_cores or None,
            "--label": label,
        }
        others = [flag for flag, value in saved.items() if value is not None]
        if others:
            raise ConfigError(f"--resume takes the sweep's saved settings; drop {', '.join(others)}")
        if bisections is not None:
            raise ConfigError(
                "--resume: --bisections is fixed when a sweep starts (run.json keeps it); drop it",
                hint="start a new sweep to bisect more or less finely",
            )
        changing = [flag for flag, value in (("--seed", seed), ("--param", param)) if value is not None]
        if changing:
            raise ConfigError(
                f"--resume: {' and '.join(changing)} would change the records of the jobs already run, "
                "so the resumed sweep would mix records; drop them",
                hint="start a new sweep to change them (--max-jobs and --success may change on --resume)",
            )
        check_run_folder(resume)
        result = api.resume_sweep(
            resume,
            success=success,
            max_jobs=max_jobs,
            argv=sys.argv,
            progress=progress,
            execution=execution if given_flags(*exec_flags) else None,
            ci=ci,
            ci_method=ci_method,
        )
    else:
        vary_list = _no_repeats("--vary", split_list(vary))
        axes_list = _no_repeats("--axes", split_list(axes))
        counts = parse_ints(points) if points else []
        point_counts = counts if "points" in vary_list else []
        spec = build_spec(
            config=config,
            param=param,
            methods=methods,
            dataset=dataset,
            dataset_option=dataset_option,
            pairs=pairs,
            points=None if point_counts else (counts[0] if counts else None),
            seed=seed,
            repeats=repeats,
            perturb=None,
            preprocess=preprocess,
            tau=None,
            success=success,
            threads=threads,
            pin_cores=pin_cores or None,
            device=None,
            label=label,
            normalize=normalize,
        )
        if max_jobs is not None and max_jobs < 1:
            raise ConfigError(f"--max-jobs must be ≥ 1, got {max_jobs}")
        check_out_folder(out)
        sweep = SweepSpec(
            axes=axes_list,
            vary=vary_list,
            point_counts=point_counts,
            max_jobs=max_jobs,
            **({} if bisections is None else {"bisections": bisections}),
        )
        result = api.run_sweep(
            spec,
            sweep,
            out_root=out,
            argv=sys.argv,
            progress=progress,
            execution=execution,
            ci=0.95 if ci is None else ci,
            ci_method=ci_method or "bca",
        )
    stdout.file.write(breakdown_text(result.breakdown))
    warn_no_breakdown(result.breakdown)
    if resume is not None and not progress.begun and not result.left_out:
        err.print("nothing left to run: the sweep's plan is done under this criterion", highlight=False)
    if result.left_out:
        err.print(
            f"[yellow]warning:[/yellow] --max-jobs left {result.left_out} planned jobs out", highlight=False
        )
    if not quiet:
        err.print(f"run folder: {result.run_dir}", highlight=False)


def _no_repeats(flag: str, items: list[str]) -> list[str]:
    """``items`` unchanged; ConfigError when one is given twice (its curve would be swept twice)."""
    from regbench.errors import ConfigError

    repeated = sorted({x for x in items if items.count(x) > 1})
    if repeated:
        raise ConfigError(f"{flag}: {', '.join(repeated)} given more than once")
    return items
