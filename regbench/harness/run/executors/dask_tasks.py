"""The dask-worker side of the ``dask`` executor (the parent side is
:mod:`regbench.harness.run.executors.dask`).

A task is small: a run's digest plus the jobs of one work unit (one pair, cell and repeat). The run
itself reaches each dask worker once, as a worker plugin (:class:`RunPlugin`, which the scheduler also
hands to workers that join later or are restarted); the worker rebuilds what it needs from it and loads
the pairs itself.

Each task thread of a dask worker runs its jobs through the ``local`` executor's machinery: a
one-worker :class:`~regbench.harness.run.executors.local.LocalPool`, started on the thread's first task of
the run and cached for the next ones (so each registrar's ``setup`` runs once per pool). Why not run
the jobs in the dask worker itself: a dask task cannot be killed, so ``--timeout`` could not be kept,
and a registrar that segfaults or exits would take the dask worker down, and the scheduler would re-run
the job on worker after worker until each had died. In the pool's child process a crash, ``--timeout``
and ``--max-memory`` become the same ``failed`` / ``timeout`` records, with the same reasons, as with
``--executor local``, and the dask worker stays up; only the loss of the dask worker itself (its machine
gone, an OOM kill of the whole worker) is left to the scheduler, which re-runs the task elsewhere.

Nothing here writes a store: records go back to the parent, the only writer. One thing goes back
ahead of them: when a job's registrar starts, its pair's fields (T_init, T_gt, sizes, perturbation …,
what a ``local`` worker sends ahead for its own death) are published as a scheduler event on the run's
topic (:func:`start_topic`), so that a job whose whole dask worker is lost (``KilledWorker``) is still
recorded with them.
"""

from __future__ import annotations

import logging
import multiprocessing
import pickle
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

from distributed import WorkerPlugin

from regbench.errors import RegbenchError
from regbench.harness.run.executors.execution import Execution
from regbench.harness.run.executors.local import LocalPool
from regbench.harness.run.plan import Job, PreparedRun, open_dataset
from regbench.harness.spec.registry import PluginEntry, adopt_entry_tables
from regbench.perturb import PerturbationSpec
from regbench.types import Record

log = logging.getLogger("regbench")


@dataclass(frozen=True)
class DaskPlan:
    """What every dask worker gets of a run, once (through :class:`RunPlugin`).

    Attributes:
        digest: names the run's plan on the workers (a hash of the rest).
        prepared: the prepared run as :func:`~regbench.harness.run.plan.for_worker` leaves it.
        entries: the parent's plug-in tables, so the workers resolve names as the parent did.
        limits: ``--timeout`` / ``--max-memory`` / ``--recycle-workers`` of each pool (``jobs`` = 1).
    """

    digest: str
    prepared: PreparedRun
    entries: dict[str, dict[str, PluginEntry]]
    limits: Execution


@dataclass
class UnitResult:
    """What a task sends back: the unit's records (one per job), the pairs skipped on first sight (one
    entry per flagged record, as :class:`~regbench.harness.run.execute.Outcome` counts them) and the regbench
    log lines of the task (level, logger name, text), which the parent writes to its run.log."""

    records: list[Record]
    skipped_pairs: list[str]
    logs: list[tuple[int, str, str]]


@dataclass
class _Slot:
    """One task thread's pool for one run."""

    pool: LocalPool
    prepared: PreparedRun  # the light prepared run with its dataset opened (records name it)
    setup_times: dict[str, float]
    busy: bool = False
    retired: bool = False


_plans: dict[str, DaskPlan] = {}
_slots: dict[tuple[str, int], _Slot] = {}
_lock = threading.Lock()


class RunPlugin(WorkerPlugin):
    """Carries a run's :class:`DaskPlan` to every worker of the cluster, now and joining later; its
    teardown (the parent unregisters it when the run ends) stops that run's pools."""

    def __init__(self, plan: DaskPlan) -> None:
        self.plan = plan
        self.name = plugin_name(plan.digest)

    def setup(self, worker: Any) -> None:
        _route_logs_to_tasks()
        with _lock:
            _plans[self.plan.digest] = self.plan

    def teardown(self, worker: Any) -> None:
        retire(self.plan.digest)


def plugin_name(digest: str) -> str:
    return f"regbench-run-{digest}"


def start_topic(digest: str) -> str:
    """The scheduler event topic on which a run's started jobs' pair fields are published."""
    return f"regbench-started-{digest}"


def _publisher(digest: str) -> Any:
    """A pool's ``on_started``: publish (job key, pair fields), pickled, on the run's topic. It runs in
    the task's thread, which is where ``get_worker`` finds the dask worker."""
    from distributed import get_worker

    topic = start_topic(digest)

    def publish(job: Job, fields: dict[str, Any]) -> None:
        get_worker().log_event(topic, pickle.dumps((job.key, fields)))

    return publish


