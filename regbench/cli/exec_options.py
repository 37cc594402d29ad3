"""The execution flags shared by ``run`` and ``sweep`` (``--jobs``, ``--timeout``, ``--max-memory``,
``--recycle-workers``, ``--in-process``, ``--executor``, ``--scheduler``): how jobs run, never what a
finished job records."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

import typer

if TYPE_CHECKING:
    from regbench.harness.run.executors import Execution

Jobs = Annotated[
    int | None,
    typer.Option(
        "--jobs",
        "-j",
        help="Jobs at once, each in its own worker process (default 1; --threads defaults to cores/N).",
    ),
]
Timeout = Annotated[
    float | None,
    typer.Option(help="Seconds a job may take; past it its worker is killed and the job recorded 'timeout'."),
]
MaxMemory = Annotated[
    str | None,
    typer.Option(
        help="Resident-memory (RSS) limit of each worker, e.g. 4G, sampled every 20 ms; a job past it "
        "has its worker killed and is recorded 'failed' with its peak RSS."
    ),
]
RecycleWorkers = Annotated[
    int | None, typer.Option(help="Replace each worker by a fresh process after this many jobs.")
]
InProcess = Annotated[
    bool,
    typer.Option(
        "--in-process",
        help="Run the jobs in this process, one at a time, without isolation (for pdb and profilers).",
    ),
]

ExecutorName = Annotated[
    str | None,
    typer.Option(
        "--executor",
        help="local (worker processes on this machine, the default) or dask (a dask.distributed cluster: "
        "--scheduler ADDR, else a LocalCluster of --jobs workers).",
    ),
]
Scheduler = Annotated[
    str | None,
    typer.Option(help="Address of a running dask scheduler, e.g. tcp://10.0.0.5:8786 (--executor dask)."),
]


def given_flags(
    jobs: int | None,
    timeout: float | None,
    max_memory: str | None,
    recycle_workers: int | None,
    in_process: bool,
    executor: str | None = None,
    scheduler: str | None = None,
) -> bool:
    """Whether any execution flag was given (``--resume`` then replaces the run's saved execution)."""
    flags = (jobs, timeout, max_memory, recycle_workers, executor, scheduler)
    return any(v is not None for v in flags) or in_process


def build_execution(
    jobs: int | None,
    timeout: float | None,
    max_memory: str | None,
    recycle_workers: int | None,
    in_process: bool,
    executor: str | None = None,
    scheduler: str | None = None,
) -> Execution:
    """The :class:`~regbench.harness.run.executors.Execution` of the flags (ConfigError naming a bad one)."""
    from regbench.harness.run.executors import Execution, parse_size

    return Execution(
        jobs=1 if jobs is None else jobs,
        timeout=timeout,
        max_memory=None if max_memory is None else parse_size(max_memory),
        in_process=in_process,
        recycle_workers=recycle_workers,
        executor=executor or "local",
        scheduler=scheduler,
    )
