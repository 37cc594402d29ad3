"""The fork server that worker processes are forked from (multiprocessing's ``forkserver``).

It is a fresh interpreter, exec'd once per parent process, single-threaded, that imports the worker
module and the run's registrar modules (with them Open3D / torch, as they need) once; every worker is then
a fork of it: milliseconds, no second interpreter start-up, and never a fork of a process whose OpenMP /
Open3D / torch threads are running. It lives as long as this process.

:func:`warm_up` starts it early, so that its imports overlap this process's own planning. This module
imports nothing heavy, so calling it costs nothing but the start of that process.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Sequence
from typing import Any

WORKER_MODULE = "regbench.harness.run.executors.worker"


def preload(modules: Sequence[str] = ()) -> list[str]:
    """What the fork server imports when it starts: the worker module, ``modules`` (the run's registrar
    modules: they import Open3D / torch themselves), Open3D and torch when this process has them, the
    built-in plug-in modules this process has imported, and what every job's metrics import
    (:data:`_JOB_MODULES`). (A module that fails to import is skipped.)"""
    loaded = [m for m in ("open3d", "torch") if m in sys.modules]
    plugins = sorted(m for m in sys.modules if m.startswith(("regbench.methods.", "regbench.datasets.")))
    # Every job's metrics need scipy.spatial, which regbench imports lazily (a light CLI start): imported
    # here once, not in each fresh worker's first job (~0.3 s each, inside the run).
    return list(dict.fromkeys([WORKER_MODULE, *modules, *loaded, *plugins, *_JOB_MODULES]))


#: Modules every job imports (lazily in regbench), preloaded so that no worker's first job pays for them.
_JOB_MODULES = ("scipy.spatial",)


def context(modules: Sequence[str] = ()) -> Any:
    """The forkserver multiprocessing context (its preload set; that takes effect when it starts)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(preload(modules))
    return ctx


#: Set in the fork server's environment when it starts: the worker module, imported there, then makes it
#: ignore SIGTERM (see :func:`ensure_running`).
FORK_SERVER_ENV = "REGBENCH_FORK_SERVER"


def ensure_running() -> None:
    """Start the fork server if it is not running (returns at once, without waiting for its imports).

    It is started marked (:data:`FORK_SERVER_ENV`) so that it ignores SIGTERM as it ignores SIGINT: a
    cluster scheduler's SIGTERM or a terminal's Ctrl-C reaches the whole process group, and the fork
    server must not die of it, for its workers die with it. It ends when this process does.
    """
    from multiprocessing import forkserver

    previous = os.environ.get(FORK_SERVER_ENV)
    os.environ[FORK_SERVER_ENV] = "1"
    try:
        forkserver.ensure_running()
    finally:
        if previous is None:
            del os.environ[FORK_SERVER_ENV]
        else:
            os.environ[FORK_SERVER_ENV] = previous


def warm_up(modules: Sequence[str] = ()) -> None:
    """Start the fork server now (if it is not running), preloading ``modules`` too."""
    context(modules)
    ensure_running()
