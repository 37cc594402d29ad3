"""Closed-form checks of the gsfilter parts (regbench.cleaning): ground frame, features, pseudo-labels,
connectivity, ceiling, scores."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.cleaning import cleaning_scores, ground_frame, point_spacing
from regbench.cleaning.features import Features, anisotropy, compute_features, knn, local_density
from regbench.cleaning.pseudo_labels import AMBIGUOUS, NEGATIVE, POSITIVE, pseudo_labels
from regbench.cleaning.structure import ceiling_layer, column_strata, largest_components
from regbench.geometry import axis_angle_rotation, make_transform, transform_points


def grid(n: int, a: float) -> np.ndarray:
    """(n², 3) square grid of pitch ``a`` in the z = 0 plane, centred."""
    u = (np.arange(n) - (n - 1) / 2) * a
    x, y = np.meshgrid(u, u)
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])


def plane_with_cube(a: float = 0.1, side: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A 60×60 ground grid (pitch a) with a cube of edge ``side`` on it (its 5 visible faces, pitch a);
    returns the points and which are the cube's top."""
    ground = grid(60, a)
    m = round(side / a) + 1
    u = np.linspace(0, side, m)
    U, V = (g.ravel() for g in np.meshgrid(u, u))
    top = np.column_stack([U, V, np.full_like(U, side)])
    faces = [
        np.column_stack([U, np.zeros_like(U), V]),
        np.column_stack([U, np.full_like(U, side), V]),
        np.column_stack([np.zeros_like(U), U, V]),
        np.column_stack([np.full_like(U, side), U, V]),
    ]
    cube = np.vstack([top, *faces]) + [0.5, 0.5, 0.0]
    pts, is_top = np.vstack([ground, cube]), np.zeros(len(ground) + len(cube), bool)
    is_top[len(ground) : len(ground) + len(top)] = True
    return pts, is_top


def test_density_of_a_square_grid_is_k_over_pi_rbar_squared() -> None:
    a = 0.2
    pts = grid(21, a)
    interior = np.flatnonzero(np.all(np.abs(pts[:, :2]) < 8 * a, axis=1))
    d4, _ = knn(pts, 4)
    assert local_density(d4)[interior] == pytest.approx(4 / (np.pi * a**2))
    d8, _ = knn(pts, 8)  # 4 neighbours at a, 4 at a√2
    rbar = a * (1 + np.sqrt(2)) / 2
    assert local_density(d8)[interior] == pytest.approx(8 / (np.pi * rbar**2))


def test_anisotropy_is_one_on_a_plane_and_zero_on_a_full_cubic_shell() -> None:
    pts = grid(15, 0.1)
    _, idx = knn(pts, 8)
    interior = np.flatnonzero(np.all(np.abs(pts[:, :2]) < 0.5, axis=1))
    assert anisotropy(pts, idx)[interior] == pytest.approx(1.0)
    u = np.arange(-2, 3) * 0.1
    lattice = np.stack(np.meshgrid(u, u, u), -1).reshape(-1, 3)
    centre = int(np.argmin(np.linalg.norm(lattice, axis=1)))
    _, idx = knn(lattice, 26)  # the 3×3×3 shell: an isotropic covariance
    assert anisotropy(lattice, idx)[centre] == pytest.approx(0.0, abs=1e-9)


def test_anisotropy_separates_surfaces_from_isotropic_noise() -> None:
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.uniform(0, 5, (4000, 2)), rng.normal(0, 0.002, 4000)])
    blob = rng.normal(0, 1.0, (4000, 3))
    for pts in (plane, blob):
        _, idx = knn(pts, 20)
        pts_a = anisotropy(pts, idx)
        if pts is plane:
            assert np.median(pts_a) > 0.98
        else:
            assert np.median(pts_a) < 0.8  # ≈ 0 in the limit; 20 neighbours leave a sampling spread


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ground_frame_recovers_a_tilted_plane_and_heights_above_it(seed: int) -> None:
    pts, is_top = plane_with_cube()
    R = axis_angle_rotation(np.array([1.0, 0.3, 0.0]) / np.hypot(1, 0.3), np.radians(25))
    T = make_transform(R, np.array([3.0, -2.0, 10.0]))
    world = transform_points(T, pts)
    cams = transform_points(T, np.array([[0.0, 0.0, 20.0]]))
    frame = ground_frame(world, camera_centres=cams, rng=np.random.default_rng(seed))
    assert frame.normal @ (R @ [0, 0, 1]) == pytest.approx(1.0, abs=1e-9)
    local = frame.local(world)
    assert local[is_top, 2] == pytest.approx(1.0, abs=1e-9)  # the cube's top: 1 m above the ground
    assert np.abs(local[:3600, 2]).max() < 1e-9
    assert frame.spacing == pytest.approx(0.1)
    assert frame.inliers[:3600].all() and not frame.inliers[is_top].any()
    assert np.allclose(frame.T_ground_world[:3, :3] @ frame.T_ground_world[:3, :3].T, np.eye(3))
    assert np.linalg.det(frame.T_ground_world[:3, :3]) == pytest.approx(1.0)


