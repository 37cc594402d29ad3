"""GRPA: photometric adaptation, symmetric cross-rendering loss, pose refinement (docs/algorithms.md §6.5).

Convention: T is a (4, 4) rigid transform mapping P-frame → Q-frame (target ← source), x_Q = R x_P + t.
Cross rendering places Q's Gaussians in camera P with T⁻¹ and P's Gaussians in camera Q with T. Refinement
parameterises T(ξ) = exp(ξ^) · T⁰ with the twist ξ = (ω, v), rotation first (docs/algorithms.md §0), so the
update composes on the left, in the Q frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from regbench.methods._gs.gaussians import Gaussians, from_rgbd
from regbench.methods._gs.raster import RasterSettings, Render, rasterize
from regbench.methods._lk.se3 import se3_exp
from regbench.torchops import Adam


def adapt(image: torch.Tensor, alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Photometric adaptation R′ = exp(α) · R + β of an (H, W, C) image; α, β are () or (C,) tensors."""
    return torch.exp(alpha) * image + beta


def inverse_rigid(T: torch.Tensor) -> torch.Tensor:
    """Inverse of a (4, 4) rigid transform, [Rᵀ, −Rᵀ t] (differentiable, no general matrix inverse)."""
    Rt = T[:3, :3].transpose(0, 1)
    top = torch.cat((Rt, -(Rt @ T[:3, 3:4])), 1)
    return torch.cat((top, T[3:4]), 0)


def cross_render(
    gp: Gaussians,
    gq: Gaussians,
    T: torch.Tensor,
    K_p: torch.Tensor,
    K_q: torch.Tensor,
    size_p: tuple[int, int],
    size_q: tuple[int, int],
    settings: RasterSettings | None = None,
) -> tuple[Render, Render]:
    """Render G^Q into camera P (means moved by T⁻¹) and G^P into camera Q (means moved by T).

    Args:
        gp, gq: Gaussians in their own camera frames.
        T: (4, 4) P-frame → Q-frame, x_Q = R x_P + t.
        K_p, K_q: (3, 3) intrinsics; size_p, size_q: (H, W) image sizes.

    Returns:
        (render of G^Q in P, render of G^P in Q).
    """
    in_p = rasterize(gq, K_p, *size_p, T=inverse_rigid(T), settings=settings)
    in_q = rasterize(gp, K_q, *size_q, T=T, settings=settings)
    return in_p, in_q


def view_loss(
    render: Render,
    rgb: torch.Tensor,
    depth: torch.Tensor,
    alpha: torch.Tensor,
    beta: torch.Tensor,
    mask: torch.Tensor | None = None,
    normalize_depth: bool = False,
) -> torch.Tensor:
    """L = mean |R′_rgb − I| + mean |R_D − D| over the pixels with D > 0 (and ``mask``, if given).

    The colour mean runs over the masked pixels and the channels, the depth mean (metres) over the masked
    pixels; an empty mask gives 0. ``rgb`` is (H, W, C) and ``depth`` (H, W), both observed in this view;
    ``mask`` is an (H, W) bool. ``normalize_depth`` compares R_D / S instead of R_D (S clamped to ≥ 1e-6).
    """
    valid = depth > 0
    if mask is not None:
        valid = valid & mask
    if not bool(valid.any()):
        return torch.zeros((), dtype=render.color.dtype, device=render.color.device)
    # index_select of the valid pixels rather than boolean-mask indexing: the same elements in the same
    # order (so the same means), several times faster on the CPU, and a cheaper backward.
    idx = valid.reshape(-1).nonzero()[:, 0]
    n_ch = render.color.shape[-1]
    color = (adapt(render.color, alpha, beta) - rgb).abs().reshape(-1, n_ch).index_select(0, idx).mean()
    rendered = render.depth / render.silhouette.clamp(min=1e-6) if normalize_depth else render.depth
    return color + (rendered - depth).abs().reshape(-1).index_select(0, idx).mean()


def render_agreement(
    in_p: Render,
    in_q: Render,
    depth_p: torch.Tensor,
    depth_q: torch.Tensor,
    sil_threshold: float = 0.95,
    tol_m: float = 0.03,
    tol_rel: float = 0.03,
) -> tuple[float, float]:
    """(coverage, inliers) of a cross rendering: how far the views agree at the pose they were rendered at.

    Over both views together: ``coverage`` is the share of the observed pixels (D > 0) whose rendered
    silhouette exceeds ``sil_threshold`` (the rendering's estimate of the overlap), ``inliers`` the share of
    those covered pixels whose rendered depth R_D / S is within ``tol_m + tol_rel · D`` metres of D. An
    empty coverage gives (0, 0). ``in_p`` / ``in_q`` are renders into P and Q, depths (H, W) in metres.
    """
    covered = inliers = observed = 0
    for render, depth in ((in_p, depth_p), (in_q, depth_q)):
        valid = depth > 0
        sil = render.silhouette.detach()
        mask = (sil > sil_threshold) & valid
        residual = (render.depth.detach() / sil.clamp(min=1e-6) - depth).abs()
        observed += int(valid.sum())
        covered += int(mask.sum())
        inliers += int((mask & (residual <= tol_m + tol_rel * depth)).sum())
    return covered / max(observed, 1), inliers / max(covered, 1)


