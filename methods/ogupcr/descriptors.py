"""Training-free per-pixel descriptors: FPFH ‖ λ_c · colour histogram (docs/algorithms.md §6.2, option 1).

This replaces the paper's learned PointMBF backbone (KPConv + image U-Net): the descriptors are
**hand-crafted**, so results measure OG-UPCR's correspondence, OCID and GRPA stages on top of FPFH + colour,
not the seed's learned features.

Both parts are computed directly on the back-projected valid pixels (no voxel grid, so no two pixels share a
descriptor, which would make every Lowe ratio 1): normals over radius ``normal_factor · v`` oriented towards
the camera, FPFH over ``feature_factor · v`` (Open3D), and over the same neighbourhood a 1/d-weighted
histogram of the neighbours' colours, ``bins`` per channel in CIE-Lab or HSV, optionally standardised per
neighbourhood or per image first (:data:`COLOR_NORMALIZE`) so that a view's gain and bias do not move it.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from regbench.geometry import nn_tree
from regbench.methods.ogupcr.fpfh import fpfh_from_neighbours

COLOR_SPACES = ("lab", "hsv")
#: Colour normalisation before binning: raw (the colour space as it is), per image, or per neighbourhood (each
#: neighbourhood's channels standardised, which removes any affine change that is locally constant).
COLOR_NORMALIZE = ("raw", "image", "local")
#: Standardised values are binned over ±_Z_RANGE standard deviations.
_Z_RANGE = 2.5


def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB in [0, 1] → (N, 3) CIE-Lab (D65): L in [0, 100], a and b roughly in [−110, 110]."""
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack((116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]), 200 * (f[:, 1] - f[:, 2])), -1)


