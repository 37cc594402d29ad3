"""Summaries of stored records, re-derivable at any time from a run's store.

Success is applied here, at report time, from the stored metrics: a run scored under one preset can be
re-scored under another without re-running. The success rate counts ``failed`` records as misses and
leaves out ``skipped`` records (their pair never reached the registrar) and records whose criterion
cannot be evaluated (e.g. no ground truth).
"""

from __future__ import annotations

import logging
import operator
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from regbench.errors import ConfigError
from regbench.harness.run.runfolder import read_run_json
from regbench.harness.run.store import RecordStore
from regbench.harness.stats.intervals import CiSpec, Kind, group_intervals
from regbench.metrics import METRICS, REGISTRAR_VALUES, metric_direction, metric_key
from regbench.success import SuccessCriterion

#: Metrics summarised with mean / median / p90, in table order.
SUMMARY_METRICS = (
    "rre_deg",
    "rte_m",
    "rte_norm",
    "rmse_gt_m",
    "rmse_3dmatch_m",
    "chamfer_m",
    "chamfer_urr",
    "chamfer_urr_x1e3",
    "hit_rate",
    "inlier_rmse_m",
    "ro_in",
    "ro_out",
    "delta_ro",
)
GROUP_COLUMNS = ("registrar", "dataset", "cell", "preprocess")
#: What the ``gsfilter`` stage records per side (``gs_NAME_source`` / ``gs_NAME_target``): study tables may
#: pivot them; run summaries leave them out (records.csv and the store hold them).
GSFILTER_METRICS = tuple(
    f"gs_{name}_{side}"
    for side in ("source", "target")
    for name in (
        "kept", "iou", "precision", "recall", "noise_kept", "noise_raw", "noise_removal", "time",
        "features", "spacing", "ground_inliers", "ambiguous", "ceiling_found", "n_train", "batch", "epochs",
    )
)  # fmt: skip


log = logging.getLogger("regbench")

