"""The ToF generator and loader: satellite model, ray casting, declared noise laws, flying pixels, labels,
pose presets, determinism, and a hand-made folder fixture read through the loader (errors included)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from regbench.dataset import Dataset
from regbench.datasets.gen.primitives import Box
from regbench.datasets.gen.satellite import PART_NAMES, Dish, Mesh, RayCaster, make_satellite, triangulate
from regbench.datasets.gen.tof_camera import (
    FLYING_JUMP_M,
    FRAME_RATES,
    LABEL_FLYING,
    LABEL_OBJECT,
    Intrinsics,
    render_frame,
)
from regbench.datasets.tof import POSE_ANGLES_DEG, POSES, TOF_SUCCESS, ToFDataset, pose_rotation
from regbench.errors import ConfigError, DatasetError, PairLoadError
from regbench.geometry import invert, make_transform, rotation_error_deg, transform_points
from regbench.success import parse_success
from regbench.types import Pair


@pytest.fixture(scope="module")
def satellite():
    return make_satellite(np.random.default_rng(0))


def source_ray_residuals(pair: Pair, mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Range residual along each object point's viewing ray to the GT-posed CAD mesh, and the true range.

    Works only from the pair (source, T_gt, viewpoint) and the CAD mesh, not from the renderer's images.
    """
    obj = pair.source.points[pair.source.labels == LABEL_OBJECT]
    viewpoint = pair.extras["viewpoint"]
    offsets = obj - viewpoint
    measured = np.linalg.norm(offsets, axis=1)
    caster = RayCaster(mesh.transformed(invert(pair.T_gt)))  # the CAD in source coordinates
    true_range, part = caster.cast(viewpoint, offsets / measured[:, None])
    hit = part >= 0
    return (measured - true_range)[hit], true_range[hit]


# --------------------------------------------------------------------------------------------------------
# Satellite model and ray caster
# --------------------------------------------------------------------------------------------------------


def test_satellite_size_parts_and_determinism(satellite) -> None:
    assert satellite.part_names == PART_NAMES
    assert satellite.extent() == pytest.approx(0.7, abs=1e-9)
    other = make_satellite(np.random.default_rng(0))
    a, _ = satellite.sample(500, np.random.default_rng(1))
    b, _ = other.sample(500, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    c, _ = make_satellite(np.random.default_rng(1)).sample(500, np.random.default_rng(1))
    assert not np.allclose(a, c)
    # The two panels differ in size (and so in area).
    areas = dict(zip(satellite.part_names, satellite.shape.areas(), strict=True))
    assert areas["panel+x"] > 1.3 * areas["panel-x"]


def test_satellite_has_no_symmetry(satellite) -> None:
    """No 180° turn about a bus axis and no mirror in a bus plane (through the centroid) maps the model
    onto itself: a quarter or more of its surface lands more than 1 cm away from the model."""
    pts, _ = satellite.sample(20000, np.random.default_rng(2))
    tree, c = cKDTree(pts), pts.mean(axis=0)
    for k in range(3):
        turn = np.diag(np.where(np.arange(3) == k, 1.0, -1.0))
        mirror = np.diag(np.where(np.arange(3) == k, -1.0, 1.0))
        for M in (turn, mirror):
            d, _ = tree.query((pts - c) @ M.T + c)
            assert np.mean(d > 0.01) > 0.2, (k, M)


def test_sampling_is_on_the_mesh_and_normals_are_unit(satellite) -> None:
    pts, nrm = satellite.sample(5000, np.random.default_rng(3))
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
    mesh = satellite.mesh()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.triangles.astype(np.uint32))
    )
    d = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    assert np.max(d) < 2e-4  # chord error of the triangulation (64 segments) + float32
    # Per part, the mesh area matches the analytic area.
    for k, (_, prim) in enumerate(satellite.parts):
        assert mesh.triangle_areas()[mesh.part == k].sum() == pytest.approx(prim.area(), rel=3e-3)