def test_ground_normal_faces_the_side_with_most_off_plane_points_without_cameras() -> None:
    pts, is_top = plane_with_cube()
    flipped = pts * [1, 1, -1]  # the cube hangs below: "up" is now −z
    frame = ground_frame(flipped, rng=np.random.default_rng(0))
    assert frame.normal == pytest.approx([0, 0, -1])
    assert frame.local(flipped)[is_top, 2] == pytest.approx(1.0)


def test_height_outlierness_flags_a_point_above_a_plane_and_isolated_points() -> None:
    pts = np.vstack([grid(30, 0.1), [[0.0, 0.0, 0.2], [50.0, 50.0, 50.0]]])
    pts[:900, 2] += np.random.default_rng(0).normal(0, 0.005, 900)
    f = compute_features(pts, k=8, zh_radius=0.5)
    assert np.median(np.abs(f.z_height[:900])) < 1.5
    assert f.z_height[900] > 3  # 20 cm above a plane of 5 mm noise
    assert f.z_height[901] == np.inf  # nobody within the sphere
    assert f.height[900] == pytest.approx(0.2) and f.opacity is None and len(f.names) == 5


def test_pseudo_label_rules_closed_form() -> None:
    n = 6
    f = Features(
        height=np.array([0.0, 5.0, 5.0, 5.0, 9.0, 5.0]),
        radial=np.zeros(n),
        density=np.array([10.0, 10.0, 10.0, 1.0, 10.0, 10.0]),
        z_height=np.array([0.0, 0.0, 4.0, 0.0, 0.0, 0.0]),
        anisotropy=np.ones(n),
        opacity=np.array([0.9, 0.9, 0.9, 0.9, 0.9, 0.1]),
        opacity_gradient=np.zeros(n),
    )
    # h_max = 99.5th pct ≈ 9: positives need 0.1 ≤ h ≤ 7.2, ρ ≥ median 10, α ≥ 0.3.
    got = pseudo_labels(f, spacing=0.1, top_percentile=100)
    assert list(got) == [AMBIGUOUS, POSITIVE, AMBIGUOUS, NEGATIVE, AMBIGUOUS, NEGATIVE]
    # (2) is positive by the positive rule and negative by |z_h| > 3: both → ambiguous.


def test_largest_component_and_min_ratio() -> None:
    a = grid(10, 0.1)  # 100 points
    b = grid(5, 0.1) + [5.0, 0.0, 0.0]  # 25 points, far away
    c = np.array([[9.0, 9.0, 9.0]])
    pts = np.vstack([a, b, c])
    cand = np.ones(len(pts), bool)
    keep = largest_components(pts, cand, 0.15)
    assert keep[:100].all() and not keep[100:].any()
    keep = largest_components(pts, cand, 0.15, min_ratio=0.2)
    assert keep[:125].all() and not keep[125]
    assert not largest_components(pts, np.zeros(len(pts), bool), 0.15).any()


