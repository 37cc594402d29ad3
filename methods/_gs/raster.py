"""Windowed-pair rasteriser for isotropic 3-D Gaussians, in plain torch (docs/algorithms.md §6.5).

The design is §6.5 "CPU rasteriser design": every Gaussian enumerates the integer pixels of a (2R+1)²
window around its rounded centre, pairs with α < 1/255 are dropped, the surviving (pixel, Gaussian) pairs
are put in (pixel, depth) order (Gaussians sorted by depth, then one stable sort by pixel), the
transmittance comes from a segmented exclusive cumulative sum of log(1 − α), and w = α T is summed into
colour, depth and silhouette per pixel (one sparse pixel × pair product). Everything runs on the device of
the input tensors (CPU by default; CUDA tensors stay on CUDA).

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
import warnings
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


@dataclass(frozen=True)
class _PairLists:
    """The discrete part of a render (no autograd graph): which (pixel, Gaussian) pairs contribute, in
    (pixel, depth) order, plus the per-Gaussian tables they gather from.

    Attributes:
        geometry: (N, 6) pose-dependent terms (u, v, A, B, C, z) per Gaussian in depth order (differentiable).
        appearance: (N, 1 + C) opacity and colour per Gaussian, in depth order.
        local: (M,) each pair's Gaussian as a row of those tables; by_depth: (N,) the index into g of each
            row (:attr:`point` maps the pairs through it).
        pixel: (M,) flat pixel index v·W + u; pair_u, pair_v: (M,) its column and row (means' dtype).
        raw: (M,) the unclamped α = o e^{−P/2} of each pair (detached; the same values the pair's
            differentiable terms give).
        seg_start: (M,) index of the first pair of each pair's pixel.
        row_start: (H·W + 1,) index of each pixel's first pair (then M): the CSR row pointers of the
            pixel × pair matrix; columns: (M,) 0, 1, …, M − 1, its column indices.
    """

    geometry: torch.Tensor
    appearance: torch.Tensor
    local: torch.Tensor
    by_depth: torch.Tensor
    pixel: torch.Tensor
    pair_u: torch.Tensor
    pair_v: torch.Tensor
    raw: torch.Tensor
    seg_start: torch.Tensor
    row_start: torch.Tensor
    columns: torch.Tensor

    @property
    def point(self) -> torch.Tensor:
        """(M,) each pair's Gaussian as an index into g (only splat_pairs needs it)."""
        return self.by_depth.index_select(0, self.local)


def _window_alpha(
    geometry: torch.Tensor,
    opacity: torch.Tensor,
    radius: torch.Tensor,
    valid: torch.Tensor,
    H: int,
    W: int,
    s: RasterSettings,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The window grid and the α ≥ alpha_min cut of N Gaussians, separably (detached values only).

    Args:
        geometry: (N, 6) rows (u, v, A, B, C, z); opacity: (N,); radius: (N,) int64 window radii (px);
            valid: (N,) bool.

    Returns:
        keep (N, S, S) bool — window row a, column b of Gaussian i is inside its radius and the image and
        has α ≥ alpha_min —, raw (N, S, S) the unclamped α = o e^{−P/2} there (meaningful where keep is
        set: outside the windows it may be 0 or NaN), and the (N, S) int64 pixel
        rows and columns of the window rows and columns (S = 2 R_max + 1, windows around the rounded
        centres). Entry by entry the same arithmetic as :func:`window_grid` followed by :func:`_alpha` on the
        dense (N, S²) grid, but every term that depends on one window axis only is computed on (N, S)
        tables and broadcast: ~8 instead of ~25 full-grid kernels.
    """
    device, dtype = geometry.device, geometry.dtype
    r_max = int(radius[valid].max()) if bool(valid.any()) else 0
    offsets = torch.arange(-r_max, r_max + 1, device=device)
    # floor(x + ½) rather than torch.round: no half-to-even surprises, the same rule everywhere.
    centre = torch.floor(geometry[:, :2] + 0.5).to(torch.int64)
    cols = centre[:, 0:1] + offsets
    rows = centre[:, 1:2] + offsets
    near = offsets.abs() <= radius[:, None]
    ok_u = near & (cols >= 0) & (cols < W) & valid[:, None]
    ok_v = near & (rows >= 0) & (rows < H)
    du, dv = cols.to(dtype) - geometry[:, 0:1], rows.to(dtype) - geometry[:, 1:2]
    mask_by_alpha = s.alpha_min > 0
    if mask_by_alpha:
        # Outside the radius or the image an offset of inf: P is inf (or NaN) there, so α = 0 (or NaN) fails
        # α ≥ α_min > 0 and the one comparison is the whole mask (the boolean broadcasts cost more than
        # the α grid itself). Inside, every value is computed as before.
        du = torch.where(ok_u, du, math.inf)
        dv = torch.where(ok_v, dv, math.inf)
    A = geometry[:, 2:3]
    if s.exact_ewa:
        B, C = geometry[:, 3:4], geometry[:, 4:5]
        power = ((A * du * du)[:, None, :] + (2 * B * du)[:, None, :] * dv[:, :, None]) + (C * dv * dv)[
            :, :, None
        ]
    else:
        power = A[:, :, None] * ((du * du)[:, None, :] + (dv * dv)[:, :, None])
    raw = opacity[:, None, None] * torch.exp(-0.5 * power)
    # min(α_max, raw) ≥ α_min is raw ≥ α_min whenever α_max ≥ α_min: no clamped copy of the grid.
    alpha = raw if s.alpha_max >= s.alpha_min else torch.clamp(raw, max=s.alpha_max)
    keep = alpha >= s.alpha_min
    if not mask_by_alpha:
        keep &= ok_v[:, :, None] & ok_u[:, None, :]
    return keep, raw, rows, cols


def _pair_lists(
    g: Gaussians, K: torch.Tensor, H: int, W: int, T: torch.Tensor | None, s: RasterSettings
) -> _PairLists:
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
        keep, raw, rows, cols = _window_alpha(
            geometry.detach(),
            appearance.detach()[:, 0],
            proj.radius.index_select(0, by_depth),
            proj.valid.index_select(0, by_depth),
            H,
            W,
            s,
        )
        side = rows.shape[1]
        flat = keep.reshape(-1).nonzero()[:, 0]
        # Entry i·side² + a·side + b of the (N, side, side) grid is pixel (rows[i, a], cols[i, b]); one int32
        # broadcast add forms every entry's flat pixel index, and the kept ones are gathered.
        small = torch.int16 if H * W <= 2**15 - 1 else torch.int32
        pixel_grid = (rows.to(torch.int32) * W)[:, :, None] + cols.to(torch.int32)[:, None, :]
        key = pixel_grid.reshape(-1).index_select(0, flat).to(small)
        # One stable sort by pixel; its sorted values are the pairs' pixels.
        key, order = torch.sort(key, stable=True)
        pixel = key.to(torch.int64)
        flat = flat.index_select(0, order)
        # The Gaussian of each pair, in depth order (int32: the grid's entries fit, and divide ~2x faster).
        local = torch.div(flat.to(torch.int32), side * side, rounding_mode="floor").to(torch.int64)
        # The pair's pixel coordinates, gathered from (H·W,) tables of every pixel's column and row.
        every = torch.arange(H * W, device=means.device)
        pair_u = (every % W).to(means.dtype).index_select(0, pixel)
        pair_v = torch.div(every, W, rounding_mode="floor").to(means.dtype).index_select(0, pixel)
        # The unclamped α = o e^{−P/2} of each pair, as the grid computed it (the same arithmetic the
        # compositing would repeat per pair, so it reads these values instead).
        raw_kept = raw.reshape(-1).index_select(0, flat)
        # Index of each pair's segment start, for the per-pixel offset of the cumulative sum: the pairs are
        # sorted by pixel, so it is the number of pairs of all lower pixels (cheaper than a segmented scan).
        counts = torch.bincount(pixel, minlength=H * W)
        row_start = torch.cat((counts.new_zeros(1), torch.cumsum(counts, 0)))
        seg_start = row_start.index_select(0, pixel)
        columns = torch.arange(pixel.shape[0], device=means.device)
    return _PairLists(
        geometry, appearance, local, by_depth, pixel, pair_u, pair_v, raw_kept, seg_start, row_start, columns
    )


def _transmittance(
    alpha: torch.Tensor, seg_start: torch.Tensor, t_min: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """(T, alive) per pair from (M,) α in (pixel, depth) order: T = Π_{j<i} (1 − α_j) within the pixel, as
    exp of a segmented exclusive cumsum of log(1 − α); alive (0/1, α's dtype) marks the pairs before the
    pixel's T < t_min stop. Differentiable in α like any torch expression."""
    # Done in float64: the running sum over ~10⁶ pairs reaches ~10⁶ in magnitude, where float32 would lose
    # the per-pixel differences.
    log_keep = torch.log1p(-alpha.to(torch.float64))
    inclusive = torch.cumsum(log_keep, 0)
    exclusive = inclusive - log_keep
    seg_offset = exclusive.index_select(0, seg_start)
    # 3DGS stops before the contribution whose T·(1 − α) would fall below t_min; T decreases, so a prefix.
    # A 0/1 factor instead of a selection: the pairs past the stop are few, a gather would cost more.
    alive = ((inclusive - seg_offset).detach() >= math.log(t_min)).to(alpha.dtype)
    return torch.exp(exclusive - seg_offset).to(alpha.dtype), alive


def splat_pairs(
    g: Gaussians,
    K: torch.Tensor,
    H: int,
    W: int,
    T: torch.Tensor | None = None,
    settings: RasterSettings | None = None,
) -> Pairs:
    """The compositing weights α T of every contributing pair; :func:`rasterize` sums the same weights up
    (with its own fused backward pass; this one's gradients are plain torch autograd).

    Arguments as for :func:`rasterize`. Exposed so that tests can check that the discrete pair set does not
    change under a finite-difference step, and that the fused backward agrees with autograd.
    """
    s = settings or RasterSettings()
    lists = _pair_lists(g, K, H, W, T, s)
    n_pairs = int(lists.point.shape[0])
    # Differentiable α only for the kept pairs, already in (pixel, depth) order. index_select rather than
    # advanced indexing: its backward is an index_add, not a sorting index_put.
    rows = lists.geometry.index_select(0, lists.local)
    looks = lists.appearance.index_select(0, lists.local)
    alpha = _alpha(rows[:, :5], looks[:, 0], lists.pair_u, lists.pair_v, s.alpha_max, s.exact_ewa)
    trans, alive = _transmittance(alpha, lists.seg_start, s.t_min)
    weight = trans * alpha * alive
    return Pairs(lists.point, lists.pixel, weight, alive.bool(), rows[:, 5], looks[:, 1:], n_pairs)


def _pixel_matrix(lists: _PairLists, entries: torch.Tensor, n_pix: int) -> torch.Tensor:
    """The sparse (n_pix, M) CSR matrix with ``entries`` (M,) at (pixel of pair i, i): the pairs are sorted
    by pixel, so the row pointers are the segment starts. Times an (M, k) matrix it sums each pixel's pairs
    in pair order."""
    with warnings.catch_warnings():  # "sparse CSR support is in beta": the product used here is not
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(
            lists.row_start, lists.columns, entries, size=(n_pix, entries.shape[0]), check_invariants=False
        )


#: Rows of the (u, v, A, B, C, z) geometry table that the compositing reads term-major, per conic kind.
_EWA_TERMS = (0, 1, 2, 3, 4)
_ISO_TERMS = (0, 1, 2)


class _Composite(torch.autograd.Function):
    """Front-to-back compositing of the pairs into (colour, depth, silhouette) with a hand-written backward.

    The forward pass is :func:`splat_pairs`'s arithmetic followed by the scatter-adds, op for op, so renders
    are bit-identical to summing its weights. The backward pass replaces autograd's ~40 per-pair kernels
    (the cumsum's flips, the offset's scatter, each elementwise step) by the closed form, with w_i = α_i T_i
    and g_i = ∂L/∂w_i = ⟨∂L/∂colour, c_i⟩ + ∂L/∂depth · z_i + ∂L/∂silhouette at the pair's pixel:

        ∂L/∂α_i = g_i T_i alive_i − (Σ_{j after i in its pixel} g_j w_j) / (1 − α_i),

    then α = min(α_max, o e^{−P/2}) through P = A du² + 2B du dv + C dv² (du = pixel − u), and
    ∂L/∂z_i = ∂L/∂depth · w_i, ∂L/∂c_i = ∂L/∂colour · w_i. The suffix sums use the forward's device: one
    float64 cumsum over all pairs, minus each pixel's total. Gradients agree with autograd to rounding
    (tests/methods/test_gs_raster.py checks both against central differences and each other).
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx,
        geometry: torch.Tensor,
        appearance: torch.Tensor,
        lists: _PairLists,
        n_pix: int,
        s: RasterSettings,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        # The conic terms gathered term-major, (k, M): each is then a contiguous row, which the elementwise
        # kernels run faster on than on strided columns. The isotropic conic (B = 0, C = A) needs A alone.
        terms = _EWA_TERMS if s.exact_ewa else _ISO_TERMS
        rows = geometry.t()[list(terms)].contiguous().index_select(1, lists.local)
        # What each pair adds to its pixel, per unit weight, gathered row-major, (M, C + 2): colour, depth, 1.
        values = torch.cat((appearance[:, 1:], geometry[:, 5:], torch.ones_like(geometry[:, :1])), 1)
        values = values.index_select(0, lists.local)
        du, dv = lists.pair_u - rows[0], lists.pair_v - rows[1]
        # o e^{−P/2} at (du, dv): the pair lists carry it from the window grid's α cut (the same values).
        raw = lists.raw
        alpha = torch.clamp(raw, max=s.alpha_max)
        trans, alive = _transmittance(alpha, lists.seg_start, s.t_min)
        weight = trans * alpha * alive
        # Colour, depth and silhouette at once: Σ w_i values_i over each pixel's pairs is a sparse (pixel ×
        # pair) matrix with the weights as entries times the values, one CSR product (~10x faster than five
        # index_adds into the same pixel one after another; each pixel sums its pairs in order, as they do).
        sums = _pixel_matrix(lists, weight, n_pix) @ values
        n_ch = appearance.shape[1] - 1
        ctx.save_for_backward(rows, values, du, dv, raw, alpha, trans, alive, weight)
        ctx.lists, ctx.s, ctx.n_rows, ctx.appearance = lists, s, geometry.shape[0], appearance
        return sums[:, :n_ch], sums[:, n_ch], sums[:, n_ch + 1]

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx,
        g_color: torch.Tensor,
        g_depth: torch.Tensor,
        g_sil: torch.Tensor,
    ) -> tuple[torch.Tensor | None, torch.Tensor | None, None, None, None]:
        rows, values, du, dv, raw, alpha, trans, alive, weight = ctx.saved_tensors
        lists, s = ctx.lists, ctx.s
        pixel = lists.pixel
        n_ch = values.shape[1] - 2
        # Per pair, the upstream gradients at its pixel, (M, C + 2) as values: g_i = ⟨up_i, values_i⟩.
        up = torch.cat((g_color, g_depth[:, None], g_sil[:, None]), 1).index_select(0, pixel)
        # Summed column by column, left to right, as the term-by-term sum (sum(1) adds in another order).
        products = up * values
        g_w = products[:, 0]
        for c in range(1, n_ch + 2):
            g_w = g_w + products[:, c]
        g_col, g_z = up[:, :n_ch], up[:, n_ch]
        # Σ over the later pairs of the same pixel of g_j w_j: the pixel's total minus the inclusive prefix.
        gw = (g_w * weight).to(torch.float64)
        inclusive = torch.cumsum(gw, 0)
        start_excl = (inclusive - gw).index_select(0, lists.seg_start)
        total = torch.zeros(g_sil.shape[0], dtype=torch.float64, device=gw.device).index_add(0, pixel, gw)
        later = total.index_select(0, pixel) - (inclusive - start_excl)
        g_alpha = g_w * trans * alive - (later / (1.0 - alpha.to(torch.float64))).to(alpha.dtype)
        # Through the clamp (no gradient where it binds, as torch.clamp) to the unclamped α = o e^{−P/2}.
        g_raw = torch.where(raw <= s.alpha_max, g_alpha, torch.zeros_like(g_alpha))
        ga = g_raw * raw  # ∂L/∂(−P/2) … times −½ below, per conic term
        A = rows[2]
        per_term: tuple[torch.Tensor | None, ...]
        if s.exact_ewa:
            B, C = rows[3], rows[4]
            per_term = (ga * (A * du + B * dv), ga * (B * du + C * dv), -0.5 * ga * du * du, -ga * du * dv)
            per_term = (*per_term, -0.5 * ga * dv * dv)
        else:
            # P = A (du² + dv²): B and C do not enter (project's isotropic conic repeats A in C).
            per_term = (ga * A * du, ga * A * dv, -0.5 * ga * (du * du + dv * dv), None, None)
        g_geometry = g_appearance = None
        # Per column, 1-D index_adds into the Gaussians (a 2-D (M, k) source goes through scatter_add,
        # ~2x slower per value, after a strided stack); each Gaussian sums its pairs in pair order as before.
        zeros = ga.new_zeros(ctx.n_rows)
        if ctx.needs_input_grad[0]:
            columns = (*per_term, g_z * weight)
            g_geometry = torch.stack(
                [zeros if x is None else zeros.index_add(0, lists.local, x) for x in columns], 1
            )
        if ctx.needs_input_grad[1]:
            # ∂α/∂o = e^{−P/2} = raw / o; o > 0 for every kept pair (α ≥ alpha_min > 0).
            opacity = ctx.appearance[:, 0].index_select(0, lists.local)
            columns = (g_raw * raw / opacity, *(g_col[:, c] * weight for c in range(n_ch)))
            g_appearance = torch.stack([zeros.index_add(0, lists.local, x) for x in columns], 1)
        return g_geometry, g_appearance, None, None, None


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
    s = settings or RasterSettings()
    lists = _pair_lists(g, K, H, W, T, s)
    color, depth, sil = _Composite.apply(lists.geometry, lists.appearance, lists, H * W, s)
    return Render(color.reshape(H, W, -1), depth.reshape(H, W), sil.reshape(H, W), int(lists.local.shape[0]))
