"""Ground plane by RANSAC + PCA refinement, and the ground-referenced local frame (seed 002 §4.2).

:func:`ground_frame` is the public entry point (the orthophoto renderer takes its ``T_ground_world``):
local coordinates are (x, y) on the ground plane and z = signed height above it, in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from regbench.errors import InvalidInputError

#: Points used to score each RANSAC hypothesis (all of them below this count).
_SCORE_SAMPLE = 20000


@dataclass(frozen=True)
class GroundFrame:
    """The ground plane and its local frame.

    Attributes:
        T_ground_world: (4,4) rigid transform, local (ground) ← world: x, y horizontal (x the first
            horizontal principal axis), z the upward plane normal, origin the centroid projected on the plane.
        spacing: the cloud's point spacing in metres (median nearest-neighbour distance).
        inliers: (N,) bool, the points within ``threshold`` of the final plane.
        threshold: the inlier distance (metres), ½ × spacing unless given.
        normal: (3,) the upward unit normal in world coordinates.
        offset: plane offset d in n·x + d = 0 (world).
        fitted: False for the fallback frame (no plane search: world z up; see :func:`level_frame`).
    """

    T_ground_world: np.ndarray
    spacing: float
    inliers: np.ndarray
    threshold: float
    normal: np.ndarray
    offset: float
    fitted: bool = True

    def local(self, points: np.ndarray) -> np.ndarray:
        """(N,3) world points in the ground frame (metres; z = height above the plane)."""
        return points @ self.T_ground_world[:3, :3].T + self.T_ground_world[:3, 3]

    @property
    def inlier_ratio(self) -> float:
        return float(np.mean(self.inliers)) if len(self.inliers) else float("nan")


def point_spacing(points: np.ndarray, tree: cKDTree | None = None) -> float:
    """Median distance (m) from each point to its nearest neighbour.

    The seed's "mean point spacing" is a mean; the median is used because isolated floaters and far sky
    points (the noise this stage removes) inflate a mean severalfold on the clouds it is meant for.
    """
    if len(points) < 2:
        raise InvalidInputError("ground plane: the cloud needs at least 2 points for a spacing")
    tree = cKDTree(points) if tree is None else tree
    d, _ = tree.query(points, k=2, workers=-1)
    return float(np.median(d[:, 1]))


def _planes(points: np.ndarray, triples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normals (H,3), offsets (H,) and validity (H,) of the planes through point triples (H,3)."""
    a, b, c = points[triples[:, 0]], points[triples[:, 1]], points[triples[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-12 * np.maximum(np.linalg.norm(b - a, axis=1) * np.linalg.norm(c - a, axis=1), 1e-300)
    n = n / np.where(ok, norm, 1.0)[:, None]
    return n, -np.einsum("ij,ij->i", n, a), ok


def ransac_plane(
    points: np.ndarray, threshold: float, *, iterations: int = 500, rng: np.random.Generator
) -> tuple[np.ndarray, float]:
    """The plane (unit normal (3,), offset d) with the most points within ``threshold`` metres.

    Each hypothesis goes through 3 random non-collinear points; hypotheses are scored on at most 20 000
    random points (every point of smaller clouds), in blocks so memory stays bounded.
    """
    n_pts = len(points)
    if n_pts < 3:
        raise InvalidInputError("ground plane: RANSAC needs at least 3 points")
    score_idx = rng.choice(n_pts, _SCORE_SAMPLE, replace=False) if n_pts > _SCORE_SAMPLE else slice(None)
    scored = points[score_idx]
    best = (-1, np.array([0.0, 0.0, 1.0]), 0.0)
    block = 50
    for start in range(0, iterations, block):
        h = min(block, iterations - start)
        triples = np.stack([rng.choice(n_pts, 3, replace=False) for _ in range(h)])
        normals, offsets, ok = _planes(points, triples)
        counts = (np.abs(scored @ normals.T + offsets) < threshold).sum(axis=0)
        counts[~ok] = -1
        k = int(np.argmax(counts))
        if counts[k] > best[0]:
            best = (int(counts[k]), normals[k], float(offsets[k]))
    if best[0] < 0:
        raise InvalidInputError("ground plane: every RANSAC sample was collinear")
    return best[1], best[2]


def refine_plane(points: np.ndarray, inliers: np.ndarray, normal: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares (PCA) plane of the inliers: the smallest principal axis, signed like ``normal``."""
    p = points[inliers]
    if len(p) < 3:
        return normal, float(-normal @ points.mean(axis=0))
    c = p.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((p - c).T))
    n = vecs[:, 0]
    n = n if n @ normal >= 0 else -n
    return n, float(-n @ c)


def _up_sign(
    points: np.ndarray, normal: np.ndarray, offset: float, threshold: float, camera_centres: np.ndarray | None
) -> float:
    """+1 if ``normal`` points to the sky: toward the cameras when known, else to most off-plane points."""
    if camera_centres is not None and len(camera_centres):
        return 1.0 if float(np.mean(camera_centres @ normal + offset)) >= 0 else -1.0
    d = points @ normal + offset
    off = np.abs(d) > threshold
    return 1.0 if np.count_nonzero(d[off] > 0) >= np.count_nonzero(d[off] < 0) else -1.0


def _frame(points: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """T_ground_world: z = normal, x = first horizontal principal axis, origin = centroid on the plane."""
    c = points.mean(axis=0)
    origin = c - (c @ normal + offset) * normal
    flat = points - origin
    flat = flat - np.outer(flat @ normal, normal)
    _, vecs = np.linalg.eigh(np.cov(flat.T) if len(points) > 1 else np.eye(3))
    x = vecs[:, 2] - (vecs[:, 2] @ normal) * normal
    if np.linalg.norm(x) < 1e-9:  # degenerate (a single line along the normal): any horizontal axis
        x = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(normal, x)
    R = np.stack([x, y, normal])  # rows: local axes in world coordinates
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ origin
    return T


def ground_frame(
    points: np.ndarray,
    *,
    camera_centres: np.ndarray | None = None,
    rng: np.random.Generator,
    iterations: int = 500,
    threshold: float | None = None,
    refine: bool = True,
) -> GroundFrame:
    """The ground plane of a cloud and its local frame (seed 002 §4.2; docs/algorithms.md §9.1).

    Args:
        points: (N,3) world points, metres (N ≥ 3).
        camera_centres: optional (C,3) camera positions (world); the up side of the plane is theirs.
            Without them, up is the side holding most points off the plane.
        rng: the random stream of the RANSAC samples.
        iterations: RANSAC hypotheses (seed: 500).
        threshold: inlier distance in metres (default ½ × spacing, the seed's rule).
        refine: refit the plane to the inliers by PCA and recount them (twice).

    Returns:
        The :class:`GroundFrame` (its ``T_ground_world`` maps world → ground coordinates).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
        raise InvalidInputError(f"ground plane: expected (N≥3, 3) points, got shape {points.shape}")
    spacing = point_spacing(points)
    thr = 0.5 * spacing if threshold is None else float(threshold)
    normal, offset = ransac_plane(points, thr, iterations=iterations, rng=rng)
    inliers = np.abs(points @ normal + offset) < thr
    if refine:
        for _ in range(2):
            normal, offset = refine_plane(points, inliers, normal)
            inliers = np.abs(points @ normal + offset) < thr
    if _up_sign(points, normal, offset, thr, camera_centres) < 0:
        normal, offset = -normal, -offset
    return GroundFrame(_frame(points, normal, offset), spacing, inliers, thr, normal, offset)


def level_frame(points: np.ndarray, *, percentile: float = 1.0) -> GroundFrame:
    """The frame without ground detection (the ablation's ``ground=0``): world z is up, the ground level
    is the ``percentile``-th height percentile, and the ground points are those within ½ spacing of it."""
    points = np.asarray(points, dtype=np.float64)
    spacing = point_spacing(points)
    z0 = float(np.percentile(points[:, 2], percentile))
    normal = np.array([0.0, 0.0, 1.0])
    inliers = np.abs(points[:, 2] - z0) < 0.5 * spacing
    T = np.eye(4)
    T[:2, 3] = -np.median(points[:, :2], axis=0)
    T[2, 3] = -z0
    return GroundFrame(T, spacing, inliers, 0.5 * spacing, normal, -z0, fitted=False)