@dataclass(frozen=True)
class RefineResult:
    """Outcome of :func:`refine_pose`.

    Attributes:
        T: (4, 4) float64 refined pose, P-frame → Q-frame; exactly T⁰ when the refinement was rejected.
        losses: L_gs at ξ = 0 first, then after every Adam step (the last entry is the final loss).
        seconds: wall time of the whole stage (Gaussian construction included).
        iterations: Adam steps taken.
        accepted: whether the refined pose was kept (``verdict`` says why not; T is then T⁰).
        photometric: (α_P, β_P, α_Q, β_Q) at the end, detached (each () or (C,)).
        verdict: ``accepted``, or the first acceptance check that failed: ``no-overlap`` (the views cover
            too little of each other), ``no-decrease`` (the final loss is not below the initial one),
            ``loss`` (the final loss is above ``max_loss``), ``inliers`` (too few depth inliers).
        coverage_initial, coverage_final, inliers_initial, inliers_final: :func:`render_agreement` at T⁰ and
            at the final (unguarded) pose.
    """

    T: torch.Tensor
    losses: list[float]
    seconds: float
    iterations: int
    accepted: bool
    photometric: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]
    verdict: str = "accepted"
    coverage_initial: float = 0.0
    coverage_final: float = 0.0
    inliers_initial: float = 0.0
    inliers_final: float = 0.0


def verdict_of(
    losses: list[float],
    coverage: float,
    inliers: float,
    max_loss: float | None = None,
    min_inliers: float | None = None,
    min_coverage: float | None = None,
) -> str:
    """GRPA's acceptance rule at the final pose (docs/algorithms.md §6.5): ``accepted`` or the failed check.

    ``losses`` as in :class:`RefineResult`; ``coverage`` and ``inliers`` of the final pose
    (:func:`render_agreement`). A ``None`` bound is not checked; the loss must always go down.
    """
    if min_coverage is not None and coverage < min_coverage:
        return "no-overlap"
    if not losses[-1] < losses[0]:
        return "no-decrease"
    if max_loss is not None and losses[-1] > max_loss:
        return "loss"
    if min_inliers is not None and inliers < min_inliers:
        return "inliers"
    return "accepted"


