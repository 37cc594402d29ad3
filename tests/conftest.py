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


def pytest_configure(config: pytest.Config) -> None:
    """Under pytest-xdist, give each worker one core of its own (``pytest -n auto``, the README's default).

    Every worker would otherwise size its OpenMP / BLAS / torch pools to all the cores the machine has,
    and two workers on two cores would run four busy threads on two: measured here, that oversubscription
    made torch-heavy tests 5–10× slower than alone. Pinned, each worker is a one-core machine, which the
    suite also passes on (``taskset -c 0 pytest``); what a run records as its threads follows from it.
    """
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    if not worker.startswith("gw") or not hasattr(os, "sched_setaffinity"):
        return
    cores = sorted(os.sched_getaffinity(0))
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if count > len(cores):
        return  # more workers than cores: nothing to give each one alone
    os.sched_setaffinity(0, {cores[int(worker[2:]) % len(cores)]})
