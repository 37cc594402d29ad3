"""``regbench run``: methods × dataset → records and summary tables in a fresh run folder."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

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
from regbench.cli.progress import Progress

if TYPE_CHECKING:
    from regbench.harness.spec.runspec import RunSpec

PREPROCESS_HELP = (
    "Preprocessing pipeline applied to each pair before the registrar, e.g. "
    "'voxel:size=0.01' or 'sor:std_ratio=2,voxel:size=0.01'; 'none' for none."
)
#: ``--preprocess`` of run (several pipelines, each its own jobs) and sweep (one pipeline per sweep); both
#: go through :func:`build_spec`, so a flag and a config's ``[run] preprocess`` are read the same way.
Preprocess = Annotated[
    list[str] | None,
    typer.Option(help=PREPROCESS_HELP + " Repeat for several pipelines (each its own jobs)."),
]

HELP = """Run registrars on a dataset and write records and summary tables.

With no arguments it runs the built-in default suite: identity, icp and icp-plane on 24 synthetic
pairs of 5k points (rotation 0–20° about random axes, translation up to 5% of the scale, noise 0.2%).

[bold]Examples[/bold]

  regbench run
  regbench run --methods icp,icp-plane --pairs 8 --points 2000
  regbench run -m icp --dataset files:pairs.csv --success 3dmatch --tau 0.05
  regbench run -m og-upcr --dataset rgbd:my-sequence --dataset-option gap=4
  regbench run -m icp --param icp.max_correspondence_distance=0.05
  regbench run -m icp --perturb rotate=30 --perturb rotate=60
  regbench run --config study.toml --repeats 3
  regbench run -m icp,fgr --jobs 2 --threads 1 --timeout 60 --max-memory 4G
  regbench run --resume results/latest
  regbench run -m icp --ci 0.9 --ci-method percentile
