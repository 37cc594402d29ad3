"""The fork server that worker processes are forked from (multiprocessing's ``forkserver``).

It is a fresh interpreter, exec'd once per parent process, single-threaded, that imports the worker
module and Open3D (and torch, and the built-in registrar / dataset modules, when this process has them)
once; every worker is then a fork of it: milliseconds, no second interpreter start-up, and never a fork
of a process whose OpenMP / Open3D / torch threads are running. It lives as long as this process.

:func:`warm_up` starts it early, so that its imports overlap this process's own planning. This module
imports nothing heavy, so calling it costs nothing but the start of that process.
"""

from __future__ import annotations

import multiprocessing
import sys
from typing import Any

WORKER_MODULE = "regbench.harness.executors.worker"


def preload() -> list[str]:
    """What the fork server imports when it starts: the worker module, Open3D (most registrars use it),
    torch when this process has it, and the built-in plug-in modules this process has imported."""
    plugins = sorted(m for m in sys.modules if m.startswith(("regbench.methods.", "regbench.datasets.")))
    return [WORKER_MODULE, "open3d", *(["torch"] if "torch" in sys.modules else []), *plugins]


def context() -> Any:
    """The forkserver multiprocessing context (its preload set; that takes effect when it starts)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(preload())
    return ctx


def warm_up() -> None:
    """Start the fork server now (if it is not running), without waiting for its imports."""
    from multiprocessing import forkserver

    context()
    forkserver.ensure_running()
