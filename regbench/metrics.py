"""Registration metrics, each declared with a name, a unit and a direction (docs/algorithms.md §7).

GT metrics compare the estimate with the ground truth; GT-free metrics (chamfer, hit rate, inlier RMSE)
compare the registered source with the target. Every value becomes one row of the long metrics table
(record, metric, value, unit, parameter), so one record can carry hit rate at several τ.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from regbench.geometry import invert, nn_tree, rotation_error_deg, transform_points, translation_error
from regbench.rgbd import RGBDFrame
from regbench.types import MetricValue, Pair

if TYPE_CHECKING:  # only an annotation here: `regbench report` never loads scipy.spatial (~0.5 s)
    from scipy.spatial import cKDTree


@dataclass(frozen=True)
class MetricSpec:
    """A metric's declaration: ``direction`` says whether lower or higher values are better."""

    name: str
    unit: str
    direction: Literal["lower", "higher"]
    needs_gt: bool
    doc: str


METRICS: dict[str, MetricSpec] = {
    m.name: m
    for m in (
        MetricSpec("rre_deg", "deg", "lower", True, "geodesic rotation error between estimate and GT"),
        MetricSpec("rte_m", "m", "lower", True, "translation error ‖t_est − t_gt‖"),
        MetricSpec("rte_norm", "1", "lower", True, "translation error divided by the pair scale"),
        MetricSpec(
            "rmse_gt_m", "m", "lower", True, "sqrt of the mean ‖T̂p − T*p‖² over source points (GT residual)"
        ),
        MetricSpec(
            "rmse_3dmatch_m",
            "m",
            "lower",
            True,
            "3DMatch RMSE over GT correspondences, approximated with the gt.info information matrix",
        ),
        MetricSpec(
            "chamfer_m",
            "m",
            "lower",
            False,
            "½·(mean source→target + mean target→source NN distance), unsquared, registered source",
        ),
        MetricSpec(
            "chamfer_urr",
            "m2",
            "lower",
            True,
            "UR&R/PointMBF/OG-UPCR chamfer: squared NN distances between the joint cloud of both RGB-D "
            "frames (every pixel) placed by the estimate and by the GT, in view-0 (source) coordinates",
        ),
        MetricSpec(
            "chamfer_urr_x1e3",
            "1e-3 m2",
            "lower",
            True,
            "chamfer_urr × 1000, the value the UR&R/OG-UPCR tables print as 'mm' (the unit is 10⁻³ m²)",
        ),
        MetricSpec(
            "hit_rate",
            "1",
            "higher",
            False,
            "fraction of registered source points with a target point within τ",
        ),
        MetricSpec(
            "inlier_rmse_m",
            "m",
            "lower",
            False,
            "RMS distance of the source points counted by hit_rate (at τ)",
        ),
    )
}


#: Registrar-declared values (``RegistrarInfo.values``) of the stores read in this process: name →
#: direction. Filled by :meth:`RecordStore.metrics_frame`; summaries show these like metrics.
REGISTRAR_VALUES: dict[str, str] = {}


def declare_values(directions: dict[str, str]) -> None:
    """Note registrar-declared values (name → ``lower`` / ``higher``) so summaries and tables show them."""
    REGISTRAR_VALUES.update(directions)


def metric_direction(name: str) -> str | None:
    """``lower`` / ``higher`` for a built-in metric or a registrar-declared value, else None."""
    spec = METRICS.get(name)
    return spec.direction if spec else REGISTRAR_VALUES.get(name)


def metric_key(metric: str, param: float | None) -> str:
    """The column name of a metric in wide tables: ``name``, or ``name@param`` (e.g. ``hit_rate@0.05``)."""
    return (
        metric if param is None or (isinstance(param, float) and np.isnan(param)) else f"{metric}@{param:g}"
    )


#: Columns of the record that summaries treat like metrics.
TIME_COLUMNS: dict[str, str] = {"time_register_s": "s", "time_setup_s": "s"}


