"""Helpers for registrars that wrap an optional peer library (``small_gicp``, ``kiss-icp``).

Such a module imports its library through :func:`optional_import`, so the module itself always imports:
``regbench list`` can show the registrar as unavailable with the reason, and a run that names it stops
with that reason in one line (:meth:`regbench.registrar.Registrar.unavailable`).
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

from regbench.errors import ConfigError

#: The ``pyproject.toml`` extra that installs every peer library.
PEERS_EXTRA = "peers"


def optional_import(module: str, distribution: str) -> tuple[ModuleType | None, str | None]:
    """``(module, None)`` when ``module`` imports, else ``(None, reason)`` naming ``distribution``.

    Only an ImportError means "not installed"; any other failure of the library's import propagates (a
    broken install is not a missing one, and the registry reports it as a broken plug-in).
    """
    try:
        return importlib.import_module(module), None
    except ImportError as exc:
        return None, (
            f"needs {distribution}, which is not installed ({exc}); "
            f"pip install {distribution} or 'regbench[{PEERS_EXTRA}]'"
        )


def require_library(name: str, reason: str | None) -> None:
    """Raise ConfigError with ``reason`` when the registrar ``name``'s library is missing."""
    if reason:
        raise ConfigError(f"registrar {name!r} is unavailable: {reason}")


def run_threads(num_threads: int | None) -> int:
    """The thread count to hand a library: ``num_threads``, or the run's ``--threads`` when ``None``.

    The harness writes the run's thread count to ``OMP_NUM_THREADS`` in every process before registrars
    build (regbench.harness.spec.threads); outside a run this falls back to the cores this process may use.
    """
    if num_threads is not None:
        return int(num_threads)
    value = os.environ.get("OMP_NUM_THREADS", "")
    if value.isdigit() and int(value) > 0:
        return int(value)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
