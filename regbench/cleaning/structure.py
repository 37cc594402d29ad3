"""Spatial refinements of the classifier's candidates: connectivity (seed 002 §4.4.3) and ceiling removal.

Both take ground-frame points (metres) and a candidate mask, and return the refined mask.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree


def largest_components(
    local: np.ndarray, candidates: np.ndarray, radius: float, min_ratio: float = 0.0
) -> np.ndarray:
    """Keep the candidates in the largest connected component of the radius graph (edges between points
    closer than ``radius`` m), plus every component of at least ``min_ratio`` × its size. (N,) bool."""
    idx = np.flatnonzero(candidates)
    keep = np.zeros(len(candidates), dtype=bool)
    if len(idx) == 0:
        return keep
    pairs = cKDTree(local[idx]).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(idx), len(idx)))
    _, comp = connected_components(graph, directed=False)
    sizes = np.bincount(comp)
    big = sizes >= (sizes.max() if min_ratio <= 0 else sizes.max() * min_ratio)
    keep[idx[big[comp]]] = True
    return keep


def ceiling_height(
    local: np.ndarray,
    candidates: np.ndarray,
    spacing: float,
    *,
    cover: float = 0.05,
    band: float = 10.0,
    cell: float = 4.0,
    start: float = 0.25,
    gap: float = 4.0,
    top_percentile: float = 99.5,
) -> float | None:
    """The height (m) where a ceiling layer starts, or None.

    A ceiling ("stripping high-altitude coverage", seed 002 §6.2.1) is a layer high above the ground that
    covers a large share of the scene's footprint, which no structure does that high. The footprint is the
    set of occupied xy cells (``cell`` × spacing wide) of all candidates; for each height band ``band`` ×
    spacing thick (stepping by a fifth of it) at or above ``start`` × h_top (h_top the ``top_percentile``-th
    candidate height), the band's coverage is its occupied cells over the footprint. The ceiling starts at
    the lowest band with coverage ≥ ``cover`` that hovers: the ``gap`` × spacing below it holds fewer
    than 2 % as many candidates as the band (a roof has its walls below it; a ceiling has air). The cut is
    that gap's bottom, so the layer's lowest points go too. The defaults were set on the coverage profiles
    of ``gs-scenes`` (roofs cover ≈ 4 % with ≈ 11 % below them; the ceiling 7–10 % with < 1 %).
    """
    pts = local[candidates]
    if len(pts) < 10:
        return None
    c = cell * spacing
    ij = np.floor(pts[:, :2] / c).astype(np.int64)
    cell_id = (ij[:, 0] - ij[:, 0].min()) * (ij[:, 1].max() - ij[:, 1].min() + 1) + (
        ij[:, 1] - ij[:, 1].min()
    )
    footprint = len(np.unique(cell_id))
    h = pts[:, 2]
    h_top = float(np.percentile(h, top_percentile))
    thick, step = band * spacing, band * spacing / 5
    lo = max(start * h_top, thick)
    for bottom in np.arange(lo, h.max(), step):
        inside = (h >= bottom) & (h < bottom + thick)
        n_in = np.count_nonzero(inside)
        if n_in and len(np.unique(cell_id[inside])) >= cover * footprint:
            below = np.count_nonzero((h >= bottom - gap * spacing) & (h < bottom))
            if below < 0.02 * n_in:
                return float(bottom - gap * spacing)
    return None
