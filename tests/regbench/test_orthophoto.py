"""Orthophotos (regbench.orthophoto): a textured plane seen from above, jitter + median against one pass,
the depth-aware weights against floaters, the grid's geometry, heights, tiled rendering and input errors."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.errors import ConfigError
from regbench.geometry import axis_angle_rotation, invert, make_transform, transform_points
from regbench.imagequality import psnr, ssim
from regbench.orthophoto import (
    MAX_PIXELS,
    OrthoGrid,
    mean_spacing,
    median_and_mean,
    orthophoto,
    splat,
    tile_starts,
    tile_window,
    tile_window_sum,
)

#: The ground frame of the test planes inside the world: tilted 20° about a slanted axis and moved, so
#: the renderer must use T_ground_world (a plane at world z = 0 would pass with the identity too).
T_WORLD_GROUND = make_transform(
    axis_angle_rotation(np.array([1.0, 2.0, 0.5]), np.radians(20)), [3.0, -2.0, 7.0]
)


def texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(…,3) smooth RGB in [0.3, 0.7] at ground (x, y) m: periods of 1.6–2.8 m (over 20 px at the GSDs
    used here, so the texture is resolved)."""
    r = 0.5 + 0.2 * np.sin(2 * np.pi * x / 1.6) * np.cos(2 * np.pi * y / 2.0)
    g = 0.5 + 0.2 * np.sin(2 * np.pi * (x + y) / 2.4)
    b = 0.5 + 0.2 * np.cos(2 * np.pi * (x - 2 * y) / 2.8)
    return np.stack([r, g, b], axis=-1)


