"""Studies: several runs plus the paper-style tables built from their records (``regbench study FILE``).

A study file (``studies/*.toml``) holds::

    name = "tof"
    description = "…"

    [[runs]]                      # each run table has the layout of a run config (harness.spec.runspec)
    name = "registration"
    methods = ["fgr", "frr@tof-seed"]
    [runs.dataset]
    name = "tof"
    target_size = "20000,50000"
    [runs.quick]                  # the --quick profile: the same layout, merged over the run
    dataset = { frames_per_setting = 1 }
                                  # (quick = false in a run: not in the quick profile, nor its tables)

    [[tables]]
    name = "table4"               # written as tables/table4.{csv,md,tex}
    run = "registration"
    rows = ["registrar"]          # record columns (registrar, preprocess, pair_id, cell, …) or meta keys
    columns = ["target_size", "pose"]
    values = ["hit_rate@0.05", "inlier_rmse_m@0.05", "rre_deg"]   # metric columns or time_register_s
    stat = "mean"                 # mean | median | p90 | count, over ok records (mean, median: with
                                  # a bootstrap interval per cell, regbench.harness.stats.cell_intervals)

    [[tables]]
    name = "table1"
    run = "registration"
    summary = true                # values are summary columns under the run's success criterion:
    rows = ["registrar"]          # accuracies (urr: acc_rot5 …, failed records count as misses), success,
    values = ["acc_rot5", "rre_deg_mean", "rre_deg_median", "time_s_median"]   # n, <metric>_<stat> …
    where = { registrar = ["frr@tof-seed", "fgr"] }   # only these records; a list: any of, in its order

Each run of a study is an ordinary run folder inside the study folder, so ``regbench report`` and
``regbench run --resume`` work on it. Tables are rebuilt from the stores, never from memory. The study
folder's run.json keeps its status like a run's (``interrupted``, ``crashed`` …), and
``regbench study FILE --resume STUDY_DIR`` continues it: complete runs are kept, the others continued.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from regbench.errors import ConfigError
from regbench.harness.run import lifecycle
from regbench.harness.run.progress import SILENT, ProgressObserver
from regbench.harness.run.runfolder import STUDY, read_run_json, write_run_json
from regbench.harness.spec.runspec import RunSpec, config_fields, read_toml
from regbench.harness.stats.intervals import CiSpec, ci_spec
from regbench.harness.stats.summaries import (
    GSFILTER_METRICS,
    SUMMARY_METRICS,
    column_direction,
    load_run,
    summarize,
    wide_table,
)
from regbench.harness.stats.sweep import SweepSpec
from regbench.metrics import METRICS, metric_direction
from regbench.success import PRESETS, SuccessCriterion

if TYPE_CHECKING:
    from regbench.harness.run.executors import Execution
    from regbench.harness.run.session import RunSession

log = logging.getLogger("regbench")

_RUN_KEYS = {"name", "quick", "methods", "params", "registrars", "dataset", "run"}
_STATS: dict[str, Callable[[pd.Series], float]] = {
    "mean": lambda s: float(s.mean()),
    "median": lambda s: float(s.median()),
    "p90": lambda s: float(s.quantile(0.9)),
    "count": lambda s: float(s.count()),
}


@dataclass
class TableSpec:
    """One paper-style table: ``values`` pivoted over ``rows`` × ``columns`` with ``stat``."""

    name: str
    rows: list[str]
    run: str = ""
    sweep: str = ""
    columns: list[str] = field(default_factory=list)
    values: list[str] = field(default_factory=list)
    stat: str = "mean"
    caption: str = ""
    where: dict[str, Any] = field(default_factory=dict)
    #: Values are summary columns (regbench.harness.stats.summaries.summarize) per rows × columns group, under
    #: the run's success criterion, instead of a ``stat`` of record columns; rows keep the run's order.
    summary: bool = False
    #: Values are orthophoto similarities of the run's ok records (regbench.harness.report.orthoscores: PSNR
    #: and SSIM between the target's orthophoto and the source's at T_init / T_est / T_gt), rebuilt per
    #: record.
    ortho: bool = False


@dataclass
class Study:
    """A parsed study file: named run specs (for the chosen profile) and tables."""

    name: str
    description: str
    runs: dict[str, RunSpec]
    tables: list[TableSpec]
    path: Path
    sweeps: dict[str, tuple[RunSpec, SweepSpec]] = field(default_factory=dict)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = (
            _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
        )
    return out


def load_study(path: Path, *, quick: bool = False) -> Study:
    """Parse a study file for the full profile or, with ``quick``, each run's ``quick`` overrides."""
    path = Path(path)
    data = read_toml(path)
    unknown = set(data) - {"name", "description", "runs", "sweeps", "tables"}
    if unknown:
        raise ConfigError(f"study {path}: unknown keys {', '.join(sorted(unknown))}")
    left_out: set[str] = set()  # runs and sweeps marked quick = false, in the quick profile
    runs = {
        name: spec for name, spec, _ in _entries(data.get("runs", []), path, quick, "run", set(), left_out)
    }
    sweeps = {
        name: (spec, SweepSpec(**extra))
        for name, spec, extra in _entries(data.get("sweeps", []), path, quick, "sweep", _SWEEP_KEYS, left_out)
    }
    if not runs and not sweeps:
        raise ConfigError(f"study {path} defines no [[runs]] or [[sweeps]]")
    tables = []
    for t in data.get("tables", []):
        try:
            spec = TableSpec(**t)
        except TypeError as exc:
            raise ConfigError(f"study {path}: table {t.get('name', '?')!r}: {exc}") from exc
        if bool(spec.run) == bool(spec.sweep):
            raise ConfigError(f"study {path}: table {spec.name!r} needs exactly one of run = … or sweep = …")
        if (spec.run or spec.sweep) in left_out:
            continue  # its run is not part of the quick profile
        if spec.run and spec.run not in runs:
            raise ConfigError(
                f"study {path}: table {spec.name!r} names unknown run {spec.run!r}",
                hint=f"runs: {', '.join(runs)}",
            )
        if spec.sweep and spec.sweep not in sweeps:
            raise ConfigError(
                f"study {path}: table {spec.name!r} names unknown sweep {spec.sweep!r}",
                hint=f"sweeps: {', '.join(sweeps)}",
            )
        if spec.stat not in _STATS:
            raise ConfigError(f"study {path}: table {spec.name!r}: stat must be one of {', '.join(_STATS)}")
        _check_table(spec, path, _declared_values(runs[spec.run]) if spec.run else ())
        tables.append(spec)
    return Study(
        str(data.get("name", path.stem)), str(data.get("description", "")), runs, tables, path, sweeps
    )


