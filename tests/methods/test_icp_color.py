"""Open3D coloured ICP (``icp-color``): conformance on coloured fixtures, params, colour beats geometry."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d
import pytest

from regbench.errors import ConfigError, InvalidInputError
from regbench.geometry import axis_angle_rotation, make_transform, rotation_error_deg, translation_error
from regbench.methods.icp import PointToPlaneICP
from regbench.methods.icp_color import ColoredICP
from regbench.rgbd import RGBDFrame, relative_pose
from regbench.testing import asymmetric_fixture, fixture_colors, parametrize_checks, pytest_params
from regbench.types import PointCloud

from ..conftest import shared

CHECKS = parametrize_checks({"icp-color": ColoredICP})
RNG = np.random.default_rng(0)


@pytest.mark.parametrize(("check_id", "check"), pytest_params(CHECKS))
def test_conformance(check_id: str, check: Callable[[], None]) -> None:
    check()


def test_fixture_colours_only_when_asked() -> None:
    """The coloured fixture is the same sampling painted; other registrars keep uncoloured clouds."""
    plain, painted = asymmetric_fixture(500, seed=3), asymmetric_fixture(500, seed=3, colored=True)
    assert plain.colors is None
    np.testing.assert_array_equal(painted.points, plain.points)
    np.testing.assert_allclose(painted.colors, fixture_colors(plain.points))
    assert painted.colors.min() >= 0.1 - 1e-12 and painted.colors.max() <= 0.9 + 1e-12
    assert painted.colors.std(axis=0).min() > 0.1  # every channel varies over the surface


# --- params ----------------------------------------------------------------------------------------


def test_params_recorded_verbatim() -> None:
    assert ColoredICP().get_params() == {
        "voxel_size": 0.01,
        "level_factors": (4.0, 2.0, 1.0),
        "max_iterations": (50, 30, 14),
        "normal_factor": 2.0,
        "normal_max_nn": 30,
        "lambda_geometric": 0.968,
        "relative_fitness": 1e-6,
        "relative_rmse": 1e-6,
    }
    custom = ColoredICP(voxel_size=0.02, level_factors=[2, 1], max_iterations=[20, 10])
    assert custom.get_params()["level_factors"] == [2, 1]
    assert ColoredICP.info.kind == "local" and ColoredICP.info.uses_colors and ColoredICP.info.needs_normals
    assert set(ColoredICP.length_params) == {"voxel_size", "relative_rmse"}


@pytest.mark.parametrize(
    "params",
    [
        {"voxel_size": 0.0},
        {"voxel_size": float("inf")},
        {"voxel_size": "fine"},
        {"level_factors": []},
        {"level_factors": (4.0, -2.0, 1.0)},
        {"level_factors": 4.0},
        {"max_iterations": (50, 30.5, 14)},
        {"max_iterations": (50, 30)},  # one cap per level
        {"normal_factor": 0.0},
        {"normal_max_nn": 2},
        {"lambda_geometric": 1.5},
        {"lambda_geometric": True},
        {"relative_fitness": -1e-6},
        {"relative_rmse": float("nan")},
    ],
    ids=repr,
)
def test_check_params_rejects(params: dict[str, Any]) -> None:
    key = next(iter(params))
    with pytest.raises(ConfigError, match=key):
        ColoredICP(**params).check_params()


@pytest.mark.parametrize("role", ["source", "target"])
def test_uncoloured_cloud_is_an_error_naming_the_role(role: str) -> None:
    coloured = asymmetric_fixture(500, seed=1, colored=True)
    plain = PointCloud(coloured.points, normals=coloured.normals)
    source, target = (plain, coloured) if role == "source" else (coloured, plain)
    with pytest.raises(InvalidInputError, match=f"{role}: icp-color needs coloured clouds"):
        ColoredICP().register(source, target, init=np.eye(4), rng=RNG)


# --- colour resolves what geometry cannot ------------------------------------------------------------


def _textured_plane(n: int, rng: np.random.Generator) -> PointCloud:
    """n points uniform on the 1 m × 1 m square z = 0, painted with a smooth texture (periods 17–23 cm)."""
    xy = rng.random((n, 2)) - 0.5
    colors = np.column_stack(
        [
            0.5 + 0.4 * np.sin(2 * np.pi * xy[:, 0] / 0.2),
            0.5 + 0.4 * np.sin(2 * np.pi * xy[:, 1] / 0.17 + 1.0),
            0.5 + 0.4 * np.sin(2 * np.pi * (xy[:, 0] + xy[:, 1]) / 0.23 + 2.0),
        ]
    )
    return PointCloud(
        np.column_stack([xy, np.zeros(n)]), normals=np.tile([0.0, 0.0, 1.0], (n, 1)), colors=colors
    )


@pytest.mark.parametrize("seed", range(4))
def test_colour_resolves_an_in_plane_slide(seed: int) -> None:
    """A textured plane slid 3 cm in-plane (and turned ≤ 3° about its normal): point-to-plane ICP has no
    in-plane gradient and stays at the init; coloured ICP recovers the slide. Independent samplings."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.0, 2 * np.pi)
    R = axis_angle_rotation(np.array([0.0, 0.0, 1.0]), np.radians(rng.uniform(-3.0, 3.0)))
    T = make_transform(R, [0.03 * np.cos(angle), 0.03 * np.sin(angle), 0.0])
    source, target = _textured_plane(12_000, rng), _textured_plane(12_000, rng).transformed(T)
    coloured = ColoredICP().register(source, target, init=np.eye(4), rng=RNG)
    plane = PointToPlaneICP(max_correspondence_distance=0.04).register(
        source, target, init=np.eye(4), rng=RNG
    )
    assert coloured.converged and coloured.diagnostics["levels_run"] == 3
    assert rotation_error_deg(coloured.T[:3, :3], R) < 0.05 and translation_error(coloured.T, T) < 1e-3
    assert translation_error(plane.T, T) > 0.02  # the geometric method cannot see the slide


