"""Template Jacobians and the inverse-compositional Lucas–Kanade loop on global features
(docs/algorithms.md §3.2).

Template P_T (``p0``, regbench's target) and source P_S (``p1``), both pre-centred by the caller. The
Jacobian J = ∂φ(exp(ξ)·P_T)/∂ξ at ξ = 0, shape (B, K, 6), is computed once; then, from G = I,

    r = φ(G·P_S) − φ(P_T),   Δξ = −J⁺ r,   G ← exp(Δξ)·G,

until ‖Δξ‖ < xtol for every cloud of the batch or ``max_iter`` updates. G maps source → template, which
is regbench's target ← source. Everything is differentiable, so training back-propagates through the
unrolled loop, J and J⁺.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from regbench.methods._lk.pointnet import PointNet
from regbench.methods._lk.se3 import se3_exp, transform


def numerical_jacobian(
    phi: PointNet, p0: torch.Tensor, delta: torch.Tensor, f0: torch.Tensor | None = None
) -> torch.Tensor:
    """PointNetLK's backward difference J[:, :, k] = (φ(P_T) − φ(exp(−δ_k e_k)·P_T)) / δ_k.

    Args:
        phi: the feature extractor (in the mode the caller wants; eval for registration).
        p0: (B, N, 3) template points.
        delta: (6,) finite-difference steps (rad for ω, template units for v).
        f0: φ(p0) (B, K) when the caller has it (the IC loop needs it too), else computed here.

    Returns:
        (B, K, 6).
    """
    B, N, _ = p0.shape
    steps = se3_exp(-torch.diag(delta))  # (6, 4, 4)
    warped = p0[:, None] @ steps[None, :, :3, :3].transpose(-1, -2) + steps[None, :, None, :3, 3]
    f0 = phi(p0) if f0 is None else f0
    fw = phi(warped.reshape(B * 6, N, 3)).view(B, 6, -1)
    return ((f0[:, None, :] - fw) / delta[None, :, None]).transpose(1, 2)


def central_jacobian(phi: PointNet, p0: torch.Tensor, step: float) -> torch.Tensor:
    """Central differences (φ(exp(h e_k)P) − φ(exp(−h e_k)P)) / 2h, (B, K, 6): the test reference."""
    B, N, _ = p0.shape
    out = []
    for sign in (1.0, -1.0):
        steps = se3_exp(sign * step * torch.eye(6, dtype=p0.dtype, device=p0.device))
        warped = p0[:, None] @ steps[None, :, :3, :3].transpose(-1, -2) + steps[None, :, None, :3, 3]
        out.append(phi(warped.reshape(B * 6, N, 3)).view(B, 6, -1))
    return ((out[0] - out[1]) / (2 * step)).transpose(1, 2)


def analytic_jacobian(phi: PointNet, p0: torch.Tensor) -> torch.Tensor:
    """PointNetLK-revisited's closed-form J (eval-mode BN), same sign and shape (B, K, 6) as numerical.

    Per point, the chain rule through layer l is diag(1[y_l > 0]·s_l)·A_l (A_l the 1×1 conv weight, s_l
    the BN scale); the max-pool picks for channel k the arg-max point i*(k), so
    J_k = ∂φ_k/∂x_{i*} · [−[x_{i*}]× | I], the warp Jacobian of x ↦ exp(ξ)x at ξ = 0. All points are used;
    only the last layer is evaluated at the arg-max points, which keeps memory at O(B·K·C_{L−1}).
    """
    B, N, _ = p0.shape
    scales = phi.bn_scales()
    h = p0.transpose(1, 2)  # (B, 3, N)
    # M: per-point Jacobian of the current layer's output w.r.t. the point, (B, N, C, 3).
    M = torch.eye(3, dtype=p0.dtype, device=p0.device).expand(B, N, 3, 3)
    last = len(phi.convs) - 1
    for i, (conv, (s, c)) in enumerate(zip(phi.convs, scales, strict=True)):
        A = conv.weight[:, :, 0]  # (C_out, C_in)
        z = conv(h)
        y = s[None, :, None] * z + c[None, :, None]
        gain = (y > 0).to(p0.dtype) * s[None, :, None]  # (B, C_out, N)
        if i < last:
            M = gain.transpose(1, 2)[..., None] * torch.einsum("oc,bncd->bnod", A, M)
            h = torch.relu(y)
            continue
        feat = torch.relu(y)
        idx = feat.argmax(dim=2)  # (B, K): i*(k)
        M_at = M[torch.arange(B, device=p0.device)[:, None], idx]  # (B, K, C_in, 3)
        g_at = gain.gather(2, idx[..., None])[..., 0]  # (B, K)
        Jx = g_at[..., None] * torch.einsum("kc,bkcd->bkd", A, M_at)  # (B, K, 3)
        x_at = p0[torch.arange(B, device=p0.device)[:, None], idx]  # (B, K, 3)
        J_omega = torch.linalg.cross(x_at, Jx, dim=-1)  # u·(−[x]×) = (x × u)ᵀ
        return torch.cat((J_omega, Jx), dim=-1)
    raise ValueError("the network has no layers")


def pseudo_inverse(J: torch.Tensor) -> torch.Tensor:
    """J⁺ = (JᵀJ)⁻¹Jᵀ, (B, 6, K), through a solve (differentiable); a tiny ridge keeps it defined."""
    JtJ = J.transpose(1, 2) @ J
    ridge = 1e-10 * JtJ.diagonal(dim1=1, dim2=2).mean(-1).clamp_min(1e-30)
    eye = torch.eye(6, dtype=J.dtype, device=J.device)
    return torch.linalg.solve(JtJ + ridge[:, None, None] * eye, J.transpose(1, 2))


@dataclass
class ICResult:
    """What the loop produced.

    Attributes:
        G: (B, 4, 4) source → template estimates (in the centred frames).
        r: (B, K) the residual at the last evaluation; ``r_prev`` the one before (= r after one step).
        iterations: updates applied.
    """

    G: torch.Tensor
    r: torch.Tensor
    r_prev: torch.Tensor
    iterations: int


def inverse_compositional(
    phi: PointNet,
    p0: torch.Tensor,
    p1: torch.Tensor,
    J: torch.Tensor,
    *,
    max_iter: int,
    xtol: float,
    f0: torch.Tensor | None = None,
) -> ICResult:
    """Run the IC loop from G = I; ``p0`` (B, N, 3) template, ``p1`` (B, M, 3) source, J (B, K, 6);
    ``f0`` = φ(p0) (B, K) when the caller has it (one forward pass fewer), else computed here."""
    B = p0.shape[0]
    pinv = pseudo_inverse(J)
    f0 = phi(p0) if f0 is None else f0
    G = torch.eye(4, dtype=p0.dtype, device=p0.device).expand(B, 4, 4)
    r = phi(p1) - f0
    r_prev = r
    iterations = 0
    for _ in range(max_iter):
        dxi = -(pinv @ r[..., None])[..., 0]
        G = se3_exp(dxi) @ G
        iterations += 1
        r_prev, r = r, phi(transform(G, p1)) - f0
        if float(torch.linalg.vector_norm(dxi.detach(), dim=1).max()) < xtol:
            break
    return ICResult(G=G, r=r, r_prev=r_prev, iterations=iterations)
