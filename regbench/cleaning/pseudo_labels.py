"""Pseudo-labels from heuristic rules (seed 002 §4.4.1): 1 primary, 0 noise, −1 ambiguous.

Lengths the seed writes in metres at its 0.1 m spacing (the 0.1 m minimum height) are multiples of the
cloud's spacing here, so the rules mean the same on any scale.
"""

from __future__ import annotations

import numpy as np

from regbench.cleaning.features import Features

POSITIVE, NEGATIVE, AMBIGUOUS = 1, 0, -1


def pseudo_labels(
    f: Features,
    *,
    spacing: float,
    min_height: float = 1.0,
    height_fraction: float = 0.8,
    top_percentile: float = 99.5,
    z_limit: float = 3.0,
    alpha_positive: float = 0.3,
    alpha_negative: float = 0.15,
) -> np.ndarray:
    """(N,) int8 labels.

    Positive if all hold: ``min_height``·spacing ≤ h ≤ ``height_fraction``·h_max (h_max the
    ``top_percentile``-th height percentile, so a few floaters do not set it), ρ ≥ median ρ, α ≥ 0.3.
    Negative if any holds: |z_h| > 3, ρ < ½ median ρ, α < 0.15. Neither, or both: ambiguous. Without
    opacity (5-feature variant) the α rules are dropped.
    """
    h, rho = f.height, f.density
    h_max = float(np.percentile(h, top_percentile))
    med = float(np.median(rho))
    pos = (h >= min_height * spacing) & (h <= height_fraction * h_max) & (rho >= med)
    neg = (np.abs(f.z_height) > z_limit) | (rho < 0.5 * med)
    if f.opacity is not None:
        pos &= f.opacity >= alpha_positive
        neg |= f.opacity < alpha_negative
    out = np.full(len(h), AMBIGUOUS, dtype=np.int8)
    out[pos & ~neg] = POSITIVE
    out[neg & ~pos] = NEGATIVE
    return out


def threshold_rule(
    f: Features, *, height_fraction: float = 0.8, top_percentile: float = 99.5, alpha: float = 0.3
) -> np.ndarray:
    """The seed's multi-feature thresholding (its Table 6.3 baseline, eq. 1): h ≤ 0.8 h_max ∧ ρ ≥ median ρ
    ∧ α ≥ τ_α (α dropped without opacity). (N,) bool, primary."""
    h_max = float(np.percentile(f.height, top_percentile))
    keep = (f.height <= height_fraction * h_max) & (f.density >= np.median(f.density))
    if f.opacity is not None:
        keep &= f.opacity >= alpha
    return keep