_SWEEP_KEYS = {"axes", "vary", "point_counts", "max_jobs", "bisections"}
#: The columns of a sweep's breakdown.csv (regbench.harness.stats.sweep.breakdown_rows), numeric ones apart.
_BREAKDOWN_COLUMNS = {
    "registrar",
    "axis",
    "sign",
    "unit",
    "breakdown_ci_method",
    "finished",
    "monotone",
    "first_failure_per_pair",
}
_BREAKDOWN_VALUES = {
    "breakdown",
    "breakdown_lo",
    "breakdown_hi",
    "n_magnitudes",
    "first_failure_median",
    "first_failure_iqr",
}
#: Numeric record columns a run table may aggregate besides the metrics.
_RECORD_VALUES = {
    "time_setup_s",
    "time_register_s",
    "time_preprocess_s",
    "iterations",
    "converged",
    "n_source",
    "n_target",
    "scale",
}


#: Every metric a record can hold: the registration metrics and the preprocessing ones (ro_in, …).
_METRIC_NAMES = tuple(dict.fromkeys([*METRICS, *SUMMARY_METRICS, *GSFILTER_METRICS]))


def _declared_values(spec: RunSpec) -> tuple[str, ...]:
    """The values (``RegistrarInfo.values``) the run's single-step registrars declare."""
    from regbench.harness.spec.specs import resolve

    names: dict[str, None] = {}
    for label in spec.methods:
        steps = resolve(label, spec.variants).steps
        if len(steps) == 1:  # a chain's Result carries no values
            names.update(dict.fromkeys(v.name for v in steps[0].cls.info.values))
    return tuple(names)


def _check_table(spec: TableSpec, path: Path, declared: tuple[str, ...] = ()) -> None:
    """What a table names that can be checked before any run: its values (metrics, ``name@param``,
    numeric record columns, or values its run's registrars declare) and, for a sweep table, every
    column (breakdown.csv's are fixed). A run table's rows and columns may name a dataset's meta keys,
    known only from its records."""
    where = f"study {path}: table {spec.name!r}"
    if not spec.values:
        raise ConfigError(f"{where}: values is empty", hint='e.g. values = ["rre_deg"]')
    if spec.sweep:
        bad = [
            c
            for c in [*spec.rows, *spec.columns, *spec.where]
            if c not in _BREAKDOWN_COLUMNS | _BREAKDOWN_VALUES
        ]
        bad += [v for v in spec.values if v not in _BREAKDOWN_VALUES]
        if bad:
            raise ConfigError(
                f"{where}: no breakdown column {', '.join(map(repr, bad))}",
                hint=f"values: {', '.join(sorted(_BREAKDOWN_VALUES))}; rows/columns: "
                f"{', '.join(sorted(_BREAKDOWN_COLUMNS))}",
            )
        return
    if spec.ortho:
        from regbench.harness.report.orthoscores import SCORE_COLUMNS

        if spec.summary:
            raise ConfigError(f"{where}: ortho and summary tables are two kinds; pick one")
        bad = [v for v in spec.values if v not in SCORE_COLUMNS]
        if bad:
            raise ConfigError(
                f"{where}: no orthophoto score {', '.join(map(repr, bad))}",
                hint=f"one of {', '.join(SCORE_COLUMNS)}",
            )
        return
    if spec.summary:
        if spec.stat != "mean":
            raise ConfigError(
                f"{where}: stat does not apply to a summary table (each column names its statistic)",
                hint='e.g. values = ["rre_deg_median"]',
            )
        bad = [v for v in spec.values if not _is_summary_column(v, declared)]
        if bad:
            raise ConfigError(
                f"{where}: no summary column {', '.join(map(repr, bad))}",
                hint=f"e.g. {', '.join(sorted(_SUMMARY_FIXED))}, rre_deg_mean, rre_deg_median, a success "
                "preset's own columns (urr: acc_rot5 …)",
            )
        return
    for value in spec.values:
        name, at, param = value.partition("@")
        known = name in _METRIC_NAMES or name in declared
        ok = value in _RECORD_VALUES or (known and (not at or _is_number(param)))
        if not ok:
            raise ConfigError(
                f"{where}: value {value!r} is neither a metric (NAME or NAME@PARAM) nor a numeric record "
                "column",
                hint=f"metrics: {', '.join(_METRIC_NAMES)}; columns: {', '.join(sorted(_RECORD_VALUES))}",
            )