def test_dish_points_lie_on_the_paraboloid() -> None:
    dish = Dish(0.1, 0.03)
    pts, nrm = dish.sample(4000, np.random.default_rng(4))
    f = dish.focal
    rho2 = pts[:, 0] ** 2 + pts[:, 1] ** 2
    np.testing.assert_allclose(pts[:, 2], rho2 / (4 * f), atol=1e-12)
    assert rho2.max() <= 0.1**2 + 1e-12
    # Normal ∥ gradient of z − ρ²/4f; uniform by area: half the area lies inside ρ with A(ρ) = A(R)/2.
    grad = np.column_stack([-pts[:, 0] / (2 * f), -pts[:, 1] / (2 * f), np.ones(len(pts))])
    np.testing.assert_allclose(np.cross(nrm, grad), 0.0, atol=1e-12)
    rho_half = 2 * f * np.sqrt((0.5 * ((1 + 0.1**2 / (4 * f**2)) ** 1.5 - 1) + 1) ** (2 / 3) - 1)
    assert np.mean(np.sqrt(rho2) < rho_half) == pytest.approx(0.5, abs=0.03)


def test_ray_caster_hits_first_surface_and_reports_the_part() -> None:
    near = triangulate(Box((0.1, 0.1, 0.1), pose=make_transform(None, np.array([0.0, 0.0, 1.0]))), 7)
    far = triangulate(Box((1.0, 1.0, 0.01), pose=make_transform(None, np.array([0.0, 0.0, 3.0]))), 42)
    caster = RayCaster(Mesh.concat([near, far]))
    dirs = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 2.99], [0.0, 0.0, -1.0]])
    t, part = caster.cast(np.zeros(3), dirs / np.linalg.norm(dirs, axis=1, keepdims=True))
    assert t[0] == pytest.approx(0.9, abs=1e-6) and part[0] == 7
    assert t[1] == pytest.approx(np.linalg.norm([0.5, 0.0, 2.99]), abs=1e-5) and part[1] == 42
    assert np.isinf(t[2]) and part[2] == -1


# --------------------------------------------------------------------------------------------------------
# Dataset API
# --------------------------------------------------------------------------------------------------------


def test_class_attributes_and_ids() -> None:
    assert issubclass(ToFDataset, Dataset)
    assert (ToFDataset.name, ToFDataset.modality, ToFDataset.version) == ("tof", "tof", "1")
    assert ToFDataset.samples_points is False
    assert ToFDataset.default_success == TOF_SUCCESS
    parse_success(ToFDataset.default_success)  # a valid custom rule
    ds = ToFDataset()
    assert ds.default_tau() == 0.05
    ids = ds.pair_ids()
    assert len(ids) == 15 and len(set(ids)) == 15
    assert ids[:2] == ("fps10-pose1-20000-00", "fps10-pose1-20000-01")
    assert ids[-1] == "fps10-pose3-20000-04"
    json.dumps(ds.describe())
    big = ToFDataset(fps="all", target_size="20000,30000,50000,100000", frames_per_setting=5)
    assert len(big) == 4 * 3 * 4 * 5
    assert ToFDataset(pairs=4).pair_ids() == ids[:4]


@pytest.mark.parametrize(
    "options",
    [{"fps": 7}, {"fps": "5,x"}, {"poses": "pose9"}, {"target_size": 0}, {"distance": 5.0}, {"seed": -1},
     {"frames_per_setting": 0}, {"unit": "furlong"}],
)  # fmt: skip
def test_bad_options_are_config_errors(options) -> None:
    with pytest.raises(ConfigError):
        ToFDataset(**options)


def test_pair_contents(satellite) -> None:
    ds = ToFDataset(fps="5", poses="pose2", target_size="30000", frames_per_setting=1)
    pair = ds.load("fps5-pose2-30000-00")
    assert len(pair.target) == 30000 and pair.target.normals is not None
    assert len(pair.source) == 320 * 240  # a wall behind everything: every pixel returns
    labels = pair.source.labels
    assert set(np.unique(labels)) == {-1, 0, 1}
    assert pair.meta["n_flying"] == np.count_nonzero(labels == LABEL_FLYING) > 0
    assert 3000 < pair.meta["n_object"] < 20000
    assert pair.meta["fps"] == 5 and pair.meta["pose"] == "pose2" and pair.meta["frame"] == 0
    assert pair.scale == pytest.approx(0.7, abs=0.01)
    np.testing.assert_array_equal(pair.T_init, np.eye(4))
    # The dataset's CAD model is the seeded one, and the target samples it.
    d, _ = cKDTree(ds.scene.satellite.sample(200000, np.random.default_rng(0))[0]).query(
        pair.target.points[:2000]
    )
    assert np.percentile(d, 99) < 0.004


