"""The vectorised summaries and exports against a straightforward per-record computation.

A small real store (SQLite through ``RecordStore.add``) with three registrar labels, two preprocessing
pipelines, three cells, two repeats, ok / failed / timeout / skipped records, a pair without ground
truth, NULL metric values and a metric at two τ: the summary the report path computes (the columns it
reads, vectorised success, one array per column) must equal, value for value, a summary computed record
by record with :meth:`SuccessCriterion.evaluate` over rows read with plain ``sqlite3``.
"""

from __future__ import annotations

import csv
import json
import math
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from regbench.harness import api
from regbench.harness.run.store import RecordStore
from regbench.harness.stats.summaries import (
    SUMMARY_INPUTS,
    SUMMARY_METRICS,
    load_run,
    success_column,
    summarize,
    wide_table,
)
from regbench.metrics import METRICS, metric_key
from regbench.success import parse_success
from regbench.types import MetricValue, Record

CRITERIA = ("synthetic", "urr", "hit_rate@0.05>0.5,rre_deg<5")


def make_records(seed: int) -> list[Record]:
    """96 records of a made-up run (4 label × pipeline, 4 pairs, 3 cells, 2 repeats), in a seeded random
    write order."""
    rng = np.random.default_rng(seed)
    records = []
    for label, pre in [("a", ""), ("a", "sor"), ("b", ""), ("c+d", "")]:
        for pair in range(4):
            for cell in ("rotate=10", "rotate=20", "rotate=30"):
                for repeat in range(2):
                    key = f"{label}|ds|p{pair}|{cell}|{pre}|r{repeat}"
                    status = rng.choice(["ok", "ok", "ok", "ok", "failed", "timeout", "skipped"])
                    records.append(_record(rng, key, label, pre, f"p{pair}", cell, repeat, status))
    order = rng.permutation(len(records))
    return [records[i] for i in order]


def _record(
    rng: np.random.Generator, key: str, label: str, pre: str, pair: str, cell: str, repeat: int, status: str
) -> Record:
    metrics = []
    if status == "ok":
        metrics.append(MetricValue("chamfer_m", _maybe_nan(rng, 0.05), "m"))
        metrics += [MetricValue("hit_rate", float(rng.uniform()), "1", tau) for tau in (0.05, 0.1)]
        metrics.append(MetricValue("inlier_rmse_m", _maybe_nan(rng, 0.02), "m", 0.05))
        if pair != "p3":  # p3 has no ground truth
            metrics.append(MetricValue("rre_deg", float(rng.exponential(5.0)), "deg"))
            metrics.append(MetricValue("rte_m", float(rng.exponential(0.05)), "m"))
            metrics.append(MetricValue("rte_norm", float(rng.exponential(0.02)), "1"))
            metrics.append(MetricValue("chamfer_urr_x1e3", _maybe_nan(rng, 5.0), "1e-3 m2"))
    elif status == "failed":  # a value on a record that is not ok must stay out of the statistics
        metrics.append(MetricValue("rre_deg", 1e3, "deg"))
    skipped = status == "skipped"
    return Record(
        job_key=key,
        registrar_label=label,
        registrar_name=label.split("+")[0],
        registrar_params={"k": 1},
        dataset="ds",
        dataset_version="1",
        input_hash="h",
        pair_id=pair,
        cell=cell,
        repeat=repeat,
        seed=0,
        status=status,  # type: ignore[arg-type]
        preprocess=pre,
        perturbation={"perturb:rotate_deg": float(cell.split("=")[1])},
        error_type=None if status == "ok" else "E",
        error_message=None if status == "ok" else f"{status} here",
        T_init=np.eye(4),
        T_est=None if status != "ok" else _transform(rng),
        T_gt=None if pair == "p3" else _transform(rng),
        n_source=None if skipped else int(rng.integers(100, 300)),
        n_target=None if skipped else int(rng.integers(100, 300)),
        time_register_s=None if skipped else float(rng.exponential(0.01)),
        diagnostics={} if status != "ok" else {"fitness": float(rng.uniform())},
        metrics=metrics,
    )


def _maybe_nan(rng: np.random.Generator, scale: float) -> float:
    """A value, or NaN one time in five (the store keeps it as NULL)."""
    return math.nan if rng.uniform() < 0.2 else float(rng.exponential(scale))


def _transform(rng: np.random.Generator) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    T[:3, 3] = rng.normal(size=3)
    return T


