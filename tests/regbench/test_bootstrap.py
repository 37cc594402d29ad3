"""The pair bootstrap: exact weighted statistics, and intervals that cover what they claim to.

The coverage checks draw many seeded data sets at once (one column each) and bootstrap them all under
the same resamples, so 400 repetitions cost one vectorised call instead of 400.
"""

from __future__ import annotations

import numpy as np
import pytest

from regbench.harness.stats import bootstrap as bs


def expanded(values: np.ndarray, codes: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The records a resample holds, each repeated as often as its cluster was drawn (NaN dropped)."""
    x = values[np.repeat(np.arange(len(values)), weights[codes].astype(int))]
    return x[~np.isnan(x)]


def test_weighted_median_and_mean_are_those_of_the_expanded_sample() -> None:
    rng = np.random.default_rng(0)
    for _ in range(60):
        k, n = int(rng.integers(1, 7)), int(rng.integers(1, 15))
        codes = rng.integers(0, k, n)
        values = rng.normal(size=(n, 2)).round(1)  # rounded: ties, and even counts, are common
        values[rng.random((n, 2)) < 0.2] = np.nan
        weights = np.vstack([bs.resample_weights(k, 4, rng), 1.0 - np.eye(k)])  # resamples + jackknife
        med = bs.median(values, codes, k)(weights)
        avg = bs.mean(values, codes, k)(weights)
        np.testing.assert_array_equal(bs.median(values[:, 1], codes, k)(weights), med[:, 1])
        for r, w in enumerate(weights):
            for j in range(2):
                x = expanded(values[:, j], codes, w)
                want = (np.median(x), np.mean(x)) if len(x) else (np.nan, np.nan)
                np.testing.assert_allclose([med[r, j], avg[r, j]], want, rtol=1e-12, atol=1e-12)


def test_resample_weights_draw_k_clusters_with_replacement() -> None:
    w = bs.resample_weights(7, 5000, np.random.default_rng(1))
    assert w.shape == (5000, 7) and (w.sum(axis=1) == 7).all()
    np.testing.assert_allclose(w.mean(axis=0), 1.0, atol=0.05)  # each cluster drawn once on average


def test_cluster_codes_number_labels_by_first_appearance() -> None:
    codes, k = bs.cluster_codes(["b", "a", "b", "c", "a"])
    assert k == 3 and codes.tolist() == [0, 1, 0, 2, 1]


def test_a_large_sample_interval_matches_the_normal_approximation() -> None:
    """One record per pair, 400 pairs at p = 0.8: both methods give about p ± 1.96·√(p(1−p)/n)."""
    x = np.r_[np.ones(320), np.zeros(80)]
    half = 1.96 * np.sqrt(0.8 * 0.2 / 400)
    for method in bs.METHODS:
        iv = bs.interval(x, np.arange(400), "mean", seed=2, method=method)
        assert iv.estimate == 0.8 and iv.method == method
        assert iv.lo == pytest.approx(0.8 - half, abs=0.01) and iv.hi == pytest.approx(0.8 + half, abs=0.01)


def test_intervals_are_seeded_and_degenerate_cases_are_plain() -> None:
    rng = np.random.default_rng(3)
    x, pairs = rng.lognormal(size=30), np.arange(30) // 3
    assert bs.interval(x, pairs, "median", seed=5) == bs.interval(x, pairs, "median", seed=5)
    assert bs.interval(x, pairs, "median", seed=5) != bs.interval(x, pairs, "median", seed=6)
    always = bs.interval(np.ones(10), np.arange(10), "mean")
    assert (always.estimate, always.lo, always.hi) == (1.0, 1.0, 1.0)
    nothing = bs.interval(np.full(4, np.nan), np.arange(4), "mean")
    assert np.isnan([nothing.estimate, nothing.lo, nothing.hi]).all()
    with pytest.raises(ValueError, match="not in"):
        bs.interval(x, pairs, "mean", level=95)


# --- coverage: seeded repetitions of data with a known truth ---------------------------------------

PAIRS, REPEATS, REPS = 40, 3, 400
CODES = np.repeat(np.arange(PAIRS), REPEATS)


def coverage(intervals: bs.Intervals, truth: float) -> float:
    return float(np.mean((intervals.lo <= truth) & (truth <= intervals.hi)))


def successes(seed: int, p: float = 0.8) -> np.ndarray:
    """(PAIRS·REPEATS,) 0/1: a registrar that succeeds with probability p by construction.

    Each pair has its own success probability (Beta with mean p, so some pairs are hard and stay hard
    in every repeat); every record succeeds with probability p.
    """
    rng = np.random.default_rng(seed)
    q = rng.beta(2 * p, 2 * (1 - p), size=(PAIRS, 1))
    return (rng.random((PAIRS, REPEATS)) < q).astype(float).ravel()


def test_success_rate_interval_covers_p_at_its_level() -> None:
    """Must-show: the 95% interval covers p = 0.8 in 93–97% of 400 seeded repetitions.

    Repetition i draws its data with seed i; the 400 are bootstrapped together under one set of
    resamples. Measured on other data (3 × 2000 and 20 × 400 repetitions, BCa, 1000 resamples): 95.0–96.1%
    and 94.0–97.0%, mean 95.5%. This design over 10 blocks of 400 (seeds 400·k + i, resample seed k):
    93.75–96.25%, mean 95.6%; the block asserted here (k = 0) is the lowest of them.
    """
    x = np.column_stack([successes(i) for i in range(REPS)])
    found = bs.bootstrap_many(bs.mean(x, CODES, PAIRS), PAIRS, n_resamples=1000, seed=0)
    assert (found.method == "bca").all()
    assert 0.93 <= coverage(found, 0.8) <= 0.97
    # Resampling records instead ignores that a pair's repeats move together: too narrow, it covers
    # p less often (measured 87–90%), which is why the bootstrap resamples pairs.
    records = np.arange(len(CODES))
    naive = bs.bootstrap_many(bs.mean(x, records, len(records)), len(records), n_resamples=1000, seed=0)
    assert coverage(naive, 0.8) < 0.92


def errors(rng: np.random.Generator, pairs: int, repeats: int, reps: int) -> np.ndarray:
    """Log-normal errors with a per-pair effect: exp(a_pair + e_record), a, e ~ N(0, 0.5²) iid.

    Their median is exp(0) = 1 and their mean exp(0.25) (a + e ~ N(0, 0.5))."""
    a = rng.normal(0, 0.5, size=(pairs, 1, reps))
    e = rng.normal(0, 0.5, size=(pairs, repeats, reps))
    return np.exp(a + e).reshape(-1, reps)


def test_median_and_mean_intervals_cover_the_truth() -> None:
    """Median: 95% nominal, measured 93.2–94.4% on 3 × 1000 repetitions (30 pairs × 2).
    Mean of a skewed error: measured 91.2–93.0% on 3 × 2000 (40 pairs × 3); the bootstrap of a mean
    is known to under-cover on skewed data with few units, hence the lower bound of its band."""
    rng = np.random.default_rng(7)
    y = errors(rng, 30, 2, REPS)
    med = bs.bootstrap_many(bs.median(y, np.repeat(np.arange(30), 2), 30), 30, n_resamples=500, seed=2)
    assert 0.91 <= coverage(med, 1.0) <= 0.98
    y = errors(rng, PAIRS, REPEATS, REPS)
    avg = bs.bootstrap_many(bs.mean(y, CODES, PAIRS), PAIRS, n_resamples=1000, seed=3)
    assert 0.89 <= coverage(avg, np.exp(0.25)) <= 0.97


def test_normal_cdf_and_quantile_agree_with_scipy() -> None:
    """BCa's Φ and Φ⁻¹ (numpy + the standard library, so no process imports scipy.special for them)."""
    from scipy.special import ndtr, ndtri

    x = np.concatenate([np.linspace(-8.0, 8.0, 20_001), [np.inf, -np.inf, np.nan]]).reshape(-1, 1)
    ours = bs.normal_cdf(x)
    assert ours.shape == x.shape
    np.testing.assert_allclose(ours, ndtr(x), rtol=2e-14, atol=0)
    tails = np.linspace(-37.0, 37.0, 20_001)
    np.testing.assert_allclose(bs.normal_cdf(tails), ndtr(tails), rtol=5e-13, atol=0)
    p = np.concatenate([np.linspace(1e-9, 1 - 1e-9, 20_001), np.logspace(-300, -2, 300), [0.025, 0.975]])
    np.testing.assert_allclose(bs.normal_quantile(p), ndtri(p), rtol=1e-14, atol=1e-14)
    assert np.isnan(bs.normal_quantile(np.array([0.0, 1.0, np.nan]))).all()