"""

DATASET_OPTION_HELP = (
    "Dataset option KEY=VALUE, repeatable, e.g. gap=4 (rgbd): a key of the config's \\[dataset] table, "
    'checked the same way; VALUE is read as a TOML value (4, 0.5, true, "text"), else as text.'
)
#: ``--dataset-option`` of run and sweep: a ``[dataset]`` key of a run config, given on the command line.
DatasetOption = Annotated[list[str] | None, typer.Option("--dataset-option", help=DATASET_OPTION_HELP)]

_SPEC_FLAGS = (
    "methods",
    "dataset",
    "pairs",
    "points",
    "seed",
    "repeats",
    "perturb",
    "tau",
    "success",
    "threads",
    "device",
    "label",
)


def run_command(
    methods: Annotated[
        str | None,
        typer.Option(
            "--methods",
            "-m",
            help="Registrar labels, comma-separated: NAME, NAME@PRESET, A+B or a config variant.",
        ),
    ] = None,
    dataset: Annotated[
        str | None,
        typer.Option(
            "--dataset", "-d", help="NAME or NAME:PATH, e.g. files:pairs.csv, 3dmatch:DIR, stanford:DIR."
        ),
    ] = None,
    dataset_option: DatasetOption = None,
    pairs: Annotated[int | None, typer.Option(help="Use only the first N pairs.")] = None,
    points: Annotated[
        int | None,
        typer.Option(help="Points per cloud (generated: sampled; files: random subsample of larger clouds)."),
    ] = None,
    seed: Annotated[
        int | None, typer.Option(help="Seed of data generation, perturbations and registrars.")
    ] = None,
    repeats: Annotated[int | None, typer.Option(help="Repeats per pair and cell.")] = None,
    perturb: Annotated[
        list[str] | None,
        typer.Option(
            help="Perturbation cell, e.g. "
            "'rotate=0..20,noise=0.002'; "
            "repeat the flag for several cells; 'none' for none."
        ),
    ] = None,
    preprocess: Preprocess = None,
    out: Annotated[Path, typer.Option(help="Root folder of run folders.")] = Path("results"),
    config: Annotated[Path | None, typer.Option(help="Run config (TOML); flags override it.")] = None,
    param: Annotated[list[str] | None, typer.Option(help="LABEL.KEY=VALUE, repeatable.")] = None,
    success: Annotated[
        str | None,
        typer.Option(
            help="Success preset (synthetic, surfside, 3dmatch, "
            "3dmatch-rr, kitti) or rules like 'rre_deg<5,rte_m<0.1'."
        ),
    ] = None,
    tau: Annotated[
        str | None,
        typer.Option(
            help="Inlier distance(s) τ in metres for hit rate and inlier "
            "RMSE, comma-separated; default: the dataset's."
        ),
    ] = None,
    normalize: Annotated[
        str | None,
        typer.Option(
            help="unit-cube (Surfside) or unit-sphere: registrars see normalised clouds; length params "
            "in metres are divided by the scale automatically."
        ),
    ] = None,
    device: Annotated[
        str | None,
        typer.Option(help="cpu or cuda (registrars that cannot use it run on cpu; the record says which)."),
    ] = None,
    threads: Annotated[int | None, typer.Option(help="Threads per job (default: all cores).")] = None,
    pin_cores: Annotated[
        bool,
        typer.Option(
            "--pin-cores",
            help="Pin the process to --threads cores that no other regbench process holds "
            "(default: unpinned; the libraries' thread pools are sized either way).",
        ),
    ] = False,
    label: Annotated[str | None, typer.Option(help="Run-folder label (default: the dataset name).")] = None,
    jobs: Jobs = None,
    timeout: Timeout = None,
    max_memory: MaxMemory = None,
    recycle_workers: RecycleWorkers = None,
    in_process: InProcess = False,
    executor: ExecutorName = None,
    scheduler: Scheduler = None,
    resume: Annotated[
        Path | None,
        typer.Option(
            help="Continue an interrupted run folder; runs only the missing jobs (the execution flags "
            "may change)."
        ),
    ] = None,
    strict: Annotated[bool, typer.Option(help="Exit 1 when any pair was skipped or any job failed.")] = False,
    ci: Ci = None,
    ci_method: CiMethod = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or chatter.")] = False,
) -> None:
    from regbench.cli.checks import check_out_folder, check_run_folder
    from regbench.cli.ci_options import check_ci
    from regbench.cli.exec_options import build_execution, given_flags
    from regbench.cli.tables import print_summary  # pandas: only when a command runs, not for --help
    from regbench.errors import ConfigError
    from regbench.harness import api

    flags = {
        "methods": methods,
        "dataset": dataset,
        "dataset_option": dataset_option,
        "pairs": pairs,
        "points": points,
        "seed": seed,
        "repeats": repeats,
        "perturb": perturb,
        "preprocess": preprocess,
        "tau": tau,
        "success": success,
        "threads": threads,
        "pin_cores": pin_cores or None,
        "device": device,
        "normalize": normalize,
        "label": label,
        "param": param,
        "config": config,
    }
    check_ci(ci, ci_method)
    progress = Progress(quiet)
    exec_flags = (jobs, timeout, max_memory, recycle_workers, in_process, executor, scheduler)
    execution = build_execution(*exec_flags)
    if resume is not None:
        given = [f"--{k.replace('_', '-')}" for k, v in flags.items() if v is not None]
        if given:
            raise ConfigError(
                f"--resume takes the run's saved settings; drop {', '.join(given)}",
                hint="use `regbench report RUN --success ...` to re-score a run",
            )
        check_run_folder(resume)
        result = api.resume(
            resume,
            argv=sys.argv,
            progress=progress,
            execution=execution if given_flags(*exec_flags) else None,
            ci=ci,
            ci_method=ci_method,
        )
    else:
        spec = build_spec(**flags)
        check_out_folder(out)
        result = api.run(
            spec,
            out_root=out,
            argv=sys.argv,
            progress=progress,
            execution=execution,
            ci=0.95 if ci is None else ci,
            ci_method=ci_method or "bca",
        )
    print_summary(result.summary, title=f"{result.run_dir.name} — success: {result.criterion.describe()}")
    _report_outcome(result, quiet=quiet, strict=strict)


def build_spec(*, config: Path | None, param: list[str] | None, **flags: Any) -> RunSpec:
    """Merge a TOML config and flags (flags win) into a RunSpec."""
    from regbench.harness.spec.runspec import RunSpec, load_config, split_list

    fields: dict[str, Any] = load_config(config) if config is not None else {}
    if flags.get("dataset_option"):  # over the config's [dataset] keys; the flags below win over both
        given = dataset_option_fields(flags["dataset_option"])
        options = {**fields.get("dataset_options", {}), **given.pop("dataset_options", {})}
        fields.update(given, **({"dataset_options": options} if options else {}))
    if flags["methods"] is not None:
        fields["methods"] = split_list(flags["methods"])
    if flags["dataset"] is not None:
        name, _, root = flags["dataset"].partition(":")
        fields["dataset"], fields["dataset_root"] = name, (root or None)
    keys = ("pairs", "points", "seed", "repeats", "success", "threads", "pin_cores", "device", "label")
    for key in (*keys, "normalize"):
        if flags.get(key) is not None:
            fields[key] = flags[key]
    if flags["perturb"] is not None:
        fields["perturb"] = ["" if p.strip().lower() == "none" else p for p in flags["perturb"]]
    if flags["preprocess"] is not None:
        fields["preprocess"] = ["" if p.strip().lower() == "none" else p for p in flags["preprocess"]]
    if flags["tau"] is not None:
        fields["taus"] = _parse_taus(flags["tau"])
    if param:
        fields["params"] = [*fields.get("params", []), *param]
    return RunSpec(**fields)


def dataset_option_fields(items: list[str]) -> dict[str, Any]:
    """RunSpec fields of ``--dataset-option KEY=VALUE`` flags, read as the ``[dataset]`` table of a run
    config is (:func:`~regbench.harness.spec.runspec.config_fields`): the same keys, checks and errors.

    VALUE is a TOML value (``4``, ``0.5``, ``true``, ``"a b"``, ``[1, 2]``); anything else is text, so
    ``layout=flat`` needs no quotes. A relative ``root`` stays relative to the working directory.
    """
    import tomllib

    from regbench.errors import ConfigError
    from regbench.harness.spec.runspec import config_fields

    table: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--dataset-option {item!r}: expected KEY=VALUE, e.g. gap=4")
        try:
            table[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            table[key.strip()] = value.strip()
    return config_fields({"dataset": table}, base=Path(), where="--dataset-option")


def _parse_taus(text: str) -> list[float]:
    from regbench.errors import ConfigError

    try:
        return [float(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise ConfigError(f"--tau {text!r}: expected lengths in metres, e.g. 0.05 or 0.025,0.05") from None


def _report_outcome(result: Any, *, quiet: bool, strict: bool) -> None:
    from regbench.cli.console import err
    from regbench.errors import RegbenchError

    outcome = result.outcome
    if not quiet:
        from regbench.cli.progress import status_line

        ran = status_line(outcome.statuses)
        err.print(f"{outcome.written} jobs run{': ' + ran if ran else ''}", highlight=False)
        err.print(f"run folder: {result.run_dir}", highlight=False)
    problems = []
    if outcome.skipped_pairs:
        problems.append(f"{len(outcome.skipped_pairs)} pair(s) skipped")
    if outcome.failed:
        problems.append(f"{outcome.failed} job(s) failed")
    if outcome.timeouts:
        problems.append(f"{outcome.timeouts} job(s) timed out")
    if problems:
        err.print(
            f"[yellow]warning:[/yellow] {', '.join(problems)}; see {result.run_dir / 'run.log'}",
            highlight=False,
        )
        if strict:
            raise RegbenchError(f"--strict: {', '.join(problems)}")
