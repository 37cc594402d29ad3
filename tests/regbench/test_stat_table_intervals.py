"""Bootstrap intervals in a study's ``stat`` tables (mean / median of a record column per cell)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from regbench.harness.report.study_tables import TableSpec, build_table, table_latex, table_markdown
from regbench.harness.stats import bootstrap as bs
from regbench.harness.stats.intervals import CiSpec, group_seed
from regbench.success import PRESETS

CI = CiSpec(0.95, "bca", 400, 7)


def records(repeats: int = 1, pairs: int = 12, seed: int = 0) -> pd.DataFrame:
    """Two registrars × two bins × ``pairs`` pairs, each pair's value repeated ``repeats`` times (the
    repeats of a pair agree, as a deterministic registrar's do); one failed record per registrar."""
    rng = np.random.default_rng(seed)
    rows = []
    for reg in ("a", "b"):
        for bin_ in ("high", "low"):
            errors = rng.gamma(2.0, 1.5 if reg == "a" else 3.0, pairs)
            for p in range(pairs):
                for r in range(repeats):
                    rows.append(
                        {
                            "registrar_label": reg,
                            "status": "ok",
                            "dataset": "synthetic",
                            "pair_id": f"{bin_}-{p}",
                            "repeat": r,
                            "bin": bin_,
                            "rre_deg": errors[p],
                            "rte_norm": 0.001,
                            "time_register_s": 1.0,
                        }
                    )
        rows.append({**rows[-1], "status": "failed", "rre_deg": np.nan, "repeat": repeats})
    df = pd.DataFrame(rows)
    df["registrar"] = df["registrar_label"]
    return df


def stat_spec(stat: str, **kw) -> TableSpec:
    return TableSpec(
        name="t", run="r", rows=["registrar"], columns=["bin"], values=["rre_deg"], stat=stat, **kw
    )


@pytest.mark.parametrize("stat", ["median", "mean"])
def test_a_stat_table_gets_bounds_that_bracket_each_cell_and_match_its_summary_interval(stat: str) -> None:
    """Each cell's bounds follow its value, bracket it, and are exactly the interval a summary table
    gives the same statistic of the same records (same pairs resampled, same seed)."""
    df = records(repeats=2)
    table = build_table(df, stat_spec(stat), ci=CI)
    assert list(table.columns) == [
        (name, b) for b in ("high", "low") for name in ("rre_deg", "rre_deg_lo", "rre_deg_hi")
    ]
    lo, value, hi = (table[(c, "low")] for c in ("rre_deg_lo", "rre_deg", "rre_deg_hi"))
    assert (lo < value).all() and (value < hi).all()
    summary = build_table(
        df,
        TableSpec(
            name="s", run="r", rows=["registrar"], columns=["bin"], values=[f"rre_deg_{stat}"], summary=True
        ),
        PRESETS["synthetic"],
        CI,
    )
    for end in ("", "_lo", "_hi"):
        for b in ("high", "low"):
            assert table[(f"rre_deg{end}", b)].tolist() == pytest.approx(
                summary[(f"rre_deg_{stat}{end}", b)].tolist(), rel=1e-12
            )
    md, tex = table_markdown(table, "t"), table_latex(table, "t")
    cell = table.loc["a"]
    assert "rre_deg_lo" not in md and "| rre_deg / high | rre_deg / low |" in md
    assert f"{cell[('rre_deg', 'high')]:.4g} [" in md.replace("**", "") and "seed 7)" in md
    assert "{\\scriptsize [" in tex


@pytest.mark.parametrize("stat", ["median", "mean"])
def test_repeats_of_a_pair_stay_together(stat: str) -> None:
    """Four identical repeats of each pair add no information: with pairs resampled, the interval is
    exactly that of one record per pair. A bootstrap over records would take the 4 × 12 records for 48
    independent ones and give a much narrower interval, which this would catch."""
    once = build_table(records(repeats=1), stat_spec(stat), ci=CI)
    four = build_table(records(repeats=4), stat_spec(stat), ci=CI)
    pd.testing.assert_frame_equal(once, four, rtol=1e-12)
    df = records(repeats=4)
    cell = df[(df["registrar"] == "a") & (df["bin"] == "low") & (df["status"] == "ok")]
    key = group_seed(CI.seed, ("a", "low"))
    by_record = bs.interval(cell["rre_deg"].to_numpy(), np.arange(len(cell)), stat, n_resamples=400, seed=key)
    width = four.loc["a", ("rre_deg_hi", "low")] - four.loc["a", ("rre_deg_lo", "low")]
    assert by_record.hi - by_record.lo < 0.75 * width


