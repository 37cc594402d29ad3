"""Rigid-body geometry in one convention: 4×4 float64 transforms that map source → target.

A transform ``T`` maps a point ``x_s`` in source coordinates to ``x_t = R x_s + t`` in target
coordinates. Twists are ordered rotation first, ``ξ = (ω, v)``, as in PointNetLK / FMR.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from regbench.errors import InvalidInputError

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

#: Below this rotation angle (radians) the sinc-like coefficients use their Taylor expansions.
_SMALL_ANGLE = 1e-4


def hat(omega: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix [ω]× of a 3-vector, so that ``hat(a) @ b == cross(a, b)``."""
    wx, wy, wz = np.asarray(omega, dtype=np.float64)
    return np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])


def make_transform(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Assemble a 4×4 transform from a (3,3) rotation and a (3,) translation (identity where omitted)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4×4 transform, computed exactly as [Rᵀ | −Rᵀt]."""
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 transform to (N,3) points; returns (N,3) float64."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def rotate_vectors(T: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Apply only the rotation of a 4×4 transform to (N,3) directions such as normals."""
    return np.asarray(vectors, dtype=np.float64) @ T[:3, :3].T


def _sinc_coefficients(theta: float) -> tuple[float, float, float]:
    """Return (sin θ/θ, (1−cos θ)/θ², (θ−sin θ)/θ³), Taylor-expanded near 0 for accuracy."""
    if theta < _SMALL_ANGLE:
        t2 = theta * theta
        return 1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    s, c = np.sin(theta), np.cos(theta)
    return s / theta, (1.0 - c) / theta**2, (theta - s) / theta**3


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rotation matrix (3,3) of a rotation vector ω (radians), by Rodrigues' formula."""
    omega = np.asarray(omega, dtype=np.float64)
    theta = float(np.linalg.norm(omega))
    a, b, _ = _sinc_coefficients(theta)
    W = hat(omega)
    return np.eye(3) + a * W + b * (W @ W)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) in radians of a rotation matrix, accurate near 0 and near π."""
    R = np.asarray(R, dtype=np.float64)
    cos_theta = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    axis_sin = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    sin_theta = float(np.linalg.norm(axis_sin))
    theta = float(np.arctan2(sin_theta, cos_theta))
    if theta < _SMALL_ANGLE:
        return axis_sin * (1.0 + theta**2 / 6.0)
    if np.pi - theta < 1e-3:
        # Near π the antisymmetric part vanishes: read the axis off the symmetric part instead.
        # (R + Rᵀ)/2 = cos θ·I + (1 − cos θ)·a aᵀ, so this recovers a aᵀ exactly.
        B = ((R + R.T) / 2.0 - cos_theta * np.eye(3)) / (1.0 - cos_theta)
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
        axis /= np.linalg.norm(axis)
        if axis @ axis_sin < 0:
            axis = -axis
        return axis * theta
    return axis_sin * (theta / sin_theta)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """4×4 transform of a twist ξ = (ω, v) ∈ R⁶, rotation first."""
    xi = np.asarray(xi, dtype=np.float64)
    omega, v = xi[:3], xi[3:]
    theta = float(np.linalg.norm(omega))
    a, b, c = _sinc_coefficients(theta)
    W = hat(omega)
    W2 = W @ W
    R = np.eye(3) + a * W + b * W2
    V = np.eye(3) + b * W + c * W2
    return make_transform(R, V @ v)


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twist ξ = (ω, v) ∈ R⁶ of a rigid 4×4 transform; the inverse of :func:`se3_exp`."""
    omega = so3_log(T[:3, :3])
    theta = float(np.linalg.norm(omega))
    _, b, c = _sinc_coefficients(theta)
    W = hat(omega)
    V = np.eye(3) + b * W + c * (W @ W)
    return np.concatenate([omega, np.linalg.solve(V, T[:3, 3])])


def axis_angle_rotation(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(3,3) rotation by ``angle_rad`` about ``axis`` (normalised here)."""
    axis = np.asarray(axis, dtype=np.float64)
    norm = np.linalg.norm(axis)
    if norm == 0:
        raise InvalidInputError("rotation axis has zero length")
    return so3_exp(axis / norm * angle_rad)


def random_unit_vector(rng: np.random.Generator) -> np.ndarray:
    """A direction drawn uniformly from the unit sphere; (3,)."""
    v = rng.normal(size=3)
    while np.linalg.norm(v) < 1e-12:
        v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def rotation_about_point(R: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """4×4 transform that rotates by R about ``pivot`` (3,): x ↦ R (x − p) + p."""
    pivot = np.asarray(pivot, dtype=np.float64)
    return make_transform(R, pivot - R @ pivot)


def kabsch(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, bool]:
    """Weighted least-squares rigid fit of paired points: argmin Σ wᵢ ‖R pᵢ + t − qᵢ‖².

    Args:
        source: (N,3) points pᵢ.
        target: (N,3) points qᵢ paired with them.
        weights: (N,) non-negative weights wᵢ (linear, not squared); uniform when omitted.

    Returns:
        ``(T, ok)``: the 4×4 transform target ← source, and ``False`` (with the identity) when the pairs
        are degenerate (fewer than 3, zero total weight, or collinear). The reflection guard makes
        det R = +1 always.
    """
    p = np.asarray(source, dtype=np.float64)
    q = np.asarray(target, dtype=np.float64)
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    if len(p) < 3 or w.sum() <= 0:
        return np.eye(4), False
    w = w / w.sum()
    p_bar, q_bar = w @ p, w @ q
    H = (p - p_bar).T @ ((q - q_bar) * w[:, None])
    U, S, Vt = np.linalg.svd(H)
    if S[1] <= 1e-12 * max(S[0], 1e-300):
        return np.eye(4), False
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    return make_transform(R, q_bar - R @ p_bar), True


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation (3,3) nearest to ``R`` in the Frobenius norm (SVD projection, det +1).

    For matrices that are rotations up to rounding, e.g. GT files written with a few decimals.
    """
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0]) @ Vt


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> float:
    """Geodesic angle between two rotations in degrees, accurate near 0° and near 180°.

    Uses 2·atan2(‖q_v‖, |q_w|) of the relative rotation, which avoids arccos' loss of precision at 0°.
    """
    R_rel = np.asarray(R_est, dtype=np.float64).T @ np.asarray(R_gt, dtype=np.float64)
    # The antisymmetric part gives sin θ · axis; the trace gives 1 + 2 cos θ. atan2 of the two is exact
    # at both ends, equivalent to the quaternion form 2·atan2(|q_v|, |q_w|).
    sin_theta = 0.5 * np.linalg.norm(
        [R_rel[2, 1] - R_rel[1, 2], R_rel[0, 2] - R_rel[2, 0], R_rel[1, 0] - R_rel[0, 1]]
    )
    cos_theta = (np.trace(R_rel) - 1.0) / 2.0
    return float(np.degrees(np.arctan2(sin_theta, cos_theta)))


