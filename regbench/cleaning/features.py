"""The seven per-point features of seed 002 §4.3 (3 geometric, 2 statistical, 2 rendering).

All take points in the ground frame (:func:`regbench.cleaning.ground.ground_frame`), metres, so the height
is the local z. Formulas the seed leaves open follow docs/algorithms.md §9.2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

#: Feature order of the 7-feature (3DGS) and 5-feature (plain SfM: no opacity) variants.
FEATURES_7 = ("height", "radial", "density", "z_height", "anisotropy", "opacity", "opacity_gradient")
FEATURES_5 = FEATURES_7[:5]


@dataclass(frozen=True)
class Features:
    """Per-point features, each (N,).

    Attributes:
        height: h, local z (m).
        radial: horizontal distance to the median (x, y) of the cloud (m).
        density: ρ = k / (π r̄²), r̄ the mean distance to the k nearest neighbours (points per m²).
        z_height: height outlierness (h − mean h) / max(std h, ε) over the neighbours within a sphere;
            +∞ with fewer than 3 neighbours (noise).
        anisotropy: (λ1 − λ3) / λ1 of the k-NN covariance ∈ [0, 1]: ≈ 1 on surfaces, ≈ 0 for isotropic noise.
        opacity: α ∈ (0, 1), or None (plain SfM clouds).
        opacity_gradient: mean |α_i − α_j| over the k nearest neighbours, or None.
    """

    height: np.ndarray
    radial: np.ndarray
    density: np.ndarray
    z_height: np.ndarray
    anisotropy: np.ndarray
    opacity: np.ndarray | None = None
    opacity_gradient: np.ndarray | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return FEATURES_7 if self.opacity is not None else FEATURES_5

    def matrix(self) -> np.ndarray:
        """(N,7) or (N,5) classifier inputs: density as log ρ (it spans decades) and |z_h| clipped to 10."""
        cols = [
            self.height,
            self.radial,
            np.log(np.maximum(self.density, 1e-12)),
            np.minimum(np.abs(self.z_height), 10.0),
            self.anisotropy,
        ]
        if self.opacity is not None and self.opacity_gradient is not None:
            cols += [self.opacity, self.opacity_gradient]
        return np.column_stack(cols)


def knn(points: np.ndarray, k: int, tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distances and indices (N,k) of each point's k nearest other points (itself excluded)."""
    tree = cKDTree(points) if tree is None else tree
    k_eff = min(k + 1, len(points))
    d, idx = tree.query(points, k=k_eff, workers=-1)
    d, idx = np.asarray(d).reshape(len(points), -1), np.asarray(idx).reshape(len(points), -1)
    return d[:, 1:], idx[:, 1:]


def local_density(dist: np.ndarray) -> np.ndarray:
    """ρ = k / (π r̄²) from the (N,k) k-NN distances (points per m²)."""
    r = np.maximum(dist.mean(axis=1), 1e-12)
    return dist.shape[1] / (np.pi * r**2)


def anisotropy(points: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(λ1 − λ3)/λ1 of each point's neighbourhood covariance (the point and its k neighbours)."""
    nbrs = np.concatenate([points[:, None, :], points[idx]], axis=1)
    centred = nbrs - nbrs.mean(axis=1, keepdims=True)
    lam = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", centred, centred) / nbrs.shape[1])
    l1, l3 = lam[:, 2], np.maximum(lam[:, 0], 0.0)
    return np.where(l1 > 1e-300, (l1 - l3) / np.maximum(l1, 1e-300), 0.0)


def height_outlierness(
    points: np.ndarray, radius: float, tree: cKDTree | None = None, eps: float = 1e-6
) -> np.ndarray:
    """z_h over the other points within ``radius`` metres; +∞ where fewer than 3 lie there."""
    tree = cKDTree(points) if tree is None else tree
    pairs = tree.query_pairs(radius, output_type="ndarray")
    n, h = len(points), points[:, 2]
    i, j = pairs[:, 0], pairs[:, 1]
    count = np.bincount(i, minlength=n) + np.bincount(j, minlength=n)
    s1 = np.bincount(i, h[j], minlength=n) + np.bincount(j, h[i], minlength=n)
    s2 = np.bincount(i, h[j] ** 2, minlength=n) + np.bincount(j, h[i] ** 2, minlength=n)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / count
        std = np.sqrt(np.maximum(s2 / count - mean**2, 0.0))
        z = (h - mean) / np.maximum(std, eps)
    return np.where(count >= 3, z, np.inf)


def compute_features(
    local: np.ndarray,
    *,
    opacity: np.ndarray | None = None,
    k: int = 20,
    zh_radius: float,
    tree: cKDTree | None = None,
) -> Features:
    """The features of (N,3) ground-frame points.

    Args:
        local: points in the ground frame (metres).
        opacity: (N,) α ∈ (0, 1) for the 7-feature variant; None gives the 5-feature one.
        k: neighbours for density, anisotropy and the opacity gradient (seed: 20).
        zh_radius: sphere radius of the height outlierness (metres; the seed's 0.5 m at its 0.1 m spacing).
        tree: a k-d tree of ``local``, when the caller has one.
    """
    tree = cKDTree(local) if tree is None else tree
    dist, idx = knn(local, k, tree)
    radial = np.linalg.norm(local[:, :2] - np.median(local[:, :2], axis=0), axis=1)
    grad = None
    if opacity is not None:
        opacity = np.asarray(opacity, dtype=np.float64)
        grad = np.abs(opacity[:, None] - opacity[idx]).mean(axis=1)
    return Features(
        height=local[:, 2].copy(),
        radial=radial,
        density=local_density(dist),
        z_height=height_outlierness(local, zh_radius, tree),
        anisotropy=anisotropy(local, idx),
        opacity=opacity,
        opacity_gradient=grad,
    )
