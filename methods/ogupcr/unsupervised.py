"""The unsupervised loss of OG-UPCR / UR&R, differentiable end to end (docs/algorithms.md §6.6, §6.10).

Per view pair (P, Q) of a :class:`PairBatch`: network descriptors → Lowe-ratio matches, top k both ways, with
weights w = 1 − d₁/d₂ (d = 1 − cos) recomputed *with gradients* from the two nearest descriptors → a weighted
Procrustes fit T (P-frame → Q-frame, x_Q = R x_P + t) that is differentiable in w → each view rendered from
the other under T (the UR&R/PointMBF point renderer, or GRPA's Gaussian rasteriser) → masked L1 colour
(after GRPA's photometric adaptation exp(α)·R + β) and depth losses, plus the correspondence loss
L_corr = Σ w̃ ‖T p − q‖ with w̃ = w / Σ w. No ground-truth pose is read anywhere: the only pose is the
estimate, and a batch's ``T_gt`` exists for validation metrics outside this module.

Every tensor stays on the batch's device. The discrete choices (which matches, which Procrustes subset,
which pixels a point covers, the masks, α and β) are taken on detached values, as in UR&R.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from regbench.methods._gs.gaussians import from_rgbd
from regbench.methods._gs.points import render_points
from regbench.methods._gs.raster import RasterSettings
from regbench.methods._gs.refine import adapt, cross_render, inverse_rigid
from regbench.methods.ogupcr.matching import top_k_both_ways
from regbench.methods.ogupcr.network import camera_points
from regbench.methods.ogupcr.procrustes import apply, randomized_procrustes, weighted_procrustes
from regbench.rgbd import RGBDFrame, relative_pose

RENDERERS = ("points", "gaussians")
FITS = ("procrustes", "randomized")
PHOTOMETRIC = ("fit", "none")
CORR_FORMS = ("l1", "squared")
#: Bounds of the fitted gain exp(α) (a fit on a few pixels must not blow the rendering up or zero it).
_GAIN_RANGE = (0.25, 4.0)


@dataclass(frozen=True, eq=False)
class PairBatch:
    """B view pairs, P (source) and Q (target), as batched tensors on one device.

    Attributes:
        rgb_p, rgb_q: (B, H, W, 3) colour in [0, 1].
        depth_p, depth_q: (B, H, W) metres, 0 = invalid.
        K_p, K_q: (B, 3, 3) intrinsics.
        T_gt: optional (B, 4, 4) float64 ground truth Q ← P, for validation metrics only; the loss never
            reads it (tests/methods/test_ogupcr_network.py replaces it by garbage).
    """

    rgb_p: torch.Tensor
    depth_p: torch.Tensor
    K_p: torch.Tensor
    rgb_q: torch.Tensor
    depth_q: torch.Tensor
    K_q: torch.Tensor
    T_gt: torch.Tensor | None = field(default=None)

    def __len__(self) -> int:
        return int(self.rgb_p.shape[0])

    @property
    def device(self) -> torch.device:
        return self.rgb_p.device

    @classmethod
    def from_frames(
        cls,
        pairs: Sequence[tuple[RGBDFrame, RGBDFrame]],
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> PairBatch:
        """Stack (source, target) frames of one size; ``T_gt`` from their poses when every frame has one."""
        if not pairs:
            raise ValueError("a pair batch needs at least one (source, target) pair")
        shapes = {f.shape for pair in pairs for f in pair}
        if len(shapes) != 1:
            raise ValueError(f"every frame of a batch must have one size, got {sorted(shapes)}")

        def stack(values: list[np.ndarray], dt: torch.dtype = dtype) -> torch.Tensor:
            return torch.as_tensor(np.stack(values), dtype=dt, device=device)

        src, tgt = [p[0] for p in pairs], [p[1] for p in pairs]
        poses = [relative_pose(s, t) for s, t in pairs]
        T_gt = None if any(T is None for T in poses) else stack(poses, torch.float64)  # type: ignore[arg-type]
        return cls(
            stack([f.color for f in src]),
            stack([f.depth for f in src]),
            stack([f.K for f in src]),
            stack([f.color for f in tgt]),
            stack([f.depth for f in tgt]),
            stack([f.K for f in tgt]),
            T_gt,
        )


@dataclass(frozen=True)
class LossSettings:
    """Settings of :func:`unsupervised_loss`; the defaults are UR&R's training values (docs §6.6).

    Attributes:
        num_corres: k, matches per direction (2k in all; capped at the valid pixels).
        fit: ``randomized`` — UR&R's training fit, ``n_subsets`` random subsets of ⌈subset_ratio · 2k⌉
            distinct matches, the one with the lowest weighted residual over all matches kept; ``procrustes``
            — one weighted Procrustes over all 2k matches.
        renderer: ``points`` — UR&R/PointMBF's point renderer (radius ``point_radius`` px, the
            ``point_k`` nearest, loss mask = coverage; "GRPA off"); ``gaussians`` — GRPA's rasteriser (one
            Gaussian per valid pixel, loss mask = silhouette at T > ``sil_threshold``, depth compared as
            R_D / S).
        photometric: ``fit`` — GRPA's adaptation exp(α)·R + β per rendered view, (α, β) the least-squares fit
            of the detached rendering to the observed image on the loss mask (per channel with
            ``per_channel``); ``none`` — compare the rendering as it is.
        weight_rgb, weight_depth, weight_corr: the three loss weights (UR&R, PointMBF: 1, 1, 0.1).
        corr_form: ``l1`` — Σ w̃ ‖T p − q‖ (UR&R, PointMBF); ``squared`` — Σ w ‖T p − q‖² / 2k (the seed's
            Eq. 21).
    """

    num_corres: int = 200
    fit: str = "randomized"
    n_subsets: int = 10
    subset_ratio: float = 0.2
    renderer: str = "points"
    photometric: str = "fit"
    per_channel: bool = False
    weight_rgb: float = 1.0
    weight_depth: float = 1.0
    weight_corr: float = 0.1
    corr_form: str = "l1"
    point_radius: float = 2.0
    point_k: int = 16
    sil_threshold: float = 0.95

    def __post_init__(self) -> None:
        choices = {"fit": FITS, "renderer": RENDERERS, "photometric": PHOTOMETRIC, "corr_form": CORR_FORMS}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"loss setting {name}: expected one of {allowed}, got {getattr(self, name)!r}"
                )
        for name in ("num_corres", "n_subsets", "point_k"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"loss setting {name}: expected an integer ≥ 1, got {getattr(self, name)!r}")
        if not 0.0 < self.subset_ratio <= 1.0:
            raise ValueError(
                f"loss setting subset_ratio: expected a fraction in (0, 1], got {self.subset_ratio}"
            )


@dataclass(frozen=True)
class Matches:
    """Matches between the pixels of P and Q (P→Q first, then Q→P; duplicates allowed).

    Attributes:
        src, tgt: (M,) int64 row-major pixel indices into P and Q.
        weight: (M,) Lowe weights in [0, 1], differentiable w.r.t. both views' descriptors.
    """

    src: torch.Tensor
    tgt: torch.Tensor
    weight: torch.Tensor


def _ratio_weight(query: torch.Tensor, first: torch.Tensor, second: torch.Tensor) -> torch.Tensor:
    """UR&R's w = 1 − d₁/d₂, d = max(1 − cos, 1e-9), of (M, D) unit queries and their two neighbours."""
    d1 = (1.0 - (query * first).sum(-1)).clamp(min=1e-9)
    d2 = (1.0 - (query * second).sum(-1)).clamp(min=1e-9)
    return (1.0 - d1 / d2).clamp(min=0.0)