def refine_pose(
    rgb_p: torch.Tensor,
    depth_p: torch.Tensor,
    rgb_q: torch.Tensor,
    depth_q: torch.Tensor,
    K: torch.Tensor,
    T0: torch.Tensor,
    K_q: torch.Tensor | None = None,
    iterations: int = 25,
    lr_rot: float = 1e-3,
    lr_trans: float = 2e-3,
    lr_photo: float = 1e-2,
    per_channel: bool = False,
    use_sil_mask: bool = True,
    sil_threshold: float = 0.95,
    normalize_depth: bool = True,
    tol: float = 1e-5,
    opacity: float = 0.5,
    settings: RasterSettings | None = None,
    max_loss: float | None = None,
    min_inliers: float | None = None,
    min_coverage: float | None = None,
) -> RefineResult:
    """Refine T⁰ (P-frame → Q-frame, x_Q = R x_P + t) by Adam on L_gs = L^P + L^Q.

    Args:
        rgb_p, rgb_q: (H, W, C) images in [0, 1]; depth_p, depth_q: (H, W) depths in metres (0 = missing).
            Rendering runs in their dtype and on their device.
        K: (3, 3) intrinsics of P (and of Q unless ``K_q`` is given), pixels.
        T0: (4, 4) initial pose (any float dtype; the result is float64 on the images' device).
        iterations: at most this many Adam steps (0 returns T⁰ through the guard).
        lr_rot, lr_trans: Adam learning rates of ω (rad) and v (m); lr_photo: of every α and β.
        per_channel: one (α, β) per channel and view instead of one scalar pair per view.
        use_sil_mask: also mask the pixels whose rendered silhouette at T⁰ is ≤ ``sil_threshold`` (SplaTAM
            tracking masks S > 0.99 per iteration). The mask is frozen at T⁰; without it, pixels that the
            other view does not cover carry a residual of the whole depth and the pose drifts to cover more.
        sil_threshold: 0.95 by default, not SplaTAM's 0.99: with opacities fixed at 0.5 and ~1 px footprints
            the silhouette of a dense surface saturates near 0.98, so S > 0.99 keeps too few pixels.
        normalize_depth: compare R_D / S with D. SplaTAM's R_D alone suits its optimised opacities (S ≈ 1);
            at S ≈ 0.98 it would bias the depth by ~2 %, i.e. pull the pose along the viewing axis.
        tol: stop once ‖Δξ‖ of a step is below this.
        opacity: initial opacity of every Gaussian (0.5 = sigmoid(0)).
        settings: rasteriser constants.
        max_loss, min_inliers, min_coverage: the acceptance rule (:func:`verdict_of`); the refined pose is
            kept only when its final L_gs is below the initial one and each given bound holds at the final
            pose, else T⁰ is returned. ``None`` (the defaults) checks only that the loss went down.
    """
    start = time.perf_counter()
    dtype, device = rgb_p.dtype, rgb_p.device
    K_p = K.to(dtype=dtype, device=device)
    K_q = K_p if K_q is None else K_q.to(dtype=dtype, device=device)
    T0_64 = T0.to(dtype=torch.float64, device=device)
    gp = from_rgbd(rgb_p, depth_p, K_p, opacity=opacity)
    gq = from_rgbd(rgb_q, depth_q, K_q, opacity=opacity)
    size_p, size_q = tuple(depth_p.shape), tuple(depth_q.shape)

    omega = torch.zeros(3, dtype=torch.float64, device=device, requires_grad=True)
    v = torch.zeros(3, dtype=torch.float64, device=device, requires_grad=True)
    n_photo = rgb_p.shape[-1] if per_channel else 1
    photo = [torch.zeros(n_photo, dtype=dtype, device=device, requires_grad=True) for _ in range(4)]
    optimiser = Adam([([omega], lr_rot), ([v], lr_trans), (photo, lr_photo)])

    masks: list[torch.Tensor | None] = [None, None]
    agreement: list[tuple[float, float]] = []  # (coverage, inliers) at T⁰, then at the final pose

    def loss_at(measure: bool = False) -> torch.Tensor:
        # The pose is composed in float64 and only then cast to the rendering dtype.
        T = (se3_exp(torch.cat((omega, v))) @ T0_64).to(dtype)
        in_p, in_q = cross_render(gp, gq, T, K_p, K_q, size_p, size_q, settings)
        if measure or not agreement:
            agreement.append(render_agreement(in_p, in_q, depth_p, depth_q, sil_threshold))
        if use_sil_mask and masks[0] is None:
            # Frozen at T⁰: every iterate is scored on the same pixels, so the losses (and the guard) compare
            # like with like, and moving the views apart cannot shrink the mask to lower its mean.
            masks[0] = in_p.silhouette.detach() > sil_threshold
            masks[1] = in_q.silhouette.detach() > sil_threshold
        a_p, b_p, a_q, b_q = (x if per_channel else x[0] for x in photo)
        return view_loss(in_p, rgb_p, depth_p, a_p, b_p, masks[0], normalize_depth) + view_loss(
            in_q, rgb_q, depth_q, a_q, b_q, masks[1], normalize_depth
        )

    losses: list[float] = []
    steps = 0
    for _ in range(iterations):
        optimiser.zero_grad()
        loss = loss_at()
        losses.append(float(loss.detach()))
        if not loss.requires_grad:
            break  # the views do not cover each other at T⁰ (empty masks): nothing to refine
        loss.backward()
        before = torch.cat((omega, v)).detach().clone()
        optimiser.step()
        steps += 1
        if float(torch.linalg.vector_norm(torch.cat((omega, v)).detach() - before)) < tol:
            break
    with torch.no_grad():
        losses.append(float(loss_at(measure=True)))
        T_final = se3_exp(torch.cat((omega, v))) @ T0_64
    (cov0, in0), (cov1, in1) = agreement[0], agreement[-1]
    verdict = verdict_of(losses, cov1, in1, max_loss, min_inliers, min_coverage)
    accepted = verdict == "accepted"
    photometric = tuple(x.detach().clone() if per_channel else x.detach()[0].clone() for x in photo)
    return RefineResult(
        T=T_final.detach() if accepted else T0_64.clone(),
        losses=losses,
        seconds=time.perf_counter() - start,
        iterations=steps,
        accepted=accepted,
        photometric=photometric,  # type: ignore[arg-type]
        verdict=verdict,
        coverage_initial=cov0,
        coverage_final=cov1,
        inliers_initial=in0,
        inliers_final=in1,
    )
