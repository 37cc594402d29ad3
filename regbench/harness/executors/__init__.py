"""Executors: what runs the jobs of a run. The parent plans the jobs, hands them to an executor, gets
records back and is the only writer of the record store (one transaction per record).

* ``in-process`` (:class:`InProcess`, ``--in-process``): the jobs run in this process, one at a time; for
  debugging (pdb, profilers). A registrar that crashes the interpreter ends the run; its watchdog
  (:mod:`regbench.harness.watchdog`) then says which job did and marks the folder ``crashed``.
* ``local`` (:class:`~regbench.harness.executors.local.LocalPool`, the default): ``--jobs N`` worker
  processes, each isolated, so a crash, a hang (``--timeout``) or a memory blow-up (``--max-memory``) of one
  job becomes its ``failed`` / ``timeout`` record and the run goes on.
* ``dask`` (:class:`~regbench.harness.executors.dask.DaskExecutor`, ``--executor dask``): the jobs as
  tasks of a ``dask.distributed`` cluster (``--scheduler ADDR``, else a ``LocalCluster`` of ``--jobs``
  workers); on each worker they run in the ``local`` executor's isolated processes.

Every executor runs each job through :class:`~regbench.harness.execute.JobRunner`, so records are the same
whichever ran them (same seed, same threads per job).
"""

from __future__ import annotations

import re
import threading
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol

from regbench.errors import ConfigError
from regbench.harness.execute import Outcome, ProgressCallback, execute
from regbench.harness.plan import PreparedRun, setup_registrars
from regbench.harness.store import RecordStore
from regbench.harness.watchdog import Watchdog


@dataclass(frozen=True)
class Execution:
    """How the jobs of a run are executed (none of it changes what a finished job records).

    Attributes:
        jobs: worker processes running jobs at once (``--jobs``).
        timeout: seconds a job may take in its worker (``--timeout``) before the worker is killed and the
            job recorded as ``timeout``; ``None``: no limit.
        max_memory: resident-memory (RSS) limit of each worker in bytes (``--max-memory 4G``), kept by
            sampling (:mod:`~regbench.harness.executors.memory`); ``None``: none.
        in_process: run the jobs in this process (no isolation; ``--in-process``).
        recycle_workers: replace each worker by a fresh one after this many jobs (``--recycle-workers``).
        executor: ``local`` or ``dask`` (``--executor``).
        scheduler: the dask scheduler's address (``--scheduler tcp://HOST:PORT``); ``None`` with
            ``dask``: a LocalCluster of ``jobs`` workers on this machine.
    """

    jobs: int = 1
    timeout: float | None = None
    max_memory: int | None = None
    in_process: bool = False
    recycle_workers: int | None = None
    executor: str = "local"
    scheduler: str | None = None

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ConfigError(f"--executor {self.executor!r}: unknown", hint=f"one of {', '.join(EXECUTORS)}")
        if self.scheduler is not None and self.executor != "dask":
            raise ConfigError("--scheduler is the address of a dask scheduler", hint="add --executor dask")
        if self.executor == "dask" and self.in_process:
            raise ConfigError("--in-process runs the jobs in this process: it cannot take --executor dask")
        if self.scheduler is not None and self.jobs > 1:
            raise ConfigError(
                "--jobs sizes the LocalCluster of --executor dask; with --scheduler it cannot be given",
                hint="the cluster's workers decide how many jobs run at once (dask worker --nworkers N)",
            )
        if self.jobs < 1:
            raise ConfigError(f"--jobs must be ≥ 1, got {self.jobs}")
        if self.timeout is not None and not self.timeout > 0:
            raise ConfigError(f"--timeout must be a positive number of seconds, got {self.timeout}")
        if self.max_memory is not None and self.max_memory < 1:
            raise ConfigError(f"--max-memory must be positive, got {self.max_memory}")
        if self.recycle_workers is not None and self.recycle_workers < 1:
            raise ConfigError(f"--recycle-workers must be ≥ 1, got {self.recycle_workers}")
        if self.in_process and (self.jobs > 1 or self.timeout or self.max_memory or self.recycle_workers):
            raise ConfigError(
                "--in-process runs the jobs in this process, one at a time: it cannot take --jobs, "
                "--timeout, --max-memory or --recycle-workers",
                hint="drop --in-process (the default runs isolated workers)",
            )

    @property
    def concurrency(self) -> int:
        """Jobs running at once (what the default thread count per job is divided by)."""
        return 1 if self.in_process else self.jobs

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> Execution:
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in (data or {}).items() if k in known})


#: The executors ``--executor`` names (``--in-process`` is the local one without worker processes).
EXECUTORS = ("local", "dask")

