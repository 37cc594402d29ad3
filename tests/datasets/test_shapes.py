"""Procedural shapes: points on the surfaces, outward unit normals, area-proportional sampling, sizes,
determinism and the absence of rotational symmetry. Surface checks use the closed-form equations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from regbench.datasets.gen.families import FAMILIES, make_shape
from regbench.datasets.gen.primitives import (
    Box,
    Cone,
    Cylinder,
    HeightField,
    Primitive,
    Shape,
    Sphere,
    Torus,
)
from regbench.geometry import (
    axis_angle_rotation,
    invert,
    make_transform,
    random_unit_vector,
    transform_points,
)

TOL = 1e-9


def random_pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    R = axis_angle_rotation(random_unit_vector(rng), rng.uniform(0.3, 3.0))
    return make_transform(R, rng.uniform(-2.0, 2.0, 3))


def to_local(prim: Primitive, pts: np.ndarray, nrm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and normals in the primitive's own frame."""
    T = invert(prim.pose)
    return transform_points(T, pts), nrm @ T[:3, :3].T


def heightfield_z(hf: HeightField, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The piecewise-linear height of ``hf`` at (x, y), cells split along their (0,0)-(1,1) diagonal."""
    (a, b), (ny, nx) = hf.half_size, hf.heights.shape
    fx, fy = (x + a) / (2 * a) * (nx - 1), (y + b) / (2 * b) * (ny - 1)
    i, j = np.clip(np.floor(fx).astype(int), 0, nx - 2), np.clip(np.floor(fy).astype(int), 0, ny - 2)
    u, v = fx - i, fy - j
    z = hf.heights
    z00, z10, z01, z11 = z[j, i], z[j, i + 1], z[j + 1, i], z[j + 1, i + 1]
    lower = z00 + u * (z10 - z00) + v * (z11 - z10)
    upper = z00 + v * (z01 - z00) + u * (z11 - z01)
    return np.where(u >= v, lower, upper)


def surface_residual(prim: Primitive, p: np.ndarray) -> np.ndarray:
    """Distance-like residual (n,) of local points from the primitive's surface (0 on it)."""
    x, y, z = p.T
    rho = np.hypot(x, y)
    if isinstance(prim, Sphere):
        return np.abs(np.linalg.norm(p, axis=1) - prim.radius)
    if isinstance(prim, Box):
        excess = np.abs(p) - np.array(prim.half_extents)  # ≤ 0 inside, = 0 on the face it lies on
        return np.maximum(np.abs(excess.max(axis=1)), np.clip(excess, 0.0, None).max(axis=1))
    if isinstance(prim, Cylinder):
        r, h = prim.radius, prim.height
        side = np.abs(rho - r) + np.clip(np.abs(z) - h / 2, 0.0, None)
        cap = np.abs(np.abs(z) - h / 2) + np.clip(rho - r, 0.0, None)
        return np.minimum(side, cap)
    if isinstance(prim, Cone):
        r, h = prim.radius, prim.height
        side = np.abs(rho - r * (1 - z / h)) + np.clip(-z, 0, None) + np.clip(z - h, 0, None)
        base = np.abs(z) + np.clip(rho - r, 0.0, None)
        return np.minimum(side, base)
    if isinstance(prim, Torus):
        return np.abs(np.hypot(rho - prim.major, z) - prim.minor)
    if isinstance(prim, HeightField):
        a, b = prim.half_size
        outside = np.clip(np.abs(x) - a, 0, None) + np.clip(np.abs(y) - b, 0, None)
        return np.abs(z - heightfield_z(prim, x, y)) + outside
    raise AssertionError(f"no residual for {type(prim).__name__}")


def inside_measure(prim: Primitive, p: np.ndarray) -> np.ndarray:
    """Signed implicit function (n,) of a closed primitive in local coordinates: < 0 inside, > 0 outside."""
    x, y, z = p.T
    rho = np.hypot(x, y)
    if isinstance(prim, Sphere):
        return np.linalg.norm(p, axis=1) - prim.radius
    if isinstance(prim, Box):
        return (np.abs(p) - np.array(prim.half_extents)).max(axis=1)
    if isinstance(prim, Cylinder):
        return np.maximum(rho - prim.radius, np.abs(z) - prim.height / 2)
    if isinstance(prim, Cone):
        return np.maximum(rho - prim.radius * (1 - z / prim.height), -z)
    if isinstance(prim, Torus):
        return np.hypot(rho - prim.major, z) - prim.minor
    raise AssertionError(f"{type(prim).__name__} is not closed")


CLOSED = [
    Sphere(0.3, pose=random_pose(1)),
    Box((0.4, 0.25, 0.1), pose=random_pose(2)),
    Cylinder(0.15, 0.6, pose=random_pose(3)),
    Cone(0.2, 0.5, pose=random_pose(4)),
    Torus(0.4, 0.1, pose=random_pose(5)),
]


@pytest.mark.parametrize("prim", CLOSED, ids=lambda p: type(p).__name__)
def test_closed_primitive_points_on_surface_with_outward_unit_normals(prim: Primitive) -> None:
    pts, nrm = Shape("test", (prim,)).sample(3000, np.random.default_rng(0))
    assert pts.shape == nrm.shape == (3000, 3)
    assert pts.dtype == nrm.dtype == np.float64
    local, lnrm = to_local(prim, pts, nrm)
    assert surface_residual(prim, local).max() < TOL
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=TOL)
    eps = 1e-5  # a step along the normal leaves the solid, a step against it enters
    assert np.all(inside_measure(prim, local + eps * lnrm) > 0)
    assert np.all(inside_measure(prim, local - eps * lnrm) < 0)