#: Summary columns every criterion has (regbench.harness.stats.summaries.summarize).
_SUMMARY_FIXED = {"n", "n_ok", "success", "n_source_median", "n_target_median", "time_s_median"}
_SUMMARY_STAT = re.compile(r"^(?P<metric>[a-z0-9_]+?)(?:@(?P<param>[^_]+))?_(?:mean|median|p90)$")


def _is_summary_column(value: str, declared: tuple[str, ...] = ()) -> bool:
    """Whether some criterion's summary can hold ``value`` (``declared``: the run's registrars' values);
    the run's own criterion is checked later."""
    if value in _SUMMARY_FIXED or any(value in _criterion_columns(c) for c in PRESETS.values()):
        return True
    m = _SUMMARY_STAT.match(value)
    known = m and (m["metric"] in SUMMARY_METRICS or m["metric"] in declared)
    return bool(known) and (m["param"] is None or _is_number(m["param"]))


def _criterion_columns(criterion: SuccessCriterion) -> set[str]:
    return {c.name for c in criterion.columns}


def _check_summary_values(spec: TableSpec, criterion: SuccessCriterion, path: Path) -> None:
    """A summary table's accuracy columns must be its run's criterion's (``acc_rot5`` needs ``urr``)."""
    own = _criterion_columns(criterion)
    # Only accuracies (a rule's fraction) are a criterion's own; its means and medians of a metric are
    # columns of every summary that records the metric (urr's rre_deg_median too).
    accuracies = {c.name for p in PRESETS.values() for c in p.columns if c.rule is not None}
    other = accuracies - own
    bad = [v for v in spec.values if v in other]
    if bad:
        raise ConfigError(
            f"study {path}: table {spec.name!r}: {', '.join(map(repr, bad))} is not a column of the "
            f"summary under run {spec.run!r}'s success {criterion.describe()}",
            hint=f"its own columns: {', '.join(sorted(own)) or 'none'}; set success in [runs.run]",
        )


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _entries(
    tables: list[dict[str, Any]],
    path: Path,
    quick: bool,
    kind: str,
    extra_keys: set[str],
    left_out: set[str],
) -> list[tuple[str, RunSpec, dict[str, Any]]]:
    """(name, run spec, extra keys) of each [[runs]] / [[sweeps]] table, quick overrides merged.

    ``quick = false`` keeps a run out of the quick profile (e.g. one that reads data a user may not
    have); its name goes into ``left_out``, and the tables built from it are left out too."""
    out = []
    for k, table in enumerate(tables):
        name = table.get("name") or f"{kind}{k}"
        bad = set(table) - _RUN_KEYS - extra_keys
        if bad:
            raise ConfigError(f"study {path}: {kind} {name!r} has unknown keys {', '.join(sorted(bad))}")
        body = {key: value for key, value in table.items() if key not in ("name", "quick")}
        over = table.get("quick", {})
        if over is not False and not isinstance(over, dict):
            raise ConfigError(
                f"study {path}: {kind} {name!r}: quick must be a table of overrides or false, got {over!r}"
            )
        if quick and over is False:
            left_out.add(name)
            continue
        if quick:
            body = _merge(body, over or {})
        extra = {key: body.pop(key) for key in list(body) if key in extra_keys}
        fields = config_fields(body, base=path.parent, where=f"study {path}, {kind} {name!r}")
        fields.setdefault("label", name)
        out.append((name, RunSpec(**fields), extra))
    return out


