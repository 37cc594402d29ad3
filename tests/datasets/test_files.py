"""Tests of the generic pair-list dataset (regbench.datasets.files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from regbench.dataset import Dataset
from regbench.datasets.files import FilesDataset
from regbench.errors import DatasetError, PairLoadError
from regbench.geometry import axis_angle_rotation, make_transform, rigid_defect, transform_points

from ..conftest import shared

RNG = np.random.default_rng(3)
CLOUD = RNG.uniform(0, 100, size=(50, 3))  # millimetres in the mm fixtures
T_GT = make_transform(axis_angle_rotation(np.array([0.0, 0.0, 1.0]), 0.4), np.array([10.0, -20.0, 5.0]))


def flat(T: np.ndarray) -> str:
    return " ".join(f"{v:.17g}" for v in T.ravel())


def write_ascii_ply(path: Path, points: np.ndarray) -> Path:
    head = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\n"
    head += "property float x\nproperty float y\nproperty float z\nend_header\n"
    path.write_text(head + "\n".join(" ".join(f"{v:.9g}" for v in p) for p in points) + "\n")
    return path


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    """Clouds a.npy, b.npy (b = T_GT · a), c.xyz, d.ply and gt.txt under tmp_path/clouds."""
    clouds = tmp_path / "clouds"
    clouds.mkdir()
    np.save(clouds / "a.npy", CLOUD)
    np.save(clouds / "b.npy", transform_points(T_GT, CLOUD))
    (clouds / "c.xyz").write_text("\n".join(" ".join(map(str, p)) for p in CLOUD[:10]))
    write_ascii_ply(clouds / "d.ply", CLOUD[:20])
    (clouds / "gt.txt").write_text("\n".join(" ".join(f"{v:.17g}" for v in row) for row in T_GT))
    return tmp_path


def write_csv(
    folder: Path, rows: list[str], header: str = "source,target,gt,unit", name: str = "pairs.csv"
) -> Path:
    path = folder / name
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


# --------------------------------------------------------------------------------------------------------
# Loading
# --------------------------------------------------------------------------------------------------------


def test_is_a_dataset_with_declared_defaults() -> None:
    assert issubclass(FilesDataset, Dataset)
    assert FilesDataset.name == "files" and FilesDataset.modality == "generic"
    assert FilesDataset.default_success == "3dmatch" and FilesDataset.default_perturbation == ""


def test_csv_four_rows_one_bad_the_other_three_load(folder: Path) -> None:
    lst = write_csv(
        folder,
        [
            f"clouds/a.npy,clouds/b.npy,{flat(T_GT)},mm",
            "clouds/a.npy,clouds/b.npy,clouds/gt.txt,mm",
            "clouds/a.npy,clouds/missing.ply,,mm",
            "clouds/c.xyz,clouds/d.ply,,",
        ],
    )
    ds = FilesDataset(lst)
    assert ds.pair_ids() == ["001-a-b", "002-a-b", "003-a-missing", "004-c-d"]
    good = [ds.load(pid) for pid in ("001-a-b", "002-a-b", "004-c-d")]
    for pair in good[:2]:
        np.testing.assert_allclose(pair.source.points, CLOUD * 1e-3)
        expected = T_GT.copy()
        expected[:3, 3] *= 1e-3  # the translation is converted to metres with the points
        np.testing.assert_allclose(pair.T_gt, expected, atol=1e-12)
        moved = transform_points(pair.T_gt, pair.source.points)
        np.testing.assert_allclose(moved, pair.target.points, atol=1e-12)
        assert pair.meta["unit"] == "mm"
    assert good[2].T_gt is None and len(good[2].source) == 10 and len(good[2].target) == 20
    np.testing.assert_allclose(good[2].T_init, np.eye(4))
    with pytest.raises(PairLoadError) as exc:
        ds.load("003-a-missing")
    assert "pairs.csv row 3" in str(exc.value) and "missing.ply" in str(exc.value)
    assert exc.value.path is not None and exc.value.path.endswith("missing.ply")


def test_csv_optional_columns(folder: Path) -> None:
    init = make_transform(axis_angle_rotation(np.array([1.0, 0.0, 0.0]), 0.1), np.array([1.0, 2.0, 3.0]))
    lst = write_csv(
        folder,
        [f'mine,clouds/a.npy,clouds/b.npy,clouds/gt.txt,"{", ".join(map(str, init.ravel()))}",cm,250'],
        header=" Pair_ID , source , target , gt , init , unit , scale ",
    )
    pair = FilesDataset(lst).load("mine")
    assert pair.pair_id == "mine"
    np.testing.assert_allclose(pair.T_init[:3, 3], [0.01, 0.02, 0.03])
    assert pair.scale == pytest.approx(2.5)  # 250 cm
    np.testing.assert_allclose(pair.source.points, CLOUD * 0.01)


def test_init_rounded_to_three_decimals_is_accepted(folder: Path) -> None:
    # Open3D's ICP tutorial trans_init is a rotation rounded to 3 decimals.
    trans_init = np.array(
        [[0.862, 0.011, -0.507, 0.5], [-0.139, 0.967, -0.215, 0.7], [0.487, 0.255, 0.835, -1.4], [0, 0, 0, 1]]
    )
    assert rigid_defect(trans_init) is not None
    lst = write_csv(folder, [f"clouds/a.npy,clouds/b.npy,{flat(trans_init)}"], header="source,target,init")
    pair = FilesDataset(lst).load("001-a-b")
    assert rigid_defect(pair.T_init) is None
    np.testing.assert_allclose(pair.T_init, trans_init, atol=2e-3)


def test_unit_option_is_the_default_and_row_unit_overrides(folder: Path) -> None:
    lst = write_csv(folder, ["clouds/a.npy,clouds/b.npy,,", "clouds/a.npy,clouds/b.npy,,m"])
    ds = FilesDataset(lst, unit="mm")
    np.testing.assert_allclose(ds.load("001-a-b").source.points, CLOUD * 1e-3)
    np.testing.assert_allclose(ds.load("002-a-b").source.points, CLOUD)
    assert ds.options()["unit"] == "mm"


def test_toml_list(folder: Path) -> None:
    nested = "[" + ", ".join("[" + ", ".join(f"{v:.17g}" for v in row) + "]" for row in T_GT) + "]"
    flat16 = "[" + ", ".join(f"{v:.17g}" for v in T_GT.flat) + "]"
    (folder / "pairs.toml").write_text(
        'unit = "mm"\n'
        f'[[pairs]]\nsource = "clouds/a.npy"\ntarget = "clouds/b.npy"\ngt = {nested}\n'
        f'[[pairs]]\nsource = "clouds/a.npy"\ntarget = "clouds/b.npy"\ngt = {flat16}\n'
        'unit = "m"\npair_id = "in-metres"\n'
        '[[pairs]]\nsource = "clouds/a.npy"\ntarget = "clouds/b.npy"\ngt = "clouds/gt.txt"\nscale = 100\n'
    )
    ds = FilesDataset(folder / "pairs.toml")
    assert ds.pair_ids() == ["001-a-b", "in-metres", "003-a-b"]
    first, metres, third = (ds.load(pid) for pid in ds.pair_ids())
    np.testing.assert_allclose(first.T_gt[:3, 3], T_GT[:3, 3] * 1e-3)
    np.testing.assert_allclose(metres.T_gt, T_GT, atol=1e-12)
    np.testing.assert_allclose(metres.source.points, CLOUD)
    assert third.scale == pytest.approx(0.1)
    np.testing.assert_allclose(third.T_gt, first.T_gt, atol=1e-12)


def test_pairs_option_limits(folder: Path) -> None:
    lst = write_csv(folder, ["clouds/a.npy,clouds/b.npy,,"] * 3)
    assert len(FilesDataset(lst, pairs=2)) == 2


def test_input_hash_covers_referenced_files(folder: Path) -> None:
    lst = write_csv(folder, ["clouds/a.npy,clouds/b.npy,clouds/gt.txt,", "clouds/a.npy,clouds/nope.npy,,"])
    ds = FilesDataset(lst)
    first = ds.input_hash()
    assert first.startswith("sha256:") and first == FilesDataset(lst).input_hash()
    (folder / "clouds" / "gt.txt").write_text(flat(np.eye(4)))
    assert ds.input_hash() != first
    describe = ds.describe()
    assert describe["n_pairs"] == 2 and describe["options"]["root"] == str(lst)


# --------------------------------------------------------------------------------------------------------
# Errors of the whole list: DatasetError from __init__
# --------------------------------------------------------------------------------------------------------


def test_missing_list_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"nope.csv"):
        FilesDataset(tmp_path / "nope.csv")
    with pytest.raises(DatasetError, match="root"):
        FilesDataset()


@pytest.mark.parametrize(
    ("header", "words"),
    [
        ("src,target", ["lacks column(s) source"]),
        ("source,tgt", ["lacks column(s) target"]),
        ("source,target,T_gt", ["unknown column(s) t_gt"]),
        ("source,target,gt,gt", ["repeats"]),
    ],
)
def test_bad_csv_header(folder: Path, header: str, words: list[str]) -> None:
    lst = write_csv(folder, ["clouds/a.npy,clouds/b.npy"], header=header)
    with pytest.raises(DatasetError) as exc:
        FilesDataset(lst)
    assert "pairs.csv" in str(exc.value)
    for word in words:
        assert word in str(exc.value)


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("pairs.csv", "", "empty"),
        ("pairs.csv", "source,target\n", "lists no pairs"),
        ("pairs.json", "{}", "must be .csv or .toml"),
        ("pairs.toml", "unit = \n", "cannot be read as TOML"),
        ("pairs.toml", 'unit = "furlong"\n[[pairs]]\nsource="a"\ntarget="b"\n', "unknown unit 'furlong'"),
        ("pairs.toml", 'colour = "red"\n', "unknown top-level key"),
        ("pairs.toml", '[[pairs]]\nsource="a"\ntarget="b"\nT = 1\n', "pair 1: unknown key"),
        ("pairs.csv", "pair_id,source,target\nx,a.npy,b.npy\nx,c.npy,d.npy\n", "pair id 'x' is used by"),
    ],
)
def test_bad_list(tmp_path: Path, name: str, text: str, match: str) -> None:
    (tmp_path / name).write_text(text)
    with pytest.raises(DatasetError, match=match) as exc:
        FilesDataset(tmp_path / name)
    assert name in str(exc.value)


def test_unknown_default_unit_option(folder: Path) -> None:
    lst = write_csv(folder, ["clouds/a.npy,clouds/b.npy,,"])
    with pytest.raises(DatasetError, match="unknown unit 'parsec'"):
        FilesDataset(lst, unit="parsec")


# --------------------------------------------------------------------------------------------------------
# Errors of one row: PairLoadError from load(), naming row and file or field
# --------------------------------------------------------------------------------------------------------


def bad_row_error(folder: Path, row: str, header: str = "source,target,gt,unit") -> PairLoadError:
    good = "clouds/a.npy,clouds/b.npy" + "," * (header.count(",") - 1)
    lst = write_csv(folder, [good, row], header=header)
    ds = FilesDataset(lst)
    ds.load(ds.pair_ids()[0])  # the good row still loads
    with pytest.raises(PairLoadError) as exc:
        ds.load(ds.pair_ids()[1])
    assert "pairs.csv row 2 (line 3)" in str(exc.value)
    return exc.value


def test_row_with_corrupt_ply(folder: Path) -> None:
    (folder / "clouds" / "bad.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n")
    err = bad_row_error(folder, "clouds/bad.ply,clouds/b.npy,,")
    assert "bad.ply" in str(err) and "end_header" in str(err)


def test_row_with_nan_cloud(folder: Path) -> None:
    pts = CLOUD.copy()
    pts[[1, 5, 9], 0] = np.nan
    np.save(folder / "clouds" / "nan.npy", pts)
    err = bad_row_error(folder, "clouds/a.npy,clouds/nan.npy,,")
    assert "nan.npy" in str(err) and "3 of " in str(err) and "points have NaN" in str(err)


def test_row_with_empty_cloud(folder: Path) -> None:
    write_ascii_ply(folder / "clouds" / "empty.ply", np.zeros((0, 3)))
    err = bad_row_error(folder, "clouds/empty.ply,clouds/b.npy,,")
    assert "empty.ply" in str(err) and "the cloud is empty" in str(err)


def test_row_with_reflected_gt(folder: Path) -> None:
    err = bad_row_error(folder, f"clouds/a.npy,clouds/b.npy,{flat(np.diag([1.0, 1.0, -1.0, 1.0]))},")
    assert "gt: has a reflection (det R = −1)" in str(err) and err.field == "gt"


def test_row_with_scaled_gt_file(folder: Path) -> None:
    (folder / "clouds" / "scaled.txt").write_text(flat(np.diag([2.0, 2.0, 2.0, 1.0])))
    err = bad_row_error(folder, "clouds/a.npy,clouds/b.npy,clouds/scaled.txt,")
    assert "scaled.txt" in str(err) and "not orthonormal" in str(err)


def test_row_with_short_inline_gt(folder: Path) -> None:
    err = bad_row_error(folder, "clouds/a.npy,clouds/b.npy,1 0 0 0 0 1 0 0 0 0 1 0 0 0 0,")
    assert "gt" in str(err) and "15 numbers" in str(err)


def test_row_with_missing_gt_file(folder: Path) -> None:
    err = bad_row_error(folder, "clouds/a.npy,clouds/b.npy,clouds/nogt.txt,")
    assert "nogt.txt" in str(err)


def test_row_with_unknown_unit(folder: Path) -> None:
    err = bad_row_error(folder, "clouds/a.npy,clouds/b.npy,,furlong")
    assert "unit: unknown unit 'furlong'" in str(err) and err.field == "unit"


def test_row_with_extra_cells_and_missing_source(folder: Path) -> None:
    err = bad_row_error(folder, "clouds/a.npy,clouds/b.npy,,m,surplus")
    assert "5 cells" in str(err)
    err = bad_row_error(folder, ",clouds/b.npy,,")
    assert "source: no cloud file" in str(err)


def test_row_with_bad_scale(folder: Path) -> None:
    err = bad_row_error(folder, "clouds/a.npy,clouds/b.npy,-3", header="source,target,scale")
    assert "scale" in str(err)


def test_unknown_pair_id(folder: Path) -> None:
    ds = FilesDataset(write_csv(folder, ["clouds/a.npy,clouds/b.npy,,"]))
    with pytest.raises(PairLoadError, match="no pair 'zzz'"):
        ds.load("zzz")


# --------------------------------------------------------------------------------------------------------
# Real data
# --------------------------------------------------------------------------------------------------------


def test_real_geotransformer_demo_through_a_pair_list(tmp_path: Path) -> None:
    from scipy.spatial import cKDTree

    demo = shared("3dmatch-geotransformer-demo")
    lst = tmp_path / "demo.toml"
    lst.write_text(
        f'[[pairs]]\npair_id = "demo"\nsource = "{demo / "src.npy"}"\ntarget = "{demo / "ref.npy"}"\n'
        f'gt = "{demo / "gt.npy"}"\n'
    )
    pair = FilesDataset(lst).load("demo")
    assert (len(pair.source), len(pair.target)) == (15953, 18977)
    d, _ = cKDTree(pair.target.points).query(transform_points(pair.T_gt, pair.source.points))
    assert (d < 0.05).mean() == pytest.approx(0.448, abs=0.005)  # docs/data-sources.md §8