def test_sphere_points_at_radius_with_radial_normals() -> None:
    pose = random_pose(7)
    pts, nrm = Sphere(0.37, pose=pose).sample(2000, np.random.default_rng(1))
    d = pts - pose[:3, 3]
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 0.37, atol=TOL)
    np.testing.assert_allclose(nrm, d / 0.37, atol=TOL)


def test_box_points_on_faces_with_face_normals() -> None:
    box = Box((0.5, 0.3, 0.2), pose=random_pose(8))
    local, lnrm = to_local(box, *box.sample(2000, np.random.default_rng(2)))
    h = np.array(box.half_extents)
    assert np.all(np.abs(local) <= h + TOL)
    axis = np.argmax(np.abs(local) / h, axis=1)
    rows = np.arange(len(local))
    np.testing.assert_allclose(np.abs(local[rows, axis]), h[axis], atol=TOL)
    expected = np.zeros_like(lnrm)
    expected[rows, axis] = np.sign(local[rows, axis])
    np.testing.assert_allclose(lnrm, expected, atol=TOL)


def test_box_without_bottom_has_no_bottom_points() -> None:
    box = Box((0.5, 0.3, 0.2), bottom=False)
    _, nrm = box.sample(5000, np.random.default_rng(3))
    assert not np.any(nrm[:, 2] < -0.5)
    assert box.area() == pytest.approx(8 * (0.5 * 0.3 + 0.3 * 0.2 + 0.5 * 0.2) - 4 * 0.5 * 0.3)


def test_planar_heightfield_is_the_plane_with_its_normal() -> None:
    # A linear height field is exactly representable by its triangles: z = αx + βy.
    alpha, beta, a, b = 0.3, -0.2, 0.6, 0.4
    X, Y = np.meshgrid(np.linspace(-a, a, 7), np.linspace(-b, b, 5))
    hf = HeightField((a, b), alpha * X + beta * Y, pose=random_pose(9))
    local, lnrm = to_local(hf, *hf.sample(3000, np.random.default_rng(4)))
    np.testing.assert_allclose(local[:, 2], alpha * local[:, 0] + beta * local[:, 1], atol=TOL)
    assert np.all(np.abs(local[:, 0]) <= a + TOL) and np.all(np.abs(local[:, 1]) <= b + TOL)
    n = np.array([-alpha, -beta, 1.0]) / np.sqrt(1 + alpha**2 + beta**2)
    np.testing.assert_allclose(lnrm, np.broadcast_to(n, lnrm.shape), atol=TOL)
    assert hf.area() == pytest.approx(4 * a * b * np.sqrt(1 + alpha**2 + beta**2), rel=1e-12)


