"""The worker process of the ``local`` executor (the child side; the parent side is
:mod:`regbench.harness.run.executors.local`).

A worker is forked from multiprocessing's fork server, a fresh, single-threaded interpreter that has
imported this module (and Open3D / torch when the parent uses them) once, so a worker starts in
milliseconds and is never forked from a process whose OpenMP or Open3D threads are running. It then:
takes the parent's environment, sets its threads (and pins its cores with ``--pin-cores``), builds the
registrars, opens the dataset and runs each registrar's ``setup`` once (timed apart), says ``ready``,
and runs the jobs the parent sends, one at a time, sending back each record and its log lines. It never
writes the store, and sets no limit on itself: ``--max-memory`` is kept by the parent, which samples the
worker's resident memory (:mod:`regbench.harness.run.executors.memory`). It exits when the parent says so,
when the parent's end of the pipe closes, or (Linux) with SIGKILL as soon as the fork server, which
lives exactly as long as the parent, is gone: a killed parent leaves no worker behind.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
import traceback
from contextlib import suppress
from dataclasses import dataclass
from multiprocessing.connection import Connection

from regbench.errors import RegbenchError
from regbench.harness.run.execute import JobRunner
from regbench.harness.run.executors.forkserver import FORK_SERVER_ENV
from regbench.harness.run.plan import PreparedRun, rebuild, setup_registrars
from regbench.harness.spec.registry import PluginEntry, adopt_entry_tables

#: prctl(2) option that sends the calling process a signal when its parent thread dies (Linux).
_PR_SET_PDEATHSIG = 1

if os.environ.pop(FORK_SERVER_ENV, None) == "1":
    # Imported by the fork server as it starts (its preload): it ignores SIGTERM (multiprocessing already
    # makes it ignore SIGINT), so a signal to the whole process group leaves the decision to the parent.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


@dataclass(frozen=True)
class WorkerPlan:
    """Everything a worker is started with (pickled to it once)."""

    prepared: PreparedRun  # as :func:`regbench.harness.run.plan.for_worker` leaves it
    env: dict[str, str]
    entries: dict[str, dict[str, PluginEntry]]  # the parent's plug-in tables


def main(conn: Connection, plan: WorkerPlan) -> None:
    """The worker's life: start up, say ready (or why not), then run jobs until told to stop (or until
    the parent is gone: then it just ends)."""
    with suppress(EOFError, BrokenPipeError, ConnectionResetError):  # the parent is gone: nobody to tell
        _serve(conn, plan)


def _serve(conn: Connection, plan: WorkerPlan) -> None:
    # Ctrl-C and a scheduler's SIGTERM reach the whole process group: the parent decides (it lets the
    # jobs running finish, or kills the workers).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _let_fork_server_go()
    _die_with_parent()
    os.environ.clear()
    os.environ.update(plan.env)  # the fork server has the parent's environment of when it started
    os.dup2(2, 1)  # native libraries print to stdout: keep the parent's stdout for its data
    _forward_logs(conn)
    adopt_entry_tables(plan.entries)
    try:
        prepared = rebuild(plan.prepared)
        setup_times = setup_registrars(prepared)
    except RegbenchError as exc:
        conn.send(("setup_failed", exc.message, exc.hint))
        return
    except Exception as exc:  # a plug-in's bug while building or opening: the parent reports it
        logging.getLogger("regbench").debug("worker start-up failed:\n%s", traceback.format_exc())
        conn.send(("setup_failed", f"worker start-up failed: {type(exc).__name__}: {exc}", None))
        return
    setting = prepared.thread_setting
    cores = None if setting is None else setting.pinned_cores
    conn.send(("ready", setup_times, cores, prepared.setup_failures))  # failed setups: failed records
    runner = JobRunner(prepared, setup_times, set())
    runner.on_start = lambda fields: conn.send(("started", fields))
    while True:
        message = conn.recv()
        if message[0] == "exit":
            return
        _, job, cell = message
        try:
            record, pair_skipped = runner.run(job, cell)
        except Exception as exc:  # not a registrar's (those are records): a dataset plug-in's or our bug
            conn.send(("error", f"{type(exc).__name__}: {exc}", traceback.format_exc()))
            return
        conn.send(("record", record, pair_skipped))


def _let_fork_server_go() -> None:
    """Close our copy of the fork server's "alive" pipe: multiprocessing hands every child the parent's
    write end (for grandchildren), and the fork server ends only when every copy is closed, so a worker
    in a long job would keep it, and with it itself, alive after the parent died."""
    from multiprocessing import forkserver

    server = forkserver._forkserver  # private, but the one handle on it; present since Python 3.4
    fd = getattr(server, "_forkserver_alive_fd", None)
    if fd is not None:
        with suppress(OSError):
            os.close(fd)
        server._forkserver_alive_fd = None


def _die_with_parent() -> None:
    """Be killed when the fork server (our parent, alive exactly as long as the regbench parent) dies.

    On Linux the kernel does it (PR_SET_PDEATHSIG, even while a registrar holds the GIL in native code);
    elsewhere a watchdog thread polls the parent pid. Either way a SIGKILLed run leaves no worker.
    """
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the call
            os._exit(1)
        return

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="regbench-parent-watch", daemon=True).start()


class _ToParent(logging.Handler):
    """Sends each log record of the regbench logger to the parent (which writes run.log and the console)."""

    def __init__(self, conn: Connection) -> None:
        super().__init__(logging.DEBUG)
        self.conn = conn

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if record.exc_info:
            text += "\n" + "".join(traceback.format_exception(*record.exc_info))
        with suppress(OSError):  # the parent is gone: nothing to tell
            self.conn.send(("log", record.levelno, record.name, text))


def _forward_logs(conn: Connection) -> None:
    logger = logging.getLogger("regbench")
    for handler in list(logger.handlers):
        logger.removeHandler(handler)
    logger.addHandler(_ToParent(conn))
    logger.setLevel(logging.DEBUG)
    logger.propagate = False


def describe_exit(exitcode: int | None) -> str:
    """``worker died (SIGSEGV)`` for a signal, ``worker exited with exit code 3`` for an exit."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"worker died ({name})"
    return f"worker exited with exit code {exitcode}"
