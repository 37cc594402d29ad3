"""Batched SE(3) exponential map in torch, twist ξ = (ω, v) with rotation first (docs/algorithms.md §0)."""

from __future__ import annotations

import torch

#: Below this angle (rad) the sinc-like coefficients use their Taylor expansions.
SMALL_ANGLE = 1e-4


def hat(omega: torch.Tensor) -> torch.Tensor:
    """Skew matrices [ω]× of (..., 3) vectors: (..., 3, 3)."""
    o1, o2, o3 = omega.unbind(-1)
    zero = torch.zeros_like(o1)
    rows = (
        torch.stack((zero, -o3, o2), -1),
        torch.stack((o3, zero, -o1), -1),
        torch.stack((-o2, o1, zero), -1),
    )
    return torch.stack(rows, -2)


def _coefficients(theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """sin θ/θ, (1 − cos θ)/θ², (θ − sin θ)/θ³, each with a Taylor branch near 0 (gradients stay finite)."""
    small = theta < SMALL_ANGLE
    safe = torch.where(small, torch.ones_like(theta), theta)
    t2 = theta * theta
    a = torch.where(small, 1 - t2 / 6, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - t2 / 24, (1 - torch.cos(safe)) / (safe * safe))
    c = torch.where(small, 1 / 6 - t2 / 120, (safe - torch.sin(safe)) / (safe * safe * safe))
    return a, b, c


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """exp of twists (..., 6) → (..., 4, 4) rigid transforms: R by Rodrigues, t = V v."""
    omega, v = xi[..., :3], xi[..., 3:]
    theta = torch.linalg.vector_norm(omega, dim=-1)
    a, b, c = (x[..., None, None] for x in _coefficients(theta))
    W = hat(omega)
    W2 = W @ W
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand_as(W)
    R = eye + a * W + b * W2
    V = eye + b * W + c * W2
    t = (V @ v[..., None])[..., 0]
    bottom = torch.zeros(*xi.shape[:-1], 1, 4, dtype=xi.dtype, device=xi.device)
    bottom[..., 0, 3] = 1
    return torch.cat((torch.cat((R, t[..., None]), -1), bottom), -2)


def transform(G: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply (B, 4, 4) transforms to (B, N, 3) points."""
    return points @ G[:, :3, :3].transpose(1, 2) + G[:, None, :3, 3]