def test_heightfield_uniform_across_cells_of_different_slope() -> None:
    # Left half flat, right half steep: density per unit *surface* area must be the same on both.
    X = np.tile(np.linspace(-1, 1, 3), (2, 1))
    hf = HeightField((1.0, 1.0), np.where(X > 0, 2.0 * X, 0.0))
    pts, _ = hf.sample(20000, np.random.default_rng(5))
    p = 1.0 / (1.0 + np.sqrt(5.0))  # areas 2 (flat) and 2√5 (slope 2)
    assert_binomial(int(np.sum(pts[:, 0] < 0)), 20000, p)


def assert_binomial(count: int, n: int, p: float, sigmas: float = 4.0) -> None:
    sd = np.sqrt(n * p * (1 - p))
    assert abs(count - n * p) < sigmas * sd, f"{count} of {n}, expected {n * p:.0f} ± {sd:.0f}"


@pytest.mark.parametrize(
    ("prim", "area"),
    [
        (Sphere(0.3), 4 * np.pi * 0.09),
        (Box((0.4, 0.25, 0.1)), 8 * (0.4 * 0.25 + 0.25 * 0.1 + 0.4 * 0.1)),
        (Cylinder(0.15, 0.6), 2 * np.pi * 0.15 * 0.6 + 2 * np.pi * 0.15**2),
        (Cylinder(0.15, 0.6, caps=False), 2 * np.pi * 0.15 * 0.6),
        (Cone(0.2, 0.5), np.pi * 0.2 * np.hypot(0.2, 0.5) + np.pi * 0.04),
        (Cone(0.2, 0.5, base=False), np.pi * 0.2 * np.hypot(0.2, 0.5)),
        (Torus(0.4, 0.1), 4 * np.pi**2 * 0.4 * 0.1),
    ],
    ids=lambda v: type(v).__name__ if isinstance(v, Primitive) else "",
)
def test_primitive_area_closed_form(prim: Primitive, area: float) -> None:
    assert prim.area() == pytest.approx(area, rel=1e-12)
    assert prim.scaled(2.0).area() == pytest.approx(4 * area, rel=1e-12)


def test_sampling_proportional_to_area_between_primitives() -> None:
    sphere = Sphere(0.2, pose=make_transform(t=np.array([-3.0, 0.0, 0.0])))
    box = Box((0.3, 0.2, 0.1), pose=make_transform(t=np.array([3.0, 0.0, 0.0])))
    shape = Shape("test", (sphere, box))
    n = 20000
    pts, _ = shape.sample(n, np.random.default_rng(6))
    p_sphere = (4 * np.pi * 0.04) / (4 * np.pi * 0.04 + 8 * (0.06 + 0.02 + 0.03))
    assert_binomial(int(np.sum(pts[:, 0] < 0)), n, p_sphere)
    assert shape.area() == pytest.approx(sphere.area() + box.area())


