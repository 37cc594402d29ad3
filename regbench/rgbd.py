"""RGB-D frames: a colour image, a metric depth map and the pinhole intrinsics that tie them to 3-D.

Conventions (docs/architecture.md, "RGB-D frames"):

* ``color`` is (H, W, 3) float64 RGB in [0, 1]; ``depth`` is (H, W) float64 metres with 0 = invalid.
* ``K`` is the 3×3 pinhole matrix of the *depth* image, zero skew. Pixel (row v, column u) has its centre
  at image coordinates (u, v) for integer u, v, so a camera-frame point X = d · K⁻¹ [u, v, 1]ᵀ.
* ``T_world_cam`` (optional) maps camera coordinates into the sequence's world frame (camera-to-world, the
  convention of TUM ``groundtruth.txt``, Redwood ``trajectory.log`` and ScanNet ``pose/*.txt``).
* ``T_cloud_cam`` maps camera coordinates into the coordinates of the pair's point cloud. It is the
  identity for a frame as loaded; a rigid perturbation of the pair's source cloud composes onto it, so the
  frame and its cloud stay consistent (:meth:`RGBDFrame.moved`).

The pair convention is that of :class:`regbench.types.Pair`: with camera-to-world poses of a source and a
target view, ``T_gt = inv(T_world_target) @ T_world_source`` (target ← source).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from regbench.cloud import PointCloud
from regbench.errors import InvalidInputError
from regbench.geometry import as_rigid_transform, transform_points


def _image(value: Any, name: str, *, channels: int | None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name}: cannot be read as a float array ({exc})") from exc
    want = 2 if channels is None else 3
    if arr.ndim != want or (channels is not None and arr.shape[2] != channels) or min(arr.shape[:2]) < 1:
        shape = "(H, W)" if channels is None else f"(H, W, {channels})"
        raise InvalidInputError(f"{name}: has shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(
            f"{name}: {int(np.count_nonzero(~np.isfinite(arr)))} values are NaN or infinite"
        )
    arr.setflags(write=False)
    return arr


def intrinsics_matrix(value: Any, name: str = "K") -> np.ndarray:
    """Validate a 3×3 pinhole matrix (positive focal lengths, zero skew, last row [0, 0, 1])."""
    try:
        K = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name}: cannot be read as a 3×3 matrix ({exc})") from exc
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise InvalidInputError(f"{name}: must be a finite 3×3 matrix, got shape {K.shape}")
    if not (K[0, 0] > 0 and K[1, 1] > 0) or K[0, 1] != 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise InvalidInputError(
            f"{name}: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {K.tolist()}"
        )
    K.setflags(write=False)
    return K


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    """One RGB-D view.

    Attributes:
        color: (H, W, 3) float64 RGB in [0, 1], registered to the depth image.
        depth: (H, W) float64 metres; 0 marks an invalid pixel (no return, out of range).
        K: (3, 3) float64 intrinsics of the depth image (pixels).
        T_world_cam: optional (4, 4) camera-to-world pose of the sequence (``None`` when unknown).
        T_cloud_cam: (4, 4) camera → cloud coordinates (identity unless the pair was moved).
        frame_id: the frame's name in its sequence (e.g. ``"000120"``), for messages and records.
    """

    color: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_world_cam: np.ndarray | None = None
    T_cloud_cam: np.ndarray | None = None
    frame_id: str = ""

    def __post_init__(self) -> None:
        where = f"frame {self.frame_id}: " if self.frame_id else ""
        depth = _image(self.depth, f"{where}depth", channels=None)
        color = _image(self.color, f"{where}color", channels=3)
        if color.shape[:2] != depth.shape:
            raise InvalidInputError(
                f"{where}color is {color.shape[1]}×{color.shape[0]} px "
                f"but depth is {depth.shape[1]}×{depth.shape[0]} px"
            )
        if color.min() < 0.0 or color.max() > 1.0:
            raise InvalidInputError(f"{where}color: values must lie in [0, 1]")
        if depth.min() < 0.0:
            raise InvalidInputError(f"{where}depth: {int((depth < 0).sum())} pixels are negative")
        object.__setattr__(self, "depth", depth)
        object.__setattr__(self, "color", color)
        object.__setattr__(self, "K", intrinsics_matrix(self.K, f"{where}K"))
        for name in ("T_world_cam", "T_cloud_cam"):
            value = getattr(self, name)
            if name == "T_cloud_cam" and value is None:
                value = np.eye(4)
            if value is not None:
                T = np.array(as_rigid_transform(value, f"{where}{name}"), dtype=np.float64)
                T.setflags(write=False)
                object.__setattr__(self, name, T)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in pixels."""
        return (int(self.depth.shape[0]), int(self.depth.shape[1]))

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool, depth > 0."""
        return self.depth > 0

    def camera_points(self) -> np.ndarray:
        """(H·W, 3) back-projected points of **every** pixel in camera coordinates, row-major.

        Invalid pixels (depth 0) land at the camera origin, as UR&R's grid does; use :attr:`valid` to drop
        them.
        """
        h, w = self.shape
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        z = self.depth
        x = (u - self.K[0, 2]) / self.K[0, 0] * z
        y = (v - self.K[1, 2]) / self.K[1, 1] * z
        return np.stack([x, y, z], axis=-1).reshape(-1, 3)

    def to_cloud(self) -> PointCloud:
        """The valid pixels as a coloured cloud in the pair's cloud coordinates (metres), row-major order."""
        keep = self.valid.reshape(-1)
        pts = self.camera_points()[keep]
        return PointCloud(transform_points(self.T_cloud_cam, pts), colors=self.color.reshape(-1, 3)[keep])

    def moved(self, T: np.ndarray) -> RGBDFrame:
        """The same frame whose cloud is moved by the rigid ``T`` (cloud coordinates ← cloud coordinates)."""
        T = as_rigid_transform(T, "moved: T")
        return RGBDFrame(
            self.color, self.depth, self.K, self.T_world_cam, T @ self.T_cloud_cam, self.frame_id
        )

    def resized(self, height: int, width: int | None = None) -> RGBDFrame:
        """Resample to ``height × width`` (``width`` defaults to ``height``), with K rescaled to match.

        Depth is sampled by nearest neighbour (averaging depth across an edge invents surfaces); colour is
        box-averaged over each output pixel's footprint when shrinking, nearest when enlarging. The pixel
        centre convention is kept: output pixel centre u' maps to input coordinate (u' + ½)·W/W' − ½.
        """
        width = height if width is None else width
        for name, n in (("height", height), ("width", width)):
            if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
                raise InvalidInputError(f"resize: {name} must be an integer ≥ 1, got {n!r}")
        h, w = self.shape
        sy, sx = h / height, w / width
        rows = np.clip(np.floor((np.arange(height) + 0.5) * sy).astype(int), 0, h - 1)
        cols = np.clip(np.floor((np.arange(width) + 0.5) * sx).astype(int), 0, w - 1)
        depth = self.depth[np.ix_(rows, cols)]
        color = (
            _box_resize(self.color, height, width) if (sy > 1 or sx > 1) else self.color[np.ix_(rows, cols)]
        )
        K = np.array(self.K, dtype=np.float64)
        K[0, 0] /= sx
        K[1, 1] /= sy
        K[0, 2] = (K[0, 2] + 0.5) / sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) / sy - 0.5
        return RGBDFrame(color, depth, K, self.T_world_cam, self.T_cloud_cam, self.frame_id)


def _box_resize(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W, C) → (height, width, C) by averaging each output pixel's footprint (area-weighted)."""

    def weights(n_in: int, n_out: int) -> np.ndarray:
        edges = np.linspace(0.0, n_in, n_out + 1)
        lo, hi = edges[:-1, None], edges[1:, None]
        cells = np.arange(n_in)[None, :]
        overlap = np.clip(np.minimum(hi, cells + 1) - np.maximum(lo, cells), 0.0, None)
        return overlap / overlap.sum(axis=1, keepdims=True)

    wy = weights(image.shape[0], height)
    wx = weights(image.shape[1], width)
    # One axis at a time (a three-operand einsum would contract both at once: O(H·W·h·w) operations).
    out = np.tensordot(wx, np.tensordot(wy, image, axes=(1, 0)), axes=(1, 1)).transpose(1, 0, 2)
    return np.clip(out, 0.0, 1.0)


def relative_pose(source: RGBDFrame, target: RGBDFrame) -> np.ndarray | None:
    """target ← source from the two camera-to-world poses, or ``None`` when either pose is unknown."""
    if source.T_world_cam is None or target.T_world_cam is None:
        return None
    return np.linalg.inv(target.T_world_cam) @ source.T_world_cam
