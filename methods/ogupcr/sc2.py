"""GL: SC² inlier detection with seed NMS, two-stage consensus and post-refinement (docs/algorithms.md §6.4).

After Chen et al., "SC²-PCR" (CVPR 2022), with OG-UPCR's change of seeding by non-maximum suppression over
the source coordinates, ranked by the RO weights. All matrices are (M, M) torch tensors on the inputs'
device (M = |C_f| ≈ 400), in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from regbench.methods.ogupcr.procrustes import residuals, weighted_procrustes


def length_differences(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """d_ij = | ‖pᵢ − pⱼ‖ − ‖qᵢ − qⱼ‖ | (metres), (M, M) for (M, 3) matched points."""
    return (torch.cdist(p, p) - torch.cdist(q, q)).abs()


def compatibility(d: torch.Tensor, d_thr: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Hard C = 1[d < d_thr] and soft SC = max(0, 1 − d²/d_thr²), both (M, M) with the diagonal zeroed."""
    eye = torch.eye(d.shape[0], dtype=torch.bool, device=d.device)
    hard = ((d < d_thr) & ~eye).to(torch.float64)
    soft = (1.0 - d.to(torch.float64) ** 2 / d_thr**2).clamp(min=0.0).masked_fill(eye, 0.0)
    return hard, soft


def second_order(hard: torch.Tensor) -> torch.Tensor:
    """SC²_ij = C_ij · Σ_k C_ik C_kj: the elementwise product of C and C²."""
    return hard * (hard @ hard)


def leading_eigenvector(M: torch.Tensor, iterations: int = 10) -> torch.Tensor:
    """Power iteration on a batch of non-negative symmetric (…, n, n) matrices; (…, n) with entries ≥ 0.

    Starts from the all-ones vector and stops early once an iterate equals the previous one (allclose).
    """
    v = torch.ones(*M.shape[:-1], dtype=M.dtype, device=M.device)
    for _ in range(iterations):
        nxt = (M @ v[..., None])[..., 0]
        nxt = nxt / torch.linalg.vector_norm(nxt, dim=-1, keepdim=True).clamp(min=1e-300)
        if torch.allclose(nxt, v):
            return nxt
        v = nxt
    return v


def nms_seeds(points: torch.Tensor, confidence: torch.Tensor, radius: float, max_seeds: int) -> torch.Tensor:
    """Seeds by non-maximum suppression: local confidence maxima within ``radius`` (m) of the source points.

    A correspondence is a candidate when its confidence is ≥ that of every correspondence whose source
    point lies within ``radius``; the candidates are ranked by confidence (stable order on ties) and the
    first ``max_seeds`` kept. Returns (S,) int64 indices.
    """
    near = torch.cdist(points, points) < radius
    beaten = near & (confidence[None, :] > confidence[:, None])
    cand = torch.nonzero(~beaten.any(1)).squeeze(1)
    order = torch.sort(confidence[cand], descending=True, stable=True).indices
    return cand[order[:max_seeds]]


@dataclass(frozen=True)
class GLResult:
    """Outcome of :func:`sc2_register`.

    Attributes:
        T: (4, 4) float64 pose, target ← source.
        n_seeds: hypotheses tried; n_inliers: inliers of the final pose over all of C_f (< τ_in).
        refine_iterations: post-refinement rounds run.
        best_seed: index (into C_f) of the winning hypothesis's seed; -1 when there was none.
    """

    T: torch.Tensor
    n_seeds: int
    n_inliers: int
    refine_iterations: int
    best_seed: int


def sc2_register(
    p: torch.Tensor,
    q: torch.Tensor,
    confidence: torch.Tensor,
    d_thr: float = 0.10,
    nms_radius: float = 0.10,
    seed_ratio: float = 0.2,
    seed_confidence: str = "weights",
    k1: int = 30,
    k2: int = 20,
    inlier_tau: float = 0.10,
    refine_iterations: int = 20,
) -> GLResult:
    """SC² hypotheses from NMS seeds, the one with most inliers, then iterative re-weighted refinement.

    Args:
        p, q: (M, 3) matched points of C_f (m); confidence: (M,) RO weights (seed ranking).
        d_thr: compatibility threshold (m); nms_radius: seed suppression radius (m).
        seed_ratio: at most ⌊seed_ratio · M⌋ seeds (at least 1).
        seed_confidence: ``weights`` (the RO weights, the paper) or ``eigenvector`` (SC2-PCR: the leading
            eigenvector of the soft SC matrix).
        k1, k2: consensus sizes of the two stages (capped at M).
        inlier_tau: inlier distance ‖T p − q‖ < τ_in (m), for scoring and refinement.
        refine_iterations: at most this many refinement rounds; stops when the inlier count is unchanged.
    """
    p, q = p.to(torch.float64), q.to(torch.float64)
    m = int(p.shape[0])
    hard, soft = compatibility(length_differences(p, q), d_thr)
    conf = leading_eigenvector(soft) if seed_confidence == "eigenvector" else confidence.to(torch.float64)
    seeds = nms_seeds(p, conf, nms_radius, max(1, int(seed_ratio * m)))
    k1, k2 = min(k1, m), min(k2, m, k1)
    sc2 = second_order(hard)[seeds]
    # The seed heads its own consensus set: SC² of a row with itself is its degree, not a compatibility.
    sc2[torch.arange(len(seeds), device=p.device), seeds] = float("inf")
    first = torch.topk(sc2, k=k1, dim=1).indices  # (S, k1), the seed first
    local = hard[first[:, :, None], first[:, None, :]]  # (S, k1, k1)
    local_sc2 = local * (local @ local)
    score = local_sc2[:, 0, :].clone()
    score[:, 0] = float("inf")
    second = torch.gather(first, 1, torch.topk(score, k=k2, dim=1).indices)  # (S, k2)
    w = leading_eigenvector(soft[second[:, :, None], second[:, None, :]])
    w = w / w.sum(-1, keepdim=True).clamp(min=1e-300)
    hyps = weighted_procrustes(p[second], q[second], w)
    counts = (residuals(hyps, p, q) < inlier_tau).sum(-1)
    best = int(torch.argmax(counts))
    T, n_in = hyps[best], int(counts[best])
    rounds = 0
    for _ in range(refine_iterations):
        d = residuals(T, p, q)
        inl = d < inlier_tau
        if int(inl.sum()) < 3:
            break
        rounds += 1
        T = weighted_procrustes(p, q, torch.where(inl, 1.0 / (1.0 + (d / inlier_tau) ** 2), 0.0))
        new = int((residuals(T, p, q) < inlier_tau).sum())
        if new == n_in:
            break
        n_in = new
    n_in = int((residuals(T, p, q) < inlier_tau).sum())
    return GLResult(T, len(seeds), n_in, rounds, int(seeds[best]))