def record_table(run_dir: Path) -> pd.DataFrame:
    """The wide records of a run with each record's meta keys as columns (``registrar`` = its label)."""
    data = load_run(run_dir)
    wide = wide_table(data.records, data.metrics)
    meta = pd.DataFrame(list(wide["meta"])) if len(wide) else pd.DataFrame()
    meta = meta[[c for c in meta.columns if c not in wide.columns]]
    wide = pd.concat([wide.reset_index(drop=True), meta.reset_index(drop=True)], axis=1)
    wide["registrar"] = wide["registrar_label"]
    wide["preprocess"] = wide["preprocess"].replace("", "none")
    return wide


def build_table(
    records: pd.DataFrame,
    spec: TableSpec,
    criterion: SuccessCriterion | None = None,
    ci: CiSpec | None = None,
) -> pd.DataFrame:
    """Pivot ok records: one row per ``rows`` value, one column per (value, *columns) combination.

    A ``summary`` table (``criterion`` required) takes its values from the run's summary instead, one
    summary row per rows × columns group of all its records (failed ones count as misses). With ``ci``,
    each of its values that has a summary interval (rates, means, medians) is followed by its bounds
    ``<value>_lo`` and ``<value>_hi`` (the pairs of the group resampled; :func:`summarize`); so is each
    value of a ``stat = "mean"`` / ``"median"`` table, per cell (regbench.harness.stats.cell_intervals, which
    also says what a sweep table's values get); a statistic without one is named in ``attrs["no_ci"]``."""
    if spec.summary:
        assert criterion is not None, "a summary table needs its run's success criterion"
        return _summary_table(records, spec, criterion, ci)
    missing = [c for c in [*spec.rows, *spec.columns] if c not in records.columns]
    absent = [v for v in spec.values if v not in records.columns]
    if missing or absent:
        raise ConfigError(
            f"table {spec.name!r}: no column {', '.join(missing + absent)} in the records of run "
            f"{spec.run!r}",
            hint=f"available: {', '.join(sorted(map(str, records.columns)))}",
        )
    for column in spec.where:
        if column not in records.columns:
            raise ConfigError(f"table {spec.name!r}: where names unknown column {column!r}")
    part = _select(records, spec.where)
    ok = part[part["status"] == "ok"]
    keys = [*spec.rows, *spec.columns]
    grouped = ok.groupby(keys, sort=True, dropna=False)[spec.values].agg(_STATS[spec.stat])
    bounds = _stat_bounds(part, spec, keys, ci) if ci is not None and len(grouped) else None
    if bounds is not None and bounds.shape[1]:
        from regbench.harness.stats import cell_intervals

        grouped = _with_bounds(grouped, cell_intervals.aligned(bounds, grouped.index))
    if spec.columns:
        table = grouped.unstack(spec.columns)
        table = table[sorted(table.columns, key=_value_column_order)]
    else:
        table = grouped
    table = _listed_order(table, spec)
    table.attrs["stat"] = spec.stat
    if bounds is not None and len(bound_columns(table)):
        table.attrs["ci"] = ci.describe()  # type: ignore[union-attr]  # bounds imply ci
    missing = [v for v in spec.values if ci is not None and not _has_interval(spec, v)]
    if missing:
        table.attrs["no_ci"] = missing
    return table


def _has_interval(spec: TableSpec, value: str) -> bool:
    """Whether a stat table's ``value`` gets an interval (:mod:`regbench.harness.stats.cell_intervals` says
    which)."""
    from regbench.harness.stats.cell_intervals import KINDS, SWEEP_VALUES

    return spec.stat in KINDS and (not spec.sweep or value in SWEEP_VALUES)


def _stat_bounds(part: pd.DataFrame, spec: TableSpec, keys: list[str], ci: CiSpec) -> pd.DataFrame | None:
    """The cells' bounds of the values that have an interval, or None when none has."""
    from regbench.harness.stats import cell_intervals as cells

    values = [v for v in spec.values if _has_interval(spec, v)]
    if not values:
        return None
    if spec.sweep:
        return cells.sweep_bounds(part, keys, values, ci)
    if "pair_id" not in part.columns:
        raise ConfigError(f"table {spec.name!r}: intervals need each record's pair_id")
    return cells.stat_bounds(part, keys, values, spec.stat, ci)


def _then_bounds(values: Sequence[str], present: set[str]) -> list[str]:
    """``values`` in order, each followed by its ``_lo`` / ``_hi`` columns where ``present`` has both."""
    return [
        x for v in values for x in (v, *((f"{v}_lo", f"{v}_hi") if {f"{v}_lo", f"{v}_hi"} <= present else ()))
    ]


def _with_bounds(values: pd.DataFrame, bounds: pd.DataFrame) -> pd.DataFrame:
    """``values`` with each column's ``_lo`` / ``_hi`` bounds (where ``bounds`` has them) right after it."""
    return pd.concat([values, bounds], axis=1)[_then_bounds(list(values.columns), set(bounds.columns))]


