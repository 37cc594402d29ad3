"""Tests of the Stanford range-scan dataset (regbench.datasets.stanford)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from regbench.datasets.stanford import StanfordDataset, quaternion_to_rotation
from regbench.errors import DatasetError, PairLoadError
from regbench.geometry import invert, make_transform, transform_points

from ..conftest import shared

RNG = np.random.default_rng(5)
BASE = RNG.uniform(-0.05, 0.05, size=(300, 3))  # the object, in the conf's reference frame (metres)
#: scan name → (t, quaternion (qx, qy, qz, qw)) as a conf line writes them.
CONF = {
    "s0.ply": (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])),
    "s1.ply": (np.array([-0.05, 0.001, -0.01]), Rotation.from_euler("y", 40, degrees=True).as_quat()),
    "s2.ply": (np.array([0.01, 0.02, 0.0]), Rotation.from_euler("xz", [20, -60], degrees=True).as_quat()),
    "gone.ply": (np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])),
}


def pose_ref(name: str) -> np.ndarray:
    """The verified convention: T_ref←scan = [R(q)ᵀ | t]."""
    t, q = CONF[name]
    return make_transform(Rotation.from_quat(q).as_matrix().T, t)


def write_scan(path: Path, points: np.ndarray) -> None:
    """ASCII PLY like the Stanford scans: x y z plus a range_grid list element after the vertices."""
    head = ["ply", "format ascii 1.0", "obj_info is_cyberware_data 1", f"element vertex {len(points)}"]
    head += ["property float x", "property float y", "property float z", "element range_grid 4"]
    head += ["property list uchar int vertex_indices", "end_header"]
    body = [" ".join(f"{v:.9g}" for v in p) for p in points] + ["1 0", "0", "1 2", "0"]
    path.write_text("\n".join(head + body) + "\n")


def write_conf(folder: Path) -> Path:
    lines = ["camera 0 0 0 0 0 0 1"]
    for name, (t, q) in CONF.items():
        lines.append(f"bmesh {name} " + " ".join(f"{v:.17g}" for v in (*t, *q)))
        if name != "gone.ply":
            write_scan(folder / name, transform_points(invert(pose_ref(name)), BASE))
    (folder / "scans.conf").write_text("\n".join(lines) + "\n")
    return folder / "scans.conf"


@pytest.fixture
def root(tmp_path: Path) -> Path:
    data = tmp_path / "data"
    data.mkdir()
    write_conf(data)
    return tmp_path


def test_pairs_ids_and_ground_truth(root: Path) -> None:
    ds = StanfordDataset(root)  # finds the conf in root/data
    assert ds.pair_ids() == ["s1-to-s0", "s2-to-s0", "s2-to-s1"]
    for pid in ds.pair_ids():
        pair = ds.load(pid)
        moved = transform_points(pair.T_gt, pair.source.points)
        np.testing.assert_allclose(moved, pair.target.points, atol=1e-6)  # float PLY text
        src, tgt = pid.split("-to-")
        assert (pair.meta["source_scan"], pair.meta["target_scan"]) == (src, tgt)
    np.testing.assert_allclose(
        ds.load("s2-to-s1").T_gt, invert(pose_ref("s1.ply")) @ pose_ref("s2.ply"), atol=1e-12
    )


def test_missing_scans_are_left_out_and_described(root: Path) -> None:
    ds = StanfordDataset(root / "data")
    assert not any("gone" in pid for pid in ds.pair_ids())
    info = ds.describe()
    assert info["missing_scans"] == ["gone.ply"] and "gone.ply" in info["note"]
    assert info["n_pairs"] == 3


def test_declared_defaults(root: Path) -> None:
    ds = StanfordDataset(root, pairs=1)
    assert ds.pair_ids() == ["s1-to-s0"]
    assert ds.name == "stanford" and ds.default_success == "rre_deg<2,rte_m<0.005"
    assert ds.default_tau() == 0.002


def test_input_hash_changes_with_a_scan(root: Path) -> None:
    before = StanfordDataset(root).input_hash()
    write_scan(root / "data" / "s2.ply", BASE)
    assert StanfordDataset(root).input_hash() != before


def test_quaternion_to_rotation_matches_scipy() -> None:
    q = Rotation.from_euler("zyx", [10, 20, 30], degrees=True).as_quat()
    np.testing.assert_allclose(
        quaternion_to_rotation(*(2 * q)), Rotation.from_quat(q).as_matrix(), atol=1e-12
    )


def test_dataset_errors(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"stanford: root .*nope not found \(expected a folder with"):
        StanfordDataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match=r"no .conf"):
        StanfordDataset(tmp_path)
    conf = tmp_path / "a.conf"
    conf.write_text("bmesh a.ply 0 0 0 0 0 0\n")
    with pytest.raises(DatasetError, match=r"a.conf: line 1: expected 'bmesh"):
        StanfordDataset(tmp_path)
    conf.write_text("bmesh a.ply 0 0 0 0 0 0 0\n")
    with pytest.raises(DatasetError, match=r"a.conf: line 1: quaternion"):
        StanfordDataset(tmp_path)
    conf.write_text("bmesh a.ply 0 0 0 0 0 0 1\nbmesh b.ply 0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetError, match="fewer than 2"):
        StanfordDataset(tmp_path)
    (tmp_path / "b.conf").write_text("")
    with pytest.raises(DatasetError, match=r"several .conf"):
        StanfordDataset(tmp_path)


def test_corrupt_scan_is_a_pair_load_error(root: Path) -> None:
    (root / "data" / "s1.ply").write_text("ply\nformat ascii 1.0\nelement vertex 300\nproperty float x\n")
    ds = StanfordDataset(root)
    ds.load("s2-to-s0")
    with pytest.raises(PairLoadError, match=r"s1.ply"):
        ds.load("s1-to-s0")


# --------------------------------------------------------------------------------------------------------
# Real data: bun045 → bun000
# --------------------------------------------------------------------------------------------------------


def test_real_bunny_pair_convention() -> None:
    root = shared("stanford-bunny-scans")
    ds = StanfordDataset(root)
    assert ds.pair_ids() == ["bun045-to-bun000"]
    assert "bun090.ply" in ds.describe()["missing_scans"]
    pair = ds.load("bun045-to-bun000")
    assert (len(pair.source), len(pair.target)) == (40097, 40256)
    tree = cKDTree(pair.target.points)
    hit = (tree.query(transform_points(pair.T_gt, pair.source.points))[0] < 0.001).mean()
    assert hit > 0.90  # docs/data-sources.md §5: 91.4 %
    # The other reading of the conf (R instead of Rᵀ) must fail, or this test would not check the convention.
    R_wrong = pair.T_gt[:3, :3].T
    wrong = make_transform(R_wrong, pair.T_gt[:3, 3])
    assert (tree.query(transform_points(wrong, pair.source.points))[0] < 0.001).mean() < 0.05
