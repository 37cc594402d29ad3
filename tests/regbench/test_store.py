"""The SQLite record store: one transaction per record, exact round trips, reopen for resume."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from regbench.geometry import axis_angle_rotation, make_transform
from regbench.harness.run.store import SCHEMA_VERSION, RecordStore
from regbench.types import MetricValue, Record


def make_record(key: str, **kw) -> Record:
    base = dict(
        job_key=key,
        registrar_label="icp",
        registrar_name="icp",
        registrar_params={"max_iteration": 30},
        dataset="synthetic",
        dataset_version="1",
        input_hash="sha256:x",
        pair_id="p0",
        cell="",
        repeat=0,
        seed=0,
        status="ok",
        T_est=make_transform(axis_angle_rotation([1, 2, 3], 0.123456789), [1 / 3, 2, 3]),
        metrics=[
            MetricValue("rre_deg", 0.1, "deg"),
            MetricValue("hit_rate", 0.9, "1", 0.05),
            MetricValue("hit_rate", 0.95, "1", 0.1),
        ],
    )
    base.update(kw)
    return Record(**base)


def test_round_trip_is_exact(tmp_path) -> None:
    rec = make_record("a")
    with RecordStore(tmp_path / "r.sqlite") as store:
        store.add(rec)
        df = store.records_frame()
        metrics = store.metrics_frame()
    assert np.array_equal(df.loc[0, "T_est"], rec.T_est)  # bit-exact, not just close
    assert df.loc[0, "registrar_params"] == {"max_iteration": 30}
    assert df.loc[0, "T_gt"] is None
    assert sorted(metrics["param"].dropna()) == [0.05, 0.1]


def test_wal_mode_schema_version_and_reopen(tmp_path) -> None:
    path = tmp_path / "r.sqlite"
    with RecordStore(path) as store:
        store.add(make_record("a"))
    with RecordStore(path) as store:
        assert store.keys() == {"a"}
        store.add(make_record("b"))
        assert len(store) == 2
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("SELECT value FROM meta").fetchone()[0] == str(SCHEMA_VERSION)


def test_duplicate_key_is_rejected_and_leaves_no_partial_rows(tmp_path) -> None:
    with RecordStore(tmp_path / "r.sqlite") as store:
        store.add(make_record("a"))
        with pytest.raises(sqlite3.IntegrityError):
            store.add(make_record("a"))
        assert len(store) == 1
        assert len(store.metrics_frame()) == 3  # the failed insert's metric rows were rolled back


def test_failed_record_without_transform(tmp_path) -> None:
    with RecordStore(tmp_path / "r.sqlite") as store:
        store.add(
            make_record(
                "f", status="failed", T_est=None, metrics=[], error_type="ValueError", error_message="boom"
            )
        )
        row = store.records_frame().iloc[0]
    assert row["status"] == "failed" and row["T_est"] is None and row["error_message"] == "boom"


def test_numpy_scalars_are_stored_as_numbers(tmp_path) -> None:
    """sqlite3 would store np.int64(7) as an 8-byte BLOB (records.csv then showed b'\\x07…')."""
    rec = make_record(
        "n",
        iterations=np.int64(7),
        converged=np.bool_(True),
        n_source=np.int32(400),
        scale=np.float32(0.5),
        time_register_s=np.float64(0.25),
        diagnostics={"fitness": np.float32(0.75), "inliers": np.int64(12)},
        metrics=[
            MetricValue("rre_deg", np.float32(0.5), "deg"),
            MetricValue("hit_rate", 1.0, "1", np.float64(0.05)),
        ],
    )
    path = tmp_path / "r.sqlite"
    with RecordStore(path) as store:
        store.add(rec)
        row = store.records_frame().iloc[0]
    db = sqlite3.connect(path)
    types = db.execute(
        "SELECT typeof(iterations), typeof(converged), typeof(n_source), typeof(scale), "
        "typeof(time_register_s) FROM records"
    ).fetchone()
    assert types == ("integer", "integer", "integer", "real", "real")
    assert set(db.execute("SELECT typeof(value) || typeof(param) FROM metrics")) == {
        ("realnull",),
        ("realreal",),
    }
    assert row["iterations"] == 7 and row["n_source"] == 400 and row["scale"] == 0.5
    assert row["diagnostics"] == {"fitness": 0.75, "inliers": 12}
