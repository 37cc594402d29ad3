"""Breakdown sweeps: how far can a perturbation go before each registrar stops succeeding?

A sweep measures, per registrar label and per *curve* (an axis and sign of rigid misalignment, or one
varied quantity), the success rate ŝ(m) over K pairs × S repeats at each magnitude m. Magnitudes are
chosen adaptively (docs/algorithms.md §8, with fewer steps):

1. a coarse grid from easy to hard (rotation 0.5, 1, 2, … 64, 90°; translation 0.0025 … 0.16 of the
   pair scale, doubling), stopped early once a curve has stayed at 0% for two steps;
2. then ``bisections`` steps (6 by default) between the last magnitude with ŝ ≥ 50% and the first with
   ŝ < 50%; each halves the bracket, so the breakdown value is known to 1/2⁶ of a grid step by default.

The next magnitudes are always re-derived from the records in the store, so the sweep adds jobs as it
goes and ``--resume`` continues where it stopped. The breakdown value m* is the first magnitude (easy to
hard) with ŝ < 50% after bisection; a curve whose rate ever rises again is flagged non-monotone.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from regbench.errors import ConfigError
from regbench.harness.spec.curves import Curve
from regbench.harness.stats.breakdown_ci import breakdown_interval
from regbench.harness.stats.intervals import CiSpec
from regbench.harness.stats.summaries import success_column
from regbench.success import SuccessCriterion

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")
VARY = ("rotation", "translation", "noise", "outliers", "points", "overlap")
BISECTION_STEPS = 6
#: Easy-to-hard coarse grids; lengths are fractions of the pair scale (normalised units).
GRIDS: dict[str, tuple[float, ...]] = {
    "rotation": (0.5, 1, 2, 4, 8, 16, 32, 64, 90),
    "translation": tuple(0.0025 * 2**k for k in range(7)),  # 0.0025 … 0.16
    "noise": tuple(0.0005 * 2**k for k in range(8)),  # 0.0005 … 0.064
    "outliers": (0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2),
    "overlap": (0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1),  # less overlap is harder
}


def _round(m: float) -> float:
    """Magnitudes are kept to 6 significant digits so cell strings (job keys) are stable."""
    return float(f"{m:.6g}")


def curves_for(axes: Sequence[str], vary: Sequence[str]) -> list[Curve]:
    """Curves for ``--axes`` (both signs each) and ``--vary`` (random axis / direction)."""
    out: list[Curve] = []
    for a in axes:
        if a not in AXES:
            raise ConfigError(f"--axes: unknown axis {a!r}", hint=f"one of {', '.join(AXES)}")
        quantity = "rotation" if a[0] == "r" else "translation"
        out += [Curve(quantity, a[1], +1), Curve(quantity, a[1], -1)]
    for v in vary:
        if v not in VARY:
            raise ConfigError(f"--vary: unknown quantity {v!r}", hint=f"one of {', '.join(VARY)}")
        out.append(Curve(v))
    if not out:
        raise ConfigError("nothing to sweep", hint="give --axes rx,ry,rz,tx,ty,tz and/or --vary rotation")
    return out


@dataclass
class CurveState:
    """What is known of one (label, curve): success rate per evaluated magnitude, and what to do next."""

    rates: dict[float, float] = field(default_factory=dict)
    proposals: list[float] = field(default_factory=list)
    breakdown: float | None = None
    finished: bool = False


def plan(
    grid: Sequence[float],
    rates: dict[float, float],
    *,
    adaptive: bool = True,
    bisections: int = BISECTION_STEPS,
) -> CurveState:
    """Replay the adaptive schedule over the evaluated ``rates``; say what to evaluate next.

    ``grid`` is easy → hard. Returns the next magnitude(s) to run (empty when the curve is finished)
    and, once known, the breakdown value (first magnitude with ŝ < 0.5; ``None`` if none failed).
    """
    state = CurveState(rates=dict(rates))
    zeros = 0
    coarse: list[float] = []
    for m in map(_round, grid):
        if m not in rates:
            state.proposals = [m]
            return state
        coarse.append(m)
        zeros = zeros + 1 if rates[m] == 0 else 0
        if adaptive and zeros >= 2:
            break
    failing = [m for m in coarse if rates[m] < 0.5]
    if not failing or not adaptive:
        state.breakdown = failing[0] if failing else None
        state.finished = True
        return state
    hi = failing[0]
    index = coarse.index(hi)
    lo = coarse[index - 1] if index > 0 else None
    if lo is None:  # it already fails at the easiest grid point: bisect towards "no perturbation"
        lo = _round(grid[0] / 2 ** (bisections + 1)) if grid[0] > grid[-1] else 0.0
    for _ in range(bisections):
        mid = _round((lo + hi) / 2)
        if mid in (lo, hi):
            break
        if mid not in rates:
            state.proposals = [mid]
            return state
        lo, hi = (mid, hi) if rates[mid] >= 0.5 else (lo, mid)
    state.breakdown = hi
    state.finished = True
    return state


def is_monotone(rates: dict[float, float], grid: Sequence[float]) -> bool:
    """True when ŝ never rises from an easier to a harder magnitude (the grid gives the direction)."""
    descending = grid[0] > grid[-1]
    ordered = [rates[m] for m in sorted(rates, reverse=descending)]
    return all(b <= a + 1e-12 for a, b in itertools.pairwise(ordered))


def success_table(wide: pd.DataFrame, criterion: SuccessCriterion) -> pd.DataFrame:
    """Per record: label, cell, pair, repeat and success (skipped records left out)."""
    df = wide.assign(success=success_column(wide, criterion))
    df = df[df["status"] != "skipped"].dropna(subset=["success"])
    return df.assign(success=df["success"].astype(bool))


def rates_by_cell(table: pd.DataFrame) -> dict[tuple[str, str], float]:
    """(label, cell) → success rate."""
    grouped = table.groupby(["registrar_label", "cell"])["success"].mean()
    return {key: float(v) for key, v in grouped.items()}


def first_failures(
    table: pd.DataFrame, label: str, curve: Curve, magnitudes: Sequence[float], grid: Sequence[float]
) -> list[float]:
    """The seed-style breakdown of each pair: the first magnitude (easy → hard) where its repeats fail
    by majority (NaN for a pair that never fails)."""
    descending = grid[0] > grid[-1]
    order = sorted(magnitudes, reverse=descending)
    cells = {curve.cell(m): m for m in order}
    mine = table[(table["registrar_label"] == label) & table["cell"].isin(cells)]
    out = []
    for _, part in mine.groupby("pair_id"):
        ok = part.groupby("cell")["success"].mean()
        fails = [m for m in order if curve.cell(m) in ok.index and ok[curve.cell(m)] < 0.5]
        out.append(fails[0] if fails else math.nan)
    return out


def breakdown_rows(
    table: pd.DataFrame,
    labels: Sequence[str],
    curves: Sequence[Curve],
    grids: Callable[[Curve], Sequence[float]],
    adaptive: Callable[[Curve], bool],
    bisections: int = BISECTION_STEPS,
    ci: CiSpec | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``breakdown.csv`` rows and the curves table from the records so far; with ``ci``, each breakdown
    value's interval (``breakdown_lo``, ``breakdown_hi``; :func:`breakdown_interval`) and, after the
    unit, the method it used (``breakdown_ci_method``: bca, or percentile with BCa's reason for not
    applying; :meth:`regbench.harness.stats.breakdown_ci.BreakdownInterval.label`)."""
    rates = rates_by_cell(table)
    rows, points = [], []
    for label in labels:
        for curve in curves:
            grid = grids(curve)
            r = {m: rates[(label, curve.cell(m))] for m in _magnitudes(rates, label, curve)}
            state = plan(grid, r, adaptive=adaptive(curve), bisections=bisections)
            note = failure_note(table, label, [curve.cell(m) for m in r])
            measured = not note.startswith(NO_BREAKDOWN)  # failed jobs are no measurements
            firsts = first_failures(table, label, curve, list(r), grid) if measured else []
            finite = np.array([f for f in firsts if not math.isnan(f)])
            q1, med, q3 = np.percentile(finite, [25, 50, 75]) if len(finite) else (math.nan,) * 3
            value = state.breakdown if state.finished and state.breakdown is not None else math.nan
            finished = state.finished and measured
            if not measured:
                value = math.nan
            bounds, used = {}, {}
            if ci is not None:
                found = breakdown_interval(table, label, curve, list(r), grid, value, ci)
                bounds = {"breakdown_lo": found.lo, "breakdown_hi": found.hi}
                used = {"breakdown_ci_method": found.label()}
            rows.append(
                {
                    "registrar": label,
                    "axis": curve.name,
                    "sign": "+" if curve.sign > 0 else "-",
                    "breakdown": value,
                    **bounds,
                    "unit": curve.unit,
                    **used,
                    "finished": finished,
                    "monotone": is_monotone(r, grid) if r else True,
                    "n_magnitudes": len(r),
                    "first_failure_per_pair": ";".join(f"{f:g}" for f in firsts),
                    "first_failure_median": med,
                    "first_failure_iqr": q3 - q1,
                    "note": note,
                }
            )
            points += [
                {"registrar": label, "axis": curve.name, "magnitude": m, "unit": curve.unit, "success": v}
                for m, v in sorted(r.items())
            ]
    return pd.DataFrame(rows), pd.DataFrame(points)


