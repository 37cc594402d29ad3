"""Tests of the ModelNet40 dataset (regbench.datasets.modelnet40): layouts, categories, normalisation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from regbench.datasets.modelnet40 import CATEGORIES, HALF1, HALF2, ModelNet40Dataset, category_of
from regbench.errors import ConfigError, DatasetError

from ..conftest import shared


def write_off(path: Path, vertices: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = ["OFF", f"{len(vertices)} 0 0", *(" ".join(f"{v:.9g}" for v in p) for p in vertices)]
    path.write_text("\n".join(lines) + "\n")


def test_the_halves_are_the_reference_split() -> None:
    assert len(CATEGORIES) == 40 and (HALF1[0], HALF1[-1], HALF2[0], HALF2[-1]) == (
        "airplane", "lamp", "laptop", "xbox",
    )  # fmt: skip
    assert category_of("airplane_0004") == "airplane"
    assert category_of("open3d_bathtub_0154") == "bathtub"
    assert category_of("night_stand_0201") == "night_stand"  # not "stand"
    assert category_of("teapot") is None


def test_off_tree_layout_filters_categories_and_split(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    for cat in ("airplane", "laptop", "xbox"):
        for k in range(3):
            write_off(tmp_path / cat / "test" / f"{cat}_{k:04d}.off", rng.normal(size=(50, 3)) * [3, 1, 2])
        write_off(tmp_path / cat / "train" / f"{cat}_9999.off", rng.normal(size=(50, 3)))
    unseen = ModelNet40Dataset(tmp_path, categories="half2", per_category=2, points=64)
    assert unseen.layout == "off-tree"
    assert unseen.pair_ids() == [
        "laptop/laptop_0000",
        "laptop/laptop_0001",
        "xbox/xbox_0000",
        "xbox/xbox_0001",
    ]
    pair = unseen.load("xbox/xbox_0001")
    assert pair.meta == {"category": "xbox", "half": "half2", "shape": "xbox_0001"}
    assert pair.source.points.shape == (64, 3) and np.array_equal(pair.source.points, pair.target.points)
    again = ModelNet40Dataset(tmp_path, categories="half2", per_category=2, points=64).load("xbox/xbox_0001")
    assert np.array_equal(again.source.points, pair.source.points)  # seeded per shape
    assert ModelNet40Dataset(tmp_path, split="train").pair_ids() == [
        f"{c}/{c}_9999" for c in ("airplane", "laptop", "xbox")
    ]
    assert len(ModelNet40Dataset(tmp_path, categories="airplane,xbox")) == 6
    with pytest.raises(ConfigError, match="unknown category 'teapot'"):
        ModelNet40Dataset(tmp_path, categories="teapot")
    with pytest.raises(DatasetError, match=r"no test shape of categories .bed."):
        ModelNet40Dataset(tmp_path, categories="bed")


def test_a_folder_without_any_layout_is_refused_in_one_line(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(DatasetError, match=r"no ply_data_test.*h5, no <category>/test/.*off"):
        ModelNet40Dataset(tmp_path)


def test_the_shared_samples_read_as_a_flat_folder() -> None:
    ds = ModelNet40Dataset(shared("modelnet40-samples"))
    assert ds.layout == "files" and {pid.split("/")[0] for pid in ds.pair_ids()} == {"airplane", "bathtub"}
    points = ds.load(ds.pair_ids()[0]).source.points
    assert points.shape == (1024, 3) and np.ptp(points, axis=0).max() <= 1.0 + 1e-9
