"""Batched weighted Procrustes (Kabsch), UR&R's randomized weighted Procrustes (docs/algorithms.md §0, §6.4).

Poses map source → target (x_q = R x_p + t) and are (…, 4, 4) float64 tensors on the inputs' device.
"""

from __future__ import annotations

import numpy as np
import torch


def weighted_procrustes(p: torch.Tensor, q: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Least-squares rigid fit of q ≈ R p + t with weights w, batched over leading dims.

    Args:
        p, q: (..., M, 3) corresponding points in metres.
        w: (..., M) non-negative weights (linear weights: H = Σ wᵢ (pᵢ − p̄)(qᵢ − q̄)ᵀ).

    Returns:
        (..., 4, 4) float64 poses; the identity where the weights sum to 0.
    """
    p, q, w = p.to(torch.float64), q.to(torch.float64), w.to(torch.float64)
    wsum = w.sum(-1, keepdim=True)
    ok = wsum[..., 0] > 0
    wn = torch.where(wsum > 0, w / wsum.clamp(min=1e-300), torch.zeros_like(w))
    pc = (wn[..., None] * p).sum(-2)
    qc = (wn[..., None] * q).sum(-2)
    H = ((p - pc[..., None, :]) * wn[..., None]).transpose(-1, -2) @ (q - qc[..., None, :])
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(-1, -2)
    # Reflection guard: flip the last singular direction when det(V Uᵀ) < 0.
    d = torch.sign(torch.linalg.det(V @ U.transpose(-1, -2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    D = torch.ones(*d.shape, 3, dtype=torch.float64, device=p.device)
    D[..., 2] = d
    R = (V * D[..., None, :]) @ U.transpose(-1, -2)
    t = qc - (R @ pc[..., None])[..., 0]
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=torch.float64, device=p.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    eye = torch.eye(4, dtype=torch.float64, device=p.device).expand_as(T)
    return torch.where(ok[..., None, None], T, eye)


def apply(T: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Points p (..., M, 3) moved by poses T (..., 4, 4)."""
    return p @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


def residuals(T: torch.Tensor, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """‖T pᵢ − qᵢ‖ in metres: (..., M) for poses (..., 4, 4) and pairs (M, 3)."""
    return torch.linalg.vector_norm(apply(T, p.to(T.dtype)) - q.to(T.dtype), dim=-1)


def randomized_procrustes(
    p: torch.Tensor,
    q: torch.Tensor,
    w: torch.Tensor,
    rng: np.random.Generator,
    n_subsets: int = 100,
    ratio: float = 0.05,
) -> tuple[torch.Tensor, int, torch.Tensor]:
    """UR&R's randomized weighted Procrustes: fit random subsets, keep the lowest weighted residual's.

    Each of ``n_subsets`` subsets holds max(3, ⌊ratio · M⌋) distinct correspondences (drawn by ``rng``, on the
    CPU, so every device sees the same subsets); the score of a subset's pose is Σ wᵢ ‖T pᵢ − qᵢ‖ / Σ wᵢ
    over **all** M correspondences.

    Args:
        p, q: (M, 3) correspondences; w: (M,) weights ≥ 0.

    Returns:
        (best pose (4, 4) float64, its subset index, the (n_subsets,) scores).
    """
    m = int(p.shape[0])
    size = min(m, max(3, int(ratio * m)))
    idx = np.argsort(rng.random((n_subsets, m)), axis=1)[:, :size]
    sel = torch.as_tensor(idx, device=p.device)
    Ts = weighted_procrustes(p[sel], q[sel], w[sel])
    w64 = w.to(torch.float64)
    scores = (residuals(Ts, p, q) * w64).sum(-1) / w64.sum().clamp(min=1e-300)
    best = int(torch.argmin(scores))
    return Ts[best], best, scores