NO_BREAKDOWN = "no breakdown: every job failed"


def failure_note(table: pd.DataFrame, label: str, cells: Sequence[str]) -> str:
    """What a (label, curve)'s breakdown value rests on, from its records in ``table`` at ``cells``:
    ``no breakdown: every job failed (ERROR)`` when none is ``ok`` (a registrar that raised, died or
    timed out on every job measured nothing, so a 0% curve is no breakdown), ``K of N jobs failed
    (counted as misses)`` when some failed, else empty."""
    if "status" not in table.columns:
        return ""
    mine = table[(table["registrar_label"] == label) & table["cell"].isin(cells)]
    failed = mine[mine["status"] != "ok"]
    if failed.empty:
        return ""
    if len(failed) < len(mine):
        return f"{len(failed)} of {len(mine)} jobs failed (counted as misses)"
    why = ""
    if "error_type" in failed.columns:  # the most common error, and how many others there were
        errors = failed["error_type"].fillna(failed["status"]) + ": " + failed["error_message"].fillna("")
        top = errors.str.rstrip(": ").value_counts()
        others = len(top) - 1
        why = f" ({top.index[0]}" + (f"; and {others} other error{'s' * (others > 1)})" if others else ")")
    return f"{NO_BREAKDOWN}{why}"


def all_failed(table: pd.DataFrame, label: str, cells: Sequence[str]) -> bool:
    """True when ``label`` has records at ``cells`` in ``table`` and none of them is ``ok``."""
    return failure_note(table, label, cells).startswith(NO_BREAKDOWN)


