"""The ``dask`` executor: the jobs of a run on a ``dask.distributed`` cluster (the parent side; the
worker side is :mod:`regbench.harness.run.executors.dask_tasks`).

``--executor dask --scheduler tcp://HOST:PORT`` connects to a running scheduler (workers on any number
of machines); ``--executor dask`` alone starts a ``LocalCluster`` of ``--jobs`` single-threaded worker
processes on this machine. Tasks are small: the run reaches each worker once (a worker plug-in) and a
task names the jobs of one unit (pair, cell, repeat); the workers load the pairs themselves, so a file
dataset's folder must be reachable under the same path from every worker (generated datasets need
nothing). On each worker the jobs run in the ``local`` executor's isolated processes, so crashes,
``--timeout`` and ``--max-memory`` become the same records as with ``--executor local``.

The parent submits a few tasks per worker thread at a time (so Ctrl-C has little to wait for) and is the
only writer of the store: it writes each record as its task's result arrives, once per job key. A task
whose dask worker is lost is re-run by the scheduler on another worker, up to the scheduler's
``allowed-failures`` (:data:`ALLOWED_FAILURES` for the ``LocalCluster``); past that its jobs are recorded
``failed`` (``WorkerLost``) and the run goes on.
"""

from __future__ import annotations

import hashlib
import logging
import pickle
import queue
import threading
import time
from collections import Counter, deque
from contextlib import suppress
from itertools import chain
from typing import Any

from regbench.errors import ConfigError, RegbenchError
from regbench.harness.run.execute import Outcome, ProgressCallback, base_record, work_units, write_record
from regbench.harness.run.executors.execution import Execution
from regbench.harness.run.plan import Job, PreparedRun, for_worker
from regbench.harness.run.store import RecordStore
from regbench.harness.spec.registry import entry_tables

log = logging.getLogger("regbench")

#: Times the LocalCluster's scheduler runs a task again after the worker running it died.
ALLOWED_FAILURES = 3
#: Tasks in flight per worker thread (one running, one ready, so a worker never waits on the parent).
TASKS_PER_THREAD = 2
#: Seconds to wait for a worker when the cluster has none (at the start, or all lost during a run).
WAIT_FOR_WORKERS_S = 60.0
#: Longest wait for a result between checks of the stop flag, in seconds.
_POLL_S = 0.5


def import_distributed() -> Any:
    """``dask.distributed``, or a one-line ConfigError saying how to install it."""
    try:
        import distributed
    except ImportError:
        raise ConfigError(
            "--executor dask needs dask.distributed, which is not installed",
            hint='pip install "regbench[dask]" (or: pip install "dask[distributed]")',
        ) from None
    return distributed