def test_determinism_and_independence_of_the_pair_list() -> None:
    a = ToFDataset(fps="5,25", frames_per_setting=3, seed=4)
    b = ToFDataset(fps="25", poses="pose2", frames_per_setting=2, seed=4, pairs=1)
    pid = "fps25-pose2-20000-01"
    assert pid in a.pair_ids() and b.pair_ids() == ("fps25-pose2-20000-00",)
    b = ToFDataset(fps="25", poses="pose2", frames_per_setting=2, seed=4)
    pa, pb = a.load(pid), b.load(pid)
    np.testing.assert_array_equal(pa.source.points, pb.source.points)
    np.testing.assert_array_equal(pa.source.labels, pb.source.labels)
    np.testing.assert_array_equal(pa.target.points, pb.target.points)
    np.testing.assert_array_equal(pa.T_gt, pb.T_gt)
    assert a.input_hash() == b.input_hash() != ToFDataset(seed=5).input_hash()
    other = ToFDataset(fps="25", poses="pose2", frames_per_setting=2, seed=5).load(pid)
    assert not np.array_equal(other.source.points, pa.source.points)
    # Frames 0 and 1 are different draws.
    assert not np.array_equal(a.load("fps25-pose2-20000-00").source.points, pa.source.points)


def test_a_used_dataset_pickles_and_loads_the_same() -> None:
    ds = ToFDataset(frames_per_setting=1)
    first = ds.load("fps10-pose1-20000-00")
    again = pickle.loads(pickle.dumps(ds)).load("fps10-pose1-20000-00")
    np.testing.assert_array_equal(first.source.points, again.source.points)


def test_same_frame_under_every_pose_and_target_size() -> None:
    """A frame is one acquisition: poses only re-express it, target sizes do not touch it; GT stays exact."""
    ds = ToFDataset(fps="10", poses=",".join(POSES), target_size="20000,50000", frames_per_setting=1)
    ref = ds.load("fps10-camera-20000-00")
    in_model = transform_points(ref.T_gt, ref.source.points)
    for pose in POSES:
        for size in (20000, 50000):
            pair = ds.load(f"fps10-{pose}-{size}-00")
            np.testing.assert_allclose(transform_points(pair.T_gt, pair.source.points), in_model, atol=1e-9)
            np.testing.assert_array_equal(pair.source.labels, ref.source.labels)


def test_pose_presets_have_the_declared_rotations() -> None:
    ds = ToFDataset(fps="5", poses=",".join(POSES), frames_per_setting=1)
    for pose, euler in POSES.items():
        pair = ds.load(f"fps5-{pose}-20000-00")
        if euler is None:  # camera: the raw camera frame; the model hangs 1 m ahead on the optical axis
            np.testing.assert_allclose(invert(pair.T_gt)[:3, 3], [0.0, 0.0, 1.0], atol=1e-12)
            np.testing.assert_array_equal(pair.extras["viewpoint"], np.zeros(3))
            continue
        R_p = Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
        np.testing.assert_allclose(pose_rotation(pose), R_p, atol=1e-12)
        np.testing.assert_allclose(pair.T_gt[:3, :3], R_p.T, atol=1e-12)  # target ← source undoes R_p
        assert rotation_error_deg(pair.T_gt[:3, :3], np.eye(3)) == pytest.approx(
            POSE_ANGLES_DEG[pose], abs=1e-3
        )
        assert pair.meta["pose_angle_deg"] == POSE_ANGLES_DEG[pose]
        # The viewpoint is the camera centre: every object point's ray from it meets the CAD model.
        np.testing.assert_allclose(pair.extras["viewpoint"], pair.extras["T_source_camera"][:3, 3])
    # pose1 is two 90° rotations about two axes: x first, then y.
    Rx = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    Ry = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    np.testing.assert_allclose(pose_rotation("pose1"), Ry @ Rx, atol=1e-12)


# --------------------------------------------------------------------------------------------------------
# Noise, flying pixels and labels
# --------------------------------------------------------------------------------------------------------


