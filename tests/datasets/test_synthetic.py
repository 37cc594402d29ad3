"""The synthetic dataset: ids, pair contents, determinism, independence of ``pairs``, hashing, validation."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from regbench.dataset import Dataset, hash_generator
from regbench.datasets.gen.families import make_shape
from regbench.datasets.synthetic import SyntheticDataset
from regbench.errors import ConfigError, PairLoadError


def test_class_attributes() -> None:
    assert issubclass(SyntheticDataset, Dataset)
    assert SyntheticDataset.name == "synthetic"
    assert SyntheticDataset.modality == "synthetic"
    assert SyntheticDataset.version == "1"
    assert SyntheticDataset.samples_points is True
    assert SyntheticDataset.default_success == "synthetic"
    assert SyntheticDataset.default_perturbation == "rotate=0..20,translate=0..0.05,noise=0.002"


def test_defaults_and_ids() -> None:
    ds = SyntheticDataset()
    ids = ds.pair_ids()
    assert len(ids) == len(ds) == 24
    assert ids[:4] == ("0000-primitives", "0001-furniture", "0002-rubble", "0003-primitives")
    assert ids[-1] == "0023-rubble"
    assert len(set(ids)) == 24
    assert ds.options() == {
        "pairs": 24,
        "points": 5000,
        "seed": 0,
        "families": "primitives,furniture,rubble",
        "size": 1.0,
    }
    json.dumps(ds.describe())  # run.json must be able to hold it


@pytest.mark.parametrize("families", ["rubble, furniture", ["rubble", "furniture"], ("rubble", "furniture")])
def test_families_cycle(families: str | list[str]) -> None:
    ds = SyntheticDataset(pairs=5, families=families)
    assert ds.pair_ids() == ("0000-rubble", "0001-furniture", "0002-rubble", "0003-furniture", "0004-rubble")
    assert ds.options()["families"] == "rubble,furniture"


def test_pair_contents() -> None:
    ds = SyntheticDataset(pairs=3, points=2000)
    for i, pid in enumerate(ds.pair_ids()):
        pair = ds.load(pid)
        family = pid.split("-", 1)[1]
        assert pair.pair_id == pid
        assert pair.meta == {"family": family, "shape_index": i}
        np.testing.assert_array_equal(pair.T_gt, np.eye(4))
        np.testing.assert_array_equal(pair.T_init, np.eye(4))
        assert pair.scale == pytest.approx(pair.target.bbox_extent())
        for cloud in (pair.source, pair.target):
            assert cloud.points.shape == cloud.normals.shape == (2000, 3)
            np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-9)
        assert 1 / 1.5 < pair.target.bbox_extent() < 1.5


def test_source_and_target_are_independent_samplings_of_one_surface() -> None:
    ds = SyntheticDataset(pairs=3, points=5000)
    for pid in ds.pair_ids():
        pair = ds.load(pid)
        src, tgt = pair.source.points, pair.target.points
        # Same surface: each source point is about one sampling spacing from the target, no more.
        shape = ds.shape(pair.meta["shape_index"])  # type: ignore[arg-type]
        spacing = np.sqrt(shape.area() / len(tgt))
        d = cKDTree(tgt).query(src)[0]
        assert d.mean() < spacing
        assert float(d.min()) > 0.0  # no point is shared: two samplings, not one cloud copied


def test_points_lie_on_the_seeded_shape() -> None:
    # The shape of pair i comes from SeedSequence(seed, spawn_key=(i,)), per the dataset's contract.
    ds = SyntheticDataset(pairs=6, points=3000, seed=5, size=2.0)
    for i, pid in enumerate(ds.pair_ids()):
        rng = np.random.default_rng(np.random.SeedSequence(5, spawn_key=(i,)))
        shape = make_shape(ds.family(i), rng, size=2.0)
        lo, hi = shape.bounds()
        np.testing.assert_array_equal(np.stack(ds.shape(i).bounds()), np.stack([lo, hi]))
        pts = ds.load(pid).source.points
        assert np.all(pts >= lo - 1e-9) and np.all(pts <= hi + 1e-9)
        assert float(np.ptp(pts, axis=0).max()) > 2.0 / 1.5


def arrays(pair: object) -> list[np.ndarray]:
    return [pair.source.points, pair.source.normals, pair.target.points, pair.target.normals]  # type: ignore[attr-defined]


def test_deterministic_for_a_seed() -> None:
    a, b = SyntheticDataset(pairs=3, seed=7), SyntheticDataset(pairs=3, seed=7)
    for pid in a.pair_ids():
        for x, y in zip(arrays(a.load(pid)), arrays(b.load(pid)), strict=True):
            np.testing.assert_array_equal(x, y)
        # Loading again (any order) gives the same arrays: nothing is consumed from a shared stream.
        np.testing.assert_array_equal(a.load(pid).source.points, b.load(pid).source.points)


def test_different_seeds_differ() -> None:
    a, b = SyntheticDataset(pairs=3, seed=0), SyntheticDataset(pairs=3, seed=1)
    for pid in a.pair_ids():
        assert not np.allclose(a.load(pid).source.points, b.load(pid).source.points)
    assert a.input_hash() != b.input_hash()


def test_pair_does_not_depend_on_pairs() -> None:
    small, large = SyntheticDataset(pairs=3, points=1000), SyntheticDataset(pairs=40, points=1000)
    assert large.pair_ids()[:3] == small.pair_ids()
    for pid in small.pair_ids():
        for x, y in zip(arrays(small.load(pid)), arrays(large.load(pid)), strict=True):
            np.testing.assert_array_equal(x, y)
    assert small.input_hash() == large.input_hash()


def test_shape_does_not_depend_on_points() -> None:
    a, b = SyntheticDataset(pairs=3, points=500), SyntheticDataset(pairs=3, points=4000)
    for i in range(3):
        np.testing.assert_array_equal(np.stack(a.shape(i).bounds()), np.stack(b.shape(i).bounds()))


def test_input_hash() -> None:
    ds = SyntheticDataset(pairs=2, points=300, seed=3, families="rubble", size=0.5)
    assert ds.input_hash() == hash_generator(
        "synthetic", "1", seed=3, points=300, families=["rubble"], size=0.5
    )
    base = {"points": 300, "seed": 3, "families": "rubble", "size": 0.5}
    hashes = {ds.input_hash()}
    for key, value in [("points", 301), ("seed", 4), ("families", "rubble,furniture"), ("size", 0.6)]:
        hashes.add(SyntheticDataset(**{**base, key: value}).input_hash())  # type: ignore[arg-type]
    assert len(hashes) == 5


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"pairs": 0}, "pairs"),
        ({"pairs": -3}, "pairs"),
        ({"pairs": 2.5}, "pairs"),
        ({"pairs": True}, "pairs"),
        ({"points": 0}, "points"),
        ({"points": "100"}, "points"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.0}, "seed"),
        ({"size": 0.0}, "size"),
        ({"size": -1.0}, "size"),
        ({"size": float("nan")}, "size"),
        ({"size": float("inf")}, "size"),
        ({"size": "1"}, "size"),
        ({"families": "primitives,blobs"}, "'blobs'"),
        ({"families": ["furniture", "Rubble"]}, "'Rubble'"),
        ({"families": ""}, "families"),
        ({"families": " , "}, "families"),
        ({"families": []}, "families"),
        ({"families": [1, 2]}, "families"),
    ],
)
def test_bad_options_raise_config_error(options: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        SyntheticDataset(**options)  # type: ignore[arg-type]


def test_unknown_family_error_names_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="known: primitives, furniture, rubble"):
        SyntheticDataset(families="chairs")


@pytest.mark.parametrize(
    "pair_id", ["0003-primitives", "0000-rubble", "0000", "primitives", "", "0001-Furniture"]
)
def test_unknown_pair_id_raises_pair_load_error(pair_id: str) -> None:
    ds = SyntheticDataset(pairs=3)
    with pytest.raises(PairLoadError, match="unknown pair id") as info:
        ds.load(pair_id)
    assert info.value.field == "pair_id"


def test_default_tau_scales_with_size_and_spacing() -> None:
    assert SyntheticDataset().default_tau() == pytest.approx(0.02)
    assert SyntheticDataset(size=3.0).default_tau() == pytest.approx(0.06)
    assert SyntheticDataset(points=20000).default_tau() == pytest.approx(0.01)  # spacing halves