def write_run(folder: Path, records: list[Record]) -> Path:
    folder.mkdir()
    with RecordStore(folder / "records.sqlite") as store:
        for record in records:
            store.add(record)
    (folder / "run.json").write_text(json.dumps({"success_spec": "synthetic", "status": "complete"}))
    return folder


# --- the reference: record by record, from plain sqlite3 rows ---------------------------------------


def reference_rows(store: Path) -> list[dict[str, Any]]:
    """Each record as a dict (write order) with its metrics under ``name`` / ``name@param`` keys."""
    db = sqlite3.connect(store)
    db.row_factory = sqlite3.Row
    rows = [dict(r) for r in db.execute("SELECT * FROM records ORDER BY seq")]
    by_key = {r["job_key"]: r for r in rows}
    for job, metric, value, param in db.execute("SELECT job_key, metric, value, param FROM metrics"):
        by_key[job][metric_key(metric, param)] = math.nan if value is None else value
    db.close()
    return rows


def reference_summary(rows: list[dict[str, Any]], spec: str) -> pd.DataFrame:
    criterion = parse_success(spec)
    # The wide table has a column for each metric key that holds at least one value (an all-NULL
    # metric is no column), ordered as METRICS lists them.
    keys_seen = {k for r in rows for k, v in r.items() if "@" in k or k in METRICS or k in SUMMARY_METRICS}
    metric_cols = sorted(
        (k for k in keys_seen if any(not _nan(r.get(k)) for r in rows)),
        key=lambda k: (list(METRICS).index(k.split("@")[0]) if k.split("@")[0] in METRICS else 99, k),
    )

    def score(row: dict[str, Any], rules_criterion: Any) -> float | bool:
        if row["status"] == "skipped":
            return math.nan
        if row["status"] != "ok":
            return False
        ok = rules_criterion.evaluate({k: row.get(k) for k in metric_cols})
        return math.nan if ok is None else ok

    keys = ["registrar", "dataset", "cell", "preprocess"]
    for optional in ("cell", "preprocess"):
        if len({r[optional] or "" for r in rows}) <= 1:
            keys.remove(optional)
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple({**r, "registrar": r["registrar_label"]}[k] for k in keys), []).append(r)
    out = []
    for group, part in groups.items():
        ok = [r for r in part if r["status"] == "ok"]
        row: dict[str, Any] = dict(zip(keys, group, strict=True))
        row["n"], row["n_ok"] = len(part), len(ok)
        row["success"] = _fraction([score(r, criterion) for r in part])
        for side in ("n_source", "n_target"):
            row[f"{side}_median"] = _stat([r[side] for r in part], np.median)
        for column in criterion.columns:
            if column.rule is not None:
                one = type(criterion)(column.name, (column.rule,))
                row[column.name] = _fraction([score(r, one) for r in part])
            else:
                stat = {"mean": np.mean, "median": np.median}[column.stat]
                row[column.name] = _stat([r.get(column.metric) for r in ok], stat)
        for col in (c for c in metric_cols if c.split("@")[0] in SUMMARY_METRICS):
            for name, stat in (("mean", np.mean), ("median", np.median), ("p90", _p90)):
                row.setdefault(f"{col}_{name}", _stat([r.get(col) for r in ok], stat))
        row["time_s_median"] = _stat([r["time_register_s"] for r in ok], np.median)
        if "preprocess" in row:
            row["preprocess"] = row["preprocess"] or "none"
        out.append(row)
    return pd.DataFrame(out)


def _nan(value: Any) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def _fraction(scores: list[float | bool]) -> float:
    counted = [bool(s) for s in scores if not _nan(s)]
    return sum(counted) / len(counted) if counted else math.nan


def _stat(values: list[Any], stat: Any) -> float:
    present = np.array([v for v in values if not _nan(v)], dtype=float)
    return float(stat(present)) if len(present) else math.nan


def _p90(values: np.ndarray) -> float:
    return float(np.percentile(values, 90))


# --- the tests ------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_report_summary_equals_the_per_record_reference(tmp_path: Path, seed: int) -> None:
    run = write_run(tmp_path / "run", make_records(seed))
    rows = reference_rows(run / "records.sqlite")
    statuses = {r["status"] for r in rows}
    assert statuses == {"ok", "failed", "timeout", "skipped"}  # the draw covers every status
    for spec in CRITERIA:
        _, got = api.report([run], success=spec, fmt="csv")
        # The interval bounds (on by default; tests/regbench/test_intervals.py checks them) sit beside
        # the values they bound; the values themselves are what the reference computes.
        bounds = [c for c in got.columns if c.endswith(("_lo", "_hi"))]
        assert "success_lo" in bounds and "rre_deg_median_hi" in bounds
        got = got.drop(columns=bounds)
        expected = reference_summary(rows, spec)
        assert list(got.columns) == list(expected.columns), spec
        assert len(got) == len(expected) == 4 * 3  # (label, pipeline) × cell
        pd.testing.assert_frame_equal(got, expected, check_exact=True, check_dtype=False, obj=spec)
        assert got["success"].notna().all() and (got["success"] < 1).any()  # nothing vacuous