#: The comparison of each rule operator, elementwise on arrays (as :mod:`regbench.success` applies it).
_OPS = {"<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge}


@dataclass
class RunData:
    """A finished (or interrupted) run read back from its folder."""

    run_dir: Path
    info: dict[str, Any]
    records: pd.DataFrame
    metrics: pd.DataFrame


#: The record columns a summary reads (the metrics come from the long table): a report loads only these.
SUMMARY_INPUTS = (
    "job_key",
    "registrar_label",
    "dataset",
    "pair_id",
    "cell",
    "preprocess",
    "status",
    "n_source",
    "n_target",
    "time_register_s",
)


def load_run(run_dir: Path, columns: Sequence[str] | None = None) -> RunData:
    """Read ``run.json`` and ``records.sqlite`` of a run folder (ConfigError when it is not one);
    ``columns`` reads only those record columns (e.g. :data:`SUMMARY_INPUTS`) and the metric columns a
    wide table needs (no units), else every column."""
    run_dir = Path(run_dir)
    store_path = run_dir / "records.sqlite"
    if not store_path.is_file():
        raise ConfigError(
            f"{run_dir} is not a run folder (no records.sqlite)",
            hint="pass a folder under results/, e.g. results/latest",
        )
    info_path = run_dir / "run.json"
    info = read_run_json(run_dir) if info_path.is_file() else {}
    with RecordStore(store_path, readonly=True) as store:  # a reader never writes the store
        metrics = store.metrics_frame(None if columns is None else ("job_key", "metric", "value", "param"))
        return RunData(run_dir, info, store.records_frame(columns), metrics)


def wide_table(records: pd.DataFrame, metrics: pd.DataFrame) -> pd.DataFrame:
    """One row per record with a column per metric (``name`` or ``name@param``), in write order.

    A record's value of a metric is its first non-NULL one; a metric with no value in any row is no
    column. Built with numpy (a row and a column code per metric row), not a pandas pivot: at 10⁵
    records the long table has ~10⁶ rows.
    """
    base = records.drop(columns=["T_init", "T_est", "T_gt"], errors="ignore").copy()
    if metrics.empty:
        return base
    # One metric_key call per distinct (metric, param), not per metric row.
    metric_codes, metric_names = pd.factorize(metrics["metric"])
    param_codes, params = pd.factorize(metrics["param"], use_na_sentinel=False)  # NULL: a value too
    distinct, key_codes = np.unique(metric_codes * len(params) + param_codes, return_inverse=True)
    keys = [metric_key(metric_names[c // len(params)], params[c % len(params)]) for c in distinct]
    values = metrics["value"].to_numpy(dtype=float, na_value=np.nan)
    rows = pd.Index(base["job_key"]).get_indexer(metrics["job_key"])  # -1: not a record of this frame
    present = ~np.isnan(values)
    shown = np.unique(key_codes[present])  # keys with at least one value
    ordered = sorted(shown, key=lambda c: (_metric_order(keys[c]), keys[c]))
    column_of = np.full(len(keys), -1)
    column_of[ordered] = np.arange(len(ordered))
    use = np.flatnonzero(present & (rows >= 0))[::-1]  # reversed: the first value is the one kept
    table = np.full((len(base), len(ordered)), np.nan)
    table[rows[use], column_of[key_codes[use]]] = values[use]
    wide = pd.DataFrame(table, index=base.index, columns=[keys[c] for c in ordered])
    return pd.concat([base, wide], axis=1)


def _metric_order(key: str) -> int:
    name = key.split("@", 1)[0]
    return list(METRICS).index(name) if name in METRICS else len(METRICS)


def success_column(wide: pd.DataFrame, criterion: SuccessCriterion) -> pd.Series:
    """Per record: True / False, or NaN where it does not count (skipped, or not evaluable).

    Vectorised :meth:`SuccessCriterion.evaluate`: the rules are read in order and the first one whose
    value is missing (→ NaN) or that fails (→ False) decides; an ok record that passes all is True.
    """
    n = len(wide)
    status = wide["status"].to_numpy(dtype=object)
    out = np.full(n, np.nan, dtype=object)
    out[(status != "ok") & (status != "skipped")] = False
    undecided = status == "ok"
    for rule in criterion.rules:
        if rule.key in wide.columns:
            values = pd.to_numeric(wide[rule.key], errors="raise").to_numpy(dtype=float, na_value=np.nan)
        else:
            values = np.full(n, np.nan)
        missing = undecided & np.isnan(values)
        undecided &= ~missing  # out stays NaN there
        with np.errstate(invalid="ignore"):
            failing = undecided & ~_OPS[rule.op](values, rule.threshold)
        out[failing] = False
        undecided &= ~failing
    out[undecided] = True
    return pd.Series(out, index=wide.index, dtype="object")


def summarize(
    wide: pd.DataFrame,
    criterion: SuccessCriterion,
    *,
    by_run: bool = False,
    strict: bool = True,
    keys: list[str] | None = None,
    ci: CiSpec | None = None,
) -> pd.DataFrame:
    """The summary table: one row per registrar label × dataset (× cell, × run), or per ``keys``.

    Columns: n, n_ok, success (fraction), the median point counts of the clouds the registrars received
    (``n_source_median``, ``n_target_median``, after preprocessing), then the criterion's own columns in
    its order (e.g. ``urr``: ``acc_rot5`` … fractions counted like success, and means / medians), then
    mean / median / p90 of each metric over ok records (those not already shown), then the median
    registration time in seconds. The cell column is kept only when cells differ. ``keys`` replaces
    the grouping columns (``registrar`` names the label; others are columns of ``wide``, e.g. meta keys).
    A criterion on a metric the records do not hold raises ConfigError (``strict``) or warns.

    With ``ci``, each success / accuracy fraction and each mean and median column ``c`` is followed by
    ``c_lo`` and ``c_hi``: its bootstrap interval over the group's pairs (``dataset`` × ``pair_id``;
    :mod:`regbench.harness.stats.intervals`), NaN for a group of fewer than 2 pairs.
    """
    df = wide.copy()
    missing = [r.key for r in criterion.rules if r.key not in df.columns]
    if missing:
        recorded = sorted(c for c in df.columns if c.split("@", 1)[0] in METRICS)
        message = (
            f"success {criterion.describe()} needs {', '.join(missing)}, which these records do not hold"
        )
        if strict:
            raise ConfigError(message, hint=f"recorded metrics: {', '.join(recorded) or 'none'}")
        log.warning("%s; success is left blank", message)
    df["success"] = success_column(df, criterion)
    accuracies = [c for c in criterion.columns if c.rule is not None]
    for column in accuracies:  # each accuracy is a one-rule criterion, scored exactly like success
        df[column.name] = success_column(df, SuccessCriterion(column.name, (column.rule,)))
    df = df.rename(columns={"registrar_label": "registrar"})
    if keys is None:
        keys = [*(["run"] if by_run else []), *GROUP_COLUMNS]
        for optional in ("cell", "preprocess"):  # shown only when a run has several
            if optional not in df.columns or df[optional].fillna("").nunique() <= 1:
                keys.remove(optional)
    metric_cols = [c for c in df.columns if is_summary_metric(c.split("@", 1)[0])]
    # Every column a group needs, as one array each; a group is then a set of row positions (in write
    # order, so each mean sums in the same order as over the group's own frame).
    ok_rows = (df["status"] == "ok").to_numpy()
    fractions = {c: _fractions(df[c]) for c in ["success", *(c.name for c in accuracies)]}
    numbers = {c: _floats(df, c) for c in {"n_source", "n_target", "time_register_s", *metric_cols}}
    numbers.update({c.metric: _floats(df, c.metric) for c in criterion.columns if c.metric})
    grouped = df.groupby(keys, sort=False, dropna=False)
    rows = []
    group_keys: list[tuple[Any, ...]] = []
    group_of = np.empty(len(df), dtype=np.intp)  # each record's row in the summary
    for group, where in sorted(grouped.indices.items(), key=lambda item: item[1][0]):  # first-seen order
        group = group if isinstance(group, tuple) else (group,)
        group_of[where] = len(group_keys)
        group_keys.append(group)
        ok = where[ok_rows[where]]
        row: dict[str, Any] = dict(zip(keys, group, strict=True))
        row["n"] = len(where)
        row["n_ok"] = len(ok)
        row["success"] = _fraction(fractions["success"][where])
        for side in ("n_source", "n_target"):  # what the registrars received, after preprocessing
            row[f"{side}_median"] = _stat(numbers[side][where], "median")
        for column in criterion.columns:
            if column.rule is not None:
                row[column.name] = _fraction(fractions[column.name][where])
            else:
                assert column.metric is not None and column.stat is not None
                counted = ok[fractions["success"][ok] == 1.0] if column.successful else ok
                row[column.name] = _stat(numbers[column.metric][counted], column.stat)
        for col in metric_cols:
            for stat in _STATS:
                if f"{col}_{stat}" not in row:
                    row[f"{col}_{stat}"] = _stat(numbers[col][ok], stat)
        row["time_s_median"] = _stat(numbers["time_register_s"][ok], "median")
        rows.append(row)
    out = pd.DataFrame(rows)
    if ci is not None and len(out):
        ci_columns = _interval_columns(criterion, metric_cols, fractions, numbers, ok_rows)
        out = _with_intervals(out, df, ci_columns, group_of, group_keys, ci)
    if "preprocess" in out.columns:
        out["preprocess"] = out["preprocess"].replace("", "none")
    out.attrs["success"] = criterion.describe()
    out.attrs["criterion_columns"] = [c.name for c in criterion.columns]
    return out


def _interval_columns(
    criterion: SuccessCriterion,
    metric_cols: list[str],
    fractions: dict[str, np.ndarray],
    numbers: dict[str, np.ndarray],
    ok_rows: np.ndarray,
) -> dict[str, tuple[np.ndarray, Kind]]:
    """Summary column → (record values (N,), NaN where a record does not count; its statistic): the
    fractions, and every mean and median, counted over the records the summary counts them over."""

    def ok_only(values: np.ndarray) -> np.ndarray:
        return np.where(ok_rows, values, np.nan)

    out: dict[str, tuple[np.ndarray, Kind]] = {"success": (fractions["success"], "mean")}
    for side in ("n_source", "n_target"):
        out[f"{side}_median"] = (numbers[side], "median")
    for column in criterion.columns:
        if column.rule is not None:
            out[column.name] = (fractions[column.name], "mean")
        elif column.metric is not None and column.stat in ("mean", "median"):
            values = ok_only(numbers[column.metric])
            if column.successful:  # only the records that succeed count
                values = np.where(fractions["success"] == 1.0, values, np.nan)
            out[column.name] = (values, column.stat)  # type: ignore[assignment]
    for col in metric_cols:
        for stat in ("mean", "median"):
            out.setdefault(f"{col}_{stat}", (ok_only(numbers[col]), stat))  # type: ignore[arg-type]
    out["time_s_median"] = (ok_only(numbers["time_register_s"]), "median")
    return out


def _with_intervals(
    summary: pd.DataFrame,
    df: pd.DataFrame,
    columns: dict[str, tuple[np.ndarray, Kind]],
    group_of: np.ndarray,
    group_keys: list[tuple[Any, ...]],
    ci: CiSpec,
) -> pd.DataFrame:
    """``summary`` with ``c_lo``, ``c_hi`` after each column ``c`` of ``columns`` (pairs resampled)."""
    if "pair_id" not in df.columns:
        raise ConfigError("intervals need each record's pair_id, which these records do not hold")
    dataset = df["dataset"].astype(str) if "dataset" in df.columns else ""
    pairs = (dataset + "\x1f" + df["pair_id"].astype(str)).to_numpy()
    names = [c for c in columns if c in summary.columns]
    bounds = group_intervals([columns[c] for c in names], group_of, pairs, group_keys, ci)
    extra = {}
    for j, name in enumerate(names):
        extra[f"{name}_lo"], extra[f"{name}_hi"] = bounds.lo[j], bounds.hi[j]
    order = [x for c in summary.columns for x in (c, *([f"{c}_lo", f"{c}_hi"] if c in names else []))]
    out = pd.concat([summary, pd.DataFrame(extra, index=summary.index)], axis=1)[order]
    out.attrs["ci"] = ci.describe()
    return out


def _floats(df: pd.DataFrame, column: str) -> np.ndarray:
    """A column as float64 (NaN where missing); all NaN when the frame has no such column."""
    if column not in df.columns:
        return np.full(len(df), np.nan)
    return df[column].to_numpy(dtype=float, na_value=np.nan)


def _fractions(column: pd.Series) -> np.ndarray:
    """A True / False / NaN column (:func:`success_column`) as 1.0 / 0.0 / NaN."""
    values = column.to_numpy(dtype=object)
    return np.where(pd.isna(values), np.nan, values.astype(bool).astype(float))


def _fraction(values: np.ndarray) -> float:
    """The fraction of 1.0 among the values that count (not NaN); NaN when none counts."""
    counted = values[~np.isnan(values)]
    return float(counted.mean()) if len(counted) else np.nan


def _p90(values: np.ndarray) -> float:
    return float(np.percentile(values, 90))


_STATS = {"mean": np.mean, "median": np.median, "p90": _p90}


def _stat(values: np.ndarray, stat: str) -> float:
    """``stat`` of the values that are not NaN; NaN when there is none."""
    vals = values[~np.isnan(values)]
    return float(_STATS[stat](vals)) if len(vals) else np.nan


def column_direction(column: str) -> str | None:
    """``lower`` / ``higher`` is better for a summary column, or None for counts and keys."""
    if column.endswith(("_lo", "_hi")):
        return None  # an interval bound, not a value to rank
    if column == "success" or column.startswith("acc_"):
        return "higher"
    if column.startswith("time_s"):
        return "lower"
    name = column.rsplit("_", 1)[0].split("@", 1)[0].removesuffix("_success")
    return metric_direction(name)


def is_summary_metric(name: str) -> bool:
    """Whether summaries show mean / median / p90 of metric ``name``: :data:`SUMMARY_METRICS` and the
    registrar-declared values of the stores read (``RegistrarInfo.values``)."""
    return name in SUMMARY_METRICS or name in REGISTRAR_VALUES


def combine_runs(runs: list[RunData]) -> pd.DataFrame:
    """Wide tables of several (distinct) runs stacked, with a ``run`` column naming each folder by
    :func:`regbench.harness.run.runfolder.run_labels` (distinct even for two runs named alike)."""
    from regbench.harness.run.runfolder import run_labels

    frames = []
    for data, label in zip(runs, run_labels([r.run_dir for r in runs]), strict=True):
        wide = wide_table(data.records, data.metrics)
        wide.insert(0, "run", label)
        frames.append(wide)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