def _magnitudes(rates: dict[tuple[str, str], float], label: str, curve: Curve) -> list[float]:
    """The magnitudes of this curve that have records, recovered from the cell strings."""
    found = []
    for (lab, cell), _ in rates.items():
        if lab != label:
            continue
        m = magnitude_of(curve, cell)
        if m is not None:
            found.append(m)
    return found


def magnitude_of(curve: Curve, cell: str) -> float | None:
    """Inverse of :meth:`Curve.cell` (None when the cell is not on this curve)."""
    items = dict(part.split("=", 1) for part in cell.split(",") if "=" in part)
    key = {"rotation": "rotate", "translation": "translate"}.get(curve.quantity, curve.quantity)
    if key not in items:
        return None
    extra = {"rotation": "rotate_axis", "translation": "translate_dir"}.get(curve.quantity)
    if extra and items.get(extra, "") != curve.axis:
        return None
    if set(items) - {key, *([extra] if extra else [])}:
        return None
    value = float(items[key])
    if curve.sign * value < 0 or (value == 0 and curve.sign < 0):
        return None
    return _round(abs(value))


@dataclass
class SweepSpec:
    """What to sweep: ``axes`` (both signs each), ``vary`` quantities, point counts for ``vary points``."""

    axes: list[str] = field(default_factory=list)
    vary: list[str] = field(default_factory=list)
    point_counts: list[int] = field(default_factory=list)
    max_jobs: int | None = None
    bisections: int = BISECTION_STEPS

    def __post_init__(self) -> None:
        b = self.bisections
        if isinstance(b, bool) or not isinstance(b, int) or not 0 <= b <= 20:
            raise ConfigError(f"bisections must be an integer in 0..20, got {b!r}")

    def curves(self) -> list[Curve]:
        return curves_for(self.axes, self.vary)

    def grid(self, curve: Curve) -> Sequence[float]:
        if curve.quantity == "points":
            if not self.point_counts:
                raise ConfigError("--vary points needs the point counts", hint="e.g. --points 1000,2000,5000")
            return sorted(self.point_counts, reverse=True)  # fewer points is harder
        return GRIDS[curve.quantity]

    def adaptive(self, curve: Curve) -> bool:
        return curve.quantity != "points"  # a point-count curve evaluates every requested count


@dataclass
class SweepResult:
    run_dir: Path
    breakdown: pd.DataFrame
    curves: pd.DataFrame
    left_out: int
