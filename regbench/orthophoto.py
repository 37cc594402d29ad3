"""Orthophotos of coloured point clouds by depth-aware soft rasterisation on a ground frame (seed 002 §5).

Input: points (N,3) in metres in any world frame, their colours (N,3) in [0, 1], and the 4×4
``T_ground_world`` that maps world coordinates into a ground frame: z up, so local (x, y) are the map
coordinates and local z = h is the height above the ground plane. This module does not estimate the
frame (a ground-plane estimator provides it).

Steps (docs/algorithms.md §9.5):

1. **Grid** (:class:`OrthoGrid`): square pixels of ``gsd`` metres, row 0 at the largest y (north up),
   column 0 at the smallest x. GSD defaults to the mean 1-NN spacing; the extent to the points' bounding
   box. Several clouds share one grid by passing the same ``grid``.
2. **Weights**: h_norm = clip(h / h_max, 0, 1) with h_max the 99.5th height percentile (a few floaters do
   not set it), w = exp(−β h_norm): near-ground points count fully, high floaters hardly.
3. **Splatting**: each point adds b·w·c and b·w to the 4 pixels around it (bilinear b); a pass's image
   is Σ b w c / Σ b w.
4. **Multi-jitter**: ``passes`` passes, each with the grid shifted by a random sub-pixel offset in
   [−0.5, 0.5]² px (one pass: no shift). The per-pixel median of the passes is the *teacher*, their mean
   the *student*.
5. **Confidence fusion**: the confidence is the weight sum W (mean per pass), divided by its 95th
   percentile over covered pixels, clipped to 1 and Gaussian-smoothed (σ = 1 px). Below the 10 % quantile
   of W the teacher is used; above it, confidence·student + (1 − confidence)·teacher.
6. **Holes**: the footprint is the covered pixels closed morphologically (a disc of ``close_px``);
   uncovered pixels inside it are filled by Telea inpainting (:func:`regbench.inpaint.inpaint_telea`,
   radius 3 px).
7. **Sharpening**: unsharp masking, I + 0.5 (I − G_σ=1px * I), the blur normalised over the footprint.

**Tiles** (seed step 6): a raster of more than ``tile_above`` pixels renders steps 3–4 (the per-pass stack,
8 passes × 4 float32 channels per pixel, the memory peak) in overlapping tiles of ``tile_px`` pixels a side,
``tile_overlap`` pixels shared with each neighbour. Each tile's teacher, student and weight are weighted by
a 2-D cosine window — the outer product of two 1-D windows that rise as sin² (a Hann half-window) over the
overlap with a neighbour and are flat elsewhere (a Tukey window; ``tile_overlap = tile_px / 2`` makes it a
full Hann window) — and the sums are divided by the summed windows. Neighbouring tapers are cos² and sin² of
the same angle, so the windows sum to 1 at every pixel (:func:`tile_window_sum`). Every tile splats every
point that reaches its pixels, with the jitter offsets of the whole raster, so a tile's values equal the
whole raster's there and the tiled render equals the untiled one to rounding; the windows guard the seams.
The stack's memory is then one tile's (≈ 0.3 GB with its sort at 1024 px) instead of the raster's (≈ 2.6
GB at 10 M px); fusion, inpainting and sharpening still run on the whole raster, so :data:`MAX_PIXELS`
still bounds it (docs/algorithms.md §9.5 has measured peaks).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.ndimage import binary_closing, gaussian_filter

from regbench.errors import ConfigError
from regbench.geometry import nn_tree, transform_points
from regbench.inpaint import inpaint_telea

#: Largest raster rendered (pixels): 8 passes of 3 channels in float32 take ~1 GB at this size.
MAX_PIXELS = 10_000_000
#: Height percentile used as the scene maximum (h_max) when normalising heights.
H_MAX_PERCENTILE = 99.5
#: Quantile of the weight sum below which the teacher alone is used.
LOW_CONFIDENCE_QUANTILE = 0.10
#: Percentile of the weight sum that maps to full confidence.
FULL_CONFIDENCE_PERCENTILE = 95.0
INPAINT_RADIUS_PX = 3.0
SHARPEN_SIGMA_PX = 1.0
SHARPEN_AMOUNT = 0.5
#: Rasters of more than this many pixels are rendered in tiles (module docstring).
TILE_ABOVE = 4_000_000
#: Tile side and overlap with each neighbour (pixels).
TILE_PX = 1024
TILE_OVERLAP = 64


@dataclass(frozen=True)
class OrthoGrid:
    """A raster on the ground frame: ``width`` × ``height`` square pixels of ``gsd`` m; the top-left
    corner of pixel (row 0, col 0) lies at ground (x0, y1); rows run towards −y (north up)."""

    x0: float
    y1: float
    gsd: float
    width: int
    height: int

    @classmethod
    def covering(cls, xy: np.ndarray, gsd: float, *, margin_px: int = 1) -> OrthoGrid:
        """The smallest grid holding every (N,2) ground position, plus ``margin_px`` pixels each side.

        Raises:
            ConfigError: ``gsd`` is not a positive number, or the raster would exceed :data:`MAX_PIXELS`.
        """
        if not (math.isfinite(gsd) and gsd > 0):
            raise ConfigError(f"orthophoto: gsd must be a positive number of metres, got {gsd!r}")
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        width = int(np.ceil((hi[0] - lo[0]) / gsd)) + 1 + 2 * margin_px
        height = int(np.ceil((hi[1] - lo[1]) / gsd)) + 1 + 2 * margin_px
        if width * height > MAX_PIXELS:
            raise ConfigError(
                f"orthophoto: {width}×{height} px at gsd {gsd:g} m exceeds {MAX_PIXELS} pixels",
                hint="use a larger gsd",
            )
        return cls(
            float(lo[0] - margin_px * gsd), float(hi[1] + margin_px * gsd + gsd), float(gsd), width, height
        )

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns)."""
        return self.height, self.width

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) in metres: matplotlib ``imshow``'s ``extent``."""
        return self.x0, self.x0 + self.width * self.gsd, self.y1 - self.height * self.gsd, self.y1

    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """(N,2) continuous (col, row) of (N,2) ground positions; pixel centres at integers."""
        col = (xy[:, 0] - self.x0) / self.gsd - 0.5
        row = (self.y1 - xy[:, 1]) / self.gsd - 0.5
        return np.column_stack([col, row])

    def centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(H,W) ground x and y of every pixel centre."""
        cols = self.x0 + (np.arange(self.width) + 0.5) * self.gsd
        rows = self.y1 - (np.arange(self.height) + 0.5) * self.gsd
        return np.meshgrid(cols, rows)


@dataclass(frozen=True)
class Orthophoto:
    """A rendered orthophoto.

    Attributes:
        image: (H,W,3) colours in [0, 1]; 0 outside ``mask``.
        weight: (H,W) Σ b·w per pass (mean over passes): the coverage the confidence comes from.
        height: (H,W) height h (m, ground frame) of the covered pixels (the median over passes of
            Σ b w h / Σ b w); NaN where no point fell (holes are not filled with made-up heights).
        covered: (H,W) bool, some point fell in the pixel in some pass.
        mask: (H,W) bool, the footprint: ``covered`` plus the inpainted holes.
        grid: the raster's :class:`OrthoGrid`.
        settings: the options it was rendered with (``gsd``, ``beta``, ``passes``, ``h_max`` as used,
            ``inpaint``, ``sharpen``, ``close_px``, ``tile_above``, ``tile_px``, ``tile_overlap``) and
            ``tiles``, the number of tiles drawn (1: rendered whole).
    """

    image: np.ndarray
    weight: np.ndarray
    height: np.ndarray
    covered: np.ndarray
    mask: np.ndarray
    grid: OrthoGrid
    settings: Mapping[str, Any] = field(default_factory=dict)


def mean_spacing(points: np.ndarray) -> float:
    """Mean distance (m) from each of (N,3) points to its nearest other point."""
    if len(points) < 2:
        raise ConfigError("orthophoto: at least 2 points are needed to measure the point spacing")
    d, _ = nn_tree(points).query(points, k=2)
    return float(d[:, 1].mean())


def ground_coordinates(points: np.ndarray, T_ground_world: np.ndarray) -> np.ndarray:
    """(N,3) ground-frame coordinates (x, y, h) of (N,3) world points."""
    T = np.asarray(T_ground_world, dtype=np.float64)
    if T.shape != (4, 4):
        raise ConfigError(f"orthophoto: T_ground_world must be 4×4, got {T.shape}")
    return transform_points(T, np.asarray(points, dtype=np.float64))


def splat(
    uv: np.ndarray, values: np.ndarray, weights: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear splatting: (H,W,C) Σ b·w·value and (H,W) Σ b·w of points at (N,2) continuous (col, row)
    pixel positions, (N,C) ``values``, (N,) ``weights``. Corners outside the raster are dropped."""
    H, W = shape
    c0 = np.floor(uv).astype(np.int64)
    frac = uv - c0
    num = np.zeros((H * W, values.shape[1]))
    den = np.zeros(H * W)
    for dc in (0, 1):
        for dr in (0, 1):
            col, row = c0[:, 0] + dc, c0[:, 1] + dr
            b = (frac[:, 0] if dc else 1 - frac[:, 0]) * (frac[:, 1] if dr else 1 - frac[:, 1])
            ok = (col >= 0) & (col < W) & (row >= 0) & (row < H)
            index, bw = row[ok] * W + col[ok], (b * weights)[ok]
            den += np.bincount(index, bw, minlength=H * W)
            for k in range(values.shape[1]):
                num[:, k] += np.bincount(index, bw * values[ok, k], minlength=H * W)
    return num.reshape(H, W, -1), den.reshape(H, W)


