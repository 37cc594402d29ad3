"""Breakdown sweeps: the adaptive schedule, the curve cells, a sweep run with a cap and a resume, and
re-scoring a finished sweep from its store."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest

from regbench.errors import ConfigError
from regbench.harness.campaigns.sweep_run import resume_sweep, run_sweep
from regbench.harness.report.sweep_report import is_sweep_folder, rescore_sweep
from regbench.harness.spec.runspec import RunSpec
from regbench.harness.stats.summaries import load_run
from regbench.harness.stats.sweep import GRIDS, Curve, SweepSpec, curves_for, is_monotone, magnitude_of, plan
from regbench.perturb import PerturbationSpec


def drive(grid, rate, **kwargs) -> tuple[dict[float, float], float | None]:
    """Run the schedule against a known success-rate function; returns evaluations and breakdown."""
    rates: dict[float, float] = {}
    for _ in range(100):
        state = plan(grid, rates, **kwargs)
        if state.finished:
            return rates, state.breakdown
        (m,) = state.proposals
        rates[m] = rate(m)
    raise AssertionError("the schedule did not finish")


def test_step_function_is_bisected_to_its_edge() -> None:
    rates, breakdown = drive(GRIDS["rotation"], lambda m: 1.0 if m < 10 else 0.0)
    # Coarse 0.5 … 16 and one more zero (32) for the early stop, then 6 bisection steps in (8, 16].
    assert {0.5, 1, 2, 4, 8, 16, 32} <= set(rates) and 64 not in rates
    assert len(rates) == 13
    assert 10 <= breakdown <= 10 + 8 / 2**6


@pytest.mark.parametrize("bisections", [0, 2, 9])
def test_bisections_set_the_precision_of_the_breakdown(bisections: int) -> None:
    rates, breakdown = drive(GRIDS["rotation"], lambda m: 1.0 if m < 10 else 0.0, bisections=bisections)
    assert len(rates) == 7 + bisections  # the coarse grid to the early stop, then one job per bisection
    assert 10 <= breakdown <= 10 + 8 / 2**bisections


@pytest.mark.parametrize("bad", [-1, 21, 2.5, True, "3"])
def test_bisections_out_of_range_are_a_config_error(bad) -> None:
    with pytest.raises(ConfigError, match=r"bisections must be an integer in 0\.\.20"):
        SweepSpec(axes=["rx"], bisections=bad)


def test_a_method_that_never_fails_has_no_breakdown() -> None:
    rates, breakdown = drive(GRIDS["translation"], lambda m: 1.0)
    assert breakdown is None and len(rates) == len(GRIDS["translation"])


def test_failure_at_the_easiest_step_bisects_towards_zero() -> None:
    _, breakdown = drive(GRIDS["rotation"], lambda m: 0.0)
    assert 0 < breakdown <= 0.5


def test_decreasing_grid_for_overlap() -> None:
    rates, breakdown = drive(GRIDS["overlap"], lambda m: 1.0 if m > 0.45 else 0.2)
    assert 0.4 <= breakdown <= 0.45 + 1e-9
    assert 0.1 in rates  # 20% is not 0%: no early stop on this curve


def test_monotone_flag() -> None:
    grid = GRIDS["rotation"]
    assert is_monotone({1: 1.0, 2: 0.5, 4: 0.0}, grid)
    assert not is_monotone({1: 1.0, 2: 0.2, 4: 0.8}, grid)
    assert not is_monotone({0.9: 0.2, 0.5: 0.8}, GRIDS["overlap"])


@pytest.mark.parametrize("curve", curves_for(["rx", "tz"], ["rotation", "noise", "overlap", "points"]))
def test_cells_round_trip_through_their_canonical_form(curve: Curve) -> None:
    values = {"points": (500.0, 2000.0), "overlap": (0.9, 0.45)}.get(curve.quantity, (0.0025, 0.5, 12.375))
    for m in values:
        cell = PerturbationSpec.parse(curve.cell(m)).canonical()
        assert magnitude_of(curve, cell) == pytest.approx(m)
    other = Curve("rotation", "y", +1)
    if curve != other:
        assert magnitude_of(other, PerturbationSpec.parse(curve.cell(values[0])).canonical()) is None


def test_bad_axes_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="rw"):
        curves_for(["rw"], [])
    with pytest.raises(ConfigError, match="nothing to sweep"):
        curves_for([], [])


@pytest.mark.slow
def test_capped_sweep_resumes_to_the_uncapped_result(tmp_path) -> None:
    spec = RunSpec(methods=["icp"], pairs=2, points=600, repeats=1, seed=1)
    sweep = SweepSpec(axes=["rx"])
    full = run_sweep(spec, sweep, out_root=tmp_path / "full")
    capped = run_sweep(spec, SweepSpec(axes=["rx"], max_jobs=10), out_root=tmp_path / "capped")
    assert capped.left_out > 0 and len(load_run(capped.run_dir).records) == 10
    assert math.isnan(capped.breakdown.loc[0, "breakdown"])  # an unfinished curve has no value
    info = __import__("json").loads((capped.run_dir / "run.json").read_text())
    assert info["status"] == "capped"
    # Lift the cap in the saved settings and resume: the plan continues from the store.
    info["sweep"]["max_jobs"] = None
    (capped.run_dir / "run.json").write_text(__import__("json").dumps(info))
    resumed = resume_sweep(capped.run_dir)
    a = load_run(resumed.run_dir).records
    b = load_run(full.run_dir).records
    assert a["job_key"].is_unique and set(a["job_key"]) == set(b["job_key"])
    pd.testing.assert_frame_equal(resumed.breakdown, full.breakdown)
    for name in (
        "breakdown.csv",
        "curves.csv",
        "plots/success_vs_magnitude.png",
        "plots/success_vs_magnitude.svg",
    ):
        assert (resumed.run_dir / name).is_file(), name


def test_a_sweep_is_rescored_from_its_store_alone(tmp_path) -> None:
    import hashlib

    spec = RunSpec(methods=["icp"], pairs=2, points=600, repeats=1, seed=1)
    swept = run_sweep(spec, SweepSpec(vary=["rotation"]), out_root=tmp_path / "results")
    assert is_sweep_folder(swept.run_dir) and not is_sweep_folder(tmp_path)

    def fingerprint() -> dict[str, str]:
        files = sorted(p for p in swept.run_dir.rglob("*") if p.is_file())
        return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}

    before = fingerprint()
    same = rescore_sweep(swept.run_dir)
    pd.testing.assert_frame_equal(same.breakdown, swept.breakdown)
    pd.testing.assert_frame_equal(same.curves, swept.curves)

    # Nobody meets this criterion, so the easiest magnitude run already fails: its crossing lies below
    # 0.5°, where nothing was run, and the curve is unfinished rather than given a made-up value.
    strict = rescore_sweep(swept.run_dir, success="rre_deg<0", out=tmp_path / "strict")
    assert (strict.curves["success"] == 0).all()
    assert not strict.breakdown["finished"].any() and strict.breakdown["breakdown"].isna().all()
    assert (tmp_path / "strict" / "breakdown.csv").is_file()
    assert (tmp_path / "strict" / "plots" / "success_vs_magnitude.png").is_file()
    # Everybody meets this one at every magnitude run, up to 90°: finished, with no breakdown value.
    lenient = rescore_sweep(swept.run_dir, success="rre_deg<181")
    assert lenient.breakdown["finished"].all() and lenient.breakdown["breakdown"].isna().all()
    assert fingerprint() == before  # re-scoring never touches the run folder


def _bisected_curves() -> pd.DataFrame:
    """Curves as a sweep leaves them: the coarse rotation grid on both registrars, six bisection steps
    crowding 8–16° (icp) and 32–64° (fgr)."""
    grid = [0.5, 1, 2, 4, 8, 16, 32, 64, 90]
    steps = {"icp": [12, 10, 9, 8.5, 8.25, 8.125], "fgr": [48, 40, 36, 34, 33, 32.5]}
    edges = {"icp": 8.2, "fgr": 40}
    return pd.DataFrame(
        [
            {"registrar": reg, "axis": f"rx{s}", "magnitude": m, "unit": "deg", "success": float(m < edge)}
            for reg, edge in edges.items()
            for s in "+-"
            for m in grid + steps[reg]
        ]
    )


def _overlapping(ax) -> list[tuple[str, str]]:
    labels = [t for t in ax.get_xticklabels() if t.get_visible() and t.get_text()]
    boxes = [(t.get_text(), t.get_window_extent()) for t in labels]
    return [(a, b) for (a, box_a), (b, box_b) in itertools.combinations(boxes, 2) if box_a.overlaps(box_b)]


def test_success_curve_tick_labels_do_not_overlap_after_bisection() -> None:
    """Every swept magnitude is a tick; the labelled ones are spaced so that no two labels overlap
    (labelling every magnitude, as before, overlaps on these curves), coarse grid values first."""
    import matplotlib.pyplot as plt

    from regbench.harness.report.plots import success_curves_figure

    fig = success_curves_figure(_bisected_curves())
    try:
        ax = fig.axes[0]
        fig.canvas.draw()
        assert _overlapping(ax) == []
        labelled = [float(t.get_text()) for t in ax.get_xticklabels() if t.get_text()]
        assert {0.5, 1, 2, 4, 8, 16, 32, 90} <= set(labelled), labelled
        ticks = set(np.round([*ax.get_xticks(minor=True), *ax.get_xticks()], 6))
        assert set(_bisected_curves()["magnitude"]) <= ticks  # every magnitude run is still marked
        ax.set_xticks(sorted(set(_bisected_curves()["magnitude"])))  # all labelled: the old trap
        fig.canvas.draw()
        assert _overlapping(ax)
    finally:
        plt.close(fig)
