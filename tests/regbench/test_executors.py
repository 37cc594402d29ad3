"""Executors: the same records whichever runs the jobs; the execution flags are checked up front."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from regbench.errors import ConfigError
from regbench.harness import api
from regbench.harness.run.executors import Execution, format_size, parse_size
from regbench.harness.stats.summaries import load_run

SPEC = {"methods": ["identity", "icp"], "pairs": 3, "points": 300, "seed": 4, "threads": 1}


def test_in_process_one_worker_and_two_workers_give_the_same_records(tmp_path: Path) -> None:
    runs = {
        name: load_run(api.run(**SPEC, out_root=tmp_path / name, execution=execution).run_dir)
        for name, execution in {
            "in-process": Execution(in_process=True),
            "jobs1": Execution(jobs=1),
            "jobs2": Execution(jobs=2, recycle_workers=2),  # and fresh workers every second job
        }.items()
    }
    reference = runs["in-process"].records.set_index("job_key").sort_index()
    assert len(reference) == 6 and (reference["status"] == "ok").all()
    columns = ["status", "pair_id", "cell", "perturbation", "n_source", "n_target", "converged", "iterations"]
    for name in ("jobs1", "jobs2"):
        other = runs[name].records.set_index("job_key").sort_index()
        pd.testing.assert_frame_equal(other[columns], reference[columns], obj=name)
        for key in reference.index:
            np.testing.assert_array_equal(other.loc[key, "T_est"], reference.loc[key, "T_est"], err_msg=key)
        a, b = (
            r.metrics.sort_values(["job_key", "metric", "param"]).reset_index(drop=True)
            for r in (runs[name], runs["in-process"])
        )
        pd.testing.assert_frame_equal(a, b, obj=name)
    info = runs["jobs2"].info
    assert info["execution"]["jobs"] == 2 and info["execution"]["recycle_workers"] == 2


@pytest.mark.parametrize(
    ("text", "expected"),
    [("4G", 4 << 30), ("512M", 512 << 20), ("1.5GiB", 3 << 29), ("1000", 1000), ("2k", 2048)],
)
def test_sizes(text: str, expected: int) -> None:
    assert parse_size(text) == expected


def test_bad_sizes_and_settings_are_one_line_errors() -> None:
    for text in ("lots", "4X", "-1G", "0"):
        with pytest.raises(ConfigError, match="--max-memory"):
            parse_size(text)
    assert format_size(4 << 30) == "4G" and format_size(1000) == "1000"
    for bad, flag in (
        ({"jobs": 0}, "--jobs"),
        ({"timeout": 0}, "--timeout"),
        ({"recycle_workers": 0}, "--recycle"),
    ):
        with pytest.raises(ConfigError, match=flag):
            Execution(**bad)
    with pytest.raises(ConfigError, match="--in-process"):
        Execution(in_process=True, jobs=2)


def test_the_fork_server_preloads_what_every_job_imports() -> None:
    """scipy.spatial (every job's metrics) is imported once in the fork server, not in each worker's first
    job (~0.3 s each; measured in bench/parallel.py as harness cost per job)."""
    from regbench.harness.run.executors import forkserver

    assert "scipy.spatial" in forkserver.preload()
