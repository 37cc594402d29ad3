"""FPFH from precomputed neighbour lists, Open3D's arithmetic (docs/algorithms.md §6.2 "In regbench").

Why not ``open3d.pipelines.registration.compute_fpfh_feature``: it runs its own hybrid k-d tree search twice
(once for the SPFH, once for the weighted sum), which was ~80 % of the descriptor stage at 128×128, while the
colour histograms already query the very same neighbourhoods (≤ max_nn nearest within 5v). This module takes
those lists and reproduces Open3D 0.20's ``ComputeFPFHFeature`` step by step, vectorised over the
(point, neighbour) pairs: the same pair features, the same 3 × 11 bins, the same 1/d² weights and the same
per-block 100/Σ scaling (tests/methods/test_ogupcr_stages.py compares the two on real frames).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix

#: Bins per FPFH angle feature (Open3D, PCL): 3 × 11 = 33 values.
BINS = 11
#: Pairs per chunk of the pair-feature arithmetic.
_CHUNK = 32768


def _bin(x: np.ndarray, lo: float, span: float) -> np.ndarray:
    """Open3D's ⌊11 (x − lo)/span⌋ clamped to 0..10."""
    return np.clip(np.floor(BINS * (x - lo) / span), 0, BINS - 1).astype(np.int64)


Vec = tuple[np.ndarray, np.ndarray, np.ndarray]


def _dot(a: Vec, b: Vec) -> np.ndarray:
    """a·b of vectors stored as (x, y, z) component arrays, summed left to right from the first product as
    Eigen's fixed-size dot is: a sum that starts from +0 (einsum, np.sum) turns −0 into +0, and atan2(±0, −0)
    = ±π then lands in the other end bin."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Vec, b: Vec) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def pair_features(
    p1: Vec, n1: Vec, p2: Vec, n2: Vec
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Open3D's ``ComputePairFeatures`` for M pairs, each vector given as three (M,) component arrays
    (contiguous components: several times faster than strided columns of (M, 3) arrays): (θ, α, φ) per
    pair and a mask of the pairs whose features Open3D sets to zero (coincident points, or a displacement
    parallel to the chosen normal)."""
    d = (p2[0] - p1[0], p2[1] - p1[1], p2[2] - p1[2])
    dist = np.sqrt(_dot(d, d))
    safe = np.where(dist == 0, 1.0, dist)
    a1 = _dot(n1, d) / safe
    a2 = _dot(n2, d) / safe
    # Open3D swaps the roles when acos|a1| > acos|a2|; acos on the same values keeps its tie behaviour.
    swap = np.arccos(np.abs(a1)) > np.arccos(np.abs(a2))
    u = tuple(np.where(swap, b, a) for a, b in zip(n1, n2, strict=True))
    w2 = tuple(np.where(swap, a, b) for a, b in zip(n1, n2, strict=True))
    d = tuple(np.where(swap, -x, x) for x in d)
    phi = np.where(swap, -a2, a1)
    v = _cross(d, u)
    v_norm = np.sqrt(_dot(v, v))
    inv = 1.0 / np.where(v_norm == 0, 1.0, v_norm)
    v = tuple(x * inv for x in v)
    w = _cross(u, v)
    alpha = _dot(v, w2)
    theta = np.arctan2(_dot(w, w2), _dot(u, w2))
    zero = (dist == 0) | (v_norm == 0)
    return theta, alpha, phi, zero


def fpfh_from_neighbours(
    points: np.ndarray, normals: np.ndarray, nbr: np.ndarray, dist: np.ndarray
) -> np.ndarray:
    """(N, 33) FPFH of every point from its neighbour list.

    Args:
        points, normals: (N, 3) float64 (metres; unit normals).
        nbr: (N, k) neighbour indices sorted by distance, the point itself first, padded with N (scipy's
            ``cKDTree.query`` with ``distance_upper_bound``); dist: (N, k) their distances (inf for padding).

    Returns:
        Open3D's FPFH: SPFH(p) + (100 / Σ_block) Σ_k SPFH(k)/d_k² over the neighbours k ≠ p; zero rows for
        points without neighbours.
    """
    n = len(points)
    found = nbr[:, 1:] < n  # column 0 is the point itself (distance 0), skipped as Open3D skips it
    count = found.sum(1)
    # The pairs in row-major order of the found entries: point i count[i] times (np.repeat, the same as
    # the boolean selection of a broadcast index, far cheaper).
    rows = np.repeat(np.arange(n), count)
    cols = nbr[:, 1:][found]
    pt, nt = points.T.copy(), normals.T.copy()  # (3, N): per-component gathers stay contiguous
    # Whole-array gathers once (np.repeat for the pairs' own points, np.take for their neighbours: ~5x
    # faster than fancy indexing per chunk); the chunks below read slices of them.
    p1, n1 = np.repeat(pt, count, axis=1), np.repeat(nt, count, axis=1)
    p2, n2 = np.take(pt, cols, axis=1), np.take(nt, cols, axis=1)
    theta, alpha, phi = (np.empty(len(rows)) for _ in range(3))
    # In chunks of _CHUNK pairs: the ~80 elementwise steps then run on cache-resident arrays (about twice
    # as fast as on whole (M,) arrays at 128×128, M ≈ 0.7 M); each pair's arithmetic is the same.
    for lo in range(0, len(rows), _CHUNK):
        c = slice(lo, lo + _CHUNK)
        t, a, f, zero = pair_features(tuple(p1[:, c]), tuple(n1[:, c]), tuple(p2[:, c]), tuple(n2[:, c]))
        # A zero feature vector still lands in bins (5, 5, 5), as in Open3D.
        for out, x in zip((theta, alpha, phi), (t, a, f), strict=True):
            out[c] = np.where(zero, 0.0, x)
    incr = 100.0 / np.where(count > 0, count, 1)
    # The three angle blocks listed one after another (not interleaved per pair): they are disjoint bins,
    # so bincount still sums each bin in the order of the pairs, i.e. in neighbour order, as Open3D's += does.
    base = rows * 33
    flat = np.concatenate(
        (
            base + _bin(theta, -np.pi, 2 * np.pi),
            base + BINS + _bin(alpha, -1.0, 2.0),
            base + 2 * BINS + _bin(phi, -1.0, 2.0),
        )
    )
    spfh = np.bincount(flat, np.tile(np.repeat(incr, count), 3), minlength=n * 33).reshape(n, 33)
    d2 = dist[:, 1:][found] ** 2
    inv = np.where(d2 > 0, 1.0 / np.where(d2 > 0, d2, 1.0), 0.0)  # Open3D skips coincident neighbours
    # CSR straight from the row-major pairs (row pointers from the counts), without the COO conversion's
    # per-row sort by index (~5x its cost): each point then sums its neighbours in neighbour order rather
    # than index order, a rounding-level change (~1e-16 relative; the float32 descriptors of the SUN3D
    # frames of bench/ogupcr.py come out bit-identical, and Open3D's values are matched no worse).
    indptr = np.concatenate(([0], np.cumsum(count)))
    weighted = csr_matrix((inv, cols, indptr), shape=(n, n)) @ spfh
    block = weighted.reshape(n, 3, BINS).sum(2)
    scale = np.where(block != 0, 100.0 / np.where(block != 0, block, 1.0), 0.0)
    fpfh = (weighted.reshape(n, 3, BINS) * scale[:, :, None]).reshape(n, 33) + spfh
    return np.where((count > 0)[:, None], fpfh, 0.0)
