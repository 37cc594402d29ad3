"""Thread counts of the numerical back-ends for one regbench process, and core pinning when asked.

Threads are set through the libraries, never by shrinking the process's CPU set: ``OMP_NUM_THREADS`` (and the
BLAS variables) for pools that start later, Open3D's own pool, torch's intra-op pool, and every OpenMP/BLAS
pool already loaded (threadpoolctl). Pinning the process to ``cores[:N]`` — what an earlier version did —
made every concurrent ``--threads 1`` job share core 0 (a 0.5 s ICP took 15 s next to another job).

With ``pin_cores`` the process is pinned, but only to cores that no other regbench process on this machine
holds: each pinned core is held through an exclusive lock on a file in a machine-wide folder
(``$REGBENCH_CORE_LOCKS``, default ``<tmp>/regbench-cores``). The operating system drops the locks when the
process ends, however it ends, so a killed job never keeps its cores.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

log = logging.getLogger("regbench")

#: Environment variables read by OpenMP and BLAS pools when they start (after this process sets them).
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

_held: dict[int, IO[Any]] = {}  # pinned core → its open, locked file (kept for the process's life)
_original_affinity: set[int] | None = None


@dataclass(frozen=True)
class ThreadSetting:
    """What :func:`apply_threads` put in force: the thread count and the pinned cores (``None``: unpinned)."""

    threads: int
    pinned_cores: tuple[int, ...] | None = None


def usable_cores() -> list[int]:
    """The cores this process may run on (its affinity set before any pinning), sorted."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(_original_affinity if _original_affinity is not None else os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def apply_threads(threads: int, *, pin_cores: bool = False) -> ThreadSetting:
    """Set the thread count of every numerical back-end of this process to ``threads``.

    Safe to call again (a later run in the same process): the last call wins. With ``pin_cores`` the process
    is also pinned to ``threads`` cores that no other regbench process holds; when fewer are free it runs
    unpinned and says so. Returns what is in force, for the run's records.
    """
    if threads < 1:
        raise ValueError(f"threads: expected a positive count, got {threads}")
    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)
    o3d = sys.modules.get("open3d")
    if o3d is not None:
        o3d.utility.set_max_threads(threads)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)
    _limit_loaded_pools(threads)
    pinned = _pin(threads) if pin_cores else _unpin()
    return ThreadSetting(threads, pinned)


def _limit_loaded_pools(threads: int) -> None:
    """Limit the OpenMP and BLAS pools already loaded (they read the environment only when they start)."""
    from threadpoolctl import threadpool_limits  # imported here: `regbench --help` stays light

    threadpool_limits(limits=threads)


def lock_folder() -> Path:
    """The machine-wide folder of core lock files."""
    root = os.environ.get("REGBENCH_CORE_LOCKS") or os.path.join(tempfile.gettempdir(), "regbench-cores")
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _try_hold(core: int, folder: Path) -> bool:
    import fcntl

    handle = open(folder / f"core-{core}.lock", "a+")  # noqa: SIM115 (held open for the process's life)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return False
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    _held[core] = handle
    return True


def _release(cores: list[int] | None = None) -> None:
    for core in list(_held) if cores is None else cores:
        handle = _held.pop(core, None)
        if handle is not None:
            handle.close()  # closing the file drops its lock


def _pin(threads: int) -> tuple[int, ...] | None:
    """Pin to ``threads`` cores no other regbench process holds; ``None`` (unpinned) when too few are free."""
    global _original_affinity
    if not hasattr(os, "sched_setaffinity"):
        log.warning("--pin-cores: this operating system has no CPU affinity; running unpinned")
        return None
    if _original_affinity is None:
        _original_affinity = set(os.sched_getaffinity(0))
    if len(_held) == threads:  # already pinned to as many cores as asked: keep them
        return tuple(sorted(_held))
    _release()
    folder = lock_folder()
    cores = usable_cores()
    for core in cores:
        if len(_held) == threads:
            break
        _try_hold(core, folder)
    if len(_held) < threads:
        log.warning(
            "--pin-cores: only %d of the %d cores are free of other regbench jobs, %d needed; "
            "running unpinned",
            len(_held),
            len(cores),
            threads,
        )
        _release()
        os.sched_setaffinity(0, _original_affinity)
        return None
    chosen = tuple(sorted(_held))
    os.sched_setaffinity(0, set(chosen))
    return chosen


def _unpin() -> None:
    """Undo an earlier pinning of this process (a later run in the same process did not ask for it)."""
    if _held:
        _release()
        if _original_affinity is not None and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, _original_affinity)
    return None