def test_success_column_equals_evaluate_record_by_record(tmp_path: Path) -> None:
    run = write_run(tmp_path / "run", make_records(3))
    data = load_run(run)
    wide = wide_table(data.records, data.metrics)
    for spec in CRITERIA:
        criterion = parse_success(spec)
        got = success_column(wide, criterion).tolist()
        for value, row in zip(got, wide.to_dict("records"), strict=True):
            if row["status"] == "skipped":
                assert _nan(value)
            elif row["status"] != "ok":
                assert value is False
            else:
                expected = criterion.evaluate(row)
                assert (value is expected) if expected is not None else _nan(value), (spec, row["job_key"])
        assert {True, False} <= set(got)  # both outcomes occur


def test_reading_only_the_summary_columns_changes_nothing(tmp_path: Path) -> None:
    run = write_run(tmp_path / "run", make_records(4))
    full, part = load_run(run), load_run(run, SUMMARY_INPUTS)
    assert list(part.records.columns) == list(SUMMARY_INPUTS)
    for spec in CRITERIA:
        criterion = parse_success(spec)
        a = summarize(wide_table(full.records, full.metrics), criterion)
        b = summarize(wide_table(part.records, part.metrics), criterion)
        pd.testing.assert_frame_equal(a, b, check_exact=True)


def test_records_csv_equals_a_per_record_export(tmp_path: Path) -> None:
    """records.csv: dict columns as sorted-key JSON ({} for NULL), transforms as 16 %.17g numbers."""
    run = write_run(tmp_path / "run", make_records(5))
    with RecordStore(run / "records.sqlite") as store:
        api.write_records_csv(run / "records.csv", store)
        records = store.records_frame()  # decoded: dicts and 4×4 arrays
    with open(run / "records.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(records)
    for got, (_, rec) in zip(rows, records.iterrows(), strict=True):
        assert got["job_key"] == rec["job_key"]
        for name in ("registrar_params", "perturbation", "stage_times", "diagnostics", "meta"):
            assert got[name] == json.dumps(rec[name], sort_keys=True, default=str)
        for name in ("T_init", "T_est", "T_gt"):
            T = rec[name]
            assert got[name] == ("" if T is None else ",".join(f"{v:.17g}" for v in T.ravel()))
            if T is not None:  # and the text reads back to the exact matrix
                np.testing.assert_array_equal(np.array(got[name].split(","), dtype=float), T.ravel())
    assert any(r["T_est"] == "" for r in rows) and any(r["T_est"] for r in rows)


def test_wide_table_keeps_the_first_value_and_drops_metrics_without_any() -> None:
    """A repeated metric row: the first non-NULL value counts; a metric NULL everywhere is no column; a
    record without metric rows is all NaN; metric rows of another record are left out."""
    records = pd.DataFrame({"job_key": ["j0", "j1", "j2"], "status": ["ok", "ok", "failed"]})
    metrics = pd.DataFrame(
        [
            ("j0", "rre_deg", None, None),
            ("j0", "rre_deg", 2.0, None),
            ("j0", "rre_deg", 3.0, None),
            ("j1", "hit_rate", 0.5, 0.1),
            ("j1", "hit_rate", 0.7, 0.05),
            ("j1", "rre_deg", 4.0, None),
            ("j1", "rmse_gt_m", None, None),
            ("other", "chamfer_m", 1.0, None),
        ],
        columns=["job_key", "metric", "value", "param"],
    )
    wide = wide_table(records, metrics)
    assert list(wide.columns) == [
        "job_key",
        "status",
        "rre_deg",
        "chamfer_m",
        "hit_rate@0.05",
        "hit_rate@0.1",
    ]
    np.testing.assert_array_equal(wide["rre_deg"], [2.0, 4.0, np.nan])
    np.testing.assert_array_equal(wide["hit_rate@0.1"], [np.nan, 0.5, np.nan])
    assert wide["chamfer_m"].isna().all()  # only the other record has it
