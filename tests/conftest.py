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
    """Start every worker on its share of the ``slow`` tests (otherwise collection order).

    pytest-xdist's worksteal scheduler hands worker k the k-th contiguous share of this list (n // W items
    to the first, and so on), then balances by moving tests from the end of a busy worker's queue to an
    idle one. Were the slow tests all first, they would all land in the first share: one worker runs them
    back to back while the other runs the short ones, and a 15-second test that starts last leaves the
    other core idle while it runs. So the list is cut into the W shares xdist will hand out, and each
    share starts with its part of the slow tests: each worker begins with its long tests, which then
    overlap the many short ones, and what is left to move at the end is short. A module's slow tests stay
    together (they may share a costly module fixture, e.g. test_dask's cluster); modules go, most slow
    tests first, to the share with the fewest so far. One worker: slow tests first.
    """
    workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    by_module: dict[str, list[pytest.Item]] = {}
    for item in items:
        if item.get_closest_marker("slow") is not None:
            by_module.setdefault(item.nodeid.split("::")[0], []).append(item)
    shares: list[list[pytest.Item]] = [[] for _ in range(workers)]
    for group in sorted(by_module.values(), key=len, reverse=True):
        min(shares, key=len).extend(group)
    fast = [item for item in items if item.get_closest_marker("slow") is None]
    ordered, left = [], len(items)
    for k, share in enumerate(shares):
        size = left // (workers - k)  # what xdist's first distribution gives the k-th worker
        take = max(0, size - len(share))
        ordered += share + fast[:take]
        fast = fast[take:]
        left -= size
    items[:] = ordered + fast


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


@pytest.fixture(autouse=True, scope="session")
def _private_data_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """No test reads the user's data cache (``regbench data``): a dataset given no root would otherwise
    find a copy fetched on this machine. Tests that fetch set their own cache and catalogue."""
    os.environ["REGBENCH_DATA"] = str(tmp_path_factory.mktemp("regbench-data"))
    os.environ.pop("REGBENCH_CATALOGUE", None)
