"""A run folder's exports: records.csv and summary.{csv,md,tex}, written from its store."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from regbench.harness.report.render import RENDERERS
from regbench.harness.run.store import JSON_COLUMNS, MATRIX_COLUMNS, RecordStore
from regbench.harness.stats.intervals import CiSpec
from regbench.harness.stats.summaries import summarize, wide_table
from regbench.success import SuccessCriterion


def export_run(
    run_dir: Path, store: RecordStore, criterion: SuccessCriterion, ci: CiSpec | None
) -> tuple[pd.DataFrame, SuccessCriterion]:
    """Export records.csv and summary.{csv,md,tex} from the store (read once for both)."""
    records, metrics = store.records_frame(decode=False), store.metrics_frame()
    if records.empty:
        return pd.DataFrame(), criterion
    wide = wide_table(records, metrics)
    summary = summarize(wide, criterion, strict=False, ci=ci)
    _write_records_csv(run_dir / "records.csv", records, wide)
    for fmt, render in RENDERERS.items():
        (run_dir / f"summary.{fmt}").write_text(render(summary))
    return summary, criterion


def write_records_csv(path: Path, store: RecordStore) -> None:
    """One row per record: keys, status, times, every metric; dict columns as JSON, transforms as 16
    comma-separated numbers (row-major)."""
    records = store.records_frame(decode=False)
    _write_records_csv(path, records, wide_table(records, store.metrics_frame()))


def _write_records_csv(path: Path, records: pd.DataFrame, wide: pd.DataFrame) -> None:
    """records.csv from the undecoded records (``records_frame(decode=False)``) and their wide table.

    Vectorised: dict columns are the stored JSON text as it is (the store writes it with sorted keys;
    NULL as ``{}``), transforms are parsed in one go and printed with ``%.17g`` (one format call per
    transform; the printing is most of the export's time: ~1 µs a number).
    """
    wide = wide.copy()
    for name in JSON_COLUMNS:
        wide[name] = records[name].where(records[name].notna(), "{}")
    for name in MATRIX_COLUMNS:
        wide[name] = _matrix_text(records[name])
    wide.to_csv(path, index=False)


_MATRIX_FORMAT = ",".join(["%.17g"] * 16)


def _matrix_text(column: pd.Series) -> pd.Series:
    """Stored transforms (JSON, 16 numbers) as ``%.17g`` comma-separated text; None where NULL."""
    out = pd.Series(None, index=column.index, dtype=object)
    present = column.notna().to_numpy()
    if present.any():
        values = np.array(json.loads("[" + ",".join(column[present]) + "]"), dtype=np.float64)
        out[present] = [_MATRIX_FORMAT % tuple(row) for row in values.reshape(-1, 16).tolist()]
    return out