def _value_column_order(col: tuple[Any, ...]) -> tuple[Any, ...]:
    """A pivoted stat table's columns in natural order of value name, then of each column level; a
    value's bounds right after it within the same column key."""
    name = str(col[0])
    end = _BOUND_END.search(name)
    base, rank = (name[: end.start()], 1 if end[1] == "lo" else 2) if end else (name, 0)
    return (_natural_key(base), *(_natural_key(c) for c in col[1:]), rank)


def _select(records: pd.DataFrame, where: dict[str, Any]) -> pd.DataFrame:
    """The records whose ``column`` equals each ``where`` value, or is one of a listed value's items."""
    for column, value in where.items():
        hit = records[column].isin(value) if isinstance(value, list) else records[column] == value
        records = records[hit]
    return records


def _listed_order(table: pd.DataFrame, spec: TableSpec) -> pd.DataFrame:
    """Rows whose key is selected by a ``where`` list come in that list's order (a paper's row order)."""
    listed = [
        (level, spec.where[name])
        for level, name in enumerate(spec.rows)
        if isinstance(spec.where.get(name), list)
    ]
    if not listed:
        return table

    def position(key: Any) -> tuple[int, ...]:
        keys = key if isinstance(key, tuple) else (key,)
        return tuple(items.index(keys[level]) for level, items in listed)

    order = sorted(range(len(table)), key=lambda i: position(table.index[i]))
    return table.iloc[order]


def _summary_table(
    records: pd.DataFrame, spec: TableSpec, criterion: SuccessCriterion, ci: CiSpec | None = None
) -> pd.DataFrame:
    keys = [*spec.rows, *spec.columns]
    missing = [c for c in [*keys, *spec.where] if c not in records.columns]
    if missing:
        raise ConfigError(
            f"table {spec.name!r}: no column {', '.join(missing)} in the records of run {spec.run!r}",
            hint=f"available: {', '.join(sorted(map(str, records.columns)))}",
        )
    part = _select(records, spec.where)
    # summarize names the label ``registrar`` itself; record_table's copy of it would be a second one.
    summary = summarize(part.drop(columns=["registrar"]), criterion, keys=keys, ci=ci)
    if summary.empty:
        raise ConfigError(f"table {spec.name!r}: no records of run {spec.run!r} match where = {spec.where}")
    absent = [v for v in spec.values if v not in summary.columns]
    if absent:
        raise ConfigError(
            f"table {spec.name!r}: no summary column {', '.join(absent)} for run {spec.run!r}",
            hint=f"available: {', '.join(map(str, summary.columns))}",
        )
    names = set(summary.columns)
    wanted = _then_bounds(spec.values, names)
    table = summary.set_index(keys)[wanted]
    if spec.columns:  # the values in the order given, each value's columns in natural order
        table = table.unstack(spec.columns)
        order = {x: i for i, x in enumerate(wanted)}
        base = {x: order[_BOUND_END.sub("", x)] if _BOUND_END.search(x) else order[x] for x in wanted}
        table = table[
            sorted(table.columns, key=lambda c: (base[c[0]], *_natural_order(pd.Index(c[1:])), order[c[0]]))
        ]
    table = _listed_order(table, spec)
    table.attrs["note"] = f"summary under success {criterion.describe()}; failed records count as misses"
    if ci is not None and len(bound_columns(table)):
        table.attrs["ci"] = ci.describe()
    return table


#: The suffix of an interval bound's column: ``success_lo`` is the lower bound of ``success``.
_BOUND_END = re.compile(r"_(lo|hi)$")


def _value_name(col: Any) -> str:
    return str(col[0] if isinstance(col, tuple) else col)


def _bound_of(col: Any, end: str) -> Any:
    """The column of ``col``'s ``end`` (lo | hi) bound: the same column key with ``_<end>`` on its value."""
    return (f"{col[0]}_{end}", *col[1:]) if isinstance(col, tuple) else f"{col}_{end}"


def bound_columns(table: pd.DataFrame) -> dict[Any, tuple[Any, Any]]:
    """Column → its (lo, hi) bound columns, for each column of a summary table that has both (only in a
    table with intervals, ``attrs['ci']`` or bounds built by :func:`build_table`)."""
    present = set(table.columns)
    return {
        c: (_bound_of(c, "lo"), _bound_of(c, "hi"))
        for c in table.columns
        if not _BOUND_END.search(_value_name(c)) and {_bound_of(c, "lo"), _bound_of(c, "hi")} <= present
    }


def _shown(table: pd.DataFrame) -> list[Any]:
    """The columns Markdown and LaTeX show: all but the bounds of :func:`bound_columns` (folded into
    their value's cell)."""
    bounds = {b for pair in bound_columns(table).values() for b in pair}
    return [c for c in table.columns if c not in bounds]


def _natural_key(value: Any) -> tuple[tuple[int, Any], ...]:
    """A sort key that orders numbers inside labels by value: ``points=500`` before ``points=1500``."""
    parts = re.split(r"(\d+(?:\.\d+)?)", str(value))
    return tuple((0, float(p)) if i % 2 else (1, p) for i, p in enumerate(parts) if p)