def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) RGB in [0, 1] → (N, 3) HSV, each in [0, 1] (hue as a fraction of a turn)."""
    mx, mn = rgb.max(1), rgb.min(1)
    c = mx - mn
    r, g, b = rgb.T
    safe = np.where(c > 0, c, 1.0)
    h = np.where(mx == r, ((g - b) / safe) % 6, np.where(mx == g, (b - r) / safe + 2, (r - g) / safe + 4))
    h = np.where(c > 0, h / 6.0, 0.0)
    s = np.where(mx > 0, c / np.where(mx > 0, mx, 1.0), 0.0)
    return np.stack((h, s, mx), -1)


def color_unit(rgb: np.ndarray, space: str) -> np.ndarray:
    """(N, 3) colours in ``space`` scaled so each channel roughly spans [0, 1]."""
    if space == "lab":
        lab = rgb_to_lab(rgb)
        lo, hi = np.array([0.0, -100.0, -100.0]), np.array([100.0, 100.0, 100.0])
        return (lab - lo) / (hi - lo)
    if space == "hsv":
        return rgb_to_hsv(rgb)
    raise ValueError(f"color space must be one of {COLOR_SPACES}, got {space!r}")


def _binned(unit: np.ndarray, bins: int) -> np.ndarray:
    return np.clip((unit * bins).astype(np.int64), 0, bins - 1)


def _z_unit(z: np.ndarray) -> np.ndarray:
    """Standardised values → [0, 1] over ±_Z_RANGE."""
    return (z + _Z_RANGE) / (2 * _Z_RANGE)


def color_bins(rgb: np.ndarray, space: str, bins: int, normalize: str = "raw") -> np.ndarray:
    """(N, 3) int bin index per channel, in 0..bins−1.

    ``normalize = "image"`` standardises each channel over the N colours first (mean 0, std 1, binned over
    ±2.5 std), so a global gain and bias of the image move no colour to another bin.
    """
    unit = color_unit(rgb, space)
    if normalize == "image":
        unit = _z_unit((unit - unit.mean(0)) / np.maximum(unit.std(0), 1e-6))
    elif normalize != "raw":
        raise ValueError(f"color normalisation must be raw or image here, got {normalize!r}")
    return _binned(unit, bins)


def neighbourhoods(
    points: np.ndarray, radius: float, max_nn: int, workers: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """(dist, nbr), both (N, k) with k = min(max_nn, N): each point's ≤ max_nn nearest neighbours within
    ``radius`` (itself first), sorted by distance, padded with index N and distance inf."""
    n = len(points)
    dist, nbr = nn_tree(points).query(points, k=min(max_nn, n), distance_upper_bound=radius, workers=workers)
    return dist.reshape(n, -1), nbr.reshape(n, -1)


def color_histograms(
    points: np.ndarray,
    rgb: np.ndarray,
    radius: float,
    max_nn: int,
    space: str,
    bins: int,
    floor: float,
    normalize: str = "raw",
    workers: int = 1,
    neighbours: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """(N, 3·bins) histograms of the neighbours' colours within ``radius`` (≤ ``max_nn`` nearest).

    Each neighbour at distance d adds 1 / max(d, floor) to its bin in each channel (the point itself counts
    at ``floor``). Rows are not normalised. ``normalize``: see :data:`COLOR_NORMALIZE`; ``local``
    standardises each channel over the point's neighbours (std floored at 1e-3 of the channel's range).
    ``neighbours``: the (dist, nbr) of :func:`neighbourhoods` for these arguments, if already at hand.
    """
    if normalize not in COLOR_NORMALIZE:
        raise ValueError(f"color normalisation must be one of {COLOR_NORMALIZE}, got {normalize!r}")
    n = len(points)
    dist, nbr = neighbours or neighbourhoods(points, radius, max_nn, workers)
    found = nbr < n
    count = found.sum(1)
    # The M found (point, neighbour) entries in row-major order: point i count[i] times, so per-point values
    # reach the entries by np.repeat and per-point sums are bincounts over `rows` (gathers by the row index
    # and the dense (N, k, 3) arrays with masks were ~3x slower). One channel at a time, on contiguous
    # arrays; every value is computed as before.
    rows = np.repeat(np.arange(n), count)
    cols = nbr[found]
    w = 1.0 / np.maximum(dist[found], floor)
    if normalize == "local":
        unit = color_unit(rgb, space).T.copy()  # (3, N)
        b = []
        for channel in unit:
            vals = np.take(channel, cols)
            mean = np.bincount(rows, vals, minlength=n) / count
            dev = vals - np.repeat(mean, count)
            var = np.bincount(rows, dev**2, minlength=n) / count
            b.append(_binned(_z_unit(dev / np.repeat(np.maximum(np.sqrt(var), 1e-3), count)), bins))
    else:
        b = [np.take(channel, cols) for channel in color_bins(rgb, space, bins, normalize).T.copy()]
    # bincount rather than np.add.at (an order of magnitude slower); each bin sums its neighbours in
    # neighbour order (the channels are disjoint bins, so listing them channel by channel changes nothing).
    flat = np.concatenate([rows * (3 * bins) + c * bins + b[c] for c in range(3)])
    hist = np.bincount(flat, weights=np.tile(w, 3), minlength=n * 3 * bins)
    return hist.reshape(n, 3 * bins)


def _unit_rows(x: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(x, axis=1, keepdims=True)
    return np.where(norm > 0, x / np.where(norm > 0, norm, 1.0), 0.0)


def pixel_descriptors(
    points: np.ndarray,
    rgb: np.ndarray,
    valid: np.ndarray,
    voxel: float = 0.025,
    normal_factor: float = 2.0,
    normal_max_nn: int = 30,
    feature_factor: float = 5.0,
    feature_max_nn: int = 100,
    color_weight: float = 1.0,
    color_space: str = "lab",
    bins: int = 8,
    color_normalize: str = "local",
    workers: int = 1,
) -> np.ndarray:
    """Unit descriptors [FPFH/‖FPFH‖ ; λ_c · hist/‖hist‖] / ‖·‖ of every pixel (zeros where invalid).

    Args:
        points: (N, 3) camera-frame points of all N = H·W pixels (metres); rgb: (N, 3) in [0, 1];
            valid: (N,) bool, depth > 0.
        voxel: the length unit v (m); normals over ``normal_factor · v``, FPFH and colours over
            ``feature_factor · v``.
        color_weight: λ_c (0 drops colour). color_normalize: see :data:`COLOR_NORMALIZE` (default ``local``,
            the registrar's).
        workers: threads of the colour neighbourhoods' k-d tree queries (FPFH runs on Open3D's pool).

    Returns:
        (N, 33 + 3·bins) float32.
    """
    keep = np.flatnonzero(valid)
    pts = points[keep]
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(normal_factor * voxel, normal_max_nn))
    # Camera-facing normals: FPFH depends on the sign, and the camera is the one viewpoint both views share.
    cloud.orient_normals_towards_camera_location(np.zeros(3))
    # One neighbour query serves FPFH and the colour histograms (the same ball, the same cap); FPFH is then
    # Open3D's arithmetic on those lists (fpfh.py), not Open3D's own two searches.
    neighbours = neighbourhoods(pts, feature_factor * voxel, feature_max_nn, workers)
    fpfh = fpfh_from_neighbours(pts, np.asarray(cloud.normals), neighbours[1], neighbours[0])
    parts = [_unit_rows(fpfh)]
    if color_weight > 0:
        hist = color_histograms(
            pts,
            rgb[keep],
            feature_factor * voxel,
            feature_max_nn,
            color_space,
            bins,
            0.5 * voxel,
            color_normalize,
            workers,
            neighbours,
        )
        parts.append(color_weight * _unit_rows(hist))
    desc = np.zeros((len(points), sum(p.shape[1] for p in parts)), dtype=np.float32)
    desc[keep] = _unit_rows(np.concatenate(parts, axis=1))
    return desc
