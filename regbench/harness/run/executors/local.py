"""The ``local`` executor: ``--jobs N`` isolated worker processes on this machine (the parent side; the
child side is :mod:`regbench.harness.run.executors.worker`).

The parent hands out work one job at a time, so it always knows which job each worker runs: a job that
outlives ``--timeout`` is recorded ``timeout`` and its worker killed; a worker that dies (a signal,
``os._exit``, ``sys.exit``) or is killed past ``--max-memory`` (its resident memory, sampled from here by
:mod:`regbench.harness.run.executors.memory`) has its job recorded ``failed`` with the reason;
either way the rest of that worker's unit goes back to the front of the queue for a fresh worker, and
the run goes on. A unit is one (pair, cell, repeat): a worker keeps the pair it loaded, so a unit's jobs
load and perturb it once, and an idle worker prefers a unit of the pair it holds.

Workers are forked from the fork server of :mod:`regbench.harness.run.executors.forkserver`, so a worker
starts with a fork, not a new interpreter, and never from a process whose OpenMP / Open3D threads run.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
import types
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any

from regbench.errors import ConfigError
from regbench.harness.run.execute import Outcome, ProgressCallback, base_record, work_units, write_record
from regbench.harness.run.executors import forkserver
from regbench.harness.run.executors.execution import Execution, format_size
from regbench.harness.run.executors.memory import MemoryWatch, Watched, human_size, workable_limit
from regbench.harness.run.executors.worker import WorkerPlan, describe_exit
from regbench.harness.run.plan import Job, PreparedRun, for_worker
from regbench.harness.run.store import RecordStore
from regbench.harness.spec.registry import entry_tables
from regbench.harness.spec.threads import usable_cores
from regbench.perturb import PerturbationSpec
from regbench.types import Record

log = logging.getLogger("regbench")

#: Longest wait between checks of the deadlines and the stop flag, in seconds.
_POLL_S = 0.5


@dataclass
class _Worker:
    """One worker process as the parent sees it."""

    proc: Any  # a multiprocessing ForkServerProcess
    conn: Connection
    setup_times: dict[str, float] = field(default_factory=dict)
    unit: deque[Job] = field(default_factory=deque)  # the rest of its unit, after ``job``
    job: Job | None = None  # the job it runs now
    started: float = 0.0  # time.monotonic() when ``job`` was sent
    pair_fields: dict[str, Any] = field(default_factory=dict)  # what the worker said of the job's pair
    pair_id: str | None = None  # the pair it holds loaded
    done: int = 0  # jobs it has finished
    memory: Watched | None = None  # its RSS as the memory watch sees it (with --max-memory)


@contextmanager
def _without_main() -> Iterator[None]:
    """Hide this process's ``__main__`` while a worker starts: multiprocessing would otherwise re-run the
    main script (the console script, pytest) in every worker; a worker runs regbench code only."""
    main = sys.modules["__main__"]
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


class LocalPool:
    """``execution.jobs`` worker processes running the jobs of one run (or of every round of a sweep)."""

    def __init__(self, prepared: PreparedRun, execution: Execution) -> None:
        self.prepared = prepared
        self.execution = execution
        self.workers: list[_Worker] = []
        self.pinned_cores: list[int] | None = None
        limit = execution.max_memory
        self._memory = None if limit is None else MemoryWatch(limit)
        self._plan: WorkerPlan | None = None
        self._count = 0
        #: Called (in the thread running :meth:`run`) with a job and its pair's fields (T_init, T_gt, sizes,
        #: perturbation …) when its worker says its registrar starts; the dask executor forwards them
        #: to the parent, so a job whose whole dask worker is lost still has them in its record.
        self.on_started: Callable[[Job, dict[str, Any]], None] | None = None

    # ---------------------------------------------------------------------------------------------
    # Workers

    def start(self) -> dict[str, float]:
        """Start the workers and wait until each has run its registrars' ``setup`` (a failed one goes into
        ``prepared.setup_failures``); ConfigError when a worker cannot start. Returns the first worker's
        setup seconds per label."""
        jobs, threads = self.execution.jobs, self.prepared.threads
        if jobs * threads > len(usable_cores()):
            log.warning(
                "--jobs %d × --threads %d is more threads than the %d cores this process may use: the jobs "
                "share cores (slower, same records)",
                jobs,
                threads,
                len(usable_cores()),
            )
        self._plan = WorkerPlan(
            for_worker(self.prepared),
            dict(os.environ),
            entry_tables(),
        )
        try:
            started = [self._spawn() for _ in range(self.execution.jobs)]
            for worker in started:
                self._await_ready(worker)
                self.workers.append(worker)
        except BaseException:
            for worker in started:
                _kill(worker)
            self.close()
            raise
        return self.workers[0].setup_times

    def _spawn(self) -> _Worker:
        from regbench.harness.run.executors.worker import main as worker_main

        ctx = forkserver.context()
        forkserver.ensure_running()  # (again, if it died): marked, so that it outlives a SIGTERM
        here, there = ctx.Pipe(duplex=True)
        self._count += 1
        proc = ctx.Process(
            target=worker_main, args=(there, self._plan), name=f"regbench-worker-{self._count}", daemon=True
        )
        with _without_main():
            proc.start()
        there.close()
        worker = _Worker(proc, here)
        if self._memory is not None:
            worker.memory = self._memory.watch(proc.pid)
        return worker

    def _await_ready(self, worker: _Worker) -> None:
        while True:
            try:
                message = worker.conn.recv()
            except (EOFError, OSError):
                worker.proc.join(5)
                if worker.memory is not None and worker.memory.killed:
                    raise self._too_small(worker.memory.peak, starting=True) from None
                raise ConfigError(
                    f"a worker process ended while starting: {describe_exit(worker.proc.exitcode)}",
                    hint="run with --in-process to see the error in this process",
                ) from None
            if message[0] == "log":
                _relog(message)
            elif message[0] == "setup_failed":
                raise ConfigError(message[1], hint=message[2])
            else:  # ready
                worker.setup_times, cores = message[1], message[2]
                self.prepared.setup_failures.update(message[3])  # its jobs are failed records
                if cores is not None:
                    self.pinned_cores = sorted({*(self.pinned_cores or []), *cores})
                self._arm(worker)
                return

    def _arm(self, worker: _Worker) -> None:
        """A worker has started: hold it to --max-memory, or refuse the limit when starting took more."""
        if self._memory is None or worker.memory is None:
            return
        self._memory.sample_now(worker.memory)
        if worker.memory.peak > self._memory.limit:
            raise self._too_small(worker.memory.peak, starting=False)
        self._memory.arm(worker.memory)

    def _too_small(self, peak: int, *, starting: bool) -> ConfigError:
        """The one line for a --max-memory under what a worker needs before its first job."""
        assert self._memory is not None
        limit = format_size(self._memory.limit)
        if starting:  # killed at the start ceiling: the need is above what was seen
            return ConfigError(
                f"--max-memory {limit}: a worker's resident memory passed {human_size(peak)} while it "
                f"started, before any job (imports, registrars' setup, the dataset)",
                hint=f"give --max-memory well above {format_size(workable_limit(peak))}",
            )
        return ConfigError(
            f"--max-memory {limit} is below what a worker needs before any job: its resident memory "
            f"reached {human_size(peak)} while it started (imports, registrars' setup, the dataset); "
            f"the smallest workable limit is --max-memory {format_size(workable_limit(peak))}",
            hint="jobs need memory on top of that: give them room",
        )

    def _drop(self, worker: _Worker, queue: deque[deque[Job]]) -> None:
        """Drop a worker (dead, killed or retired); the rest of its unit goes back to the queue's front,
        for the next idle worker (a fresh one is started while there is work)."""
        if worker.unit:
            queue.appendleft(worker.unit)
            worker.unit = deque()
        self.workers.remove(worker)
        worker.conn.close()
        if self._memory is not None:
            self._memory.forget(worker.memory)

    def close(self) -> None:
        """Tell every worker to exit and reap it (killing one that does not exit within 2 s)."""
        for worker in self.workers:
            with suppress(OSError):
                worker.conn.send(("exit",))
        for worker in self.workers:
            worker.proc.join(2.0)
            if worker.proc.is_alive():
                _kill(worker)
            worker.conn.close()
        self.workers = []
        if self._memory is not None:
            self._memory.close()

    # ---------------------------------------------------------------------------------------------
    # Jobs

    def run(
        self,
        prepared: PreparedRun,
        store: RecordStore,
        *,
        on_record: ProgressCallback | None,
        stop: threading.Event | None,
    ) -> Outcome:
        """Run the jobs of ``prepared`` not yet in ``store``; the parent (this process) writes each record.

        Once ``stop`` is set no job is handed out; the jobs running finish (or time out) and are recorded,
        then KeyboardInterrupt is raised.
        """
        outcome = Outcome(stop=stop)
        queue: deque[deque[Job]] = deque(deque(unit) for unit in work_units(prepared, store.keys()))
        cells = {c.canonical(): c for c in prepared.cells}  # a sweep's rounds add cells

        def write(job: Job, record: Record, pair_skipped: bool = False) -> None:
            write_record(store, outcome, record, job, on_record, pair_skipped=pair_skipped)

        while True:
            stopping = stop is not None and stop.is_set()
            if not stopping:
                self._dispatch(queue, cells)
            busy = [w for w in self.workers if w.job is not None]
            if not busy:
                if stopping and (queue or any(w.unit for w in self.workers)):
                    raise KeyboardInterrupt
                if not queue:
                    return outcome
                continue
            self._wait(busy, prepared, queue, write)

    def _dispatch(self, queue: deque[deque[Job]], cells: dict[str, PerturbationSpec]) -> None:
        """Give every idle worker its next job: the rest of its unit, else a unit of the pair it holds,
        else the next unit; start workers to replace the ones lost while there is work."""
        while len(self.workers) < self.execution.jobs and queue:
            worker = self._spawn()
            try:
                self._await_ready(worker)
            except BaseException:
                _kill(worker)
                raise
            self.workers.append(worker)
        for worker in list(self.workers):
            if worker.job is not None:
                continue
            if not worker.unit:
                if not queue:
                    continue
                worker.unit = _take(queue, worker.pair_id)
            job = worker.unit.popleft()
            try:
                worker.conn.send(("job", job, cells[job.cell]))
            except OSError:  # it died while idle (nothing of ours was running): put the job back
                worker.unit.appendleft(job)
                worker.proc.join(1.0)
                self._drop(worker, queue)
                continue
            worker.job, worker.started, worker.pair_id = job, time.monotonic(), job.pair_id
            worker.pair_fields = {}
            if self._memory is not None and worker.memory is not None:
                self._memory.reset_peak(worker.memory)

    def _wait(self, busy: list[_Worker], prepared: PreparedRun, queue: deque[deque[Job]], write: Any) -> None:
        """Wait for a record, a worker's death or a deadline, and record what happened."""
        timeout = self.execution.timeout
        now = time.monotonic()
        wake = _POLL_S
        if timeout is not None:
            wake = min(wake, max(0.0, min(w.started + timeout for w in busy) - now))
        ready = set(wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], wake))
        now = time.monotonic()
        for worker in busy:
            job = worker.job
            assert job is not None
            if worker.conn in ready and self._receive(worker, write):
                if worker.job is None:
                    self._retire_if_due(worker, queue)
                continue  # its record is written (or it sent log lines only and runs on)
            if worker.conn in ready or worker.proc.sentinel in ready:  # ended without a record
                worker.proc.join(5.0)
                kind, reason = self._death(worker)
                log.warning("%s on pair %s failed: %s", job.label, job.pair_id, reason)
                write(job, self._error_record(prepared, worker, "failed", kind, reason, now))
            elif timeout is not None and now >= worker.started + timeout:
                _kill(worker)
                reason = f"no result within --timeout {timeout:g} s; its worker was killed"
                log.warning("%s on pair %s: %s", job.label, job.pair_id, reason)
                write(job, self._error_record(prepared, worker, "timeout", "Timeout", reason, now))
            else:
                continue
            self._drop(worker, queue)

    def _death(self, worker: _Worker) -> tuple[str, str]:
        """The error type and reason of a worker that ended without its job's record."""
        watched = worker.memory
        if self._memory is not None and watched is not None and watched.killed:
            limit = format_size(self._memory.limit)
            peak = human_size(watched.peak)
            return "MemoryError", f"over --max-memory {limit} (peak RSS {peak}); its worker was killed"
        return "WorkerDied", describe_exit(worker.proc.exitcode)

    def _receive(self, worker: _Worker, write: Any) -> bool:
        """Read what a worker sent; True unless it ended (EOF) before sending its job's record."""
        try:
            while worker.conn.poll():
                message = worker.conn.recv()
                if message[0] == "log":
                    _relog(message)
                    continue
                if message[0] == "started":  # its registrar runs now: keep the pair's fields for a death
                    worker.pair_fields = message[1]
                    if self.on_started is not None and worker.job is not None:
                        self.on_started(worker.job, message[1])
                    continue
                if message[0] == "error":
                    log.debug("traceback in the worker process:\n%s", message[2])
                    raise WorkerError(f"{message[1]} (in a worker process; its traceback is in run.log)")
                _, record, pair_skipped = message
                job, worker.job = worker.job, None
                worker.done += 1
                write(job, record, pair_skipped)
                return True
        except (EOFError, OSError):
            return False
        return True

    def _retire_if_due(self, worker: _Worker, queue: deque[deque[Job]]) -> None:
        """``--recycle-workers K``: a worker that has run K jobs exits; a fresh one takes its place."""
        k = self.execution.recycle_workers
        if k is None or worker.done < k:
            return
        with suppress(OSError):
            worker.conn.send(("exit",))
        worker.proc.join(2.0)
        _kill(worker)
        self._drop(worker, queue)

    def _error_record(
        self, prepared: PreparedRun, worker: _Worker, status: str, kind: str, reason: str, now: float
    ) -> Record:
        job = worker.job
        assert job is not None
        fields = {
            **worker.pair_fields,  # T_init, T_gt, sizes… when the worker got as far as the registrar
            "time_setup_s": worker.setup_times.get(job.label),
            "time_register_s": now - worker.started,
        }
        return base_record(prepared, job, status=status, error_type=kind, error_message=reason, **fields)


class WorkerError(Exception):
    """An error outside any registrar in a worker (a dataset plug-in's bug, a harness bug): it ends the run
    as ``crashed``, as it would in this process."""


def _take(queue: deque[deque[Job]], pair_id: str | None) -> deque[Job]:
    """The first unit of ``pair_id`` in the queue (its pair is loaded already), else the first unit."""
    if pair_id is not None:
        for i, unit in enumerate(queue):
            if unit[0].pair_id == pair_id:
                del queue[i]
                return unit
    return queue.popleft()


def _kill(worker: _Worker) -> None:
    if worker.proc.is_alive():
        worker.proc.kill()
    worker.proc.join(5.0)


def _relog(message: tuple[Any, ...]) -> None:
    _, level, name, text = message
    logging.getLogger(name).log(level, "%s", text)
