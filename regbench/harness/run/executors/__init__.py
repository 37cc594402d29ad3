"""Executors: what runs the jobs of a run. The parent plans the jobs, hands them to an executor, gets
records back and is the only writer of the record store (one transaction per record).

* ``in-process`` (:class:`InProcess`, ``--in-process``): the jobs run in this process, one at a time; for
  debugging (pdb, profilers). A registrar that crashes the interpreter ends the run; its watchdog
  (:mod:`regbench.harness.run.watchdog`) then says which job did and marks the folder ``crashed``.
* ``local`` (:class:`~regbench.harness.run.executors.local.LocalPool`, the default): ``--jobs N`` worker
  processes, each isolated, so a crash, a hang (``--timeout``) or a memory blow-up (``--max-memory``) of one
  job becomes its ``failed`` / ``timeout`` record and the run goes on.
* ``dask`` (:class:`~regbench.harness.run.executors.dask.DaskExecutor`, ``--executor dask``): the jobs as
  tasks of a ``dask.distributed`` cluster (``--scheduler ADDR``, else a ``LocalCluster`` of ``--jobs``
  workers); on each worker they run in the ``local`` executor's isolated processes.

Every executor runs each job through :class:`~regbench.harness.run.execute.JobRunner`, so records are the same
whichever ran them (same seed, same threads per job).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

from regbench.harness.run.execute import Outcome, ProgressCallback, execute
from regbench.harness.run.executors.execution import EXECUTORS as EXECUTORS
from regbench.harness.run.executors.execution import Execution
from regbench.harness.run.executors.execution import format_size as format_size
from regbench.harness.run.executors.execution import parse_size as parse_size
from regbench.harness.run.plan import PreparedRun, setup_registrars
from regbench.harness.run.store import RecordStore
from regbench.harness.run.watchdog import Watchdog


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
    from regbench.harness.run.executors import forkserver
    from regbench.harness.spec.registry import registrar_entries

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
        from regbench.harness.run.executors.dask import DaskExecutor

        return DaskExecutor(prepared, execution)
    from regbench.harness.run.executors.local import LocalPool

    return LocalPool(prepared, execution)