def _natural_order(index: pd.Index) -> pd.Index:
    """:func:`_natural_key` of each label of ``index``."""
    return pd.Index([_natural_key(v) for v in index], tupleize_cols=False)


def _column_name(col: Any) -> str:
    parts = col if isinstance(col, tuple) else (col,)
    return " / ".join(str(p) for p in parts)


def _direction(col: Any) -> str | None:
    value = col[0] if isinstance(col, tuple) else col
    name = str(value).split("@", 1)[0]
    if name.startswith("time_"):
        return "lower"
    return metric_direction(name) or column_direction(str(value))


def _best(table: pd.DataFrame) -> dict[Any, set[int]]:
    best: dict[Any, set[int]] = {}
    if len(table) < 2:
        return best
    for col in _shown(table):
        direction, values = _direction(col), pd.to_numeric(table[col], errors="coerce")
        if direction and values.nunique() >= 2:
            target = values.min() if direction == "lower" else values.max()
            best[col] = {i for i, v in enumerate(values) if v == target}
    return best


def _fmt(v: Any) -> str:
    return "–" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.4g}"


def _subtitle(table: pd.DataFrame) -> str:
    text = table.attrs.get("note") or f"{table.attrs.get('stat', '')} over ok records"
    bounds = bound_columns(table)
    if table.attrs.get("ci") and bounds:
        shown = any(table[list(pair)].notna().all(axis=1).any() for pair in bounds.values())
        # A table whose cells all lack one (fewer than 2 pairs each) says so rather than name a method.
        text += f"; [lo, hi]: {table.attrs['ci']}" if shown else "; no cell has an interval (too few pairs)"
    if table.attrs.get("no_ci"):  # said, not left to be guessed (regbench.harness.stats.cell_intervals)
        text += f"; no interval for the {table.attrs.get('stat', '')} of {', '.join(table.attrs['no_ci'])}"
    return text


def _cell_bounds(table: pd.DataFrame, row: pd.Series, col: Any) -> str:
    """``col``'s interval in ``row`` as compact text, ``[0.708, 0.917]`` (in the value's own unit, as
    the cell shows it), or empty where it has none."""
    from regbench.harness.report.render import format_bounds

    pair = bound_columns(table).get(col)
    return format_bounds(row[pair[0]], row[pair[1]], "value") if pair else ""


def table_markdown(table: pd.DataFrame, title: str) -> str:
    """Markdown with the best value per column in bold."""
    index_names = [str(n) for n in (table.index.names or ["row"])]
    cols = _shown(table)
    best = _best(table)
    lines = [
        f"**{title}** ({_subtitle(table)})",
        "",
        "| " + " | ".join([*index_names, *map(_column_name, cols)]) + " |",
        "| " + " | ".join(["---"] * len(index_names) + ["---:"] * len(cols)) + " |",
    ]
    for i, (key, row) in enumerate(table.iterrows()):
        keys = key if isinstance(key, tuple) else (key,)
        cells = [f"**{_fmt(row[c])}**" if i in best.get(c, ()) else _fmt(row[c]) for c in cols]
        bounds = [_cell_bounds(table, row, c) for c in cols]
        cells = [f"{v} {b}" if b else v for v, b in zip(cells, bounds, strict=True)]
        lines.append("| " + " | ".join([*map(str, keys), *cells]) + " |")
    return "\n".join(lines) + "\n"


def table_latex(table: pd.DataFrame, title: str) -> str:
    """A booktabs tabular, best per column in \\textbf."""
    from regbench.harness.report.render import tex_escape

    index_names = [str(n) for n in (table.index.names or ["row"])]
    cols = _shown(table)
    best = _best(table)
    lines = [
        f"% {title} ({_subtitle(table)})",
        f"\\begin{{tabular}}{{{'l' * len(index_names)}{'r' * len(cols)}}}",
        "\\toprule",
        " & ".join(tex_escape(x) for x in [*index_names, *map(_column_name, cols)]) + r" \\",
        "\\midrule",
    ]
    for i, (key, row) in enumerate(table.iterrows()):
        keys = key if isinstance(key, tuple) else (key,)
        cells = [tex_escape(_fmt(row[c])).replace("–", "--") for c in cols]
        cells = [f"\\textbf{{{v}}}" if i in best.get(c, ()) else v for c, v in zip(cols, cells, strict=True)]
        bounds = [tex_escape(_cell_bounds(table, row, c)) for c in cols]
        cells = [f"{v} {{\\scriptsize {b}}}" if b else v for v, b in zip(cells, bounds, strict=True)]
        lines.append(" & ".join([*(tex_escape(str(k)) for k in keys), *cells]) + r" \\")
    lines += ["\\bottomrule", "\\end{tabular}"]
    return "\n".join(lines) + "\n"


