"""Thread counts are set through the libraries; the process is pinned only when asked, to cores no other
regbench process holds."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from regbench.harness.spec import threads as threads_module
from regbench.harness.spec.threads import apply_threads, usable_cores

needs_affinity = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this OS")


@pytest.fixture(autouse=True)
def _restore(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    """Each test gets its own lock folder; the process's affinity and thread settings are put back."""
    monkeypatch.setenv("REGBENCH_CORE_LOCKS", str(tmp_path / "locks"))
    for name in threads_module.THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    before = os.sched_getaffinity(0) if hasattr(os, "sched_setaffinity") else None
    yield
    apply_threads(len(usable_cores()))  # unpins and releases any held core
    if before is not None:
        os.sched_setaffinity(0, before)


@needs_affinity
def test_threads_do_not_shrink_the_cpu_set() -> None:
    before = os.sched_getaffinity(0)
    setting = apply_threads(1)
    assert os.sched_getaffinity(0) == before
    assert setting.threads == 1 and setting.pinned_cores is None
    assert all(os.environ[name] == "1" for name in threads_module.THREAD_VARIABLES)


def test_loaded_libraries_get_the_thread_count() -> None:
    import open3d as o3d
    import torch

    previous = torch.get_num_threads()
    try:
        apply_threads(1)
        assert torch.get_num_threads() == 1
        assert o3d.utility.get_max_threads() == 1
    finally:
        torch.set_num_threads(previous)


def test_loaded_openmp_and_blas_pools_are_limited() -> None:
    import numpy as np
    import threadpoolctl

    np.ones((4, 4)) @ np.ones((4, 4))  # loads the BLAS pool
    apply_threads(1)
    pools = threadpoolctl.threadpool_info()
    assert pools, "no OpenMP/BLAS pool is loaded"
    assert all(pool["num_threads"] == 1 for pool in pools), pools


HOLDER = textwrap.dedent(
    """
    import sys, time
    from regbench.harness.spec.threads import apply_threads
    setting = apply_threads(1, pin_cores=True)
    print(",".join(map(str, setting.pinned_cores or ())), flush=True)
    sys.stdin.read()  # hold the core until the test closes stdin
    """
)


@needs_affinity
def test_pinning_picks_cores_no_other_regbench_process_holds(tmp_path: Path) -> None:
    env = {**os.environ, "REGBENCH_CORE_LOCKS": str(tmp_path / "locks")}
    env.pop("PYTHONPATH", None)
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        held = {int(c) for c in holder.stdout.readline().strip().split(",") if c}
        assert len(held) == 1, "the first process pins itself to one free core"
        setting = apply_threads(1, pin_cores=True)
        if len(usable_cores()) >= 2:
            assert setting.pinned_cores is not None
            assert not held & set(setting.pinned_cores), "two regbench processes share a pinned core"
            assert os.sched_getaffinity(0) == set(setting.pinned_cores)
        else:  # one core (e.g. under `taskset -c 0`), and the other process holds it: run unpinned
            assert setting.pinned_cores is None
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)


@needs_affinity
def test_a_later_unpinned_run_gives_the_cores_back(tmp_path: Path) -> None:
    pinned = apply_threads(1, pin_cores=True)
    assert pinned.pinned_cores is not None and len(pinned.pinned_cores) == 1
    apply_threads(1)
    assert os.sched_getaffinity(0) == set(usable_cores())
    again = apply_threads(1, pin_cores=True)  # the lock was released, so the same first core is free
    assert again.pinned_cores == pinned.pinned_cores


@needs_affinity
def test_too_few_free_cores_runs_unpinned() -> None:
    setting = apply_threads(len(usable_cores()) + 1, pin_cores=True)
    assert setting.pinned_cores is None
    assert os.sched_getaffinity(0) == set(usable_cores())


def test_a_non_positive_thread_count_is_refused() -> None:
    with pytest.raises(ValueError, match="threads"):
        apply_threads(0)


@needs_affinity
def test_a_run_with_pin_cores_records_the_cores_it_held(tmp_path: Path) -> None:
    from regbench.harness import api
    from regbench.harness.run.runfolder import read_run_json

    pinned = api.run(methods=["identity"], pairs=1, points=200, threads=1, pin_cores=True, out_root=tmp_path)
    info = read_run_json(pinned.run_dir)
    assert info["spec"]["pin_cores"] is True and len(info["pinned_cores"]) == 1
    plain = api.run(methods=["identity"], pairs=1, points=200, threads=1, out_root=tmp_path)
    assert read_run_json(plain.run_dir)["pinned_cores"] is None
    assert os.sched_getaffinity(0) == set(usable_cores())