def height_weights(h: np.ndarray, beta: float, h_max: float | None = None) -> np.ndarray:
    """(N,) w = exp(−β clip(h / h_max, 0, 1)); h_max defaults to the 99.5th percentile of ``h``."""
    top = _h_top(h, h_max)
    if top <= 0:  # everything on or under the plane: every point is ground
        return np.ones(len(h))
    return np.exp(-beta * np.clip(h / top, 0.0, 1.0))


def _h_top(h: np.ndarray, h_max: float | None) -> float:
    return float(np.percentile(h, H_MAX_PERCENTILE)) if h_max is None else float(h_max)


def tile_starts(size: int, tile: int, overlap: int) -> list[int]:
    """First pixel of each tile along an axis of ``size`` pixels: a stride of ``tile − overlap``, the last
    tile reaching the end (it may extend past it)."""
    return list(range(0, max(size - overlap, 1), tile - overlap))


def tile_window(tile: int, overlap: int, *, rise: bool, fall: bool) -> np.ndarray:
    """(tile,) 1-D blending window: sin²(π (i + ½) / (2·overlap)) over the first ``overlap`` pixels when
    ``rise`` (a neighbour before), its mirror over the last ``overlap`` when ``fall``, 1 elsewhere."""
    w = np.ones(tile)
    if overlap > 0:
        taper = np.sin(np.pi * (np.arange(overlap) + 0.5) / (2 * overlap)) ** 2
        if rise:
            w[:overlap] = taper
        if fall:
            w[tile - overlap :] = taper[::-1]
    return w