def write_table(table: pd.DataFrame, spec: TableSpec, out_dir: Path) -> dict[str, Path]:
    """Write ``<name>.csv`` (full precision), ``.md`` and ``.tex``; returns the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    title = spec.caption or spec.name
    flat = table.copy()
    flat.columns = [_column_name(c) for c in flat.columns]
    paths = {
        "csv": out_dir / f"{spec.name}.csv",
        "md": out_dir / f"{spec.name}.md",
        "tex": out_dir / f"{spec.name}.tex",
    }
    flat.to_csv(paths["csv"], float_format="%.10g")
    paths["md"].write_text(table_markdown(table, title))
    paths["tex"].write_text(table_latex(table, title))
    return paths


@dataclass
class StudyResult:
    """A finished study: its folder, each run's folder and the rendered tables (Markdown)."""

    study_dir: Path
    run_dirs: dict[str, Path]
    tables: dict[str, str]


def run_study(
    path: Path | str,
    *,
    quick: bool = False,
    out_root: Path | str = "results",
    argv: Sequence[str] | None = None,
    progress: ProgressObserver = SILENT,
    resume: Path | str | None = None,
    execution: Execution | None = None,
    ci: float | None = None,
    ci_method: str | None = None,
) -> StudyResult:
    """Run every run and sweep of a study into one study folder, then build its tables from the stores.

    Every run and table is validated (names, params, dataset, table values) before the first job of the
    first run starts. With ``resume`` (a study folder of the same file and profile), complete runs are kept,
    unfinished ones continued and missing ones started; the tables are then built from all of them.
    ``progress`` is told each run and sweep (a section each) and their jobs, as a run or sweep of its own
    tells it. ``execution`` says how every run's jobs run (default: a new run's default, a resumed run's own
    saved execution); it never changes what a job records. ``ci`` (0: none) and ``ci_method`` set the
    bootstrap intervals of every run's summary and of the study's summary tables (each table's seeded with
    its run's seed); by default 95% BCa, and on resume the study's own (its run.json ``ci``). ``argv``: the
    command line the study folder and each of its runs record (default ``sys.argv``).
    """
    from regbench.harness.run.plan import prepare

    study = load_study(Path(path), quick=quick)
    ci_spec(ci, ci_method, seed=0)  # a bad level or method fails before anything runs
    criteria = {name: prepare(spec).criterion for name, spec in study.runs.items()}
    for spec, _ in study.sweeps.values():
        prepare(spec)  # fails before anything runs or any folder is made
    for table in study.tables:
        if table.summary:
            _check_summary_values(table, criteria[table.run], study.path)
    wanted = {
        **{name: {"spec": spec.to_dict()} for name, spec in study.runs.items()},
        **{name: {"spec": spec.to_dict(), "sweep": asdict(sw)} for name, (spec, sw) in study.sweeps.items()},
    }
    with ExitStack() as stack:
        lock = None
        if resume is not None:
            folder = stack.enter_context(lifecycle.reopened(resume, STUDY))
            study_dir, info, lock = folder.run_dir, folder.info, folder.lock
            _check_study_resumable(study_dir, info, study, quick, wanted)
            lifecycle.note_resume(info, argv)
            ci, ci_method = _study_ci(info, ci, ci_method)
            info["ci"] = {"level": ci, "method": ci_method}
        else:
            study_dir = lifecycle.new_folder(out_root, f"study-{study.name}{'-quick' if quick else ''}")
            info = {
                "study": study.name,
                "file": str(study.path),
                "profile": "quick" if quick else "full",
                "specs": wanted,
                "runs": {},
                "ci": {"level": 0.95 if ci is None else ci, "method": ci_method or "bca"},
            }
            lifecycle.stamp_new(info, argv)
            ci, ci_method = info["ci"]["level"], info["ci"]["method"]
        with lifecycle.session(study_dir, info, with_store=False, lock=lock) as session:
            how = {
                "argv": argv,
                "progress": progress,
                "execution": execution,
                "ci": ci,
                "ci_method": ci_method,
            }
            run_dirs = _run_all(study, study_dir, info, session, how)
            tables = _build_tables(study, run_dirs, criteria, study_dir, ci, ci_method)
            info["tables"] = [t.name for t in study.tables]
            (study_dir / "tables.md").write_text("\n".join(tables.values()))
    return StudyResult(study_dir, run_dirs, tables)


