"""The perturbations dataset: exact ground truth from FMR/PointNetLK CSVs, ids, options, errors, real data."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from regbench.dataset import Dataset
from regbench.datasets.perturbations import (
    PerturbationSetDataset,
    perturbation_transform,
    read_perturbations,
)
from regbench.errors import ConfigError, PairLoadError
from regbench.geometry import invert, make_transform, rotation_error_deg, se3_exp, so3_exp, transform_points

from ..conftest import shared

#: Three rows: none, a general motion, 90° about z with a translation.
ROWS = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.3, -0.2, 0.1, 0.1, 0.2, -0.05],
        [0.0, 0.0, math.pi / 2, 0.25, 0.0, 0.0],
    ]
)
#: A cube of side 2 away from the origin, so that normalising it matters.
CUBE_V = np.array([[x, y, z] for x in (3.0, 5.0) for y in (-1.0, 1.0) for z in (10.0, 12.0)])
CUBE_QUADS = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def write_csv(path: Path, rows: np.ndarray = ROWS) -> Path:
    path.write_text("".join(",".join(repr(float(v)) for v in row) + "\n" for row in rows))
    return path


def write_cube(path: Path) -> Path:
    vertices = "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in CUBE_V)
    faces = "".join("4 " + " ".join(map(str, q)) + "\n" for q in CUBE_QUADS)
    path.write_text(f"OFF\n{len(CUBE_V)} {len(CUBE_QUADS)} 0\n" + vertices + faces)
    return path


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path]:
    return write_csv(tmp_path / "pert.csv"), write_cube(tmp_path / "cube.off")


def make(files: tuple[Path, Path], **options) -> PerturbationSetDataset:
    csv, cube = files
    return PerturbationSetDataset(perturbations=csv, shapes=str(cube), **options)


def test_class_attributes() -> None:
    assert issubclass(PerturbationSetDataset, Dataset)
    assert PerturbationSetDataset.name == "perturbations"
    assert PerturbationSetDataset.modality == "synthetic"
    assert PerturbationSetDataset.samples_points is True
    assert PerturbationSetDataset.default_success == "synthetic"
    assert PerturbationSetDataset.default_perturbation == ""


# --------------------------------------------------------------------------------------------------------
# Ground truth
# --------------------------------------------------------------------------------------------------------


def test_vertex_samples_map_back_onto_the_cube_vertices(files: tuple[Path, Path]) -> None:
    """T_gt takes the source exactly onto the template's shape: the unit cube's corners (±0.5)."""
    ds = make(files, points=64)
    for row, pid in enumerate(ds.pair_ids()):
        pair = ds.load(pid)
        assert np.abs(np.abs(pair.target.points) - 0.5).max() == 0.0  # normalised, not moved
        back = transform_points(pair.T_gt, pair.source.points)
        assert np.abs(np.abs(back) - 0.5).max() < 1e-12
        g = perturbation_transform(ROWS[row], "rotvec")
        np.testing.assert_allclose(pair.T_gt @ g, np.eye(4), atol=1e-15)
        np.testing.assert_array_equal(pair.T_init, np.eye(4))


def test_surface_samples_map_back_onto_the_cube_surface(files: tuple[Path, Path]) -> None:
    ds = make(files, points=500, sampling="surface")
    for pid in ds.pair_ids():
        pair = ds.load(pid)
        for pts in (pair.target.points, transform_points(pair.T_gt, pair.source.points)):
            assert np.abs(pts).max() < 0.5 + 1e-12
            assert np.abs(np.abs(pts).max(axis=1) - 0.5).max() < 1e-12  # every point on a face
        assert len(np.unique(pair.target.points.round(9), axis=0)) > 400  # not the 8 corners


def test_rotvec_rows_give_g_and_the_angle(files: tuple[Path, Path]) -> None:
    ds = make(files, points=16)
    for row in range(3):
        pair = ds.load(f"cube/{row:04d}")
        g = make_transform(so3_exp(ROWS[row, :3]), ROWS[row, 3:])
        np.testing.assert_allclose(pair.T_gt, invert(g), atol=1e-15)
        angle = math.degrees(float(np.linalg.norm(ROWS[row, :3])))
        assert pair.meta["angle_deg"] == pytest.approx(angle, abs=1e-12)
        assert rotation_error_deg(pair.T_gt[:3, :3], np.eye(3)) == pytest.approx(angle, abs=1e-9)
        assert pair.meta["translation_norm"] == pytest.approx(np.linalg.norm(ROWS[row, 3:]), abs=1e-15)
        assert pair.meta["row"] == row
        assert pair.meta["shape_file"] == "cube.off" and pair.meta["csv_file"] == "pert.csv"
    assert ds.load("cube/0002").meta["angle_deg"] == pytest.approx(90.0, abs=1e-12)


def test_twist_rows_use_the_se3_exponential(files: tuple[Path, Path]) -> None:
    ds = make(files, points=16, format="twist")
    for row in range(3):
        pair = ds.load(f"cube/{row:04d}")
        g = se3_exp(ROWS[row])
        np.testing.assert_allclose(pair.T_gt, invert(g), atol=1e-15)
        assert pair.meta["translation_norm"] == pytest.approx(np.linalg.norm(g[:3, 3]), abs=1e-15)
        back = transform_points(pair.T_gt, pair.source.points)
        assert np.abs(np.abs(back) - 0.5).max() < 1e-12
    # t = V v, not v: 90° about z moves v = (0.25, 0, 0) to (0.25·sin θ/θ, 0.25·(1 − cos θ)/θ, 0).
    g = perturbation_transform(ROWS[2], "twist")
    theta = math.pi / 2
    np.testing.assert_allclose(g[:3, 3], [0.25 * math.sin(theta) / theta, 0.25 / theta, 0.0], atol=1e-15)


def test_normalize_none_keeps_file_units(files: tuple[Path, Path]) -> None:
    pair = make(files, points=64, normalize="none").load("cube/0001")
    assert set(np.unique(pair.target.points[:, 0])) <= {3.0, 5.0}
    back = transform_points(pair.T_gt, pair.source.points)
    assert np.abs(back[:, 2] - 11.0).max() == pytest.approx(1.0, abs=1e-12)
    assert make(files, normalize="none").default_tau() is None


# --------------------------------------------------------------------------------------------------------
# Ids, determinism, independence
# --------------------------------------------------------------------------------------------------------


def test_ids_rows_and_pairs_shape_major(tmp_path: Path, files: tuple[Path, Path]) -> None:
    csv, cube = files
    other = write_cube(tmp_path / "box.off")
    ds = PerturbationSetDataset(perturbations=csv, shapes=f"{cube}, {other}")
    assert list(ds.pair_ids()) == [f"{s}/{r:04d}" for s in ("cube", "box") for r in range(3)]
    assert len(ds) == 6 and ds.options()["points"] == 1024
    assert list(PerturbationSetDataset(perturbations=csv, shapes=[cube, other], rows=2).pair_ids()) == [
        "cube/0000", "cube/0001", "box/0000", "box/0001"
    ]  # fmt: skip
    assert list(PerturbationSetDataset(perturbations=csv, shapes=[cube, other], pairs=4).pair_ids()) == [
        "cube/0000", "cube/0001", "cube/0002", "box/0000"
    ]  # fmt: skip
    assert len(PerturbationSetDataset(perturbations=csv, shapes=[cube], rows=99)) == 3
    with pytest.raises(PairLoadError, match="no pair 'cube/0003'"):
        ds.load("cube/0003")


def test_folder_of_shapes_sorted_and_texts_ignored(tmp_path: Path) -> None:
    csv = write_csv(tmp_path / "pert.csv", ROWS[:1])
    folder = tmp_path / "shapes"
    folder.mkdir()
    write_cube(folder / "b_cube.off")
    np.savetxt(folder / "a_points.xyz", CUBE_V)
    (folder / "LICENSE.txt").write_text("not a cloud\n")
    ds = PerturbationSetDataset(perturbations=csv, shapes=folder)
    assert list(ds.pair_ids()) == ["a_points/0000", "b_cube/0000"]
    assert ds.load("a_points/0000").meta["shape_file"] == "a_points.xyz"


def test_deterministic_and_independent_of_rows_and_pairs(tmp_path: Path) -> None:
    csv = write_csv(tmp_path / "pert.csv")
    cloud = tmp_path / "blob.xyz"
    np.savetxt(cloud, np.random.default_rng(5).normal(size=(500, 3)), fmt="%.17g")
    a = PerturbationSetDataset(perturbations=csv, shapes=cloud, points=100).load("blob/0002")
    b = PerturbationSetDataset(perturbations=csv, shapes=[cloud], points=100, pairs=3).load("blob/0002")
    np.testing.assert_array_equal(a.source.points, b.source.points)
    np.testing.assert_array_equal(a.target.points, b.target.points)
    c = PerturbationSetDataset(perturbations=csv, shapes=cloud, points=100, seed=1).load("blob/0002")
    assert not np.array_equal(a.target.points, c.target.points)
    # The source is resampled independently of the template: its points are mostly other vertices.
    back = transform_points(a.T_gt, a.source.points)
    shared_rows = {tuple(p) for p in a.target.points.round(9)} & {tuple(p) for p in back.round(9)}
    assert len(shared_rows) < 50
    assert len({tuple(p) for p in back.round(9)}) == 100  # 500 vertices ≥ 100: drawn without replacement
    # Rows of the same shape draw different samplings, too.
    other = PerturbationSetDataset(perturbations=csv, shapes=cloud, points=100).load("blob/0001")
    assert not np.array_equal(other.target.points, a.target.points)


def test_generated_shapes(tmp_path: Path) -> None:
    csv = write_csv(tmp_path / "pert.csv")
    ds = PerturbationSetDataset(perturbations=csv, shapes="generated:rubble,primitives", count=3, points=300)
    assert list(ds.pair_ids())[::3] == ["00-rubble/0000", "01-primitives/0000", "02-rubble/0000"]
    pair = ds.load("01-primitives/0002")
    assert pair.source.normals is not None and pair.meta["shape_file"] == "generated:primitives"
    lo, hi = pair.target.points.min(axis=0), pair.target.points.max(axis=0)
    assert (hi - lo).max() <= 1.0 + 1e-9 and np.abs((hi + lo) / 2).max() < 0.1  # the unit cube
    again = PerturbationSetDataset(
        perturbations=csv, count=3, shapes="generated:rubble,primitives", points=300
    )
    np.testing.assert_array_equal(again.load("01-primitives/0002").source.points, pair.source.points)
    assert len(PerturbationSetDataset(perturbations=csv)) == 9  # default: 3 generated shapes


def test_input_hash(tmp_path: Path, files: tuple[Path, Path]) -> None:
    csv, _ = files
    h = make(files).input_hash()
    assert h.startswith("sha256:") and h == make(files, rows=2, pairs=1).input_hash()
    assert h != make(files, seed=1).input_hash() and h != make(files, sampling="surface").input_hash()
    write_csv(csv, ROWS[::-1])
    assert make(files).input_hash() != h


# --------------------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "text,message",
    [
        ("0,0,0,0,0,0\n0,0,0,0,0\n", "pert.csv line 2: has 5 values, expected 6"),
        ("# comment\n\n0,0,0,0,0,0\n0,0,x,0,0,0\n", "pert.csv line 4: 'x' is not a number"),
        ("0,0,0,0,0,0\n0,0,0,0,0,nan\n", "pert.csv line 2: holds a non-finite value"),
        ("0,0,0,0,0,0,\n", "pert.csv line 1: has 7 values"),
        ("# nothing\n", "pert.csv: holds no perturbation rows"),
    ],
)
def test_malformed_csv_names_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "pert.csv").write_text(text)
    with pytest.raises(ConfigError, match=message):
        PerturbationSetDataset(perturbations=tmp_path / "pert.csv")


def test_header_line_and_whitespace_separated_rows(tmp_path: Path) -> None:
    path = tmp_path / "pert.txt"
    path.write_text("wx,wy,wz,tx,ty,tz\n0.1 0 0 0 0 0.5\n")
    np.testing.assert_array_equal(read_perturbations(path), [[0.1, 0, 0, 0, 0, 0.5]])


def test_missing_files_fail_before_any_pair(tmp_path: Path, files: tuple[Path, Path]) -> None:
    csv, cube = files
    with pytest.raises(ConfigError, match=r"nope\.csv: perturbation file not found"):
        PerturbationSetDataset(perturbations=tmp_path / "nope.csv", shapes=cube)
    with pytest.raises(ConfigError, match="needs perturbations"):
        PerturbationSetDataset(shapes=cube)
    with pytest.raises(ConfigError, match=r"gone\.off: shape file not found"):
        PerturbationSetDataset(perturbations=csv, shapes=f"{cube},{tmp_path / 'gone.off'}")
    with pytest.raises(ConfigError, match=r"unknown shape format '\.stl'"):
        PerturbationSetDataset(perturbations=csv, shapes=tmp_path / "x.stl")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="holds no shape files"):
        PerturbationSetDataset(perturbations=csv, shapes=tmp_path / "empty")
    (tmp_path / "sub").mkdir()
    twin = write_cube(tmp_path / "sub" / "cube.off")
    with pytest.raises(ConfigError, match="share the stem 'cube'"):
        PerturbationSetDataset(perturbations=csv, shapes=[cube, twin])


def test_root_is_an_alias_of_perturbations(files: tuple[Path, Path]) -> None:
    csv, cube = files
    assert len(PerturbationSetDataset(root=str(csv), shapes=cube)) == 3
    with pytest.raises(ConfigError, match="differ"):
        PerturbationSetDataset(root=str(cube), perturbations=csv, shapes=cube)


@pytest.mark.parametrize(
    "options,message",
    [
        ({"format": "euler"}, "format must be one of rotvec, twist"),
        ({"sampling": "poisson"}, "sampling must be one of vertices, surface"),
        ({"normalize": "unit-sphere"}, "normalize must be one of unit-cube, none"),
        ({"points": 0}, "points must be an integer ≥ 1"),
        ({"points": True}, "points must be an integer ≥ 1"),
        ({"seed": -1}, "seed must be an integer ≥ 0"),
        ({"rows": 0}, "rows must be an integer ≥ 1"),
        ({"pairs": 1.5}, "pairs must be an integer ≥ 1"),
        ({"count": 2}, "count applies only to shapes = 'generated:"),
        ({"shapes": "generated:blobs"}, "names no family or an unknown one"),
        ({"shapes": "generated:rubble", "count": 0}, "count must be an integer ≥ 1"),
    ],
)
def test_bad_options_name_the_option(files: tuple[Path, Path], options: dict, message: str) -> None:
    csv, cube = files
    options = {"shapes": cube, **options}
    with pytest.raises(ConfigError, match=message):
        PerturbationSetDataset(perturbations=csv, **options)


def test_integer_options_accept_decimal_strings(files: tuple[Path, Path]) -> None:
    ds = make(files, points="32", rows="2", seed="3")
    assert (ds.n_points, ds.rows, ds.seed) == (32, 2, 3)


def test_corrupt_shape_is_a_pair_load_error(tmp_path: Path, files: tuple[Path, Path]) -> None:
    csv, cube = files
    broken = tmp_path / "broken.off"
    broken.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    ds = PerturbationSetDataset(perturbations=csv, shapes=[broken, cube])
    for row in range(2):
        with pytest.raises(
            PairLoadError, match=r"broken\.off: line 6: vertex index 7 is out of range"
        ) as info:
            ds.load(f"broken/{row:04d}")
        assert info.value.path == str(broken)
    assert len(ds.load("cube/0000").source) == 1024  # the other shape still loads
    flat = tmp_path / "flat.xyz"
    flat.write_text("1 2 3\n1 2 3\n")
    with pytest.raises(PairLoadError, match="every vertex is the same point"):
        PerturbationSetDataset(perturbations=csv, shapes=flat).load("flat/0000")


def test_registered_entry_point() -> None:
    from regbench.harness.spec.registry import dataset_class, dataset_entries

    if "perturbations" not in dataset_entries():
        pytest.skip("the 'perturbations' entry point is not registered in this install (pyproject.toml)")
    assert dataset_class("perturbations") is PerturbationSetDataset


# --------------------------------------------------------------------------------------------------------
# The published files
# --------------------------------------------------------------------------------------------------------


def test_fmr_pert_010_rotates_by_10_degrees() -> None:
    table = read_perturbations(shared("fmr-data/pert_010.csv"))
    assert table.shape == (1202, 6)
    angles = np.linalg.norm(table[:, :3], axis=1)
    # Exact to ~2.5e-8 rad (1.4e-6°): the file holds rotation vectors of single-precision accuracy.
    assert np.abs(angles - math.radians(10)).max() < 1e-7
    assert np.abs(np.degrees(angles) - 10).max() < 2e-6
    assert (table[:, 3:] >= 0).all() and (table[:, 3:] < 0.3).all()
    zero = read_perturbations(shared("fmr-data/pert_000.csv"))
    assert zero.shape == (1202, 6) and not zero[:, :3].any()


def test_fmr_pairs_on_a_modelnet_airplane() -> None:
    ds = PerturbationSetDataset(
        perturbations=shared("fmr-data/pert_010.csv"),
        shapes=shared("modelnet40-samples/airplane_0004.off"),
        rows=5,
    )
    assert list(ds.pair_ids()) == [f"airplane_0004/{r:04d}" for r in range(5)]
    for pid in ds.pair_ids():
        pair = ds.load(pid)
        assert len(pair.source) == len(pair.target) == 1024
        assert rotation_error_deg(pair.T_gt[:3, :3], np.eye(3)) == pytest.approx(10.0, abs=2e-6)
        lo, hi = pair.target.points.min(axis=0), pair.target.points.max(axis=0)
        assert (hi - lo).max() <= 1.0 + 1e-12


def test_bed_and_bathtub_load(tmp_path: Path) -> None:
    csv = write_csv(tmp_path / "pert.csv", ROWS[1:2])
    shapes = [shared("fmr-data/bed.off"), shared("modelnet40-samples/open3d_bathtub_0154.ply")]
    ds = PerturbationSetDataset(perturbations=csv, shapes=shapes, sampling="surface", points=256)
    assert list(ds.pair_ids()) == ["bed/0000", "open3d_bathtub_0154/0000"]
    for pid in ds.pair_ids():
        assert len(ds.load(pid).source) == 256


def test_revisited_gt_poses_are_40_degree_twists() -> None:
    path = shared("weights/pointnetlk_revisited/gt_poses.csv")
    table = read_perturbations(path)
    assert table.shape == (10000, 6)
    np.testing.assert_allclose(np.degrees(np.linalg.norm(table[:, :3], axis=1)), 40.0, atol=1e-9)
    ds = PerturbationSetDataset(perturbations=path, format="twist", shapes="generated:primitives", count=1)
    assert len(ds) == 10000
    pair = ds.load("00-primitives/0003")
    assert pair.meta["angle_deg"] == pytest.approx(40.0, abs=1e-9)
    np.testing.assert_allclose(pair.T_gt, invert(se3_exp(table[3])), atol=1e-15)