class DaskExecutor:
    """The jobs of one run (or of every round of a sweep) as tasks of a dask cluster."""

    def __init__(self, prepared: PreparedRun, execution: Execution) -> None:
        self.prepared = prepared
        self.execution = execution
        self.pinned_cores: list[int] | None = None  # each machine pins its own (--pin-cores)
        self.client: Any = None
        self.cluster: Any = None
        self.digest = ""
        self._plugin: str | None = None
        self._inflight: dict[Any, list[Job]] = {}
        #: Pair fields of the jobs in flight whose registrar has started (job key → fields), from the
        #: workers' start events; what a job lost with its dask worker is recorded with.
        self._started: dict[str, dict[str, Any]] = {}
        self._started_lock = threading.Lock()

    @property
    def address(self) -> str:
        return self.execution.scheduler or "a LocalCluster"

    # ---------------------------------------------------------------------------------------------
    # Cluster

    def start(self) -> dict[str, float]:
        """Connect (or start a LocalCluster), hand the run to every worker and start one pool per worker
        (its registrars' ``setup`` run there); ConfigError naming the address or the registrar when that
        fails. Returns the first worker's setup seconds per label."""
        distributed = import_distributed()
        from regbench.harness.run.executors.dask_tasks import DaskPlan, RunPlugin, start_topic, warm

        try:
            self._connect(distributed)
            light = for_worker(self.prepared)
            limits = Execution(
                timeout=self.execution.timeout,
                max_memory=self.execution.max_memory,
                recycle_workers=self.execution.recycle_workers,
            )
            entries = entry_tables()
            self.digest = hashlib.sha256(pickle.dumps((light, entries, limits))).hexdigest()[:16]
            plugin = RunPlugin(DaskPlan(self.digest, light, entries, limits))
            self.client.subscribe_topic(start_topic(self.digest), self._on_started)
            self.client.register_plugin(plugin)
            self._plugin = plugin.name
            workers = list(self.client.scheduler_info(n_workers=-1)["workers"])
            futures = [
                self.client.submit(warm, self.digest, workers=[w], allow_other_workers=False, pure=False)
                for w in workers
            ]
            answers = self.client.gather(futures)
        except BaseException:
            self.close()
            raise
        for answer in answers:
            if answer[0] == "setup_failed":
                self.close()
                raise ConfigError(answer[1], hint=answer[2])
        self.prepared.setup_failures.update(answers[0][2])  # their jobs are failed records
        return answers[0][1]

    def _on_started(self, event: tuple[float, Any]) -> None:
        """A worker's start event (on the client's event loop): keep the job's pair fields until its
        task's result arrives. The payload is a pickle from this run's own workers, as dask's are."""
        key, fields = pickle.loads(event[1])
        with self._started_lock:
            self._started[key] = fields

    def _pair_fields(self, unit: list[Job]) -> dict[str, dict[str, Any]]:
        """The kept pair fields of a finished unit's jobs (job key → fields), forgotten here."""
        with self._started_lock:
            return {job.key: f for job in unit if (f := self._started.pop(job.key, None)) is not None}

    def _connect(self, distributed: Any) -> None:
        import dask

        if self.execution.scheduler is None:
            with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
                self.cluster = distributed.LocalCluster(
                    n_workers=self.execution.jobs,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",  # a free port: never the 8787 of another cluster
                    memory_limit=0,  # --max-memory is the limit; the nanny must not restart workers itself
                )
            self.client = distributed.Client(self.cluster)
            return
        address = self.execution.scheduler
        timeout = dask.config.get("distributed.comm.timeouts.connect")
        try:
            self.client = distributed.Client(address, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(
                f"--scheduler {address}: no dask scheduler answered ({type(exc).__name__}: {exc})",
                hint="start one with `dask scheduler` and pass the address it prints",
            ) from None
        try:
            self.client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS_S)
        except TimeoutError:
            raise ConfigError(
                f"--scheduler {address}: no dask worker connected within {WAIT_FOR_WORKERS_S:g} s",
                hint=f"start one on each machine: dask worker {address} --nthreads 1",
            ) from None

    def close(self) -> None:
        """Cancel what is still in flight, stop the run's pools on the workers and disconnect (closing
        the LocalCluster this executor started)."""
        if self.client is not None:
            with suppress(Exception):
                if self._inflight:
                    self.client.cancel(list(self._inflight))
                self._inflight = {}
                if self._plugin is not None and self.cluster is None:
                    self.client.unregister_worker_plugin(self._plugin)
            with suppress(Exception):
                self.client.close()
            self.client = None
        if self.cluster is not None:
            with suppress(Exception):
                self.cluster.close()
            self.cluster = None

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
        """Run the jobs of ``prepared`` not yet in ``store``; this process writes each record, once.

        Once ``stop`` is set no task is submitted and the ones not yet running are cancelled; the running
        ones finish and are recorded, then KeyboardInterrupt is raised.
        """
        from regbench.harness.run.executors.dask_tasks import UnitResult, run_unit

        outcome = Outcome(stop=stop)
        written = store.keys()
        units = deque(work_units(prepared, written))
        cells = {c.canonical(): c for c in prepared.cells}  # a sweep's rounds add cells
        results: queue.Queue[Any] = queue.Queue()
        window, checked = self._window(), time.monotonic()
        idle_since: float | None = None  # since when the cluster has had no worker
        cancelled = False

        def write(job: Job, record: Any, pair_skipped: bool = False) -> None:
            if job.key in written:  # a task run twice (its first worker lost after finishing)
                log.debug("%s: a second record from the cluster, dropped", job.key)
                return
            written.add(job.key)
            write_record(store, outcome, record, job, on_record, pair_skipped=pair_skipped)

        while True:
            stopping = stop is not None and stop.is_set()
            if stopping and not cancelled:
                cancelled = self._cancel_queued()
            if not stopping:
                if time.monotonic() - checked > 2.0:  # workers come and go
                    window, checked = self._window(), time.monotonic()
                    idle_since = None if window else (idle_since or checked)
                    if idle_since is not None and checked - idle_since > WAIT_FOR_WORKERS_S:
                        raise RegbenchError(
                            f"the dask cluster at {self.address} has had no worker for "
                            f"{WAIT_FOR_WORKERS_S:g} s",
                            hint="start workers (dask worker ADDR --nthreads 1), then --resume the run",
                        )
                while units and len(self._inflight) < max(1, window):
                    unit = units.popleft()
                    needed = [cells[c] for c in dict.fromkeys(job.cell for job in unit)]
                    future = self.client.submit(run_unit, self.digest, unit, needed, pure=False)
                    self._inflight[future] = unit
                    future.add_done_callback(results.put)
            if not self._inflight:
                if stopping and (units or cancelled):
                    raise KeyboardInterrupt
                if not units:
                    return outcome
                continue
            try:
                future = results.get(timeout=_POLL_S)
            except queue.Empty:
                continue
            unit = self._inflight.pop(future, None)
            if unit is None:  # cancelled by us
                continue
            result = self._result(future, unit, prepared)
            if isinstance(result, UnitResult):
                self._write_unit(result, unit, write)
            else:
                for job, record in result:
                    write(job, record)

    def _window(self) -> int:
        """Tasks to keep in flight: :data:`TASKS_PER_THREAD` per worker thread (0: no worker now)."""
        threads = sum(self.client.nthreads().values())
        if threads == 0:
            log.warning("the dask cluster at %s has no worker now; waiting for one", self.address)
        return TASKS_PER_THREAD * threads

    def _cancel_queued(self) -> bool:
        """Cancel the tasks in flight that no worker has started (their jobs stay for --resume)."""
        running = set(chain.from_iterable(self.client.processing().values()))
        queued = [f for f in self._inflight if f.key not in running]
        if queued:
            self.client.cancel(queued)
            for future in queued:
                del self._inflight[future]
        return bool(queued)

    def _result(self, future: Any, unit: list[Job], prepared: PreparedRun) -> Any:
        """A task's :class:`UnitResult`; for a task the scheduler gave up on (every worker that ran it was
        lost), a ``failed`` record per job; any other error of a task is raised (it ends the run, as a
        worker's error does with ``--executor local``)."""
        from distributed.scheduler import KilledWorker

        status = future.status
        fields = self._pair_fields(unit)
        if status == "finished":
            return future.result()
        if status == "cancelled":
            raise RegbenchError(
                f"the dask scheduler at {self.address} dropped a task (is it still running?)",
                hint="continue with --resume once the cluster is back",
            )
        exc = future.exception()
        if isinstance(exc, KilledWorker):
            tries = getattr(exc, "allowed_failures", None)
            reason = "its dask worker was lost while running it" + (
                f", on each of {tries + 1} tries" if isinstance(tries, int) else ", on every try"
            )
            log.warning("%d job(s) of pair %s failed: %s", len(unit), unit[0].pair_id, reason)
            # Pair fields (T_init, T_gt, sizes …) for the jobs whose registrar had started, as a local
            # worker's death keeps them; the rest of the unit had not started on its last try.
            return [
                (
                    job,
                    base_record(
                        prepared,
                        job,
                        status="failed",
                        error_type="WorkerLost",
                        error_message=reason,
                        **fields.get(job.key, {}),
                    ),
                )
                for job in unit
            ]
        raise exc

    def _write_unit(self, result: Any, unit: list[Job], write: Any) -> None:
        for level, name, text in result.logs:
            logging.getLogger(name).log(level, "%s", text)
        jobs = {job.key: job for job in unit}
        flags = Counter(result.skipped_pairs)
        for record in result.records:
            first_skip = record.status == "skipped" and flags[record.pair_id] > 0
            flags[record.pair_id] -= first_skip
            write(jobs[record.job_key], record, first_skip)