def test_depth_noise_follows_the_declared_law_in_distance_and_frame_rate(satellite) -> None:
    """Measured σ of the object points' range residual to the GT-posed CAD matches a_f + b_f·r²."""
    measured: dict[tuple[float, int], float] = {}
    for distance in (0.6, 1.5):
        ds = ToFDataset(fps="all", poses="pose3", frames_per_setting=1, distance=distance, seed=1)
        mesh = ds.scene.satellite.mesh()
        for fps, level in FRAME_RATES.items():
            residual, true_range = source_ray_residuals(ds.load(f"fps{fps}-pose3-20000-00"), mesh)
            assert len(residual) > 1500
            rms = float(np.sqrt(np.mean(residual**2)))
            declared = float(np.sqrt(np.mean(level.sigma(true_range) ** 2)))
            assert rms == pytest.approx(declared, rel=0.06), (distance, fps)
            assert abs(np.mean(residual)) < 0.1 * declared  # unbiased
            measured[distance, fps] = rms
    for distance in (0.6, 1.5):
        rates = [measured[distance, f] for f in FRAME_RATES]
        assert rates == sorted(rates) and rates[-1] > 2 * rates[0]
    for fps in FRAME_RATES:
        assert measured[1.5, fps] > 2 * measured[0.6, fps]


def test_flying_pixels_concentrate_at_depth_edges() -> None:
    ds = ToFDataset(fps="all", frames_per_setting=1)
    for fps, level in FRAME_RATES.items():
        frame = render_frame(ds.scene, level, np.random.default_rng(fps))
        r = np.where(np.isfinite(frame.clean_range), frame.clean_range, 0.0)
        # Depth discontinuities of the noise-free range image, found here independently of the renderer.
        jump = np.zeros(r.shape, dtype=bool)
        for axis in (0, 1):
            step = np.abs(np.diff(r, axis=axis)) > FLYING_JUMP_M
            pad = [(0, 0), (0, 0)]
            pad[axis] = (0, 1)
            jump |= np.pad(step, pad)
            pad[axis] = (1, 0)
            jump |= np.pad(step, pad)
        near_edge = ndimage.binary_dilation(jump, np.ones((5, 5), dtype=bool))  # within 2 px
        flying = frame.flying
        assert flying.sum() > 300
        assert np.mean(near_edge[flying]) > 0.8
        assert np.mean(near_edge[frame.valid]) < 0.15  # edges are a small fraction of the image
        assert flying.sum() / frame.edges.sum() == pytest.approx(level.p_flying, abs=0.05)
        # A flying pixel belongs to neither surface: most lie far (> 3σ) from their pixel's own surface.
        off = np.abs(frame.depth - r / np.linalg.norm(frame.intrinsics.rays(), axis=-1))[flying]
        assert np.median(off / frame.sigma[flying]) > 3.0
        assert np.all(frame.labels[flying] == LABEL_FLYING)


def test_object_points_lie_on_the_cad_surface_within_the_noise() -> None:
    ds = ToFDataset(fps="5,25", poses="pose1", frames_per_setting=1, seed=2)
    dense = cKDTree(ds.scene.satellite.sample(400000, np.random.default_rng(9))[0])
    for fps in (5, 25):
        pair = ds.load(f"fps{fps}-pose1-20000-00")
        labels = pair.source.labels
        in_model = transform_points(pair.T_gt, pair.source.points)
        obj = labels == LABEL_OBJECT
        rng_m = np.linalg.norm(pair.source.points - pair.extras["viewpoint"], axis=1)
        d, _ = dense.query(in_model[obj])
        sigma = FRAME_RATES[fps].sigma(rng_m[obj])
        assert np.mean(d < 3 * sigma + 0.002) > 0.99  # + the dense sampling's spacing
        d_clutter, _ = dense.query(in_model[labels == 0], distance_upper_bound=0.02)
        assert np.mean(d_clutter < 0.01) < 0.01  # clutter is elsewhere (only the wire touches the model)


# --------------------------------------------------------------------------------------------------------
# Loader: a hand-made folder in the layout of docs/tof-layout.md
# --------------------------------------------------------------------------------------------------------

PLATE = 0.3  # half side (m) of the square CAD plate z = 0 in the model frame
WALL_Z = 2.0
K = Intrinsics(fx=100.0, fy=100.0, cx=39.5, cy=29.5, width=80, height=60)