def _run_all(
    study: Study, study_dir: Path, info: dict[str, Any], session: RunSession, how: dict[str, Any]
) -> dict[str, Path]:
    """Run, continue or keep each of the study's runs and sweeps (in the file's order) in its own folder
    inside ``study_dir``; their folders by name. A complete one is kept, a started one resumed (each
    through its own kind's lifecycle, which refuses a folder of another kind)."""
    from regbench.harness.campaigns.runs import resume, run
    from regbench.harness.campaigns.sweep_run import resume_sweep, run_sweep

    progress: ProgressObserver = how["progress"]
    run_dirs: dict[str, Path] = {}
    units = [(name, spec, None) for name, spec in study.runs.items()]
    units += [(name, spec, sweep) for name, (spec, sweep) in study.sweeps.items()]
    for name, spec, sweep in units:
        session.check_stop()
        run_dir = study_dir / info["runs"][name] if name in info["runs"] else None
        run_info = read_run_json(run_dir) if run_dir and (run_dir / "run.json").is_file() else None
        status = run_info.get("status") if run_info else None
        if run_dir is not None and status == "complete":
            run_dirs[name] = run_dir
            continue
        if run_dir is None:  # recorded before it starts, so a killed study resumes this very folder
            run_dir = lifecycle.new_folder(study_dir, spec.label or name)
            info["runs"][name] = run_dir.name
            write_run_json(study_dir, info)
        progress.section(f"{'resume' if status else 'run' if sweep is None else 'sweep'} {name}")
        if sweep is None:
            result = resume(run_dir, **how) if status else run(spec, run_dir=run_dir, **how)
        else:
            result = (
                resume_sweep(run_dir, **how) if status else run_sweep(spec, sweep, run_dir=run_dir, **how)
            )
        run_dirs[name] = result.run_dir
    return run_dirs


def _build_tables(
    study: Study,
    run_dirs: dict[str, Path],
    criteria: dict[str, SuccessCriterion],
    study_dir: Path,
    ci: float,
    ci_method: str,
) -> dict[str, str]:
    """Every table of the study, built from its run's store (or its sweep's breakdown.csv) and written
    under ``study_dir/tables``; their Markdown by name."""
    tables = {}
    for spec in study.tables:
        if spec.sweep:
            source = pd.read_csv(run_dirs[spec.sweep] / "breakdown.csv").assign(status="ok")
        elif spec.ortho:
            from regbench.harness.report.orthoscores import ortho_scores

            source = ortho_scores(run_dirs[spec.run])
        else:
            source = record_table(run_dirs[spec.run])
        # Every table's intervals are seeded with its run's seed, as the run's own summary is.
        run_info = read_run_json(run_dirs[spec.run or spec.sweep])
        intervals = ci_spec(ci, ci_method, seed=int(run_info.get("seed") or 0))
        if spec.sweep and intervals is not None:
            source = _sweep_bounds_as_now(source, run_info, intervals, spec.name)
        table = build_table(source, spec, criteria.get(spec.run), intervals)
        write_table(table, spec, study_dir / "tables")
        tables[spec.name] = table_markdown(table, spec.caption or spec.name)
    return tables


def _sweep_bounds_as_now(
    rows: pd.DataFrame, sweep_info: dict[str, Any], ci: CiSpec, table: str
) -> pd.DataFrame:
    """breakdown.csv ``rows`` with their breakdown bounds blanked where the sweep computed them at
    another level or method than the study's tables now use (a study resumed with other --ci flags
    keeps its complete sweeps): a cell then has no interval rather than one of another kind."""
    saved = sweep_info.get("ci") or {}
    if (saved.get("level"), saved.get("method")) == (ci.level, ci.method):
        return rows
    if {"breakdown_lo", "breakdown_hi"} & set(rows.columns):
        log.warning(
            "table %s: the sweep's breakdown intervals are %s, not %s: left out",
            table,
            f"{saved['level']:g} {saved['method']}" if saved else "absent",
            f"{ci.level:g} {ci.method}",
        )
    return rows.assign(breakdown_lo=np.nan, breakdown_hi=np.nan)


def _study_ci(info: dict[str, Any], level: float | None, method: str | None) -> tuple[float, str]:
    """The interval level and method of a resumed study: the flags where given, else its saved ones
    (a study folder from before intervals: the defaults)."""
    saved = info.get("ci") or {}
    level = float(saved.get("level", 0.95)) if level is None else level
    return level, method or str(saved.get("method", "bca"))


def _check_study_resumable(
    study_dir: Path, info: dict[str, Any], study: Study, quick: bool, wanted: dict[str, Any]
) -> None:
    """Refuse to resume a study folder of another study, profile or run settings (it would mix runs)."""
    profile = "quick" if quick else "full"
    if info["study"] != study.name or info.get("profile") != profile:
        raise ConfigError(
            f"{study_dir} holds study {info['study']!r} ({info.get('profile')} profile), not {study.name!r} "
            f"({profile})",
            hint="pass the same study file (and --quick) it was started with",
        )
    saved = json.loads(json.dumps(info.get("specs", {}), default=str))
    now = json.loads(json.dumps(wanted, default=str))
    changed = sorted(n for n in set(saved) | set(now) if saved.get(n) != now.get(n))
    if changed:
        raise ConfigError(
            f"{study_dir}: the settings of {', '.join(changed)} changed in the study file since the study "
            "started, so resuming would mix runs",
            hint="start the study afresh",
        )