@pytest.mark.parametrize(
    ("prim", "part", "p"),
    [
        # Cap fraction of a capped cylinder: 2πr² / (2πr² + 2πrh) = r / (r + h).
        (Cylinder(0.2, 0.5), lambda q: np.abs(q[:, 2]) > 0.25 - 1e-12, 0.2 / 0.7),
        # Cap points within r/2 of the axis: a quarter of the caps' area.
        (
            Cylinder(0.2, 0.5),
            lambda q: (np.abs(q[:, 2]) > 0.25 - 1e-12) & (np.hypot(q[:, 0], q[:, 1]) < 0.1),
            0.25 * 0.2 / 0.7,
        ),
        # The side of a cone above half height is a similar cone of half the slant: a quarter of the area.
        (Cone(0.3, 0.4, base=False), lambda q: q[:, 2] > 0.2, 0.25),
        # Base fraction of a cone: πr² / (πr² + πrs) = r / (r + s).
        (Cone(0.3, 0.4), lambda q: q[:, 2] < 1e-12, 0.3 / (0.3 + 0.5)),
        # Outer half of a torus (cos θ > 0): ∫(R + r cos θ) over |θ| < π/2 / (2πR) = 1/2 + r/(πR).
        (Torus(0.5, 0.2), lambda q: np.hypot(q[:, 0], q[:, 1]) > 0.5, 0.5 + 0.2 / (np.pi * 0.5)),
        # Archimedes: a sphere's points are uniform in z, so z > r/2 holds a quarter of them.
        (Sphere(0.4), lambda q: q[:, 2] > 0.2, 0.25),
        # The +x face of a box: 4bc / 8(ab + bc + ca).
        (Box((0.3, 0.2, 0.1)), lambda q: q[:, 0] > 0.3 - 1e-12, 0.02 / (2 * (0.06 + 0.02 + 0.03))),
    ],
    ids=["cylinder-caps", "cap-disc", "cone-side", "cone-base", "torus-outer", "sphere-cap", "box-face"],
)
def test_uniform_within_primitive(prim: Primitive, part: object, p: float) -> None:
    n = 20000
    pts, _ = prim.sample(n, np.random.default_rng(7))
    assert_binomial(int(np.sum(part(pts))), n, p)  # type: ignore[operator]


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("seed", range(4))
def test_family_points_lie_on_their_primitives(family: str, seed: int) -> None:
    shape = make_shape(family, np.random.default_rng(seed))
    pts, nrm, index = shape.sample_with_index(4000, np.random.default_rng(100 + seed))
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=TOL)
    for k, prim in enumerate(shape.primitives):
        sel = index == k
        local, lnrm = to_local(prim, pts[sel], nrm[sel])
        assert surface_residual(prim, local).max(initial=0.0) < TOL, type(prim).__name__
        if isinstance(prim, HeightField):
            assert np.all(lnrm[:, 2] > 0)  # "outward" of an open height field is up
        else:
            assert np.all(inside_measure(prim, local + 1e-5 * lnrm) > 0), type(prim).__name__


@pytest.mark.parametrize("family", FAMILIES)
def test_family_structure(family: str) -> None:
    shapes = [make_shape(family, np.random.default_rng(s)) for s in range(12)]
    for shape in shapes:
        assert shape.family == family
        types = [type(p) for p in shape.primitives]
        if family == "primitives":
            assert 3 <= len(types) <= 5 and types[:3] == [Box, Cylinder, Cone]
            sizes = sorted(float(np.ptp(np.stack(p.bounds()), axis=0).max()) for p in shape.primitives)
            assert np.all(np.diff(sizes) > 0)  # distinct sizes
        elif family == "rubble":
            assert types[0] is HeightField and types.count(Box) >= 3
    if family == "furniture":
        assert {s.kind for s in shapes} == {"table", "chair", "shelf"}


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("size", [1.0, 2.5])
def test_largest_extent_is_size(family: str, size: float) -> None:
    for seed in range(5):
        shape = make_shape(family, np.random.default_rng(seed), size=size)
        assert shape.extent() == pytest.approx(size, rel=1e-9)  # exact (analytic) bounds
        pts, _ = shape.sample(3000, np.random.default_rng(seed))
        extent = float(np.ptp(pts, axis=0).max())
        assert size / 1.5 < extent <= size * (1 + 1e-9)


