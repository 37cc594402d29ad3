"""Windowed-pair rasteriser for isotropic 3-D Gaussians, in plain torch (docs/algorithms.md §6.5).

The design is §6.5 "CPU rasteriser design": every Gaussian enumerates the integer pixels of a (2R+1)²
window around its rounded centre, pairs with α < 1/255 are dropped, the surviving (pixel, Gaussian) pairs
are sorted by one combined key (pixel, then depth rank), the transmittance comes from a segmented exclusive
cumulative sum of log(1 − α), and w = α T is scatter-added into colour, depth and silhouette. Everything
runs on the device of the input tensors (CPU by default; CUDA tensors stay on CUDA).

Differentiability: colour, depth and silhouette are differentiable w.r.t. the means (hence w.r.t. a pose
applied to them), colours, opacities and radii. The discrete choices (window centre and radius, the
α < 1/255 cut, the depth order, the T < 1e-4 stop, the z ≤ near cull) are taken on detached values and are
constant within a call, like the reference CUDA rasteriser; α's clamp at 0.99 has zero gradient where it
binds.

Pixel convention: as in :mod:`.gaussians`, pixel (v, u) has its centre at image coordinates (u, v) for integer
u (column) and v (row); K has zero skew.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from regbench.methods._gs.gaussians import Gaussians


@dataclass(frozen=True)
class RasterSettings:
    """Rasteriser constants; the defaults are those of the 3DGS rasteriser (docs/algorithms.md §6.5).

    Attributes:
        near: Gaussians with camera depth z ≤ near (metres) are culled.
        dilation: px² added to the 2-D covariance (3DGS anti-alias dilation); 0 disables it.
        exact_ewa: use the exact EWA covariance r₃D² J Jᵀ instead of the isotropic (f̄ r₃D / z)².
        support: the window radius is R = ⌈support · σ_max⌉ px ...
        max_radius: ... capped at this many px (bounds the pair count; larger footprints are truncated).
        alpha_min: pairs with α below this are skipped (they do not attenuate either).
        alpha_max: α is clamped to at most this.
        t_min: a pixel stops accumulating before the contribution that would bring T below this.
    """

    near: float = 0.2
    dilation: float = 0.3
    exact_ewa: bool = False
    support: float = 3.0
    max_radius: int = 6
    alpha_min: float = 1.0 / 255.0
    alpha_max: float = 0.99
    t_min: float = 1e-4


@dataclass(frozen=True)
class Projection:
    """Gaussians projected into a pinhole camera.

    Attributes:
        uv: (N, 2) centres in pixels (u = column, v = row).
        z: (N,) camera depths in metres.
        conic: (N, 3) the inverse 2-D covariance (A, B, C) in px⁻²: power = −½ (A dx² + 2B dx dy + C dy²).
        radius: (N,) int64 window radii in px (detached), 0 for culled Gaussians.
        valid: (N,) bool, False for culled Gaussians (z ≤ near).
    """

    uv: torch.Tensor
    z: torch.Tensor
    conic: torch.Tensor
    radius: torch.Tensor
    valid: torch.Tensor


@dataclass(frozen=True)
class Render:
    """One rendered view.

    Attributes:
        color: (H, W, C) Σ c α T (black background).
        depth: (H, W) Σ z α T in metres, not divided by the silhouette (SplaTAM).
        silhouette: (H, W) Σ α T in [0, 1].
        n_pairs: (pixel, Gaussian) pairs that survived the window and α ≥ alpha_min cuts.
    """

    color: torch.Tensor
    depth: torch.Tensor
    silhouette: torch.Tensor
    n_pairs: int


def project(
    means: torch.Tensor, radii: torch.Tensor, K: torch.Tensor, settings: RasterSettings
) -> Projection:
    """Project (N, 3) camera-frame means with (N,) 3-D stds (metres) through the (3, 3) intrinsics ``K``.

    u = f_x x/z + c_x, v = f_y y/z + c_y. Isotropic: σ² = (f̄ r₃D / z)² + dilation with f̄ = (f_x + f_y)/2.
    Exact EWA: Σ = r₃D² J Jᵀ + dilation·I with J = [[f_x/z, 0, −f_x x/z²], [0, f_y/z, −f_y y/z²]].
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x, y, z = means.unbind(-1)
    valid = z > settings.near
    # Culled Gaussians get a harmless depth so that nothing below divides by ~0; they are masked anyway.
    zs = torch.where(valid, z, torch.ones_like(z))
    uv = torch.stack((fx * x / zs + cx, fy * y / zs + cy), -1)
    if settings.exact_ewa:
        r2 = radii * radii
        a = r2 * fx * fx * (1 + (x / zs) ** 2) / zs**2 + settings.dilation
        b = r2 * fx * fy * x * y / zs**4
        c = r2 * fy * fy * (1 + (y / zs) ** 2) / zs**2 + settings.dilation
        det = a * c - b * b
        conic = torch.stack((c / det, -b / det, a / det), -1)
        mid = 0.5 * (a + c)
        var_max = mid + torch.sqrt(torch.clamp(mid * mid - det, min=0))
    else:
        f_mean = 0.5 * (fx + fy)
        var = (f_mean * radii / zs) ** 2 + settings.dilation
        inv = 1 / var
        conic = torch.stack((inv, torch.zeros_like(inv), inv), -1)
        var_max = var
    radius = torch.ceil(settings.support * torch.sqrt(var_max.detach()))
    radius = torch.clamp(radius, max=settings.max_radius).to(torch.int64)
    radius = torch.where(valid, radius, torch.zeros_like(radius))
    return Projection(uv, zs, conic, radius, valid)