def test_no_ci_leaves_the_bounds_out_and_a_seed_reproduces_them() -> None:
    df = records(repeats=2)
    plain = build_table(df, stat_spec("median"))
    assert list(plain.columns) == [("rre_deg", "high"), ("rre_deg", "low")] and "ci" not in plain.attrs
    with_ci = build_table(df, stat_spec("median"), ci=CI)
    pd.testing.assert_frame_equal(plain, with_ci[plain.columns])  # the values themselves do not change
    pd.testing.assert_frame_equal(with_ci, build_table(df, stat_spec("median"), ci=CI))
    other = build_table(df, stat_spec("median"), ci=CiSpec(0.95, "bca", 400, 8))
    assert not np.allclose(other[("rre_deg_lo", "low")], with_ci[("rre_deg_lo", "low")])
    # --ci-method: a mean's BCa bounds (skewed errors) differ from its percentile ones.
    bca = build_table(df, stat_spec("mean"), ci=CI)
    percentile = build_table(df, stat_spec("mean"), ci=CiSpec(0.95, "percentile", 400, 7))
    assert (bca != percentile).to_numpy().sum() == 8  # every bound, no value
    assert "95% percentile bootstrap over pairs" in table_markdown(percentile, "t")
    one_pair = build_table(records(repeats=3, pairs=1), stat_spec("mean"), ci=CI)  # no interval anywhere
    assert one_pair[("rre_deg_lo", "low")].isna().all()
    assert "no cell has an interval (too few pairs)" in table_markdown(one_pair, "t")


@pytest.mark.parametrize("stat", ["p90", "count"])
def test_statistics_without_an_interval_say_so(stat: str) -> None:
    table = build_table(records(), stat_spec(stat), ci=CI)
    assert list(table.columns) == [("rre_deg", "high"), ("rre_deg", "low")]
    assert f"no interval for the {stat} of rre_deg" in table_markdown(table, "t")


def test_sweep_tables_take_the_breakdown_interval_and_bootstrap_first_failures() -> None:
    """A breakdown cell of one breakdown.csv row shows the sweep's own interval; its median first
    failure gets a bootstrap over its pairs (one value each); n_magnitudes none."""
    firsts = [30, 45, 45, 60, float("nan"), 30, 45, 75]
    rows = pd.DataFrame(
        {
            "registrar": ["icp", "icp"],
            "axis": ["rx", "tx"],
            "breakdown": [40.0, 0.5],
            "breakdown_lo": [35.0, 0.4],
            "breakdown_hi": [48.0, 0.7],
            "n_magnitudes": [6, 6],
            "first_failure_per_pair": [";".join(f"{f:g}" for f in firsts), "0.5;0.5"],
            "first_failure_median": [45.0, 0.5],
            "status": "ok",
        }
    )
    spec = TableSpec(
        name="b",
        sweep="s",
        rows=["registrar"],
        columns=["axis"],
        values=["breakdown", "first_failure_median", "n_magnitudes"],
    )
    table = build_table(rows, spec, ci=CI)
    icp = table.loc["icp"]
    assert (icp[("breakdown_lo", "rx")], icp[("breakdown_hi", "tx")]) == (35.0, 0.7)
    direct = bs.interval(
        np.array(firsts), np.arange(8), "median", n_resamples=400, seed=group_seed(7, ("icp", "rx"))
    )
    assert (icp[("first_failure_median_lo", "rx")], icp[("first_failure_median_hi", "rx")]) == pytest.approx(
        (direct.lo, direct.hi)
    )
    assert direct.lo <= 45 <= direct.hi and direct.lo < direct.hi
    assert ("n_magnitudes_lo", "rx") not in table.columns
    assert "no interval for the mean of n_magnitudes" in table_markdown(table, "b")


def test_a_cell_keyed_by_a_missing_meta_value_keeps_its_bounds() -> None:
    """Records without a meta key (NaN in its column) form their own cell, which has bounds too."""
    df = records(repeats=2)
    df.loc[df["bin"] == "low", "bin"] = np.nan
    table = build_table(df, stat_spec("median"), ci=CI)
    # the NaN-keyed cell's columns (by position: a NaN label is not looked up)
    missing = {c[0]: table.iloc[:, k] for k, c in enumerate(table.columns) if pd.isna(c[1])}
    lo, value, hi = missing["rre_deg_lo"], missing["rre_deg"], missing["rre_deg_hi"]
    assert (lo < value).all() and (value < hi).all()
