"""Label-free distillation for og-upcr's learned backbone: dense pixel correspondences from a teacher's pose.

The seed's loss (:mod:`.unsupervised`) reaches the descriptors only through the Lowe weights of a few hundred
matches, and on a CPU budget of a few hundred steps it barely moves them (docs/training.md). This module
adds a denser signal that still reads no ground truth: the training-free og-upcr pipeline (hand-crafted
FPFH ‖ colour descriptors, RO, GL, GRPA) registers each training pair once; when GRPA's acceptance rule
keeps its pose, that pose maps every pixel of P with depth into Q, and a pixel whose reprojected depth agrees
with Q's depth (within ``tol_m`` + ``tol_rel`` · depth: not occluded, not off-screen) becomes a positive
pair. An InfoNCE loss over a seeded sample of those pairs pulls each positive together and pushes it from the
other sampled pixels (docs/algorithms.md §6.10, "distill").

Shapes: descriptors (N, D) unit rows per view, pixel indices row-major into the (H, W) grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional

from regbench.methods.ogupcr.network import camera_points

OBJECTIVES = ("render", "distill", "render+distill")


@dataclass(frozen=True)
class DistillSettings:
    """Settings of :func:`contrastive_loss` and :func:`pose_matches`.

    Attributes:
        samples: positive pairs drawn per view pair (fewer when fewer exist).
        temperature: InfoNCE temperature τ on cosine similarities.
        tol_m, tol_rel: depth agreement of a reprojected pixel, |d_Q − z| ≤ tol_m + tol_rel · z (m).
        min_matches: fewer positive pairs than this and the pair adds no distillation term.
    """

    samples: int = 1024
    temperature: float = 0.1
    tol_m: float = 0.03
    tol_rel: float = 0.03
    min_matches: int = 64


def pose_matches(
    depth_p: torch.Tensor,
    K_p: torch.Tensor,
    depth_q: torch.Tensor,
    K_q: torch.Tensor,
    T: torch.Tensor,
    settings: DistillSettings | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel pairs (i in P, j in Q) that the pose T (camera Q ← camera P) puts on the same surface.

    Args:
        depth_p, depth_q: (H, W) metres, 0 = invalid; K_p, K_q: (3, 3); T: (4, 4).

    Returns:
        (src, tgt): (M,) int64 row-major pixel indices, one per valid pixel of P that lands inside Q on a
        pixel with depth within the tolerance; each Q pixel appears at most once (the first P pixel).
    """
    s = settings or DistillSettings()
    H_q, W_q = depth_q.shape
    with torch.no_grad():
        pts = camera_points(depth_p[None], K_p[None])[0].reshape(-1, 3)
        src = torch.nonzero(depth_p.reshape(-1) > 0).squeeze(1)
        T = T.to(pts.dtype)
        x = pts[src] @ T[:3, :3].T + T[:3, 3]
        z = x[:, 2]
        front = z > 1e-6
        src, x, z = src[front], x[front], z[front]
        u = torch.round(K_q[0, 0] * x[:, 0] / z + K_q[0, 2]).to(torch.int64)
        v = torch.round(K_q[1, 1] * x[:, 1] / z + K_q[1, 2]).to(torch.int64)
        inside = (u >= 0) & (u < W_q) & (v >= 0) & (v < H_q)
        src, z, u, v = src[inside], z[inside], u[inside], v[inside]
        tgt = v * W_q + u
        d_q = depth_q.reshape(-1)[tgt]
        agree = (d_q > 0) & ((d_q - z).abs() <= s.tol_m + s.tol_rel * z)
        src, tgt = src[agree], tgt[agree]
        # One P pixel per Q pixel: a duplicate target would be its own negative in the loss.
        order = torch.argsort(tgt, stable=True)
        src, tgt = src[order], tgt[order]
        first = torch.ones_like(tgt, dtype=torch.bool)
        first[1:] = tgt[1:] != tgt[:-1]
        return src[first], tgt[first]


def contrastive_loss(
    fp: torch.Tensor,
    fq: torch.Tensor,
    src: torch.Tensor,
    tgt: torch.Tensor,
    generator: torch.Generator,
    settings: DistillSettings | None = None,
) -> torch.Tensor | None:
    """Symmetric InfoNCE over a sample of the positive pairs (src[k], tgt[k]); ``None`` when too few.

    Args:
        fp: (Np, D), fq: (Nq, D) unit descriptors; src, tgt: (M,) pixel indices from :func:`pose_matches`.
        generator: a CPU generator that draws the sample (seeded per batch: resumable, reproducible).

    Returns:
        A 0-d tensor: the mean of the P→Q and Q→P cross-entropies of the (n, n) similarity matrix / τ with
        the positives on its diagonal.
    """
    s = settings or DistillSettings()
    m = int(src.shape[0])
    if m < s.min_matches:
        return None
    n = min(s.samples, m)
    pick = torch.randperm(m, generator=generator)[:n].to(src.device)
    a, b = fp[src[pick]], fq[tgt[pick]]
    logits = a @ b.T / s.temperature
    labels = torch.arange(n, device=logits.device)
    return 0.5 * (functional.cross_entropy(logits, labels) + functional.cross_entropy(logits.T, labels))