# --- real RGB-D frames ---------------------------------------------------------------------------------


def _redwood_frame(root: Path, index: int, poses: np.ndarray) -> RGBDFrame:
    color = np.asarray(o3d.io.read_image(str(root / "color" / f"{index:05d}.jpg")), dtype=np.float64) / 255.0
    depth = np.asarray(o3d.io.read_image(str(root / "depth" / f"{index:05d}.png")), dtype=np.float64) / 1000.0
    # camera_primesense.json at every second pixel (exact: pixel 2u' is centred at u = 2u', so fx, cx halve).
    K = np.array([[262.5, 0.0, 159.75], [0.0, 262.5, 119.75], [0.0, 0.0, 1.0]])
    return RGBDFrame(color[::2, ::2], depth[::2, ::2], K, T_world_cam=poses[index], frame_id=str(index))


def test_redwood_frames_with_trajectory_ground_truth() -> None:
    """Redwood living-room1 frames 0 → 2 (1.5°, 4.7 cm apart; c2w trajectory.log GT), from identity.

    At full resolution the default 1 cm finest level diverges on this single-frame depth (the schedule
    then stops and says so); a 2 cm finest voxel recovers the motion (full resolution: 0.04° / 1.4 mm).
    """
    root = shared("open3d-redwood-livingroom1-rgbd")
    rows = [line.split() for line in (root / "trajectory.log").read_text().splitlines() if line.strip()]
    poses = np.array([[float(v) for v in row] for row in rows if len(row) == 4]).reshape(-1, 4, 4)
    source, target = _redwood_frame(root, 0, poses), _redwood_frame(root, 2, poses)
    T_gt = relative_pose(source, target)
    result = ColoredICP(voxel_size=0.02).register(
        source.to_cloud(), target.to_cloud(), init=np.eye(4), rng=RNG
    )
    assert result.converged
    assert rotation_error_deg(result.T[:3, :3], T_gt[:3, :3]) < 0.4
    assert translation_error(result.T, T_gt) < 0.01
    assert translation_error(np.eye(4), T_gt) > 0.04  # the init really is off
