"""The three-view drawing's geometry: scale-bar lengths, shared square limits, the fixed subsample."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.harness.report.views import VIEWS, Layer, Row, _shared_limits, nice_length, subsample_points


@pytest.mark.parametrize(
    "x,expected", [(1.0, 1.0), (0.19, 0.1), (0.2, 0.2), (4.99, 2.0), (5.0, 5.0), (73.0, 50.0), (3e-4, 2e-4)]
)
def test_a_scale_bar_is_the_largest_round_length_not_above(x: float, expected: float) -> None:
    assert nice_length(x) == pytest.approx(expected)


def test_the_limits_of_a_view_are_one_square_holding_every_row() -> None:
    """Columns share their limits over rows; each panel spans the same length on both axes."""
    a = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.1]])
    b = np.array([[5.0, -3.0, 2.0]])
    rows = [Row("a", (Layer(a, "k", "a"),)), Row("b", (Layer(b, "k", "b"),)), Row("empty", (), "note")]
    limits = _shared_limits(rows)
    pts = np.vstack([a, b])
    for (_, (i, j)), ((x0, x1), (y0, y1)) in zip(VIEWS, limits, strict=True):
        assert x1 - x0 == pytest.approx(y1 - y0)  # equal scales
        assert x0 < pts[:, i].min() and pts[:, i].max() < x1
        assert y0 < pts[:, j].min() and pts[:, j].max() < y1


def test_the_subsample_is_fixed_sorted_and_bounded() -> None:
    points = np.random.default_rng(3).normal(size=(5000, 3))
    keep = subsample_points(points, 700)
    assert len(keep) == 700 and len(np.unique(keep)) == 700 and np.all(np.diff(keep) > 0)
    assert np.array_equal(keep, subsample_points(points.copy(), 700))  # the same every time
    assert np.array_equal(subsample_points(points[:50], 700), np.arange(50))  # small clouds whole
