"""Bootstrap intervals for the cells of a study's ``stat`` tables (``stat = "mean"`` / ``"median"``).

A stat table (regbench.harness.campaigns.study) shows, per rows × columns cell, the mean or median of a record
column over the cell's ok records. Its interval here is the one a summary table gives the same statistic of
the same records (regbench.harness.stats.summaries.summarize): the cell's *pairs* are resampled (``dataset`` ×
``pair_id``, every record of a drawn pair — all its repeats — taken with it; a pair whose records all failed
is drawn too and adds nothing), by :func:`regbench.harness.stats.intervals.group_intervals`, with each cell's
stream seeded from the run's seed and the cell's key values
(:func:`regbench.harness.stats.intervals.group_seed`). A cell of fewer than 2 pairs has NaN bounds.

Which statistics get one (the rest are left without, on purpose, and the table says so):

- ``mean`` and ``median``: the pair bootstrap above (BCa or percentile per the CiSpec);
- ``p90`` and ``count``: none. ``count`` is fixed by the run's design (pairs × repeats that finished),
  not an estimate; a p90 of a few dozen records is itself mostly its two largest ones, where neither
  the percentile nor BCa bootstrap is trustworthy;
- sweep tables (``breakdown.csv`` rows): ``breakdown`` takes the sweep's own interval
  (``breakdown_lo``/``breakdown_hi``, the bootstrap over pairs of regbench.harness.stats.breakdown_ci) and
  ``first_failure_median`` a pair bootstrap of the median of the pairs' first failing steps
  (one value per pair, so resampling values is resampling pairs), each where a cell holds exactly one
  breakdown row; other breakdown columns (``n_magnitudes``, ``first_failure_iqr`` …) get none;
- orthophoto tables (``ortho = true``): their scores are record values like any other, so a mean or
  median of them is bootstrapped over the pairs as above.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from regbench.harness.stats import bootstrap as bs
from regbench.harness.stats.intervals import CiSpec, Kind, group_intervals, group_seed

#: The table statistics that have an interval, and the kind of bootstrap statistic each is.
KINDS: dict[str, Kind] = {"mean": "mean", "median": "median"}
#: Breakdown columns whose cells have an interval (see the module docstring).
SWEEP_VALUES = ("breakdown", "first_failure_median")


def pair_labels(records: pd.DataFrame) -> np.ndarray:
    """Each record's pair, the unit the bootstrap resamples: ``dataset`` × ``pair_id`` (N,)."""
    dataset = records["dataset"].astype(str) if "dataset" in records.columns else ""
    return (dataset + "\x1f" + records["pair_id"].astype(str)).to_numpy()


def stat_bounds(
    records: pd.DataFrame, keys: Sequence[str], values: Sequence[str], stat: str, ci: CiSpec
) -> pd.DataFrame:
    """``<value>_lo`` / ``<value>_hi`` per cell (index: the cells' ``keys`` values, as a groupby over
    ``keys`` makes it) of the ``stat`` (mean | median) of each value over the cell's ok records.

    ``records`` are all the table's records (failed ones too: their pairs are drawn, their values not
    counted), with ``status``, ``pair_id`` and each of ``values``."""
    kind = KINDS[stat]
    ok = (records["status"] == "ok").to_numpy()
    grouped = records.groupby(list(keys), sort=True, dropna=False)
    group_of = np.empty(len(records), dtype=np.intp)
    cells: list[tuple[object, ...]] = []
    for key, where in grouped.indices.items():
        group_of[where] = len(cells)
        cells.append(key if isinstance(key, tuple) else (key,))
    columns = [
        (np.where(ok, pd.to_numeric(records[v], errors="coerce").to_numpy(dtype=float), np.nan), kind)
        for v in values
    ]
    found = group_intervals(columns, group_of, pair_labels(records), cells, ci)
    index = _index(cells, keys)
    out = {}
    for j, v in enumerate(values):
        out[f"{v}_lo"], out[f"{v}_hi"] = found.lo[j], found.hi[j]
    return pd.DataFrame(out, index=index)


def sweep_bounds(rows: pd.DataFrame, keys: Sequence[str], values: Sequence[str], ci: CiSpec) -> pd.DataFrame:
    """Bounds of the :data:`SWEEP_VALUES` among ``values`` per cell of ``breakdown.csv`` ``rows``
    grouped by ``keys``: a cell of exactly one row takes that row's interval (``breakdown``: the
    sweep's own columns; ``first_failure_median``: a pair bootstrap of the median of its
    ``first_failure_per_pair``, seeded with ``ci.seed`` and the cell's key); other cells NaN."""
    wanted = [v for v in values if v in SWEEP_VALUES]
    grouped = rows.groupby(list(keys), sort=True, dropna=False)
    cells, out = [], {f"{v}_{end}": [] for v in wanted for end in ("lo", "hi")}
    for key, where in grouped.indices.items():
        key = key if isinstance(key, tuple) else (key,)
        cells.append(key)
        row = rows.iloc[where[0]] if len(where) == 1 else None
        for v in wanted:
            lo, hi = (np.nan, np.nan) if row is None else _sweep_interval(row, v, key, ci)
            out[f"{v}_lo"].append(lo)
            out[f"{v}_hi"].append(hi)
    return pd.DataFrame(out, index=_index(cells, keys))


def _sweep_interval(row: pd.Series, value: str, key: tuple[object, ...], ci: CiSpec) -> tuple[float, float]:
    if value == "breakdown":
        return float(row.get("breakdown_lo", np.nan)), float(row.get("breakdown_hi", np.nan))
    text = row.get("first_failure_per_pair")
    items = text.split(";") if isinstance(text, str) else []  # e.g. "30;nan;45", one per pair
    firsts = np.array([float(f) for f in items if f], dtype=float)
    if len(firsts) < 2:
        return np.nan, np.nan
    # One value per pair (NaN: the pair never failed, left out as the median leaves it out).
    found = bs.interval(
        firsts,
        np.arange(len(firsts)),
        "median",
        level=ci.level,
        n_resamples=ci.resamples,
        seed=group_seed(ci.seed, key),
        method=ci.method,  # type: ignore[arg-type]  # checked by ci_spec
    )
    return found.lo, found.hi


def _index(cells: list[tuple[object, ...]], keys: Sequence[str]) -> pd.Index:
    if len(keys) == 1:
        return pd.Index([c[0] for c in cells], name=keys[0])
    return pd.MultiIndex.from_tuples(cells, names=list(keys))


def aligned(bounds: pd.DataFrame, index: pd.Index) -> pd.DataFrame:
    """``bounds`` in the order of ``index`` (the table's cells), matching keys with NaN parts too
    (``reindex`` does not match a NaN key, e.g. a meta key that some records lack)."""

    def norm(key: object) -> tuple[object, ...]:
        parts = key if isinstance(key, tuple) else (key,)
        return tuple("\x00nan" if pd.isna(p) else p for p in parts)

    where = {norm(k): i for i, k in enumerate(bounds.index)}
    rows = [where.get(norm(k), -1) for k in index]
    values = np.vstack([bounds.to_numpy(dtype=float), np.full((1, bounds.shape[1]), np.nan)])
    return pd.DataFrame(values[rows], index=index, columns=bounds.columns)