def window_grid(
    uv: torch.Tensor, radius: torch.Tensor, valid: torch.Tensor, H: int, W: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each point's (2R_max+1)² window around its rounded centre, densely: (N, S) pixel columns, rows, mask.

    The mask keeps the offsets within the point's own radius, inside the image, for valid points only.
    Only the detached values of ``uv`` are used.
    """
    device = uv.device
    r_max = int(radius[valid].max()) if bool(valid.any()) else 0
    offsets = torch.arange(-r_max, r_max + 1, device=device)
    dv, du = torch.meshgrid(offsets, offsets, indexing="ij")
    du, dv = du.reshape(-1), dv.reshape(-1)
    # floor(x + ½) rather than torch.round: no half-to-even surprises, the same rule everywhere.
    centre = torch.floor(uv.detach() + 0.5).to(torch.int64)
    pu = centre[:, 0:1] + du
    pv = centre[:, 1:2] + dv
    r = radius[:, None]
    keep = (du.abs() <= r) & (dv.abs() <= r) & valid[:, None]
    keep &= (pu >= 0) & (pu < W) & (pv >= 0) & (pv < H)
    return pu, pv, keep


def window_pairs(
    uv: torch.Tensor, radius: torch.Tensor, valid: torch.Tensor, H: int, W: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Enumerate the in-image pixels of each valid point's (2R+1)² window around its rounded centre.

    Args:
        uv: (N, 2) centres in pixels (only their detached values are used).
        radius: (N,) int64 window radii in px.
        valid: (N,) bool; invalid points get no pairs.
        H, W: image size in pixels.

    Returns:
        (point index, flat pixel index v·W + u), both (M,) int64, grouped by point.
    """
    pu, pv, keep = window_grid(uv, radius, valid, H, W)
    return _select(pu, pv, keep, W)


def _select(
    pu: torch.Tensor, pv: torch.Tensor, keep: torch.Tensor, W: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """(point, flat pixel) of the True entries of an (N, S) window mask."""
    flat = keep.reshape(-1).nonzero()[:, 0]
    return torch.div(flat, keep.shape[1], rounding_mode="floor"), (pv * W + pu).reshape(-1)[flat]


def sort_pairs(
    point: torch.Tensor, pixel: torch.Tensor, z: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Order pairs by (pixel, depth) with one int64 key, pixel · N + depth rank of the point.

    Args:
        point: (M,) point indices into ``z``.
        pixel: (M,) flat pixel indices.
        z: (N,) depths (detached for the ordering; ties are broken by point index).

    Returns:
        order (M,) (a permutation of the pairs), first (M,) bool marking the first pair of each pixel segment
        in sorted order, and rank (M,) the position of each sorted pair inside its segment (0 = nearest).
    """
    n = z.shape[0]
    depth_rank = torch.empty(n, dtype=torch.int64, device=z.device)
    depth_rank[torch.argsort(z.detach(), stable=True)] = torch.arange(n, device=z.device)
    key = pixel * n + depth_rank[point]
    # The keys are unique, so any sort gives the same permutation; int32 sorts ~2x faster than int64 on the
    # CPU; H·W·N fits in int32 for images up to ~210² (checked on the actual bound, else int64).
    if pixel.numel() and int(pixel.max()) < (2**31 - 1) // max(n, 1):
        key = key.to(torch.int32)
    order = torch.sort(key).indices
    pixel_sorted = pixel[order]
    first, rank = _segments(pixel_sorted)
    return order, first, rank


def _segments(pixel_sorted: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For (M,) pixel indices in sorted order: the first pair of each pixel (bool) and each pair's rank
    inside its pixel's segment (0 = first)."""
    first = torch.ones_like(pixel_sorted, dtype=torch.bool)
    first[1:] = pixel_sorted[1:] != pixel_sorted[:-1]
    idx = torch.arange(pixel_sorted.shape[0], device=pixel_sorted.device)
    seg_start = torch.cummax(torch.where(first, idx, torch.zeros_like(idx)), 0).values
    return first, idx - seg_start


@dataclass(frozen=True)
class Pairs:
    """The (pixel, Gaussian) pairs of one render with α ≥ alpha_min, sorted by (pixel, depth).

    Attributes:
        point: (M,) int64 Gaussian indices.
        pixel: (M,) int64 flat pixel indices v·W + u.
        weight: (M,) α T of each pair (differentiable); 0 for the pairs past a pixel's T < t_min stop.
        alive: (M,) bool, False for the pairs past the stop.
        z: (M,) camera depth of each pair's Gaussian (metres, differentiable).
        color: (M, C) colour of each pair's Gaussian.
        n_pairs: pairs that survived the window and α ≥ alpha_min cuts (before the T < t_min stop).
    """

    point: torch.Tensor
    pixel: torch.Tensor
    weight: torch.Tensor
    alive: torch.Tensor
    z: torch.Tensor
    color: torch.Tensor
    n_pairs: int


def splat_pairs(
    g: Gaussians,
    K: torch.Tensor,
    H: int,
    W: int,
    T: torch.Tensor | None = None,
    settings: RasterSettings | None = None,
) -> Pairs:
    """The compositing weights α T of every contributing pair; :func:`rasterize` sums them up.

    Arguments as for :func:`rasterize`. Exposed so that tests can check that the discrete pair set does not
    change under a finite-difference step.
    """
    s = settings or RasterSettings()
    means = g.means if T is None else g.means @ T[:3, :3].transpose(0, 1) + T[:3, 3]
    proj = project(means, g.radii, K, s)
    # The Gaussians in depth order first (ties by index, as a stable sort breaks them): the window grid then
    # lists the pairs nearest-first, and one stable sort by pixel (a 2–4 byte key) gives the (pixel, depth)
    # order that :func:`sort_pairs` builds from a combined key, the same order at about half the cost.
    by_depth = torch.argsort(proj.z.detach(), stable=True)
    # Per-Gaussian terms, in depth order: the pose-dependent ones (u, v, A, B, C, z) in one (N, 6) table and
    # the rest (opacity, colour) in another, so that each pair needs one gather from each and the backward
    # pass scatters only into what the pose moves (index_add over 6 columns rather than 7 + C).
    geometry = torch.cat((proj.uv, proj.conic, proj.z[:, None]), 1).index_select(0, by_depth)
    appearance = torch.cat((g.opacities[:, None], g.colors), 1).index_select(0, by_depth)
    with torch.no_grad():
        pu, pv, in_window = window_grid(geometry[:, :2], proj.radius[by_depth], proj.valid[by_depth], H, W)
        # The α ≥ alpha_min cut is a discrete choice: decide it on the dense (N, S) window grid (broadcasts,
        # no gathers) and without an autograd graph.
        alpha_grid = _alpha(
            geometry.detach()[:, None, :5],
            appearance.detach()[:, None, 0],
            pu.to(means.dtype),
            pv.to(means.dtype),
            s.alpha_max,
            s.exact_ewa,
        )
        keep = in_window & (alpha_grid >= s.alpha_min)
        del alpha_grid
        flat = keep.reshape(-1).nonzero()[:, 0]
        pixel = (pv * W + pu).reshape(-1)[flat]
        key = pixel.to(torch.int16 if H * W <= 2**15 - 1 else torch.int32)
        order = torch.sort(key, stable=True).indices
        flat, pixel = flat[order], pixel[order]
        _, rank = _segments(pixel)
        local = torch.div(flat, keep.shape[1], rounding_mode="floor")  # the Gaussian, in depth order
        point = by_depth[local]
        # The pair's pixel coordinates straight from the grid (cheaper than pixel % W and pixel // W).
        pair_u = pu.reshape(-1)[flat].to(means.dtype)
        pair_v = pv.reshape(-1)[flat].to(means.dtype)
        # Index of each pair's segment start, for the per-pixel offset of the cumulative sum below.
        seg_start = torch.arange(rank.shape[0], device=rank.device) - rank
    n_pairs = int(point.shape[0])
    # Differentiable α only for the kept pairs, already in (pixel, depth) order. index_select rather than
    # advanced indexing: its backward is an index_add, not a sorting index_put.
    rows = geometry.index_select(0, local)
    looks = appearance.index_select(0, local)
    alpha = _alpha(rows[:, :5], looks[:, 0], pair_u, pair_v, s.alpha_max, s.exact_ewa)

    # Segmented exclusive cumsum of log(1 − α). Done in float64: the running sum over ~10⁶ pairs reaches
    # ~10⁶ in magnitude, where float32 would lose the per-pixel differences.
    log_keep = torch.log1p(-alpha.to(torch.float64))
    inclusive = torch.cumsum(log_keep, 0)
    exclusive = inclusive - log_keep
    seg_offset = exclusive.index_select(0, seg_start)
    # 3DGS stops before the contribution whose T·(1 − α) would fall below t_min; T decreases, so a prefix.
    # A 0/1 factor instead of a selection: the pairs past the stop are few, a gather would cost more.
    alive = ((inclusive - seg_offset).detach() >= math.log(s.t_min)).to(alpha.dtype)
    weight = torch.exp(exclusive - seg_offset).to(alpha.dtype) * alpha * alive
    return Pairs(point, pixel, weight, alive.bool(), rows[:, 5], looks[:, 1:], n_pairs)


def _alpha(
    terms: torch.Tensor,
    opacity: torch.Tensor,
    pu: torch.Tensor,
    pv: torch.Tensor,
    alpha_max: float,
    general: bool = True,
) -> torch.Tensor:
    """α = min(alpha_max, o exp(−½ dᵀ conic d)) of (..., 5) rows (u, v, A, B, C) with opacities (...) at
    pixels (pu, pv).

    ``general=False`` asserts an isotropic conic (B = 0, C = A), as :func:`project` builds without exact
    EWA: the power is then −½ A ‖d‖², a third fewer per-pair ops forward and backward."""
    u, v, A, B, C = terms.unbind(-1)
    du, dv = pu - u, pv - v
    power = A * du * du + 2 * B * du * dv + C * dv * dv if general else A * (du * du + dv * dv)
    return torch.clamp(opacity * torch.exp(-0.5 * power), max=alpha_max)


def rasterize(
    g: Gaussians,
    K: torch.Tensor,
    H: int,
    W: int,
    T: torch.Tensor | None = None,
    settings: RasterSettings | None = None,
) -> Render:
    """Render Gaussians into an H × W pinhole camera, front to back.

    Args:
        g: N Gaussians; their means are in the frame that ``T`` maps from (the camera frame if T is None).
        K: (3, 3) intrinsics of the rendering camera (pixels).
        H, W: image size in pixels.
        T: optional (4, 4) rigid transform camera ← Gaussian frame, applied to the means first
            (x_cam = R μ + t); gradients flow into it.
        settings: rasteriser constants (defaults: :class:`RasterSettings`).

    Returns:
        :class:`Render` with α_i = min(α_max, o_i exp(power_i)), T_i = Π_{j<i} (1 − α_j) over the pairs of a
        pixel in depth order, and colour/depth/silhouette = Σ (c_i | z_i | 1) α_i T_i.
    """
    p = splat_pairs(g, K, H, W, T, settings)
    dtype, device = p.weight.dtype, p.weight.device
    n_pix = H * W
    n_ch = g.colors.shape[1]
    color = torch.zeros(n_pix, n_ch, dtype=dtype, device=device)
    color = color.index_add(0, p.pixel, p.weight[:, None] * p.color)
    depth = torch.zeros(n_pix, dtype=dtype, device=device).index_add(0, p.pixel, p.weight * p.z)
    sil = torch.zeros(n_pix, dtype=dtype, device=device).index_add(0, p.pixel, p.weight)
    return Render(color.reshape(H, W, n_ch), depth.reshape(H, W), sil.reshape(H, W), p.n_pairs)
