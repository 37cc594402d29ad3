"""Spatial refinements of the classifier's candidates: connectivity (seed 002 §4.4.3) and ceiling removal.

Both take ground-frame points (metres) and a candidate mask.
"""

from __future__ import annotations

from dataclasses import dataclass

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


@dataclass(frozen=True)
class CeilingCut:
    """What :func:`ceiling_layer` found: ``drop`` (N,) bool, the candidates to remove, and ``height`` (m,
    ground frame), the bottom of the ceiling band (None when no ceiling was found; ``drop`` is then empty)."""

    drop: np.ndarray
    height: float | None


def column_strata(local: np.ndarray, cell: float, gap: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertical strata of (N,3) ground-frame points: each point's xy cell (``cell`` m wide) is a column;
    sorted by height, a column splits wherever ``gap`` m or more of it are empty.

    Returns (N,) ``hovering`` (bool: the point's stratum has another stratum beneath it in its column) and
    (N,) ``top`` (m: the height of the highest point of its stratum).
    """
    n = len(local)
    if n == 0:
        return np.zeros(0, dtype=bool), np.zeros(0)
    ij = np.floor(local[:, :2] / cell).astype(np.int64)
    column = (ij[:, 0] - ij[:, 0].min()) * (ij[:, 1].max() - ij[:, 1].min() + 1) + (ij[:, 1] - ij[:, 1].min())
    h = local[:, 2]
    order = np.lexsort((h, column))
    col_s, h_s = column[order], h[order]
    new_column = np.r_[True, col_s[1:] != col_s[:-1]]
    new_stratum = new_column | np.r_[False, np.diff(h_s) >= gap]
    stratum = np.cumsum(new_stratum) - 1
    starts = np.flatnonzero(new_stratum)
    top_s = np.maximum.reduceat(h_s, starts)[stratum]
    # A stratum hovers unless it is the first (lowest) of its column.
    lowest = new_column[starts][stratum]
    hovering, top = np.empty(n, dtype=bool), np.empty(n)
    hovering[order], top[order] = ~lowest, top_s
    return hovering, top


def ceiling_layer(
    local: np.ndarray,
    candidates: np.ndarray,
    spacing: float,
    *,
    cover: float = 0.05,
    band: float = 10.0,
    cell: float = 4.0,
    start: float = 0.25,
    gap: float = 4.0,
    hover_share: float = 0.5,
    top_percentile: float = 99.5,
) -> CeilingCut:
    """Find a ceiling layer among the candidates and the candidates to drop with it (docs/algorithms.md
    §9.4).

    A ceiling ("stripping high-altitude coverage", seed 002 §6.2.1) is a high layer the cameras saw the
    scene *through*: under it, after empty air, the scene appears again. A roof occludes what is beneath
    it (a building's inside is never reconstructed) and its walls join it to the ground. So each xy cell
    (``cell`` × spacing wide) is a column split into strata by vertical gaps of ≥ ``gap`` × spacing
    (:func:`column_strata`); a stratum *hovers* when another lies beneath it. Height bands ``band`` ×
    spacing thick (stepping by a fifth of it) from ``start`` × h_top up (h_top the ``top_percentile``-th
    candidate height) are tested; the lowest band whose hovering candidates cover ≥ ``cover`` of the
    footprint's cells (a layer, not a floater) and make up ≥ ``hover_share`` of its candidates is the
    ceiling. Dropped: every hovering stratum that reaches the band's bottom (the layer, and anything
    hovering above it). Strata standing on their column's lowest stratum (a tower piercing the layer)
    are kept.
    """
    drop = np.zeros(len(candidates), dtype=bool)
    idx = np.flatnonzero(candidates)
    if len(idx) < 10:
        return CeilingCut(drop, None)
    pts = local[idx]
    c = cell * spacing
    hovering, top = column_strata(pts, c, gap * spacing)
    ij = np.floor(pts[:, :2] / c).astype(np.int64)
    cell_id = (ij[:, 0] - ij[:, 0].min()) * (ij[:, 1].max() - ij[:, 1].min() + 1) + (
        ij[:, 1] - ij[:, 1].min()
    )
    footprint = len(np.unique(cell_id))
    h = pts[:, 2]
    h_top = float(np.percentile(h, top_percentile))
    thick, step = band * spacing, band * spacing / 5
    for bottom in np.arange(max(start * h_top, thick), h.max(), step):
        inside = (h >= bottom) & (h < bottom + thick)
        hov = inside & hovering
        n_hov = np.count_nonzero(hov)
        if n_hov < hover_share * max(np.count_nonzero(inside), 1) or n_hov == 0:
            continue
        if len(np.unique(cell_id[hov])) >= cover * footprint:
            drop[idx[hovering & (top >= bottom)]] = True
            return CeilingCut(drop, float(bottom))
    return CeilingCut(drop, None)
