"""bench/compare_stores.py's compare mode: the bit-identical guard of the harness refactor (issue 24)."""

from __future__ import annotations

import importlib.util
import shutil
import sqlite3
from pathlib import Path

import pytest

from regbench.harness.api import run
from regbench.harness.run.executors import Execution

ROOT = Path(__file__).resolve().parents[2]


def _guard():
    spec = importlib.util.spec_from_file_location("compare_stores", ROOT / "bench" / "compare_stores.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def produced(tmp_path_factory) -> Path:
    """Two folders, each with the store of the same tiny real run (identity and icp, 2 pairs)."""
    base = tmp_path_factory.mktemp("guard")
    for side in ("a", "b"):
        run(
            methods=["identity", "icp"],
            dataset="synthetic",
            pairs=2,
            points=300,
            out_root=base / side / "run",
            execution=Execution(in_process=True),
            ci=0,
        )
    return base


def _copy(produced: Path, tmp_path: Path) -> tuple[Path, Path, Path]:
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(produced / "a", a, symlinks=True)
    shutil.copytree(produced / "b", b, symlinks=True)
    (store,) = _guard().stores_of(b).values()
    return a, b, store


def _edit(store: Path, sql: str) -> None:
    with sqlite3.connect(store) as db:
        assert db.execute(sql).rowcount >= 1


def test_identical_stores_pass(produced: Path, tmp_path: Path, capsys) -> None:
    a, b, _ = _copy(produced, tmp_path)
    assert _guard().compare(a, b) == 0
    out = capsys.readouterr().out
    assert "IDENTICAL  run/synthetic/records.sqlite: 4 records" in out, out


@pytest.mark.parametrize(
    "sql,field",
    [
        ("UPDATE records SET T_est = replace(T_est, '1.0', '1.0000000000000002') WHERE rowid = 1", "T_est"),
        ("UPDATE records SET status = 'failed' WHERE rowid = 2", "status"),
        ("UPDATE records SET seq = seq + 100 WHERE rowid = 2", "seq"),
        ("UPDATE metrics SET value = value + 1e-12 WHERE rowid = 1", "metrics"),
        ("UPDATE records SET diagnostics = '{\"iters\": 3}' WHERE rowid = 1", "diagnostics"),
        ("DELETE FROM records WHERE rowid = 1", "record only in A"),
        ("UPDATE meta SET value = '2' WHERE key = 'schema_version'", "meta schema_version"),
    ],
)
def test_a_planted_difference_fails(produced: Path, tmp_path: Path, capsys, sql: str, field: str) -> None:
    """One changed value (down to the last bit of a float), a missing record or a meta change: exit 1,
    and the verdict names the field."""
    a, b, store = _copy(produced, tmp_path)
    _edit(store, sql)
    assert _guard().compare(a, b) == 1
    out = capsys.readouterr().out
    assert "DIFFERENT  run/synthetic/records.sqlite" in out and field in out, out


def test_only_the_listed_fields_are_left_out(produced: Path, tmp_path: Path) -> None:
    """Wall times (record fields and the gsfilter time metrics) may differ; a missing store on one side
    is a failure."""
    guard = _guard()
    a, b, store = _copy(produced, tmp_path)
    _edit(store, "UPDATE records SET time_register_s = 99, stage_times = '{\"x\": 1}'")
    _edit(store, "INSERT INTO metrics SELECT job_key, 'gs_time_source', 1.5, 's', NULL FROM records LIMIT 1")
    assert guard.compare(a, b) == 0
    assert set(guard.EXCLUDED_RECORD_FIELDS) == {
        "time_setup_s", "time_register_s", "time_preprocess_s", "stage_times"
    }  # fmt: skip
    assert set(guard.EXCLUDED_METRICS) == {"gs_time_source", "gs_time_target"}
    shutil.rmtree(b / "run")
    assert guard.compare(a, b) == 1


def test_write_order_is_left_out_only_when_asked(produced: Path, tmp_path: Path) -> None:
    """``write_order=False`` (a resumed run against an uninterrupted one) ignores ``seq`` alone: the same
    store with its records renumbered passes, a changed value beside it still fails."""
    guard = _guard()
    a, _, store = _copy(produced, tmp_path)
    _edit(store, "UPDATE records SET seq = seq + 100 WHERE rowid = 2")
    (left,) = a.rglob("records.sqlite")
    assert guard.diff_stores(left, store) != []
    assert guard.diff_stores(left, store, write_order=False) == []
    _edit(store, "UPDATE records SET status = 'failed' WHERE rowid = 2")
    assert [line for line in guard.diff_stores(left, store, write_order=False) if "status" in line]