def plate_pose(tilt_deg: float, shift: float) -> np.ndarray:
    """camera ← model: the plate faces the camera (model z → camera −z), tilted about y, 1.2 m ahead."""
    flip = Rotation.from_euler("x", 180, degrees=True).as_matrix()
    tilt = Rotation.from_euler("y", tilt_deg, degrees=True).as_matrix()
    return make_transform(tilt @ flip, np.array([shift, -0.02, 1.2]))


def render_plate(T_cam_model: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """z-depth (H,W) in metres and labels (1 plate, 0 wall) of the plate before a wall at z = 2 m."""
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    q = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(u.shape)], axis=-1)
    n, t = T_cam_model[:3, 2], T_cam_model[:3, 3]
    z = (n @ t) / (q @ n)  # ray X = z·q meets the plane n·X = n·t
    local = (z[..., None] * q - t) @ T_cam_model[:3, :3]
    on_plate = (np.abs(local[..., 0]) <= PLATE) & (np.abs(local[..., 1]) <= PLATE) & (z > 0) & (z < WALL_Z)
    return np.where(on_plate, z, WALL_Z), on_plate.astype(np.int64)


def write_ascii_ply(path: Path, points: np.ndarray) -> None:
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\n"
    rows = "\n".join(" ".join(f"{c:.6f}" for c in p) for p in points)
    path.write_text(header + "property float z\nend_header\n" + rows + "\n")


def matrix_line(T: np.ndarray) -> str:
    return " ".join(f"{x:.12g}" for x in T.ravel())


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    """intrinsics.txt (mm depth), cad.ply (a plate), a PNG, an NPY and a PLY frame, poses and labels."""
    root = tmp_path / "tof"
    (root / "frames").mkdir(parents=True)
    (root / "intrinsics.txt").write_text(
        "# fx fy cx cy width height depth_scale\n100 100 39.5 29.5 80 60 0.001\n"
    )
    g = np.linspace(-PLATE, PLATE, 121)
    X, Y = np.meshgrid(g, g)
    write_ascii_ply(root / "cad.ply", np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)]))
    poses = {"000": plate_pose(20.0, 0.05), "001": plate_pose(-30.0, -0.03), "002": plate_pose(10.0, 0.0)}
    depth, labels = render_plate(poses["000"])
    o3d.io.write_image(
        str(root / "frames" / "000.png"), o3d.geometry.Image(np.round(depth * 1000).astype(np.uint16))
    )
    np.save(root / "frames" / "000.labels.npy", labels)
    depth, _ = render_plate(poses["001"])
    np.save(root / "frames" / "001.npy", depth)
    plate_points = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])[::7]
    write_ascii_ply(root / "frames" / "002.ply", transform_points(poses["002"], plate_points))
    (root / "poses.txt").write_text(
        "# frame  T_cad<-camera (row-major)\n"
        + "".join(f"{name} {matrix_line(invert(poses[name]))}\n" for name in ("000", "001"))
    )
    (root / "frames" / "002.pose.txt").write_text(matrix_line(invert(poses["002"])) + "\n")
    return root


def plate_errors(pair: Pair, mask: np.ndarray | None = None) -> np.ndarray:
    """|z| of the (masked) source points in the CAD frame, and a check that they lie on the plate."""
    pts = transform_points(pair.T_gt, pair.source.points if mask is None else pair.source.points[mask])
    assert np.all(np.abs(pts[:, :2]) <= PLATE + 0.01)
    return np.abs(pts[:, 2])


def test_hand_made_folder_loads_with_the_right_ground_truth(folder: Path) -> None:
    ds = ToFDataset(folder)
    assert ds.pair_ids() == ("000", "001", "002")
    png = ds.load("000")
    assert png.meta["kind"] == "depth" and png.meta["n_object"] > 500
    assert len(png.source) == K.width * K.height
    on = png.source.labels == 1
    assert plate_errors(png, on).max() < 1e-3  # mm quantisation of the PNG
    assert np.all(transform_points(png.T_gt, png.source.points[~on])[:, 2] < -0.3)  # the wall lies behind
    assert len(png.target) == 121 * 121
    np.testing.assert_allclose(png.extras["K"], K.K)
    assert plate_errors(ds.load("001"), ds.load("001").source.points[:, 2] < WALL_Z - 0.01).max() < 1e-9
    cloud = ds.load("002")
    assert cloud.meta["kind"] == "cloud" and plate_errors(cloud).max() < 1e-5
    assert ds.input_hash().startswith("sha256:")
    # Pose presets work on the user's frames too.
    posed = ToFDataset(folder, poses="pose2").load("000-pose2")
    np.testing.assert_allclose(posed.T_gt[:3, :3], pose_rotation("pose2").T, atol=1e-9)
    assert plate_errors(posed, posed.source.labels == 1).max() < 1e-3


