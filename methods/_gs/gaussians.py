"""One isotropic 3-D Gaussian per valid pixel of an RGB-D view (docs/algorithms.md §6.5 "Gaussians").

Pixel convention: pixel (row v, column u) has its centre at image coordinates (u, v) with integer u, v, so the
back-projection of pixel (v, u) with depth d is X = d · K⁻¹ [u, v, 1]ᵀ (docs/algorithms.md §6.1). The
rasteriser uses the same convention, so a view re-rendered into its own camera lands on its own pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Gaussians:
    """N isotropic Gaussians, in the frame of whatever camera last placed them.

    Attributes:
        means: (N, 3) centres in metres.
        colors: (N, C) colours (RGB in [0, 1] for C = 3).
        opacities: (N,) opacities o in (0, 1].
        radii: (N,) 3-D standard deviations r₃D in metres.
    """

    means: torch.Tensor
    colors: torch.Tensor
    opacities: torch.Tensor
    radii: torch.Tensor

    def __len__(self) -> int:
        return int(self.means.shape[0])

    def transformed(self, T: torch.Tensor) -> Gaussians:
        """The same Gaussians with means moved by the rigid (4, 4) ``T``: μ′ = R μ + t (radii unchanged)."""
        means = self.means @ T[:3, :3].transpose(0, 1) + T[:3, 3]
        return Gaussians(means, self.colors, self.opacities, self.radii)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Back-project every pixel: (H, W) depth in metres and (3, 3) intrinsics → (H, W, 3) camera points.

    X = d · K⁻¹ [u, v, 1]ᵀ with u the column and v the row index; zero depth lands at the camera origin.
    """
    H, W = depth.shape
    v, u = torch.meshgrid(
        torch.arange(H, dtype=depth.dtype, device=depth.device),
        torch.arange(W, dtype=depth.dtype, device=depth.device),
        indexing="ij",
    )
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # Zero skew is assumed throughout this package (the rasteriser's projection ignores K[0, 1] as well).
    return torch.stack(((u - cx) / fx * depth, (v - cy) / fy * depth, depth), -1)


def from_rgbd(
    rgb: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, opacity: float = 0.5, min_depth: float = 0.0
) -> Gaussians:
    """SplaTAM-style initialisation: one Gaussian per pixel with depth > ``min_depth`` (metres).

    Args:
        rgb: (H, W, C) colours in [0, 1].
        depth: (H, W) depth in metres; 0 marks a missing measurement.
        K: (3, 3) intrinsics of this view.
        opacity: o for every Gaussian; 0.5 = sigmoid(0), the paper's initial logit.
        min_depth: pixels at or below this depth get no Gaussian.

    Returns:
        Gaussians in this view's camera frame, r₃D = d / f̄ with f̄ = (f_x + f_y)/2 (one pixel wide at its own
        depth), in row-major pixel order of the valid pixels.
    """
    valid = depth > min_depth
    means = backproject(depth, K)[valid]
    colors = rgb[valid]
    f_mean = 0.5 * (K[0, 0] + K[1, 1])
    radii = depth[valid] / f_mean
    opacities = torch.full_like(radii, opacity)
    return Gaussians(means, colors, opacities, radii)
