"""The "GRPA off" point renderer of UR&R / PointMBF, on the windowed-pair machinery (docs/algorithms.md §6.5).

Each point covers the pixels whose centres lie strictly within ``radius`` px of its projection. Per pixel the
``k`` nearest points in depth are kept, weighted by w = clamp(exp(−d²/r²), 0, 0.99) with d the distance from
the projected point to the pixel centre, and composited by the normalised weighted sum Σ w f / Σ w, which
ignores the depth order among the kept points. Coverage marks the pixels with at least one point.
Differentiable w.r.t. the points (hence a pose applied to them) and their features; the pair set and the
depth order are constant within a call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from regbench.methods._gs.raster import sort_pairs, window_pairs


@dataclass(frozen=True)
class PointRender:
    """One view from the point renderer.

    Attributes:
        color: (H, W, C) normalised weighted sum of the point features (0 where uncovered).
        depth: (H, W) normalised weighted sum of the camera depths in metres (0 where uncovered).
        coverage: (H, W) bool, pixels with at least one point.
        n_pairs: (pixel, point) pairs within the radius, before the k-nearest cut.
    """

    color: torch.Tensor
    depth: torch.Tensor
    coverage: torch.Tensor
    n_pairs: int


def render_points(
    points: torch.Tensor,
    colors: torch.Tensor,
    K: torch.Tensor,
    H: int,
    W: int,
    T: torch.Tensor | None = None,
    radius: float = 2.0,
    k: int = 16,
    near: float = 0.2,
    weight_max: float = 0.99,
) -> PointRender:
    """Render (N, 3) points with (N, C) features into an H × W pinhole camera.

    Args:
        points: (N, 3) in metres, in the frame ``T`` maps from (the camera frame if T is None).
        colors: (N, C) features to composite.
        K: (3, 3) intrinsics (pixels, zero skew).
        H, W: image size in pixels.
        T: optional (4, 4) camera ← point-frame transform, x_cam = R p + t.
        radius: point radius in px.
        k: the nearest points in depth kept per pixel.
        near: points with z ≤ near (metres) are culled.
        weight_max: upper clamp of the weights.
    """
    pts = points if T is None else points @ T[:3, :3].transpose(0, 1) + T[:3, 3]
    x, y, z = pts.unbind(-1)
    valid = z > near
    zs = torch.where(valid, z, torch.ones_like(z))
    uv = torch.stack((K[0, 0] * x / zs + K[0, 2], K[1, 1] * y / zs + K[1, 2]), -1)
    # A pixel within r of the projection lies within ⌈r⌉ of its rounded centre (|p − round(u)| < r + ½).
    win = torch.full_like(z, math.ceil(radius), dtype=torch.int64)
    point, pixel = window_pairs(uv, win, valid, H, W)
    du = (pixel % W).to(pts.dtype) - uv[point, 0]
    dv = torch.div(pixel, W, rounding_mode="floor").to(pts.dtype) - uv[point, 1]
    d2 = du * du + dv * dv
    inside = d2.detach() < radius * radius
    point, pixel, d2 = point[inside], pixel[inside], d2[inside]
    n_pairs = int(point.shape[0])

    order, _, rank = sort_pairs(point, pixel, zs)
    nearest = rank < k
    sel = order[nearest]
    point, pixel = point[sel], pixel[sel]
    w = torch.clamp(torch.exp(-d2[sel] / (radius * radius)), min=0.0, max=weight_max)

    n_pix = H * W
    wsum = torch.zeros(n_pix, dtype=pts.dtype, device=pts.device).index_add(0, pixel, w)
    color = torch.zeros(n_pix, colors.shape[1], dtype=pts.dtype, device=pts.device)
    color = color.index_add(0, pixel, w[:, None] * colors[point])
    depth = torch.zeros(n_pix, dtype=pts.dtype, device=pts.device).index_add(0, pixel, w * zs[point])
    count = torch.zeros(n_pix, dtype=torch.int64, device=pts.device).index_add(
        0, pixel, torch.ones_like(pixel)
    )
    coverage = count > 0
    # w ≥ exp(−1) for every kept pair, so a covered pixel never divides by 0; uncovered ones stay 0.
    denom = torch.where(coverage, wsum, torch.ones_like(wsum))
    color = color / denom[:, None]
    depth = depth / denom
    return PointRender(color.reshape(H, W, -1), depth.reshape(H, W), coverage.reshape(H, W), n_pairs)