def plane(n: int, size: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n points uniform on a size × size m textured plane (ground h = 0), in world coordinates."""
    xy = np.random.default_rng(seed).uniform(0.0, size, (n, 2))
    local = np.column_stack([xy, np.zeros(n)])
    return transform_points(T_WORLD_GROUND, local), texture(xy[:, 0], xy[:, 1])


def score(ortho, *, border_px: int = 2) -> tuple[float, float]:
    """PSNR and SSIM of an orthophoto against the texture at its pixel centres, over the footprint less a
    thin border (where the plane's edge cuts pixels)."""
    X, Y = ortho.grid.centres()
    ref = texture(X, Y)
    inner = np.zeros(ortho.grid.shape, dtype=bool)
    inner[border_px:-border_px, border_px:-border_px] = True
    keep = ortho.mask & inner
    return psnr(ortho.image, ref, mask=keep), ssim(ortho.image, ref, mask=keep)


def test_a_textured_plane_seen_from_above_matches_its_texture() -> None:
    """Default settings (GSD = the mean 1-NN spacing, 8 jittered passes, inpainting, sharpening): the
    orthophoto is the texture to ≥ 30 dB, and the footprint covers the plane. (SSIM is ~0.84 here: the
    texture's low local contrast leaves the sampling noise a large share of each window.)"""
    points, colors = plane(6000, 6.0, seed=0)
    ortho = orthophoto(points, colors, invert(T_WORLD_GROUND))
    assert ortho.grid.gsd == pytest.approx(mean_spacing(points))
    value, _ = score(ortho)
    assert value >= 30.0, value
    assert ortho.mask.mean() > 0.9
    assert np.nanmax(np.abs(ortho.height)) < 1e-6  # every point lies on the plane h = 0


def test_jitter_and_median_beat_a_single_pass_on_a_sparse_cloud() -> None:
    """At the default GSD a uniform cloud puts ~0.25 points in a pixel: one pass leaves ~40 % of the
    pixels empty (inpainted), 8 jittered passes cover most and average the rest. Over 4 seeds the fused
    image's PSNR is better by a margin every time (its SSIM stays about the same)."""
    gains, coverage = [], []
    for seed in range(4):
        points, colors = plane(2500, 4.0, seed=seed)
        T = invert(T_WORLD_GROUND)
        gsd = mean_spacing(points)
        single = orthophoto(points, colors, T, gsd=gsd, passes=1, rng=seed)
        fused = orthophoto(points, colors, T, gsd=gsd, passes=8, rng=seed)
        gains.append(score(fused)[0] - score(single)[0])
        coverage.append((single.covered.mean(), fused.covered.mean()))
    assert min(gains) > 0.5, gains
    assert all(one < 0.75 < eight for one, eight in coverage), coverage


def test_the_height_prior_keeps_floaters_out_of_the_ground() -> None:
    """10 % of the points float 3–10 m above the plane in random colours. At twice the default GSD
    (about one plane point per pixel, so floaters share pixels with ground points) β = 6 keeps them
    faint; β = 0 (plain splatting) blots the picture. Three draws of the scene."""
    for seed in range(3):
        points, colors = plane(4000, 5.0, seed=seed)
        rng = np.random.default_rng(7 + seed)
        n = len(points) // 10
        xy = rng.uniform(0.0, 5.0, (n, 2))
        floaters = transform_points(T_WORLD_GROUND, np.column_stack([xy, rng.uniform(3.0, 10.0, n)]))
        cloud, cloud_colors = np.vstack([points, floaters]), np.vstack([colors, rng.random((n, 3))])
        T = invert(T_WORLD_GROUND)
        gsd = 2 * mean_spacing(points)
        prior = score(orthophoto(cloud, cloud_colors, T, gsd=gsd))[0]
        plain = score(orthophoto(cloud, cloud_colors, T, gsd=gsd, beta=0.0))[0]
        assert prior > plain + 5.0, (seed, prior, plain)


def test_a_point_at_a_pixel_centre_splats_into_that_pixel_only() -> None:
    grid = OrthoGrid(x0=0.0, y1=4.0, gsd=0.5, width=8, height=8)
    centre_x, centre_y = grid.centres()
    assert (centre_x[0, 0], centre_y[0, 0]) == (0.25, 3.75)  # row 0 is the top (largest y)
    uv = grid.to_pixels(np.array([[1.25, 2.75], [1.5, 2.75]]))
    assert np.allclose(uv, [[2.0, 2.0], [2.5, 2.0]])
    num, den = splat(uv[:1], np.array([[0.3, 0.6, 0.9]]), np.array([2.0]), grid.shape)
    assert den[2, 2] == pytest.approx(2.0) and den.sum() == pytest.approx(2.0)
    assert np.allclose(num[2, 2], [0.6, 1.2, 1.8])
    _, den = splat(uv[1:], np.ones((1, 1)), np.ones(1), grid.shape)  # half-way: two pixels share it
    assert den[2, 2] == pytest.approx(0.5) and den[2, 3] == pytest.approx(0.5)


def test_clouds_share_a_grid_and_heights_are_metres_above_the_ground() -> None:
    """Two clouds on one grid: same raster; a copy of the plane 1.5 m higher reads 1.5 m everywhere."""
    points, colors = plane(3000, 4.0, seed=2)
    T = invert(T_WORLD_GROUND)
    low = orthophoto(points, colors, T, passes=2, inpaint=False, sharpen=False)
    up = T_WORLD_GROUND @ make_transform(t=[0.0, 0.0, 1.5]) @ T  # world → 1.5 m up the ground normal
    lift = transform_points(up, points)
    high = orthophoto(lift, colors, T, grid=low.grid, passes=2, inpaint=False, sharpen=False)
    assert high.grid == low.grid and high.image.shape == (*low.grid.shape, 3)
    both = low.covered & high.covered
    assert both.mean() > 0.5
    assert np.allclose(high.height[both] - low.height[both], 1.5)
    assert np.isnan(low.height[~low.covered]).all()
    assert not low.image[~low.mask].any()  # nothing drawn outside the footprint


def test_median_and_mean_leave_out_missing_passes() -> None:
    stack = np.array([[1.0, np.nan, np.nan], [5.0, 2.0, np.nan], [3.0, 4.0, np.nan], [np.nan, 9.0, np.nan]])
    median, mean = median_and_mean(stack[..., None])
    assert np.allclose(median[:2, 0], [3.0, 4.0]) and np.allclose(mean[:2, 0], [3.0, 5.0])
    assert np.isnan(median[2, 0]) and np.isnan(mean[2, 0])


def test_a_tiled_render_equals_the_whole_one() -> None:
    """Tiles of 24 px overlapping by 6 (about 25 tiles, seams everywhere) on a plane with floaters: the
    image, weights, heights and masks equal the whole raster's to rounding; the options are recorded."""
    points, colors = plane(3000, 4.0, seed=3)
    rng = np.random.default_rng(3)
    up = transform_points(
        T_WORLD_GROUND, np.column_stack([rng.uniform(0, 4, (300, 2)), rng.uniform(0, 3, 300)])
    )
    cloud, cloud_colors = np.vstack([points, up]), np.vstack([colors, rng.random((300, 3))])
    T = invert(T_WORLD_GROUND)
    whole = orthophoto(cloud, cloud_colors, T)
    tiled = orthophoto(cloud, cloud_colors, T, tile_above=0, tile_px=24, tile_overlap=6)
    assert whole.settings["tiles"] == 1 and tiled.settings["tiles"] >= 16
    assert (tiled.settings["tile_px"], tiled.settings["tile_overlap"], tiled.settings["tile_above"]) == (
        24,
        6,
        0,
    )
    assert tiled.settings["passes"] == 8 and tiled.settings["gsd"] == whole.grid.gsd
    assert np.array_equal(tiled.covered, whole.covered) and np.array_equal(tiled.mask, whole.mask)
    assert np.abs(tiled.image - whole.image).max() < 1e-9
    assert np.abs(tiled.weight - whole.weight).max() < 1e-9 * whole.weight.max()
    assert np.array_equal(np.isnan(tiled.height), np.isnan(whole.height))
    assert np.nanmax(np.abs(tiled.height - whole.height)) < 1e-9


@pytest.mark.parametrize("shape,tile,overlap", [((100, 77), 40, 8), ((33, 120), 32, 16), ((9, 9), 4, 0)])
def test_tile_windows_sum_to_one_across_seams(shape: tuple[int, int], tile: int, overlap: int) -> None:
    """The blending windows of all tiles sum to 1 at every pixel (no seam), tiles cover the raster, and
    across a seam both neighbours contribute (a cosine taper, not a cut)."""
    assert np.allclose(tile_window_sum(shape, tile, overlap), 1.0, atol=1e-12)
    starts = tile_starts(shape[1], tile, overlap)
    assert starts[0] == 0 and starts[-1] + tile >= shape[1]
    w = tile_window(tile, overlap, rise=True, fall=True)
    if overlap:
        assert np.all((w[:overlap] > 0) & (w[:overlap] < 1)) and np.allclose(w[:overlap] + w[-overlap:], 1)
    # Overlap of half a tile: an inner tile's window is the Hann window sin²(π (i + ½) / tile).
    half = tile_window(32, 16, rise=True, fall=True)
    assert np.allclose(half, np.sin(np.pi * (np.arange(32) + 0.5) / 32) ** 2)


@pytest.mark.parametrize(
    "kwargs,words",
    [
        ({"points": np.zeros((5, 2))}, ["points", "(N,3)"]),
        ({"colors": np.zeros((4, 3))}, ["colors", "(N,3)"]),
        ({"passes": 0}, ["passes"]),
        ({"beta": -1.0}, ["beta"]),
        ({"T_ground_world": np.eye(3)}, ["T_ground_world", "4×4"]),
        ({"gsd": 0.0}, ["gsd"]),
        ({"gsd": 1e-5}, ["exceeds", str(MAX_PIXELS)]),
        ({"tile_overlap": 600}, ["tile_overlap", "tile_px"]),
        ({"tile_above": -1}, ["tile_above"]),
    ],
)
def test_bad_input_names_the_argument(kwargs: dict, words: list[str]) -> None:
    points = np.random.default_rng(0).uniform(0, 10, (5, 3))
    args = {"points": points, "colors": np.full((5, 3), 0.5), "T_ground_world": np.eye(4), **kwargs}
    with pytest.raises(ConfigError) as info:
        orthophoto(args.pop("points"), args.pop("colors"), args.pop("T_ground_world"), **args)
    assert all(w in str(info.value) for w in words), str(info.value)