def translation_error(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """‖t_est − t_gt‖ in the transforms' length unit."""
    return float(np.linalg.norm(np.asarray(T_est)[:3, 3] - np.asarray(T_gt)[:3, 3]))


def rigid_defect(T: np.ndarray) -> str | None:
    """Why ``T`` is not a rigid 4×4 transform, or ``None`` when it is one (to 1e-6)."""
    T = np.asarray(T)
    if T.shape != (4, 4):
        return f"has shape {T.shape}, expected (4, 4)"
    if not np.all(np.isfinite(T)):
        return "has non-finite entries"
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        return f"has bottom row {T[3].tolist()}, expected [0, 0, 0, 1]"
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        return "has a rotation block that is not orthonormal (RᵀR ≠ I)"
    if np.linalg.det(R) < 0:
        return "has a reflection (det R = −1)"
    return None


def as_rigid_transform(value: object, field: str) -> np.ndarray:
    """Validate and return a rigid 4×4 float64 transform; the error names ``field``."""
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{field}: not a numeric 4×4 matrix ({exc})") from exc
    if T.shape == (16,):
        T = T.reshape(4, 4)
    defect = rigid_defect(T)
    if defect is not None:
        raise InvalidInputError(f"{field}: {defect}")
    return T


@dataclass(frozen=True)
class Normalizer:
    """Maps coordinates as x' = (x − c) / s, the same (c, s) for both clouds of a pair.

    Attributes:
        center: (3,) offset c in metres.
        scale: length s in metres; normalised lengths are multiples of s.
    """

    center: np.ndarray
    scale: float

    @classmethod
    def unit_cube(cls, points: np.ndarray) -> Normalizer:
        """c = bounding-box centre, s = largest bounding-box extent of (N,3) ``points`` (Surfside)."""
        lo, hi = points.min(axis=0), points.max(axis=0)
        return cls(center=(lo + hi) / 2.0, scale=float(max((hi - lo).max(), 1e-12)))

    @classmethod
    def unit_sphere(cls, points: np.ndarray) -> Normalizer:
        """c = centroid, s = largest distance from it: the cloud fits the unit ball."""
        c = points.mean(axis=0)
        return cls(center=c, scale=float(max(np.linalg.norm(points - c, axis=1).max(), 1e-12)))

    def points(self, points: np.ndarray) -> np.ndarray:
        """Normalise (N,3) points."""
        return (np.asarray(points, dtype=np.float64) - self.center) / self.scale

    def denormalize_points(self, points: np.ndarray) -> np.ndarray:
        """Map normalised (N,3) points back to metres."""
        return np.asarray(points, dtype=np.float64) * self.scale + self.center

    def transform(self, T: np.ndarray) -> np.ndarray:
        """Express a metric transform in normalised coordinates: R' = R, t' = (R c + t − c) / s."""
        R, t = T[:3, :3], T[:3, 3]
        return make_transform(R, (R @ self.center + t - self.center) / self.scale)

    def denormalize_transform(self, T_norm: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`transform`: t = s t' + c − R c."""
        R, t = T_norm[:3, :3], T_norm[:3, 3]
        return make_transform(R, self.scale * t + self.center - R @ self.center)


def nn_tree(points: np.ndarray) -> cKDTree:
    """A k-d tree over (N, 3) points for exact nearest-neighbour queries.

    Sliding-midpoint splits (``balanced_tree=False``) rather than scipy's default median splits: on scans and
    rendered frames (clustered, surface-like points) queries run 2–3× faster, most of all for queries far
    from the cloud (a wrong estimate), where median splits made one chamfer of a 77k-point ToF frame take
    2.4 s against 1.0 s (measured, one core). The answers are the same: the search is exact either way.
    """
    from scipy.spatial import cKDTree  # here: `import regbench.geometry` stays light (scipy.spatial ~0.5 s)

    return cKDTree(points, balanced_tree=False, compact_nodes=False)
