"""Where the real test data lives: one place computes it, ``REGBENCH_SHARED_DATA`` overrides it.

The data (point clouds, RGB-D frames, SfM models, checkpoints; docs/data-sources.md) sits beside the
repository as ``../shared/data`` and is never committed. Tests reach it through :func:`shared`, which skips
the calling test with the missing path when the folder or the file is absent. Test modules import it as
``from ..conftest import shared`` (pytest's importlib mode names this module ``tests.conftest``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: The shared data folder: $REGBENCH_SHARED_DATA, else ``../shared/data`` beside the repository.
SHARED_DATA = Path(
    os.environ.get("REGBENCH_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data"
)


def shared(rel: str | Path = "") -> Path:
    """``SHARED_DATA / rel``, or skip the calling test when it does not exist (the reason names the path)."""
    path = SHARED_DATA / rel
    if not path.exists():
        pytest.skip(
            f"shared data not present: {path} (set REGBENCH_SHARED_DATA to the folder, or check out "
            "../shared/data beside the repository)"
        )
    return path


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Run the ``slow`` tests first (otherwise in collection order).

    pytest-xdist's worksteal scheduler balances the workers by taking tests from the end of a busy
    worker's queue; a 30-second test that starts last leaves the other core idle while it runs. Started
    first, the long tests overlap the many short ones and the workers finish together.
    """
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto``: two workers per core this process may use (two under ``taskset -c 0``).

    Many tests spend part of their time waiting, not computing: on a subprocess's start-up, a worker
    killed by ``--timeout``, a signal delivered to a run, a Dask cluster coming up. With one worker per
    core such a wait leaves its core idle; with two pinned to each core, the other worker computes
    meanwhile. Each worker still has one core's worth of threads (see :func:`pytest_configure`), so two
    on a core share it without oversubscribing it."""
    return 2 * len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 2


def pytest_configure(config: pytest.Config) -> None:
    """Under pytest-xdist, pin each worker to one core (``pytest -n auto``, the README's default).

    Every worker would otherwise size its OpenMP / BLAS / torch pools to all the cores the machine has,
    and two workers on two cores would run four busy threads on two: measured here, that oversubscription
    made torch-heavy tests 5–10× slower than alone. Pinned, each worker is a one-core machine, which the
    suite also passes on (``taskset -c 0 pytest``); what a run records as its threads follows from it.
    Workers go round the cores (worker k on core k mod n), so a worker count that is a multiple of the
    core count loads every core alike; any other count is left unpinned rather than pinned unevenly.
    """
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw") or not hasattr(os, "sched_setaffinity"):
        return
    cores = sorted(os.sched_getaffinity(0))
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if count % len(cores) and count > len(cores):
        return  # the cores cannot be shared evenly: leave the scheduler to balance
    os.sched_setaffinity(0, {cores[int(worker[2:]) % len(cores)]})
