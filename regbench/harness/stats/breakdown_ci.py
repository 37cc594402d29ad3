"""The bootstrap interval of a sweep's breakdown value (``breakdown_lo`` / ``breakdown_hi``).

A curve's breakdown value is the first evaluated magnitude, easy → hard, whose success rate is below
50%. A resample draws the curve's K pairs with replacement (each with all its repeats at every
magnitude) and takes its own first failing magnitude; the interval is read off those R values.

**Percentile or BCa.** The statistic is an order statistic of a fixed set of magnitudes: discrete,
a step function of the data, and "beyond the hardest magnitude run" where a resample never fails. BCa
(Efron 1987) still applies, with the same conventions the summary's success rates and medians use
(:mod:`regbench.harness.stats.bootstrap`):

- the bias z₀ = Φ⁻¹(share of resamples breaking down before the estimate, ties counted half) depends
  only on the order of the magnitudes, so it is defined even with "beyond" values, and it is what
  corrects a skewed bootstrap distribution here (a crossing near one end of its bracket);
- the acceleration comes from the leave-one-pair-out jackknife of the magnitude. For a step statistic
  most pairs' removal moves no crossing, so it is usually 0 (BCa is then the bias-corrected
  percentile interval). It is undefined when a jackknife sample breaks down nowhere (no magnitude to
  take a moment of): BCa falls back to percentile there.

BCa also falls back to percentile (and says why, in ``note``) with fewer than 3 pairs, when every
resample lies on one side of the estimate (z₀ infinite), and when every resample breaks down at the
estimate (both intervals are the one point; nothing to correct). The bounds are quantiles of the
discrete values (``inverted_cdf``: always a magnitude that was run, or the beyond value), never an
interpolation between magnitudes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
import pandas as pd

from regbench.harness.spec.curves import Curve
from regbench.harness.stats import bootstrap as bs
from regbench.harness.stats.intervals import CiSpec, group_seed


class BreakdownInterval(NamedTuple):
    """``lo``, ``hi`` (the curve's unit; NaN when undefined), the ``method`` used (bca | percentile)
    and ``note``: why BCa fell back to percentile (empty otherwise)."""

    lo: float
    hi: float
    method: str
    note: str = ""

    def label(self) -> str:
        """``bca``, or ``percentile`` with the reason BCa was not used (``percentile: fewer than 3
        pairs``); the breakdown.csv column ``breakdown_ci_method``. Empty for an undefined interval."""
        if math.isnan(self.lo):
            return ""
        return f"{self.method}: {self.note}" if self.note else self.method


_NONE = (math.nan, math.nan)


def breakdown_interval(
    table: pd.DataFrame,
    label: str,
    curve: Curve,
    magnitudes: Sequence[float],
    grid: Sequence[float],
    estimate: float,
    ci: CiSpec,
) -> BreakdownInterval:
    """The ``ci.level`` interval (``ci.method``) of the breakdown value ``estimate`` of ``label``'s
    ``curve``, from its success records in ``table`` (registrar_label, cell, pair_id, success) at the
    evaluated ``magnitudes``, resampling its pairs (seeded from ``ci.seed``, the label and the curve).

    On the sample itself the first failing magnitude is the breakdown value the bisection found (every
    evaluated magnitude easier than it succeeded, which is how the bisection moved). A resample that
    fails nowhere breaks down beyond the hardest magnitude run: an upper bound of ``inf`` (a lower one
    of 0 on a curve where smaller is harder, e.g. points). NaN bounds without a breakdown value, with
    fewer than 2 pairs, or where the first failure on the sample is not the breakdown value (a
    rescored, non-monotone curve)."""
    if math.isnan(estimate):
        return BreakdownInterval(*_NONE, ci.method)
    descending = grid[0] > grid[-1]
    order = sorted(magnitudes, reverse=descending)  # easy → hard
    index = {curve.cell(m): i for i, m in enumerate(order)}
    mine = table[(table["registrar_label"] == label) & table["cell"].isin(index)]
    codes, k = bs.cluster_codes(mine["pair_id"].astype(str).to_numpy())
    if k < 2:
        return BreakdownInterval(*_NONE, ci.method)
    column = mine["cell"].map(index).to_numpy(dtype=np.intp)
    sums, counts = np.zeros((k, len(order))), np.zeros((k, len(order)))
    np.add.at(sums, (codes, column), mine["success"].to_numpy(dtype=float))
    np.add.at(counts, (codes, column), 1.0)

    def first_failure(weights: np.ndarray) -> np.ndarray:  # (R, K) → (R,) index into order, or M
        with np.errstate(invalid="ignore", divide="ignore"):
            failing = (weights @ sums) / (weights @ counts) < 0.5  # an undefined rate is no failure
        return np.where(failing.any(axis=1), failing.argmax(axis=1), len(order))

    sample = int(first_failure(np.ones((1, k)))[0])
    if sample == len(order) or order[sample] != estimate:
        return BreakdownInterval(*_NONE, ci.method)
    rng = np.random.default_rng(group_seed(ci.seed, (label, curve.name)))
    boot = first_failure(bs.resample_weights(k, ci.resamples, rng))
    alpha = 1.0 - ci.level
    levels = np.array([alpha / 2, 1 - alpha / 2])
    method, note = "percentile", ""
    if ci.method == "bca":
        levels, note = _bca_levels(boot, sample, k, first_failure, order, levels)
        method = "percentile" if note else "bca"
    ends = np.quantile(boot, levels, method="inverted_cdf").astype(int)
    beyond = 0.0 if descending else math.inf
    found = [order[i] if i < len(order) else beyond for i in ends]
    return BreakdownInterval(float(min(found)), float(max(found)), method, note)


def _bca_levels(
    boot: np.ndarray,
    sample: int,
    k: int,
    first_failure: Callable[[np.ndarray], np.ndarray],
    order: Sequence[float],
    levels: np.ndarray,
) -> tuple[np.ndarray, str]:
    """BCa's quantile levels (2,) for the resampled first-failure indices ``boot`` (R,) around the
    sample's index ``sample``, or the percentile ``levels`` and the reason BCa is not used."""
    if k < 3:
        return levels, "fewer than 3 pairs"
    if np.all(boot == sample):
        return levels, "every resample breaks down at the estimate"
    share = (np.sum(boot < sample) + 0.5 * np.sum(boot == sample)) / len(boot)
    if not 0 < share < 1:
        return levels, "every resample lies on one side of the estimate"
    jack = first_failure(1.0 - np.eye(k))  # (K,): each pair left out in turn
    if np.any(jack == len(order)):
        return levels, "a leave-one-pair-out sample breaks down nowhere (no acceleration)"
    values = np.asarray(order, dtype=float)[jack]
    accel = bs.acceleration(values[:, None])
    shifted = bs.bca_levels(bs.normal_quantile(np.array([share])), accel, levels)[0]
    if np.isnan(shifted).any():
        return levels, "the BCa levels are undefined"
    return shifted, ""