def test_open3d_intrinsics_json_and_fps_subfolders(folder: Path) -> None:
    (root := folder).joinpath("intrinsics.txt").unlink()
    o3d.io.write_pinhole_camera_intrinsic(
        str(root / "intrinsics.json"), o3d.camera.PinholeCameraIntrinsic(80, 60, 100.0, 100.0, 39.5, 29.5)
    )
    sub = root / "frames" / "5fps"
    sub.mkdir()
    (root / "frames" / "001.npy").rename(sub / "001.npy")
    ds = ToFDataset(root, fps=5)
    assert ds.pair_ids() == ("5fps/001",)
    pair = ds.load("5fps/001")
    assert pair.meta["fps"] == 5 and pair.T_gt is None  # poses.txt names it "001", not "5fps/001"
    assert len(ToFDataset(root).pair_ids()) == 3


def test_mesh_cad_is_sampled_to_each_target_size(folder: Path) -> None:
    (folder / "cad.ply").unlink()
    corners = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64) * PLATE
    mesh = o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(corners), o3d.utility.Vector3iVector([[0, 1, 2], [0, 2, 3]])
    )
    mesh.compute_triangle_normals()
    o3d.io.write_triangle_mesh(str(folder / "cad.stl"), mesh)
    ds = ToFDataset(folder, target_size="1000,2000")
    assert ds.pair_ids()[:2] == ("000-1000", "000-2000")
    small, large = ds.load("000-1000"), ds.load("000-2000")
    assert (len(small.target), len(large.target)) == (1000, 2000)
    np.testing.assert_allclose(large.target.points[:, 2], 0.0, atol=1e-6)
    assert np.all(np.abs(large.target.points[:, :2]) <= PLATE + 1e-6)
    np.testing.assert_array_equal(ds.load("000-1000").target.points, small.target.points)  # seeded


def test_missing_cad_model_is_a_dataset_error(folder: Path) -> None:
    (folder / "cad.ply").unlink()
    with pytest.raises(DatasetError, match=r"cad\.ply: CAD model not found"):
        ToFDataset(folder)


def test_missing_intrinsics_for_depth_images_is_a_dataset_error(folder: Path) -> None:
    (folder / "intrinsics.txt").unlink()
    with pytest.raises(DatasetError, match=r"intrinsics\.txt"):
        ToFDataset(folder)


def test_bad_poses_file_is_a_dataset_error(folder: Path) -> None:
    (folder / "poses.txt").write_text("000 1 0 0\n")
    with pytest.raises(DatasetError, match=r"poses\.txt line 1"):
        ToFDataset(folder)


def test_wrong_size_depth_image_is_a_pair_load_error_naming_the_file(folder: Path) -> None:
    bad = folder / "frames" / "003.png"
    o3d.io.write_image(str(bad), o3d.geometry.Image(np.full((50, 70), 1000, dtype=np.uint16)))
    ds = ToFDataset(folder)
    assert ds.load("000") is not None  # the other frames still load
    with pytest.raises(PairLoadError, match=r"003\.png: depth image is 70×50 px") as info:
        ds.load("003")
    assert info.value.path == str(bad)


def test_preset_without_a_frame_pose_is_a_pair_load_error(folder: Path) -> None:
    np.save(folder / "frames" / "004.npy", np.full((K.height, K.width), 1.5))
    ds = ToFDataset(folder, poses="pose1")
    with pytest.raises(PairLoadError, match=r"004\.npy: pose preset 'pose1' needs the frame's pose"):
        ds.load("004-pose1")
    assert ToFDataset(folder).load("004").T_gt is None
