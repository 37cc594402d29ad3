"""RGB-D frames: back-projection, resizing with K, poses, and how pairs and perturbations carry frames."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.errors import InvalidInputError
from regbench.geometry import axis_angle_rotation, make_transform
from regbench.perturb import add_noise, rotate
from regbench.rgbd import RGBDFrame, relative_pose
from regbench.types import Pair

K = np.array([[60.0, 0.0, 31.5], [0.0, 50.0, 23.5], [0.0, 0.0, 1.0]])


def frame(seed: int = 0, h: int = 48, w: int = 64, **kwargs) -> RGBDFrame:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.5, 4.0, (h, w))
    depth[rng.random((h, w)) < 0.1] = 0.0
    return RGBDFrame(rng.random((h, w, 3)), depth, K, **kwargs)


def project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    uvw = points @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def test_back_projection_reprojects_to_the_pixel_centres_and_drops_invalid_pixels():
    f = frame()
    cloud = f.to_cloud()
    valid = f.valid.reshape(-1)
    assert len(cloud) == int(valid.sum()) < f.depth.size
    v, u = np.nonzero(f.valid)
    np.testing.assert_allclose(project(cloud.points, K), np.stack([u, v], axis=1), atol=1e-9)
    np.testing.assert_allclose(cloud.points[:, 2], f.depth[f.valid])
    np.testing.assert_array_equal(cloud.colors, f.color[f.valid])
    # Every pixel, invalid ones at the camera origin (UR&R's grid).
    grid = f.camera_points()
    assert grid.shape == (48 * 64, 3)
    assert np.all(grid[~valid] == 0.0)


@pytest.mark.parametrize("size", [(24, 32), (16, 16), (96, 128)])
def test_resize_rescales_the_intrinsics_so_a_plane_keeps_its_metric_footprint(size):
    """A fronto-parallel plane at 2 m: every resized pixel still back-projects onto the same plane patch."""
    h, w = 48, 64
    f = RGBDFrame(np.full((h, w, 3), 0.5), np.full((h, w), 2.0), K)
    g = f.resized(*size)
    assert g.shape == size
    extent = lambda c: (c.points[:, :2].min(0), c.points[:, :2].max(0))  # noqa: E731
    (lo_f, hi_f), (lo_g, hi_g) = extent(f.to_cloud()), extent(g.to_cloud())
    # The outermost pixel centres move inward by half a (larger) pixel: compare the full image borders.
    pix_f = 2.0 / np.array([K[0, 0], K[1, 1]])
    pix_g = 2.0 / np.array([g.K[0, 0], g.K[1, 1]])
    np.testing.assert_allclose(lo_f - pix_f / 2, lo_g - pix_g / 2, atol=1e-9)
    np.testing.assert_allclose(hi_f + pix_f / 2, hi_g + pix_g / 2, atol=1e-9)


def test_resize_takes_depth_by_nearest_and_averages_colour():
    f = frame(seed=1)
    g = f.resized(24, 32)
    # Nearest: every output depth is one of the input's, never a blend across an edge.
    assert np.isin(g.depth, f.depth).all()
    # Box average of 2×2 blocks when halving.
    np.testing.assert_allclose(g.color, f.color.reshape(24, 2, 32, 2, 3).mean(axis=(1, 3)), atol=1e-12)


def test_relative_pose_is_target_from_source():
    Ts = make_transform(axis_angle_rotation(np.array([1.0, 2.0, 3.0]), 0.4), np.array([0.2, -0.1, 1.0]))
    Tt = make_transform(axis_angle_rotation(np.array([-1.0, 0.5, 0.2]), 0.7), np.array([1.0, 0.3, -0.5]))
    src, tgt = frame(0, T_world_cam=Ts), frame(1, T_world_cam=Tt)
    T = relative_pose(src, tgt)
    x_cam_src = src.to_cloud().points[:5]
    world = x_cam_src @ Ts[:3, :3].T + Ts[:3, 3]
    in_tgt = (world - Tt[:3, 3]) @ Tt[:3, :3]
    np.testing.assert_allclose(x_cam_src @ T[:3, :3].T + T[:3, 3], in_tgt, atol=1e-9)
    assert relative_pose(frame(0), tgt) is None


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"depth": -np.ones((4, 4))}, "negative"),
        ({"depth": np.full((4, 4), np.nan)}, "NaN"),
        ({"depth": np.ones((4, 5))}, "but depth is"),
        ({"color": np.full((4, 4, 3), 2.0)}, r"\[0, 1\]"),
        ({"K": [[1.0, 0.2, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}, "fx, fy > 0"),
        ({"K": np.eye(4)}, "3×3"),
        ({"T_world_cam": np.ones((4, 4))}, "T_world_cam"),
    ],
)
def test_bad_frames_name_the_field(kwargs, match):
    fields = {"color": np.zeros((4, 4, 3)), "depth": np.ones((4, 4)), "K": K, "frame_id": "f7"} | kwargs
    with pytest.raises(InvalidInputError, match=match) as info:
        RGBDFrame(**fields)
    assert "frame f7" in str(info.value)


def test_a_pair_takes_both_frames_or_neither():
    f = frame()
    with pytest.raises(InvalidInputError, match="both RGB-D frames"):
        Pair("p", f.to_cloud(), f.to_cloud(), source_rgbd=f)
    pair = Pair("p", f.to_cloud(), f.to_cloud(), source_rgbd=f, target_rgbd=f)
    assert pair.has_rgbd and pair.replace(meta={"x": 1}).has_rgbd


def test_a_rigid_perturbation_moves_the_source_frame_with_its_cloud_and_noise_drops_the_frames():
    src, tgt = frame(0), frame(1)
    pair = Pair("p", src.to_cloud(), tgt.to_cloud(), T_gt=np.eye(4), source_rgbd=src, target_rgbd=tgt)
    moved = rotate(pair, 20.0, rng=np.random.default_rng(0))
    assert moved.has_rgbd
    np.testing.assert_allclose(moved.source_rgbd.to_cloud().points, moved.source.points, atol=1e-12)
    noisy = add_noise(pair, 0.01, unit="m", rng=np.random.default_rng(0))
    assert not noisy.has_rgbd