@pytest.mark.parametrize("family", FAMILIES)
def test_deterministic_from_the_generator(family: str) -> None:
    def draw(seed: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed)
        return make_shape(family, rng).sample(500, rng)

    a, b, c = draw(3), draw(3), draw(4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[0].shape == c[0].shape and not np.allclose(a[0], c[0])


def test_sample_counts_and_shuffling() -> None:
    shape = make_shape("furniture", np.random.default_rng(0))
    assert shape.sample(0, np.random.default_rng(0))[0].shape == (0, 3)
    _, _, index = shape.sample_with_index(3000, np.random.default_rng(0))
    # Shuffled: the first tenth already draws from several primitives, not just the first one.
    assert len(np.unique(index[:300])) > 1


def mean_nn(tree: cKDTree, pts: np.ndarray) -> float:
    return float(tree.query(pts, workers=-1)[0].mean())


def symmetry_cases() -> list[tuple[str, int]]:
    """Two seeds per family, plus (for furniture) the first seed of each kind, so tables are covered too."""
    cases = [(family, seed) for family in FAMILIES for seed in (0, 1)]
    kinds: dict[str, int] = {}
    for seed in range(50):
        kinds.setdefault(make_shape("furniture", np.random.default_rng(seed)).kind, seed)
    return sorted(set(cases) | {("furniture", seed) for seed in kinds.values()})


@pytest.mark.parametrize(("family", "seed"), symmetry_cases())
def test_no_rotational_symmetry(family: str, seed: int) -> None:
    # A rotation that is a symmetry maps the surface onto itself: the rotated cloud's mean distance to the
    # original is then about the cloud's own spacing (the control below shows it). Here it must be several
    # times larger. 20° is the hardest case tested: shelves barely move under turns about the vertical.
    shape = make_shape(family, np.random.default_rng(seed))
    pts, _ = shape.sample(20000, np.random.default_rng(10 + seed))
    tree = cKDTree(pts)
    spacing = float(tree.query(pts, k=2, workers=-1)[0][:, 1].mean())
    rng = np.random.default_rng(20 + seed)
    centroid = pts.mean(axis=0)
    for angle in (20.0, rng.uniform(20.0, 180.0), rng.uniform(20.0, 180.0)):
        R = axis_angle_rotation(random_unit_vector(rng), np.radians(angle))
        rotated = (pts - centroid) @ R.T + centroid
        ratio = mean_nn(tree, rotated) / spacing
        where = f"{shape.kind or family} seed {seed}, {angle:.0f}°"
        assert ratio > 3.0, f"{where}: the turned cloud is only {ratio:.2f} × spacing away"


def test_symmetry_metric_control() -> None:
    # The same metric on a truly symmetric shape (a cylinder turned about its axis) stays near 1.
    n = 20000
    pts, _ = Cylinder(0.2, 1.0).sample(n, np.random.default_rng(0))
    tree = cKDTree(pts)
    spacing = float(tree.query(pts, k=2, workers=-1)[0][:, 1].mean())
    rotated = pts @ axis_angle_rotation(np.array([0.0, 0.0, 1.0]), np.radians(40.0)).T
    assert mean_nn(tree, rotated) / spacing < 1.3


def test_unknown_family_names_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown shape family 'blob'.*primitives, furniture, rubble"):
        make_shape("blob", np.random.default_rng(0))


@pytest.mark.parametrize("size", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_size(size: float) -> None:
    with pytest.raises(ValueError, match="size"):
        make_shape("primitives", np.random.default_rng(0), size=size)


@pytest.mark.parametrize(
    "build",
    [
        lambda: Sphere(-1.0),
        lambda: Box((1.0, 0.0, 1.0)),
        lambda: Box((1.0, 1.0)),  # type: ignore[arg-type]
        lambda: Cylinder(0.1, float("nan")),
        lambda: Cone(0.0, 1.0),
        lambda: Torus(0.2, 0.3),
        lambda: HeightField((1.0, 1.0), np.zeros(5)),
        lambda: Sphere(1.0, pose=np.diag([1.0, 1.0, -1.0, 1.0])),
        lambda: Shape("empty", ()),
    ],
)
def test_bad_primitive_raises(build: object) -> None:
    with pytest.raises(ValueError):
        build()  # type: ignore[operator]


@pytest.mark.parametrize("n", [-1, 2.5, True])
def test_bad_sample_count(n: object) -> None:
    with pytest.raises(ValueError, match="n must be"):
        Shape("test", (Sphere(1.0),)).sample(n, np.random.default_rng(0))  # type: ignore[arg-type]
