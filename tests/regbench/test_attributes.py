"""PointCloud's per-point attribute table: validation, and every operation that keeps points keeps it."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from regbench.errors import InvalidInputError
from regbench.geometry import axis_angle_rotation, make_transform
from regbench.harness.spec.preprocess import voxel_downsample
from regbench.perturb import add_outliers
from regbench.types import Pair, PointCloud


def quat_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def cloud(n: int = 10) -> PointCloud:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return PointCloud(
        rng.normal(size=(n, 3)),
        labels=np.arange(n),
        attributes={"opacity": rng.random(n), "rotation": q, "gs_class": np.arange(n) % 3},
    )


def test_attributes_are_typed_read_only_and_validated() -> None:
    c = cloud()
    assert c.attributes["opacity"].dtype == np.float64 and c.attributes["gs_class"].dtype == np.int64
    assert PointCloud(np.zeros((2, 3))).attributes == {}
    with pytest.raises(ValueError):
        c.attributes["opacity"][0] = 1.0
    with pytest.raises(TypeError):
        c.attributes["new"] = np.zeros(10)  # type: ignore[index]
    with pytest.raises(InvalidInputError, match=r"attributes\['opacity'\]: has 3 rows, but the cloud has 2"):
        PointCloud(np.zeros((2, 3)), attributes={"opacity": np.zeros(3)})
    with pytest.raises(InvalidInputError, match="NaN"):
        PointCloud(np.zeros((2, 3)), attributes={"opacity": np.array([0.0, np.nan])})
    with pytest.raises(InvalidInputError, match=r"expected \(N,\) or \(N, k\)"):
        PointCloud(np.zeros((2, 3)), attributes={"x": np.zeros((2, 2, 2))})


def test_subset_transform_with_points_and_pickle_keep_attributes() -> None:
    c = cloud()
    s = c.subset(np.array([3, 1]))
    assert (
        list(s.attributes["gs_class"]) == [0, 1] and s.attributes["opacity"][0] == c.attributes["opacity"][3]
    )
    R = axis_angle_rotation(np.array([0.0, 0.6, 0.8]), 1.1)
    t = c.transformed(make_transform(R, np.array([1.0, 2.0, 3.0])))
    assert np.array_equal(t.attributes["opacity"], c.attributes["opacity"])
    for q0, q1 in zip(c.attributes["rotation"], t.attributes["rotation"], strict=True):
        assert quat_matrix(q1) == pytest.approx(R @ quat_matrix(q0))  # the Gaussian turns with the cloud
    assert c.with_points(c.points + 1).attributes["gs_class"] is c.attributes["gs_class"]  # shared, no copy
    assert "opacity" not in c.with_attributes(opacity=None).attributes
    back = pickle.loads(pickle.dumps(c))
    assert np.array_equal(back.attributes["rotation"], c.attributes["rotation"])


def test_voxel_and_outliers_carry_attributes() -> None:
    pts = np.array([[0.0, 0, 0], [0.001, 0, 0], [0.001, 0.001, 0], [1.0, 1, 1]])
    c = PointCloud(
        pts, attributes={"opacity": np.array([0.2, 0.4, 0.6, 0.9]), "gs_class": np.array([1, 0, 0, 2])}
    )
    v = voxel_downsample(c, size=0.01)
    order = np.argsort(v.points[:, 0])
    assert v.attributes["opacity"][order] == pytest.approx([0.4, 0.9])
    assert list(v.attributes["gs_class"][order]) == [0, 2]  # the most common class per voxel
    pair = Pair("p", c, c)
    out = add_outliers(pair, 0.5, rng=np.random.default_rng(0)).source
    assert len(out) == 6 and list(out.attributes["gs_class"][4:]) == [-1, -1]  # outliers: no class
    assert out.attributes["opacity"][4:] == pytest.approx([0.5, 0.5])  # the column median