def _two_nearest(queries: torch.Tensor, pool: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices into ``pool`` (Np, D) of the most and second-most similar rows to each of (M, D) queries."""
    with torch.no_grad():
        top = torch.topk(queries @ pool.T, k=2, dim=1).indices
    return top[:, 0], top[:, 1]


def differentiable_matches(
    fp: torch.Tensor, fq: torch.Tensor, valid_p: torch.Tensor, valid_q: torch.Tensor, k: int
) -> Matches:
    """The k best-weighted P→Q and Q→P Lowe matches, with weights that carry the descriptors' gradients.

    The selection is that of the registrar's matching (:func:`.matching.top_k_both_ways`, the cosine form)
    on detached descriptors; each selected query's two nearest neighbours are then found again (k × N
    similarities, not N × N) and its weight recomputed from those three descriptors with gradients, as
    UR&R's k-NN distances carry them.

    Args:
        fp: (Np, D), fq: (Nq, D) unit descriptors of every pixel; valid_p (Np,), valid_q (Nq,) bool.
        k: matches per direction.
    """
    chosen = top_k_both_ways(fp.detach(), fq.detach(), valid_p, valid_q, k, "cosine")
    ip, iq = torch.nonzero(valid_p).squeeze(1), torch.nonzero(valid_q).squeeze(1)
    n_pq = min(k, int(ip.numel()))
    query_p, query_q = chosen.src[:n_pq], chosen.tgt[n_pq:]
    a1, a2 = _two_nearest(fp.detach()[query_p], fq.detach()[iq])
    b1, b2 = _two_nearest(fq.detach()[query_q], fp.detach()[ip])
    w_pq = _ratio_weight(fp[query_p], fq[iq[a1]], fq[iq[a2]])
    w_qp = _ratio_weight(fq[query_q], fp[ip[b1]], fp[ip[b2]])
    src = torch.cat((query_p, ip[b1]))
    tgt = torch.cat((iq[a1], query_q))
    return Matches(src, tgt, torch.cat((w_pq, w_qp)))


def fit_pose(
    p: torch.Tensor, q: torch.Tensor, w: torch.Tensor, settings: LossSettings, rng: np.random.Generator
) -> torch.Tensor:
    """(4, 4) float64 pose Q ← P fitted to (M, 3) matches p, q with weights w, differentiable in w, p, q."""
    if settings.fit == "procrustes":
        return weighted_procrustes(p, q, w)
    T, _, _ = randomized_procrustes(p, q, w, rng, settings.n_subsets, settings.subset_ratio)
    return T


def correspondence_loss(
    T: torch.Tensor, p: torch.Tensor, q: torch.Tensor, w: torch.Tensor, form: str = "l1"
) -> torch.Tensor:
    """``l1``: Σ w̃ ‖T p − q‖ with w̃ = w / Σ w (m); ``squared``: Σ w ‖T p − q‖² / M (m²). Float64 scalar."""
    r = torch.linalg.vector_norm(apply(T, p.to(T.dtype)) - q.to(T.dtype), dim=-1)
    w64 = w.to(T.dtype)
    if form == "squared":
        return (w64 * r * r).sum() / max(int(w.shape[0]), 1)
    return (w64 / w64.sum().clamp(min=1e-9) * r).sum()


def photometric_fit(
    rendered: torch.Tensor, observed: torch.Tensor, mask: torch.Tensor, per_channel: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares (α, β) of exp(α)·R + β ≈ I on the masked pixels, detached: each () or (C,).

    The gain is clamped to [¼, 4]; with fewer than 2 masked pixels or a flat rendering it is 1 and β the
    mean difference (0 on an empty mask).
    """
    with torch.no_grad():
        n_ch = rendered.shape[-1]
        x = rendered.reshape(-1, n_ch)[mask.reshape(-1)]
        y = observed.reshape(-1, n_ch)[mask.reshape(-1)]
        if not per_channel:
            x, y = x.reshape(-1, 1), y.reshape(-1, 1)
        if x.shape[0] == 0:
            zero = torch.zeros(x.shape[1], dtype=rendered.dtype, device=rendered.device)
            alpha, beta = zero, zero.clone()
        else:
            xm, ym = x.mean(0), y.mean(0)
            var = ((x - xm) ** 2).mean(0)
            cov = ((x - xm) * (y - ym)).mean(0)
            gain = torch.where(var > 1e-8, cov / var.clamp(min=1e-8), torch.ones_like(var)).clamp(
                *_GAIN_RANGE
            )
            alpha, beta = torch.log(gain), ym - gain * xm
    return (alpha, beta) if per_channel else (alpha[0], beta[0])