def rre_deg(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """Rotation error in degrees (geodesic, accurate near 0°)."""
    return rotation_error_deg(T_est[:3, :3], T_gt[:3, :3])


def rte_m(T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """Translation error in the transforms' unit (metres)."""
    return translation_error(T_est, T_gt)


def rmse_gt(source_points: np.ndarray, T_est: np.ndarray, T_gt: np.ndarray) -> float:
    """sqrt(mean ‖T̂p − T*p‖²) over (N,3) source points, in metres."""
    d = transform_points(T_est, source_points) - transform_points(T_gt, source_points)
    return float(np.sqrt(np.mean(np.einsum("ij,ij->i", d, d))))


def chamfer(source_points: np.ndarray, target_points: np.ndarray, T: np.ndarray) -> float:
    """Symmetric mean of unsquared nearest-neighbour distances between T·source and target, in metres.

    ½ · (mean_{p} min_q ‖Tp − q‖ + mean_{q} min_p ‖Tp − q‖).
    """
    moved = transform_points(T, source_points)
    d_st, _ = nn_tree(target_points).query(moved, k=1, workers=-1)
    return _chamfer_from(d_st, moved, target_points)


def _chamfer_from(d_st: np.ndarray, moved: np.ndarray, target_points: np.ndarray) -> float:
    """:func:`chamfer` given the (N,) source → target NN distances of the moved (N,3) source."""
    d_ts, _ = nn_tree(moved).query(target_points, k=1, workers=-1)
    return float(0.5 * (d_st.mean() + d_ts.mean()))


def _mean_sq_nn(queries: np.ndarray, reference: np.ndarray) -> float:
    """Σ over the (M,3) ``queries`` (with multiplicity) of the squared distance to the nearest (K,3)
    ``reference`` point. Both are deduplicated first: invalid pixels all sit on a camera centre, and a
    k-d tree over thousands of identical points degrades to a linear scan."""
    ref = np.unique(reference, axis=0)
    uq, counts = np.unique(queries, axis=0, return_counts=True)
    d, _ = nn_tree(ref).query(uq, k=1, workers=-1)
    return float(np.sum(counts * d * d))


def chamfer_urr(
    source_frame: RGBDFrame, target_frame: RGBDFrame, T_est: np.ndarray, T_gt: np.ndarray
) -> float:
    """The UR&R / PointMBF / OG-UPCR chamfer of an estimate, in m² (docs/algorithms.md §7).

    View 0 is the **source** frame and view 1 the target: UR&R's Rt maps view 0 into view 1, and our T maps
    source into target, so Rt = T. Both sets live in view-0 (source cloud) coordinates: every H·W pixel of
    view 0 (``camera_points``, invalid ones at the camera centre) placed by its ``T_cloud_cam``, plus every
    pixel of view 1 placed by ``T_cloud_cam`` and then mapped by inv(T): inv(T_est) for the predicted set P,
    inv(T_gt) for the GT set G. The value is mean_{p∈P} min_{g∈G} ‖p − g‖² + mean_{g∈G} min_{p∈P} ‖p − g‖²
    (PyTorch3D ``chamfer_distance`` defaults: squared, mean per direction, summed).

    View 0's points are in both sets, so their NN distance is exactly 0 and only view 1's points are
    queried; the means still divide by the full count, |P| = |G| = H₀W₀ + H₁W₁.
    """
    view0 = transform_points(source_frame.T_cloud_cam, source_frame.camera_points())
    view1 = transform_points(target_frame.T_cloud_cam, target_frame.camera_points())
    pred1 = transform_points(invert(T_est), view1)
    gt1 = transform_points(invert(T_gt), view1)
    pred, gt = np.vstack([view0, pred1]), np.vstack([view0, gt1])
    n = len(pred)
    return (_mean_sq_nn(pred1, gt) + _mean_sq_nn(gt1, pred)) / n


def hit_rate_and_inlier_rmse(
    source_points: np.ndarray,
    target_points: np.ndarray,
    T: np.ndarray,
    tau: float,
    *,
    tree: cKDTree | None = None,
) -> tuple[float, float]:
    """Open3D ``evaluate_registration`` semantics, computed here.

    Returns ``(fitness, inlier_rmse)``: the fraction of the (N,3) source points whose transformed position
    has a target neighbour within ``tau`` metres, and the RMS of those neighbour distances (0 when none).
    """
    tree = tree if tree is not None else nn_tree(target_points)
    d, _ = tree.query(transform_points(T, source_points), k=1, distance_upper_bound=tau, workers=-1)
    return _hit_rate_from(d, tau)


def _hit_rate_from(d: np.ndarray, tau: float) -> tuple[float, float]:
    """:func:`hit_rate_and_inlier_rmse` given the (N,) NN distances of the moved source points (exact
    ones, or ``inf`` beyond a bound ≥ ``tau``)."""
    inliers = d <= tau  # inf (no neighbour within a bound) is never ≤ tau
    n = int(inliers.sum())
    if n == 0:
        return 0.0, 0.0
    return n / len(d), float(np.sqrt(np.mean(d[inliers] ** 2)))


def rmse_3dmatch(T_est: np.ndarray, T_gt: np.ndarray, info: np.ndarray) -> float:
    """3DMatch's RMSE estimate: sqrt(ξᵀ Σ ξ / Σ₀₀) with ξ = (t, q_xyz) of inv(T_gt)·T_est.

    ``info`` is the (6,6) information matrix of the pair from ``gt.info``; the registration-recall
    threshold of the classic protocol is 0.2 m on this value.
    """
    delta = invert(T_gt) @ T_est
    q = _quaternion_wxyz(delta[:3, :3])
    xi = np.concatenate([delta[:3, 3], q[1:]])
    return float(np.sqrt(max(xi @ info @ xi / info[0, 0], 0.0)))


def _quaternion_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0, of a (3,3) rotation (Shepperd's method)."""
    m = R
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = np.empty(4)
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    return q if q[0] >= 0 else -q


def compute_metrics(pair: Pair, T_est: np.ndarray, *, taus: Sequence[float]) -> list[MetricValue]:
    """Every metric that applies to ``pair`` for the estimate ``T_est``.

    Hit rate and inlier RMSE are computed at each τ in ``taus`` (metres) and carry τ as their parameter.
    GT metrics are left out when the pair has no ground truth; ``rmse_3dmatch_m`` needs
    ``pair.extras["gt_info"]``; ``chamfer_urr`` (and its ×10³ twin) needs the pair's RGB-D frames.
    """
    src, tgt = pair.source.points, pair.target.points
    out: list[MetricValue] = []

    def add(name: str, value: float, param: float | None = None) -> None:
        out.append(MetricValue(name, float(value), METRICS[name].unit, param))

    if pair.T_gt is not None:
        add("rre_deg", rre_deg(T_est, pair.T_gt))
        rte = rte_m(T_est, pair.T_gt)
        add("rte_m", rte)
        if pair.scale:
            add("rte_norm", rte / pair.scale)
        add("rmse_gt_m", rmse_gt(src, T_est, pair.T_gt))
        info = pair.extras.get("gt_info")
        if info is not None:
            add("rmse_3dmatch_m", rmse_3dmatch(T_est, pair.T_gt, np.asarray(info, dtype=np.float64)))
        if pair.has_rgbd:
            assert pair.source_rgbd is not None and pair.target_rgbd is not None  # has_rgbd says so
            cd = chamfer_urr(pair.source_rgbd, pair.target_rgbd, T_est, pair.T_gt)
            add("chamfer_urr", cd)
            add("chamfer_urr_x1e3", 1e3 * cd)
    # One exact source → target query serves the chamfer and every τ's hit rate (a bounded query per τ
    # would find the same neighbours again).
    moved = transform_points(T_est, src)
    d_st, _ = nn_tree(tgt).query(moved, k=1, workers=-1)
    add("chamfer_m", _chamfer_from(d_st, moved, tgt))
    for tau in taus:
        fitness, rmse = _hit_rate_from(d_st, float(tau))
        add("hit_rate", fitness, float(tau))
        add("inlier_rmse_m", rmse, float(tau))
    return out