def _tiles(shape: tuple[int, int], tile: int, overlap: int):
    """(row slice, col slice, (h, w) window cropped to the raster) of every tile."""
    H, W = shape
    rows, cols = tile_starts(H, tile, overlap), tile_starts(W, tile, overlap)
    for i, r0 in enumerate(rows):
        wr = tile_window(tile, overlap, rise=i > 0, fall=i < len(rows) - 1)[: H - r0]
        for j, c0 in enumerate(cols):
            wc = tile_window(tile, overlap, rise=j > 0, fall=j < len(cols) - 1)[: W - c0]
            yield slice(r0, r0 + len(wr)), slice(c0, c0 + len(wc)), np.outer(wr, wc)


def tile_window_sum(shape: tuple[int, int], tile: int, overlap: int) -> np.ndarray:
    """(H,W) the sum of every tile's window over a raster of ``shape``: 1 everywhere (no seam)."""
    total = np.zeros(shape)
    for rs, cs, win in _tiles(shape, tile, overlap):
        total[rs, cs] += win
    return total


def _disc(radius: int) -> np.ndarray:
    y, x = np.mgrid[-radius : radius + 1, -radius : radius + 1]
    return x**2 + y**2 <= radius**2


def unsharp(image: np.ndarray, mask: np.ndarray, sigma: float, amount: float) -> np.ndarray:
    """I + amount·(I − blur(I)) inside ``mask``, the Gaussian blur normalised over the mask so the
    empty outside does not darken the edge; clipped to [0, 1]."""
    m = mask.astype(np.float64)
    blur = gaussian_filter(image * m[..., None], (sigma, sigma, 0))
    norm = gaussian_filter(m, sigma)[..., None]
    blur = np.where(norm > 1e-9, blur / np.maximum(norm, 1e-9), image)
    return np.where(mask[..., None], np.clip(image + amount * (image - blur), 0.0, 1.0), 0.0)