def _masked_l1(
    color: torch.Tensor,
    depth: torch.Tensor,
    rgb: torch.Tensor,
    obs_depth: torch.Tensor,
    mask: torch.Tensor,
    settings: LossSettings,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean |R′ − I| over masked pixels and channels, mean |R_D − D| over masked pixels in m)."""
    if not bool(mask.any()):
        zero = color.sum() * 0.0  # keeps the graph (and the device) when a view sees nothing of the other
        return zero, zero
    if settings.photometric == "fit":
        alpha, beta = photometric_fit(color, rgb, mask, settings.per_channel)
        color = adapt(color, alpha, beta)
    idx = mask.reshape(-1).nonzero()[:, 0]
    n_ch = color.shape[-1]
    l_rgb = (color - rgb).abs().reshape(-1, n_ch).index_select(0, idx).mean()
    l_depth = (depth - obs_depth).abs().reshape(-1).index_select(0, idx).mean()
    return l_rgb, l_depth


def consistency_loss(
    rgb_p: torch.Tensor,
    depth_p: torch.Tensor,
    K_p: torch.Tensor,
    rgb_q: torch.Tensor,
    depth_q: torch.Tensor,
    K_q: torch.Tensor,
    T: torch.Tensor,
    settings: LossSettings | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Symmetric cross-rendering losses of one pair under the pose T (Q ← P): (colour L1, depth L1 in m).

    Q's valid pixels are rendered into camera P (moved by T⁻¹) and compared with P's image, and P's into Q
    (moved by T); each term is the sum of the two views' masked means (a view's mask also requires its own
    depth > 0). Gradients flow into T (and the images).

    Args:
        rgb_*: (H, W, 3); depth_*: (H, W) metres; K_*: (3, 3); T: (4, 4) any float dtype.
    """
    s = settings or LossSettings()
    dtype = rgb_p.dtype
    T = T.to(dtype)
    Ti = inverse_rigid(T)
    H_p, W_p = depth_p.shape
    H_q, W_q = depth_q.shape
    if s.renderer == "points":
        views = []
        for rgb_src, depth_src, K_src, K_dst, size, pose in (
            (rgb_q, depth_q, K_q, K_p, (H_p, W_p), Ti),
            (rgb_p, depth_p, K_p, K_q, (H_q, W_q), T),
        ):
            valid = depth_src > 0
            pts = camera_points(depth_src[None], K_src[None])[0][valid]
            r = render_points(pts, rgb_src[valid], K_dst, *size, T=pose, radius=s.point_radius, k=s.point_k)
            views.append((r.color, r.depth, r.coverage))
    else:
        gp, gq = from_rgbd(rgb_p, depth_p, K_p), from_rgbd(rgb_q, depth_q, K_q)
        in_p, in_q = cross_render(gp, gq, T, K_p, K_q, (H_p, W_p), (H_q, W_q), RasterSettings())
        views = [
            (r.color, r.depth / r.silhouette.clamp(min=1e-6), r.silhouette.detach() > s.sil_threshold)
            for r in (in_p, in_q)
        ]
    l_rgb, l_depth = [], []
    for (color, depth, mask), rgb, obs in zip(views, (rgb_p, rgb_q), (depth_p, depth_q), strict=True):
        a, b = _masked_l1(color, depth, rgb, obs, mask & (obs > 0), s)
        l_rgb.append(a)
        l_depth.append(b)
    return l_rgb[0] + l_rgb[1], l_depth[0] + l_depth[1]


