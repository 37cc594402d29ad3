"""Summary intervals: all groups at once, each equal to a bootstrap of that group alone, covering what
they claim, in the summary's columns and its renderings, and on a sweep's breakdown values."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from regbench.errors import ConfigError
from regbench.harness.report.render import to_csv, to_latex, to_markdown
from regbench.harness.stats import bootstrap as bs
from regbench.harness.stats import intervals as iv
from regbench.harness.stats.summaries import summarize
from regbench.harness.stats.sweep import Curve, breakdown_interval, breakdown_rows, plan
from regbench.success import parse_success

SIZES = (1, 2, 3, 5, 12, 30)  # pairs per group: 1 has no interval, 2 is too few for BCa


def grouped_data(seed: int) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, iv.Kind]]]:
    """Records of len(SIZES) groups (1–4 repeats per pair), with ties, NaN values and an all-NaN group."""
    rng = np.random.default_rng(seed)
    groups, pairs = [], []
    for g, k in enumerate(SIZES):
        for p in range(k):
            n = int(rng.integers(1, 5))
            groups += [g] * n
            pairs += [f"p{p}"] * n  # the same pair names in every group: resampled within its group
    n = len(groups)
    values = rng.lognormal(size=n).round(1)  # rounded: ties and even counts
    values[rng.random(n) < 0.2] = np.nan
    values[np.asarray(groups) == 3] = np.nan  # a group without any value of this column
    success = (rng.random(n) < 0.7).astype(float)
    success[rng.random(n) < 0.1] = np.nan  # records that do not count
    columns: list[tuple[np.ndarray, iv.Kind]] = [(success, "mean"), (values, "median"), (values, "mean")]
    return np.asarray(groups), np.asarray(pairs), columns


def direct(values, pairs, kind, key, ci: iv.CiSpec) -> bs.Interval:
    return bs.interval(
        values,
        pairs,
        kind,
        level=ci.level,
        n_resamples=ci.resamples,
        seed=iv.group_seed(ci.seed, key),
        method=ci.method,  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("method", ["bca", "percentile"])
def test_each_group_equals_a_bootstrap_of_that_group_alone(method: str) -> None:
    ci = iv.CiSpec(0.9, method, 400, 3)
    for seed in (0, 1):
        groups, pairs, columns = grouped_data(seed)
        keys = [("icp", "ds", g) for g in range(len(SIZES))]
        found = iv.group_intervals(columns, groups, pairs, keys, ci)
        defined = 0
        for g, k in enumerate(SIZES):
            mine = groups == g
            for j, (values, kind) in enumerate(columns):
                want = direct(values[mine], pairs[mine], kind, keys[g], ci)
                if k < 2 or math.isnan(want.estimate):
                    assert math.isnan(found.lo[j, g]) and math.isnan(found.hi[j, g]), (g, j)
                    continue
                assert found.lo[j, g] == pytest.approx(want.lo, abs=1e-12), (g, j)
                assert found.hi[j, g] == pytest.approx(want.hi, abs=1e-12), (g, j)
                assert found.method[j, g] == want.method == (method if k >= 3 else "percentile")
                defined += 1
        assert defined >= 10  # most cells have an interval: the comparison is not vacuous


def test_a_median_crossing_outside_its_window_is_recomputed_exactly(monkeypatch) -> None:
    """With a window of no width every resample's median falls outside it and takes the exact fallback
    over the whole group; the intervals must not change."""
    rng = np.random.default_rng(4)
    groups = rng.integers(0, 3, 600)
    pairs = rng.integers(0, 40, 600)
    values = rng.normal(size=600).round(1)
    keys = [(g,) for g in range(3)]
    ci = iv.CiSpec(0.95, "bca", 300, 1)
    windowed = iv.group_intervals([(values, "median")], groups, pairs, keys, ci)
    monkeypatch.setattr(iv, "_WINDOW_SIGMAS", 0.0)
    monkeypatch.setattr(iv, "_WINDOW_SLACK", 0)
    whole = iv.group_intervals([(values, "median")], groups, pairs, keys, ci)
    np.testing.assert_array_equal(windowed.lo, whole.lo)
    np.testing.assert_array_equal(windowed.hi, whole.hi)
    for g in range(3):
        want = direct(values[groups == g], pairs[groups == g], "median", keys[g], ci)
        assert (whole.lo[0, g], whole.hi[0, g]) == pytest.approx((want.lo, want.hi), abs=1e-12)


def test_ci_flags_are_checked() -> None:
    assert iv.ci_spec(0, "bca", seed=1) is None
    assert iv.ci_spec(None, None, seed=7) == iv.CiSpec(0.95, "bca", 1000, 7)
    with pytest.raises(ConfigError, match="--ci 95 is not a confidence level"):
        iv.ci_spec(95, None, seed=0)
    with pytest.raises(ConfigError, match="--ci-method 'normal'"):
        iv.ci_spec(0.9, "normal", seed=0)
    # A run folder's own settings are the default; flags replace them; a run recorded without none.
    info = {"seed": 5, "ci": {"level": 0.9, "method": "percentile", "resamples": 500, "seed": 5}}
    assert iv.saved_ci(info, None, None) == iv.CiSpec(0.9, "percentile", 500, 5)
    assert iv.saved_ci(info, 0.8, "bca") == iv.CiSpec(0.8, "bca", 500, 5)
    assert iv.saved_ci({"seed": 2, "ci": None}, None, None) is None
    assert iv.saved_ci({}, None, None) == iv.CiSpec(seed=0)


# --- the summary's columns --------------------------------------------------------------------------


def wide_frame(seed: int = 0) -> pd.DataFrame:
    """A wide table: icp (12 pairs × 3 repeats, mixed outcomes, a failed record), perfect (12 pairs, all
    successful) and lonely (one pair)."""
    rng = np.random.default_rng(seed)
    rows = []
    for label, k in (("icp", 12), ("perfect", 12), ("lonely", 1)):
        for p in range(k):
            hard = rng.random() < 0.4
            for r in range(3):
                rre = float(rng.exponential(8.0 if hard else 1.0)) if label != "perfect" else 0.5
                rows.append(
                    {
                        "registrar_label": label,
                        "dataset": "ds",
                        "pair_id": f"p{p}",
                        "repeat": r,
                        "status": "failed" if (label == "icp" and p == 0 and r == 0) else "ok",
                        "rre_deg": rre,
                        "rte_norm": float(rng.exponential(0.005)) if label != "perfect" else 0.001,
                        "n_source": 1000.0,
                        "n_target": 900.0 + p,
                        "time_register_s": float(rng.exponential(0.01)),
                    }
                )
    return pd.DataFrame(rows)


def test_summary_intervals_hold_their_estimates_and_ci_none_removes_them() -> None:
    criterion = parse_success("synthetic")
    ci = iv.CiSpec(0.95, "bca", 1000, 3)
    plain = summarize(wide_frame(), criterion)
    with_ci = summarize(wide_frame(), criterion, ci=ci)
    bounded = [c for c in plain.columns if f"{c}_lo" in with_ci.columns]
    assert {"success", "n_target_median", "rre_deg_mean", "rre_deg_median", "time_s_median"} <= set(bounded)
    assert not any(c.endswith("_p90") for c in bounded)  # quantiles other than the median have none
    assert not any(c.endswith(("_lo", "_hi")) for c in plain.columns)
    # Adding intervals changes no value, and each bound sits right after its column.
    pd.testing.assert_frame_equal(with_ci[list(plain.columns)], plain)
    cols = list(with_ci.columns)
    assert cols[cols.index("success") + 1 : cols.index("success") + 3] == ["success_lo", "success_hi"]
    rows = with_ci.set_index("registrar")
    icp = rows.loc["icp"]
    for c in bounded:
        assert icp[f"{c}_lo"] <= icp[c] <= icp[f"{c}_hi"], c
    assert icp["success_lo"] < icp["success"] < icp["success_hi"]  # a mixed rate: a real interval
    assert (rows.loc["perfect", "success_lo"], rows.loc["perfect", "success_hi"]) == (1.0, 1.0)
    assert rows.loc["lonely", [f"{c}_{e}" for c in bounded for e in ("lo", "hi")]].isna().all()
    # The icp row is the bootstrap of icp's records alone, seeded from the run's seed and its key.
    wide = wide_frame()
    mine = (wide["registrar_label"] == "icp").to_numpy()
    ok = (wide["status"] == "ok").to_numpy()
    success = np.where((wide["rre_deg"] < 5) & (wide["rte_norm"] < 0.02), 1.0, 0.0)
    success[~ok] = 0.0  # a failed record is a miss
    pairs = ("ds\x1f" + wide["pair_id"]).to_numpy()
    key = ("icp", "ds")
    want = direct(success[mine], pairs[mine], "mean", key, ci)
    assert (icp["success_lo"], icp["success_hi"]) == pytest.approx((want.lo, want.hi), abs=1e-12)
    median = direct(np.where(ok, wide["rre_deg"], np.nan)[mine], pairs[mine], "median", key, ci)
    assert (icp["rre_deg_median_lo"], icp["rre_deg_median_hi"]) == pytest.approx((median.lo, median.hi))
    assert with_ci.attrs["ci"] == "95% BCa bootstrap over pairs (1000 resamples, seed 3)"


def test_renderings_carry_the_bounds() -> None:
    summary = summarize(wide_frame(), parse_success("synthetic"), ci=iv.CiSpec(seed=0))
    csv = to_csv(summary).splitlines()[0].split(",")
    assert "success_lo" in csv and "rre_deg_median_hi" in csv
    md = to_markdown(summary)
    header = md.splitlines()[0]
    assert "success" in header and "_lo" not in header  # folded into the value's cell
    icp = summary.set_index("registrar").loc["icp"]
    text = f"{100 * icp['success']:.1f}% [{100 * icp['success_lo']:.1f}, {100 * icp['success_hi']:.1f}]"
    assert text in md
    assert "Intervals: 95% BCa bootstrap over pairs (1000 resamples, seed 0)" in md
    tex = to_latex(summary)
    assert "{\\scriptsize [" in tex and "\\_lo" not in tex
    plain = to_markdown(summarize(wide_frame(), parse_success("synthetic")))
    assert "Intervals" not in plain and " [" not in plain


@pytest.mark.slow  # ~2 s of CPU (400 rows × 1000 resamples); more wall time on a busy machine
def test_summary_interval_covers_p_at_its_level() -> None:
    """Must-show, through summarize itself: 400 seeded repetitions, each a registrar of 40 pairs × 3
    repeats that succeeds with probability p = 0.8 by construction (hard pairs stay hard: each pair's
    probability is Beta with mean p), in one summary of 400 rows. The 95% BCa interval covers p in
    93–97% of them. Measured over 6 blocks of 400 (seeds 400·b + i, bootstrap seed b): BCa 94.75–96.0%,
    percentile 93.5–95.25%; the block asserted here (b = 0) is the lowest for BCa."""
    pairs, repeats, reps, p = 40, 3, 400, 0.8
    labels, names, outcomes = [], [], []
    for i in range(reps):
        rng = np.random.default_rng(i)
        q = rng.beta(2 * p, 2 * (1 - p), size=(pairs, 1))
        outcomes.append((rng.random((pairs, repeats)) < q).ravel())
        labels += [f"r{i}"] * (pairs * repeats)
        names += [f"p{j}" for j in range(pairs) for _ in range(repeats)]
    hit = np.concatenate(outcomes)
    wide = pd.DataFrame(
        {
            "registrar_label": labels,
            "dataset": "ds",
            "pair_id": names,
            "status": "ok",
            "rre_deg": np.where(hit, 1.0, 10.0),
        }
    )
    summary = summarize(wide, parse_success("rre_deg<5"), ci=iv.CiSpec(0.95, "bca", 1000, 0))
    assert len(summary) == reps
    covered = (summary["success_lo"] <= p) & (p <= summary["success_hi"])
    assert 0.93 <= covered.mean() <= 0.97


# --- the breakdown value of a sweep -----------------------------------------------------------------


def sweep_table(thresholds: list[float], curve: Curve) -> tuple[pd.DataFrame, dict[float, float], float]:
    """A success table as a sweep leaves it: each pair (2 repeats) succeeds below its own threshold; the
    magnitudes the adaptive plan evaluates, and the breakdown value it finds."""
    grid = (0.5, 1, 2, 4, 8, 16, 32, 64, 90)
    rates: dict[float, float] = {}
    rows: list[dict[str, object]] = []
    for _ in range(100):
        state = plan(grid, rates)
        if state.finished:
            assert state.breakdown is not None
            return pd.DataFrame(rows), rates, state.breakdown
        (m,) = state.proposals
        for i, t in enumerate(thresholds):
            for r in range(2):
                rows.append(
                    {
                        "registrar_label": "icp",
                        "cell": curve.cell(m),
                        "pair_id": f"p{i}",
                        "repeat": r,
                        "success": m < t,
                    }
                )
        rates[m] = float(np.mean([m < t for t in thresholds]))
    raise AssertionError("the plan did not finish")


GRID = (0.5, 1, 2, 4, 8, 16, 32, 64, 90)


def test_breakdown_interval_brackets_the_breakdown_value() -> None:
    curve = Curve("rotation")
    grid = (0.5, 1, 2, 4, 8, 16, 32, 64, 90)
    ci = iv.CiSpec(0.95, "percentile", 1000, 0)
    thresholds = list(np.random.default_rng(0).uniform(5, 40, size=12))
    table, rates, value = sweep_table(thresholds, curve)
    lo, hi, method, note = breakdown_interval(table, "icp", curve, list(rates), grid, value, ci)
    assert (method, note) == ("percentile", "")
    assert lo < value < hi  # thresholds spread over 5–40°: a real interval around the crossing
    assert lo in rates and hi in rates  # bounds are magnitudes that were run
    # Where every pair succeeds (fails), so does every resample: the bounds lie between the last such
    # magnitude and the first magnitude where every pair fails.
    assert lo > max(m for m, rate in rates.items() if rate == 1.0)
    assert hi <= min(m for m, rate in rates.items() if rate == 0.0)
    # Every pair alike: every resample has the sample's breakdown.
    same, rates_same, value_same = sweep_table([10.0] * 6, curve)
    alike = breakdown_interval(same, "icp", curve, list(rates_same), grid, value_same, ci)
    assert alike[:2] == (value_same, value_same)
    one = table[table["pair_id"] == "p0"]
    found = breakdown_interval(one, "icp", curve, list(rates), grid, value, ci)
    assert math.isnan(found.lo) and math.isnan(found.hi) and found.label() == ""
    # breakdown_rows puts the bounds right after the value, the method after the unit, and only with ci.
    rows, _ = breakdown_rows(table, ["icp"], [curve], lambda c: grid, lambda c: True, ci=ci)
    assert list(rows.columns[3:7]) == ["breakdown", "breakdown_lo", "breakdown_hi", "unit"]
    assert (rows.loc[0, "breakdown_lo"], rows.loc[0, "breakdown_hi"]) == (lo, hi)
    assert rows.loc[0, "breakdown_ci_method"] == "percentile"
    plain, _ = breakdown_rows(table, ["icp"], [curve], lambda c: grid, lambda c: True)
    assert "breakdown_lo" not in plain.columns and "breakdown_ci_method" not in plain.columns


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_breakdown_interval_follows_ci_method_bca(seed: int) -> None:
    """``--ci-method bca`` on a breakdown value is Efron's BCa, recomputed here from scratch on the same
    resamples: z₀ from the share of resamples breaking down earlier (ties half), the acceleration from
    the leave-one-pair-out breakdowns. On a fine magnitude grid (1° steps) and skewed per-pair
    thresholds it differs from the percentile interval (for these seeds, by 1-7°)."""
    from scipy.stats import norm

    from regbench.harness.stats.bootstrap import resample_weights

    curve = Curve("rotation")
    mags = [float(m) for m in range(1, 61)]
    thresholds = np.random.default_rng(seed).lognormal(np.log(12), 0.8, size=15)
    table = pd.DataFrame(
        [
            {"registrar_label": "icp", "cell": curve.cell(m), "pair_id": f"p{i}", "success": m < t}
            for m in mags
            for i, t in enumerate(thresholds)
            for _ in range(2)
        ]
    )
    ok = np.array([[m < t for m in mags] for t in thresholds], dtype=float)  # (K, M) per-pair success

    def first_failure(weights: np.ndarray) -> np.ndarray:
        failing = (weights @ ok) / weights.sum(axis=1, keepdims=True) < 0.5
        return np.where(failing.any(axis=1), failing.argmax(axis=1), len(mags))

    value = mags[int(first_failure(np.ones((1, 15)))[0])]
    spec = iv.CiSpec(0.95, "bca", 1000, seed)
    found = breakdown_interval(table, "icp", curve, mags, GRID, value, spec)
    rng = np.random.default_rng(iv.group_seed(seed, ("icp", curve.name)))
    boot = first_failure(resample_weights(15, 1000, rng))
    at = mags.index(value)
    z0 = norm.ppf(np.mean(boot < at) + 0.5 * np.mean(boot == at))
    jack = np.array(mags)[first_failure(1 - np.eye(15))]
    d = jack.mean() - jack
    accel = (d**3).sum() / (6 * ((d**2).sum()) ** 1.5) if (d**2).sum() > 0 else 0.0
    z = norm.ppf([0.025, 0.975])
    levels = norm.cdf(z0 + (z0 + z) / (1 - accel * (z0 + z)))
    expected = [mags[i] for i in np.quantile(boot, levels, method="inverted_cdf").astype(int)]
    assert found.label() == "bca" and [found.lo, found.hi] == expected
    plain = iv.CiSpec(0.95, "percentile", 1000, seed)
    percentile = breakdown_interval(table, "icp", curve, mags, GRID, value, plain)
    assert (found.lo, found.hi) != (percentile.lo, percentile.hi)
    assert found.lo <= value <= found.hi


def test_breakdown_bca_falls_back_to_percentile_with_its_reason() -> None:
    curve = Curve("rotation")
    grid = (0.5, 1, 2, 4, 8, 16, 32, 64, 90)
    ci = iv.CiSpec(0.95, "bca", 1000, 0)
    same, rates, value = sweep_table([10.0] * 6, curve)  # every resample breaks down where the sample does
    found = breakdown_interval(same, "icp", curve, list(rates), grid, value, ci)
    assert found == (value, value, "percentile", "every resample breaks down at the estimate")
    assert found.label() == "percentile: every resample breaks down at the estimate"
    two, rates, value = sweep_table([6.0, 30.0], curve)
    found = breakdown_interval(two, "icp", curve, list(rates), grid, value, ci)
    assert found.method == "percentile" and found.note == "fewer than 3 pairs" and found.lo <= value
    rows, _ = breakdown_rows(same, ["icp"], [curve], lambda c: grid, lambda c: True, ci=ci)
    assert rows.loc[0, "breakdown_ci_method"] == "percentile: every resample breaks down at the estimate"