def warm(digest: str) -> tuple[Any, ...]:
    """Start this thread's pool for the run (its registrars' ``setup`` runs in the pool's worker):
    ``("ready", setup seconds per label, failed setups)`` or ``("setup_failed", message, hint)``."""
    try:
        slot = _slot(digest)
    except RegbenchError as exc:
        return ("setup_failed", exc.message, exc.hint)
    return ("ready", slot.setup_times, slot.prepared.setup_failures)  # the pool's worker filled it in


def run_unit(digest: str, jobs: list[Job], cells: list[PerturbationSpec]) -> UnitResult:
    """Run the jobs of one unit (in order, so the pair is loaded and perturbed once) in this thread's pool."""
    slot = _slot(digest)
    slot.busy = True
    collected = _Collected()
    try:
        with _captured_logs() as logs:
            unit = replace(slot.prepared, jobs=list(jobs), cells=list(cells))
            outcome = slot.pool.run(unit, collected, on_record=None, stop=None)  # type: ignore[arg-type]
    except BaseException:
        _discard(digest)  # a worker error left the pool mid-job: the next task starts a fresh one
        raise
    finally:
        slot.busy = False
    if slot.retired:
        _discard(digest)
    return UnitResult(collected.records, outcome.skipped_pairs, logs)


def retire(digest: str) -> None:
    """The run is over: forget its plan and stop its idle pools (a busy one stops after its task)."""
    with _lock:
        _plans.pop(digest, None)
        mine = [(key, slot) for key, slot in _slots.items() if key[0] == digest]
        for key, slot in mine:
            slot.retired = True
            if not slot.busy:
                del _slots[key]
    for _, slot in mine:
        if not slot.busy:
            slot.pool.close()


def _slot(digest: str) -> _Slot:
    """This thread's pool for the run, started on first use. A thread holds one run's pool at a time:
    starting one closes the thread's pools of other runs (idle, since the thread is here)."""
    key = (digest, threading.get_ident())
    with _lock:
        slot = _slots.get(key)
        plan = _plans.get(digest)
        stale = [k for k in _slots if k[1] == key[1] and k[0] != digest] if slot is None else []
        old = [_slots.pop(k) for k in stale]
    for other in old:
        other.pool.close()
    if slot is not None:
        return slot
    if plan is None:
        raise RuntimeError(f"this dask worker has no regbench run {digest} (its plug-in did not reach it)")
    _allow_children()
    adopt_entry_tables(plan.entries)
    prepared = replace(plan.prepared, dataset=open_dataset(plan.prepared.spec))
    pool = LocalPool(prepared, plan.limits)
    pool.on_started = _publisher(digest)
    setup_times = pool.start()
    slot = _Slot(pool, prepared, setup_times)
    with _lock:
        _slots[key] = slot
    return slot


def _discard(digest: str) -> None:
    with _lock:
        slot = _slots.pop((digest, threading.get_ident()), None)
    if slot is not None:
        slot.pool.close()


def _allow_children() -> None:
    """Let this (daemonic) dask worker start the pool's processes.

    A nanny starts its worker as a daemonic process (``distributed.worker.daemon``, true by default), and
    multiprocessing refuses children to daemonic processes so that none outlives them. The pool's
    processes cannot: they are forked from a fork server that exits with this process, and each is
    SIGKILLed by the kernel when the fork server goes (see :mod:`regbench.harness.run.executors.worker`).
    """
    multiprocessing.current_process()._config["daemon"] = False  # type: ignore[attr-defined]


class _Collected:
    """The store a task's pool writes to: it keeps the records for the parent (jobs are all new to it)."""

    def __init__(self) -> None:
        self.records: list[Record] = []

    def keys(self) -> set[str]:
        return set()

    def add(self, record: Record) -> None:
        self.records.append(record)


# -------------------------------------------------------------------------------------------------
# The regbench log of a task goes back with its result (the parent writes run.log), not to the dask
# worker's stderr.

_buffers: dict[int, list[tuple[int, str, str]]] = {}


class _ToTask(logging.Handler):
    """Appends each regbench log record to the buffer of the task thread that logged it."""

    def emit(self, record: logging.LogRecord) -> None:
        buffer = _buffers.get(record.thread or 0)
        if buffer is not None:
            buffer.append((record.levelno, record.name, record.getMessage()))


def _route_logs_to_tasks() -> None:
    logger = logging.getLogger("regbench")
    if not any(isinstance(h, _ToTask) for h in logger.handlers):
        logger.addHandler(_ToTask(logging.DEBUG))
        logger.setLevel(logging.DEBUG)
        logger.propagate = False


@contextmanager
def _captured_logs() -> Iterator[list[tuple[int, str, str]]]:
    buffer: list[tuple[int, str, str]] = []
    _buffers[threading.get_ident()] = buffer
    try:
        yield buffer
    finally:
        _buffers.pop(threading.get_ident(), None)