def pair_features(network: torch.nn.Module, batch: PairBatch) -> torch.Tensor:
    """The network's (2B, D, H, W) descriptors of a batch in one pass: the B P views, then the B Q views."""
    return network(
        torch.cat((batch.rgb_p, batch.rgb_q)),
        torch.cat((batch.depth_p, batch.depth_q)),
        torch.cat((batch.K_p, batch.K_q)),
    )


def unsupervised_loss(
    batch: PairBatch,
    network: torch.nn.Module,
    settings: LossSettings | None = None,
    rng: np.random.Generator | None = None,
    features: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The training loss of a batch, its mean over pairs of w_rgb·L_rgb + w_depth·L_depth + w_corr·L_corr.

    ``network`` maps (B, H, W, 3) colour, (B, H, W) depth and (B, 3, 3) K to (B, D, H, W) unit descriptors
    (:class:`.network.DescriptorNet`). ``rng`` draws the randomized fit's subsets (default: a fresh
    ``default_rng(0)``). ``batch.T_gt`` is never read.

    Returns:
        (the loss, a 0-d tensor on the batch's device with gradients; parts: ``rgb``, ``depth``, ``corr``
        (detached means over the pairs), ``n_matches`` (mean), ``T`` ((B, 4, 4) float64 detached
        estimates Q ← P)).
    """
    s = settings or LossSettings()
    rng = np.random.default_rng(0) if rng is None else rng
    B = len(batch)
    H, W = batch.depth_p.shape[1:]
    feats = pair_features(network, batch) if features is None else features
    if feats.shape[-2:] != (H, W) or batch.depth_q.shape[1:] != (H, W):
        raise ValueError(f"descriptors and depth must share one size, got {tuple(feats.shape)} for {H}×{W}")
    flat = feats.flatten(2).transpose(1, 2)  # (2B, H·W, D)
    pts_p = camera_points(batch.depth_p, batch.K_p).reshape(B, -1, 3)
    pts_q = camera_points(batch.depth_q, batch.K_q).reshape(B, -1, 3)
    totals, parts_rgb, parts_depth, parts_corr, n_matches, poses = [], [], [], [], [], []
    for b in range(B):
        valid_p = batch.depth_p[b].reshape(-1) > 0
        valid_q = batch.depth_q[b].reshape(-1) > 0
        m = differentiable_matches(flat[b], flat[B + b], valid_p, valid_q, s.num_corres)
        p, q = pts_p[b][m.src], pts_q[b][m.tgt]
        T = fit_pose(p, q, m.weight, s, rng)
        l_rgb, l_depth = consistency_loss(
            batch.rgb_p[b],
            batch.depth_p[b],
            batch.K_p[b],
            batch.rgb_q[b],
            batch.depth_q[b],
            batch.K_q[b],
            T,
            s,
        )
        l_corr = correspondence_loss(T, p, q, m.weight, s.corr_form).to(l_rgb.dtype)
        totals.append(s.weight_rgb * l_rgb + s.weight_depth * l_depth + s.weight_corr * l_corr)
        parts_rgb.append(l_rgb.detach())
        parts_depth.append(l_depth.detach())
        parts_corr.append(l_corr.detach())
        n_matches.append(float(m.src.shape[0]))
        poses.append(T.detach())
    parts = {
        "rgb": torch.stack(parts_rgb).mean(),
        "depth": torch.stack(parts_depth).mean(),
        "corr": torch.stack(parts_corr).mean(),
        "n_matches": torch.tensor(float(np.mean(n_matches)), device=batch.device),
        "T": torch.stack(poses),
    }
    return torch.stack(totals).mean(), parts