_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([KMGT]?)i?B?\s*$", re.IGNORECASE)


def parse_size(text: str, flag: str = "--max-memory") -> int:
    """Bytes of a size such as ``4G``, ``512M``, ``1.5GiB`` or ``1000000`` (binary multiples)."""
    match = _SIZE.match(text)
    if not match:
        raise ConfigError(f"{flag} {text!r}: expected a size such as 4G, 512M or 2.5G")
    number, unit = float(match.group(1)), match.group(2).upper()
    value = int(number * 1024 ** " KMGT".index(unit or " "))
    if value < 1:
        raise ConfigError(f"{flag} {text!r}: must be positive")
    return value


def format_size(value: int) -> str:
    """A byte count as the shortest of ``4G`` / ``512M`` / ``100K`` / bytes that is exact."""
    for unit, power in (("T", 4), ("G", 3), ("M", 2), ("K", 1)):
        if value % 1024**power == 0:
            return f"{value // 1024**power}{unit}"
    return str(value)


class Executor(Protocol):
    """Runs jobs of a run and hands each record to the parent, which writes it.

    ``start`` gets the executor ready (workers started, each registrar's ``setup`` run, a failed one
    noted in ``prepared.setup_failures``) before the run folder exists, and returns setup seconds per label;
    ``run`` executes the jobs of ``prepared`` not yet in ``store`` (it may be called once per sweep
    round); ``close`` releases the workers. ``run`` raises KeyboardInterrupt once ``stop`` is set and the
    jobs in progress are recorded.
    """

    pinned_cores: list[int] | None

    def start(self) -> dict[str, float]: ...

    def run(
        self,
        prepared: PreparedRun,
        store: RecordStore,
        *,
        on_record: ProgressCallback | None,
        stop: threading.Event | None,
    ) -> Outcome: ...

    def close(self) -> None: ...


class InProcess:
    """The jobs run in this process (``--in-process``): no isolation, for debugging."""

    def __init__(self, prepared: PreparedRun) -> None:
        self.prepared = prepared
        self.setup_times: dict[str, float] = {}
        self.watchdog: Watchdog | None = None  # started with the first jobs, for their folder
        setting = prepared.thread_setting
        cores = None if setting is None else setting.pinned_cores
        self.pinned_cores = None if cores is None else list(cores)

    def start(self) -> dict[str, float]:
        self.setup_times = setup_registrars(self.prepared)
        return self.setup_times

    def run(
        self,
        prepared: PreparedRun,
        store: RecordStore,
        *,
        on_record: ProgressCallback | None,
        stop: threading.Event | None,
    ) -> Outcome:
        folder = getattr(store, "path", None)
        if self.watchdog is None and folder is not None:
            self.watchdog = Watchdog(Path(folder).parent)
        watch = None if self.watchdog is None else self.watchdog.job
        return execute(
            prepared, store, setup_times=self.setup_times, on_record=on_record, stop=stop, watch=watch
        )

    def close(self) -> None:
        if self.watchdog is not None:
            self.watchdog.close()
            self.watchdog = None


def warm_up(execution: Execution, methods: Sequence[str], variants: dict[str, dict[str, Any]]) -> None:
    """Start what ``execution`` will need before planning, so the two overlap: the workers' fork server,
    preloading the modules of the registrars named in ``methods`` (labels: ``A+B``, ``NAME@PRESET``,
    variants)."""
    if execution.in_process or execution.executor != "local":  # dask: the fork servers are the workers'
        return
    from regbench.harness.executors import forkserver
    from regbench.harness.registry import registrar_entries

    def name(step: str) -> str:  # a variant's registrar, else the step's own name
        variant = variants.get(step) if isinstance(variants, dict) else None
        use = variant.get("use", step) if isinstance(variant, dict) else step
        return str(use).split("@", 1)[0]

    entries = registrar_entries()
    labels = [m for m in methods if isinstance(m, str)] if isinstance(methods, list | tuple) else []
    names = sorted({name(step.split("@", 1)[0]) for label in labels for step in label.split("+")})
    modules = [entries[n].target.partition(":")[0] for n in names if n in entries]
    # Built-in modules only: a third-party plug-in's import could start threads in the fork server.
    forkserver.warm_up([m for m in modules if m.startswith("regbench.")])


def open_executor(prepared: PreparedRun, execution: Execution) -> Executor:
    """The executor ``execution`` asks for (not yet started)."""
    if execution.in_process:
        return InProcess(prepared)
    if execution.executor == "dask":
        from regbench.harness.executors.dask import DaskExecutor

        return DaskExecutor(prepared, execution)
    from regbench.harness.executors.local import LocalPool

    return LocalPool(prepared, execution)