def orthophoto(
    points: np.ndarray,
    colors: np.ndarray,
    T_ground_world: np.ndarray,
    *,
    gsd: float | None = None,
    grid: OrthoGrid | None = None,
    beta: float = 6.0,
    passes: int = 8,
    rng: np.random.Generator | int | None = 0,
    inpaint: bool = True,
    sharpen: bool = True,
    h_max: float | None = None,
    close_px: int = 3,
    tile_above: int = TILE_ABOVE,
    tile_px: int = TILE_PX,
    tile_overlap: int = TILE_OVERLAP,
) -> Orthophoto:
    """The orthophoto of (N,3) world ``points`` with (N,3) ``colors`` in [0, 1] (module docstring).

    Args:
        T_ground_world: 4×4 world → ground frame (z up; local z is the height h in metres).
        gsd: metres per pixel (default: the mean 1-NN spacing); ignored when ``grid`` is given.
        grid: the raster to draw into (share one between clouds to compare them pixel for pixel).
        beta: the height prior's strength; 0 weights every point alike.
        passes: jittered passes (1: a single pass without jitter, no median).
        rng: the jitter's generator or seed.
        inpaint, sharpen: steps 6 and 7 on or off.
        h_max: the height (m) that maps to h_norm = 1 (default: the cloud's 99.5th percentile); pass the
            same value to clouds that should be weighted alike.
        close_px: radius (px) of the closing that turns the covered pixels into the footprint.
        tile_above: render in tiles when the raster has more pixels than this (0: always).
        tile_px, tile_overlap: tile side and the overlap with each neighbour (pixels; overlap ≤ tile / 2).

    Raises:
        ConfigError: shapes or options out of range (the message names the argument).
    """
    pts = np.asarray(points, dtype=np.float64)
    col = np.asarray(colors, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ConfigError(f"orthophoto: points must be a non-empty (N,3) array, got {pts.shape}")
    if col.shape != pts.shape:
        raise ConfigError(f"orthophoto: colors must be (N,3) like points {pts.shape}, got {col.shape}")
    if passes < 1:
        raise ConfigError(f"orthophoto: passes must be ≥ 1, got {passes}")
    if beta < 0:
        raise ConfigError(f"orthophoto: beta must be ≥ 0, got {beta}")
    if tile_above < 0:
        raise ConfigError(f"orthophoto: tile_above must be ≥ 0 pixels, got {tile_above}")
    if tile_px < 2 or not (0 <= 2 * tile_overlap <= tile_px):
        raise ConfigError(
            f"orthophoto: tile_px must be ≥ 2 and tile_overlap in [0, tile_px / 2], got tile_px {tile_px}, "
            f"tile_overlap {tile_overlap}"
        )
    local = ground_coordinates(pts, T_ground_world)
    if grid is None:
        if gsd is None:
            gsd = mean_spacing(pts)
            if gsd == 0:
                raise ConfigError("orthophoto: the mean point spacing is 0 (duplicate points); pass gsd")
        grid = OrthoGrid.covering(local[:, :2], float(gsd))
    generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    w = height_weights(local[:, 2], beta, h_max)
    uv = grid.to_pixels(local[:, :2])
    offsets = np.zeros((1, 2)) if passes == 1 else generator.uniform(-0.5, 0.5, (passes, 2))
    values = np.column_stack([col, local[:, 2]])  # colour and height splatted alike
    tiled = grid.width * grid.height > tile_above
    if tiled:
        teacher, student, weight, n_tiles = _render_tiled(
            uv, values, w, offsets, grid.shape, tile_px, tile_overlap
        )
    else:
        teacher, student, weight = _render_block(uv, values, w, offsets, grid.shape)
        n_tiles = 1
    covered = weight > 1e-12
    settings = {
        "gsd": grid.gsd,
        "beta": float(beta),
        "passes": int(passes),
        "h_max": _h_top(local[:, 2], h_max),
        "inpaint": bool(inpaint),
        "sharpen": bool(sharpen),
        "close_px": int(close_px),
        "tile_above": int(tile_above),
        "tile_px": int(tile_px),
        "tile_overlap": int(tile_overlap),
        "tiles": n_tiles,
    }
    height = np.where(covered, teacher[..., 3], np.nan)
    image = _fuse(teacher[..., :3], student[..., :3], weight, covered)
    mask = (covered | binary_closing(covered, _disc(close_px))) if close_px > 0 else covered.copy()
    if inpaint:
        holes = mask & ~covered
        image = inpaint_telea(image, holes, radius=INPAINT_RADIUS_PX)
    else:
        mask = covered.copy()
    image = np.where(mask[..., None], np.clip(image, 0.0, 1.0), 0.0)
    if sharpen:
        image = unsharp(image, mask, SHARPEN_SIGMA_PX, SHARPEN_AMOUNT)
    return Orthophoto(image, weight, height, covered, mask, grid, settings)


def _render_block(
    uv: np.ndarray, values: np.ndarray, w: np.ndarray, offsets: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 3–4 on one raster block: (H,W,4) teacher and student (colour, height; NaN where no pass
    hit) and the (H,W) weight, from (N,2) pixel positions ``uv`` in the block, (N,4) ``values``, (N,)
    weights ``w`` and (P,2) jitter ``offsets``."""
    passes = len(offsets)
    stack = np.full((passes, *shape, 4), np.nan, dtype=np.float32)
    weight = np.zeros(shape)
    for p, offset in enumerate(offsets):
        num, den = splat(uv + offset, values, w, shape)
        hit = den > 1e-12
        stack[p][hit] = num[hit] / den[hit, None]
        weight += den / passes
    teacher, student = median_and_mean(stack)
    return teacher, student, weight


def _render_tiled(
    uv: np.ndarray,
    values: np.ndarray,
    w: np.ndarray,
    offsets: np.ndarray,
    shape: tuple[int, int],
    tile: int,
    overlap: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """:func:`_render_block` tile by tile, blended by the tiles' cosine windows (module docstring).
    Returns teacher, student, weight and the number of tiles."""
    teacher = np.zeros((*shape, 4))
    student = np.zeros((*shape, 4))
    valid = np.zeros(shape)  # summed windows where a tile's teacher is defined
    weight = np.zeros(shape)
    window_sum = np.zeros(shape)
    reach = 2.0  # a point splats into pixels up to 1 px + ½ px of jitter beyond its own
    n_tiles = 0
    for rs, cs, win in _tiles(shape, tile, overlap):
        n_tiles += 1
        near = (
            (uv[:, 0] >= cs.start - reach)
            & (uv[:, 0] < cs.stop + reach)
            & (uv[:, 1] >= rs.start - reach)
            & (uv[:, 1] < rs.stop + reach)
        )
        block = (rs.stop - rs.start, cs.stop - cs.start)
        window_sum[rs, cs] += win
        if not near.any():
            continue
        shift = np.array([cs.start, rs.start], dtype=np.float64)
        t, st, wt = _render_block(uv[near] - shift, values[near], w[near], offsets, block)
        ok = ~np.isnan(t[..., 0])
        teacher[rs, cs] += np.where(ok[..., None], t, 0.0) * win[..., None]
        student[rs, cs] += np.where(ok[..., None], st, 0.0) * win[..., None]
        valid[rs, cs] += ok * win
        weight[rs, cs] += wt * win
    has = valid > 0
    teacher = np.where(has[..., None], teacher / np.maximum(valid, 1e-300)[..., None], np.nan)
    student = np.where(has[..., None], student / np.maximum(valid, 1e-300)[..., None], np.nan)
    return teacher, student, weight / window_sum, n_tiles


def median_and_mean(stack: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel median and mean (float64) over axis 0 of ``stack`` (P, ...), NaN entries left out; NaN
    where all P are. (np.nanmedian does the same some 20× slower.)"""
    ordered = np.sort(stack, axis=0)  # NaNs sort last; the k valid entries take indices 0 … k − 1
    count = np.sum(~np.isnan(stack), axis=0)
    lo = np.take_along_axis(ordered, np.maximum((count - 1) // 2, 0)[None], axis=0)[0]
    hi = np.take_along_axis(ordered, (count // 2)[None], axis=0)[0]
    median = (lo.astype(np.float64) + hi) / 2.0
    total = np.where(np.isnan(stack), 0.0, stack).sum(axis=0, dtype=np.float64)
    empty = count == 0
    mean = total / np.maximum(count, 1)
    median[empty], mean[empty] = np.nan, np.nan
    return median, mean


def _fuse(teacher: np.ndarray, student: np.ndarray, weight: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """Confidence fusion (module docstring, step 5) on the covered pixels; 0 elsewhere."""
    out = np.zeros_like(teacher)
    if not covered.any():
        return out
    w = weight[covered]
    full = float(np.percentile(w, FULL_CONFIDENCE_PERCENTILE))
    confidence = gaussian_filter(np.clip(weight / max(full, 1e-12), 0.0, 1.0), 1.0)
    low = covered & (weight < float(np.quantile(w, LOW_CONFIDENCE_QUANTILE)))
    c = confidence[..., None]
    blend = c * student + (1.0 - c) * teacher
    out[covered] = np.where(low[covered][:, None], teacher[covered], blend[covered])
    return out