def test_connectivity_default_keeps_a_detached_roof_and_drops_a_clump() -> None:
    """The stage's connectivity rule (radius 5 s, ``min_ratio`` of GSFilterConfig) on a gs-scenes-like
    layout at spacing 1: a ground slab (14 400 points) with a block joined to it by a thin wall, a roof
    whose walls were too sparse to join it (144 points, 1% of the slab) and a floater clump (40 points,
    0.3%) hanging above. The clump goes, the roof stays; the earlier 5% ratio dropped the roof too."""
    from regbench.cleaning import GSFilterConfig

    rng = np.random.default_rng(0)
    slab = grid(120, 1.0)
    block = grid(8, 1.0) + [-30.0, -30.0, 12.0]
    wall = np.column_stack([np.full(4, -26.5), np.full(4, -26.5), [2.5, 5.0, 7.5, 10.0]])  # 2.5 apart
    roof = grid(12, 1.0) + [30.0, 30.0, 15.0]
    stray = np.array([[30.0, 23.0, 7.5]])  # what is left of its wall: 7.5 from slab and roof
    clump = rng.normal(0.0, 0.7, (40, 3)) + [0.0, 0.0, 30.0]
    parts = [slab, block, wall, roof, stray, clump]
    pts = np.vstack(parts)
    part = np.repeat(np.arange(len(parts)), [len(p) for p in parts])
    cfg = GSFilterConfig()
    cand = np.ones(len(pts), bool)
    keep = largest_components(pts, cand, cfg.connect_radius * 1.0, cfg.min_ratio)
    assert keep[part <= 3].all()  # slab, linked block, its wall, the detached roof
    assert not keep[part >= 4].any()  # the stray wall point and the clump
    old = largest_components(pts, cand, cfg.connect_radius * 1.0, 0.05)
    assert old[part <= 2].all() and not old[part == 3].any()


def test_ceiling_found_above_a_gap_and_not_on_a_walled_roof() -> None:
    """A layer the ground shows through is dropped whole; a walled roof (nothing visible beneath it) is no
    ceiling, and neither is a tower that pierces the layer."""
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(-50, 50, (20000, 2)), rng.normal(0, 0.05, 20000)])
    walls = np.column_stack([rng.uniform(-6, 6, 3000), np.full(3000, 6.0), rng.uniform(0, 30, 3000)])
    roof = np.column_stack([rng.uniform(-6, 6, (1500, 2)), np.full(1500, 30.0)])
    layer = np.column_stack([rng.uniform(-20, 20, (3000, 2)), rng.normal(40, 0.2, 3000)])
    spacing = 0.4
    base = np.vstack([ground, walls, roof])
    none = ceiling_layer(base, np.ones(len(base), bool), spacing)
    assert none.height is None and not none.drop.any()
    pts = np.vstack([base, layer])
    cut = ceiling_layer(pts, np.ones(len(pts), bool), spacing)
    assert cut.height is not None and 30.5 < cut.height < 39.5
    assert cut.drop[len(base) :].mean() > 0.95 and not cut.drop[: len(base)].any()
    # A chimney from the ground through the layer up to 45 m stands on the ground: kept, but for a few of
    # its sparse fringe points (cells its edge barely enters, where the column has gaps, do hover).
    chimney = np.column_stack([rng.normal(30, 0.3, (800, 2)), rng.uniform(0, 45, 800)])
    pts = np.vstack([base, chimney, layer])
    cut = ceiling_layer(pts, np.ones(len(pts), bool), spacing)
    assert cut.height is not None and not cut.drop[: len(base)].any()
    assert cut.drop[len(base) : len(base) + len(chimney)].mean() < 0.1
    assert point_spacing(grid(10, 0.3)) == pytest.approx(0.3)


def test_column_strata_split_at_vertical_gaps() -> None:
    # One column: ground at 0, a stratum at 5–5.2 m, one at 9 m; a second column with ground only.
    pts = np.array([[0.1, 0.1, 0.0], [0.2, 0.1, 5.0], [0.1, 0.2, 5.2], [0.3, 0.3, 9.0], [3.0, 3.0, 0.0]])
    hovering, top = column_strata(pts, cell=1.0, gap=1.0)
    assert list(hovering) == [False, True, True, True, False]
    assert list(top) == pytest.approx([0.0, 5.2, 5.2, 9.0, 0.0])


def test_cleaning_scores_closed_form() -> None:
    primary = np.array([1, 1, 1, 1, 0, 0, 0, 0, 0, 0], bool)
    keep = np.array([1, 1, 1, 0, 1, 0, 0, 0, 0, 0], bool)  # TP 3, FN 1, FP 1, TN 5
    s = cleaning_scores(keep, primary)
    assert s["iou"] == pytest.approx(3 / 5)
    assert s["precision"] == pytest.approx(3 / 4) and s["recall"] == pytest.approx(3 / 4)
    assert s["noise_kept"] == pytest.approx(1 / 4) and s["noise_raw"] == pytest.approx(0.6)
    assert s["noise_removal"] == pytest.approx(5 / 6) and s["kept"] == pytest.approx(0.4)
