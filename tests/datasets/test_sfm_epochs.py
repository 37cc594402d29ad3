"""Tests of the ``sfm-epochs`` generator (regbench.datasets.sfm_epochs)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest
from scipy.spatial import cKDTree

from regbench.datasets.gen.primitives import Box
from regbench.datasets.sfm_epochs import (
    CLASS_FLOATER,
    CLASS_STRUCTURE,
    CLASS_TERRAIN,
    LABEL_FLOATER,
    LABEL_SURFACE,
    SfMEpochsDataset,
)
from regbench.errors import ConfigError, PairLoadError
from regbench.geometry import invert, transform_points

POINTS = 8000  # enough for the statistics, quick to generate


@pytest.fixture(scope="module")
def ds() -> SfMEpochsDataset:
    return SfMEpochsDataset(points=POINTS, seed=3)


def site_frame(ds: SfMEpochsDataset, k: int) -> np.ndarray:
    """Epoch k's reconstructed points (n,3) taken back into the site frame."""
    e = ds.epoch(k)
    return transform_points(invert(e.state.offset), e.cloud.points)


def box_distance(points: np.ndarray, boxes: Sequence[Box]) -> np.ndarray:
    """(N,) distance of each point to the nearest surface of any of ``boxes`` (shapes.Box)."""
    best = np.full(len(points), np.inf)
    for box in boxes:
        q = np.abs(transform_points(invert(box.pose), points)) - np.array(box.half_extents)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        inside = -np.minimum(q.max(axis=1), 0.0)
        best = np.minimum(best, outside + inside)
    return best


def test_class_attributes_and_pair_ids() -> None:
    ds = SfMEpochsDataset()
    assert (ds.name, ds.modality, ds.version) == ("sfm-epochs", "sfm", "1")
    assert ds.samples_points and ds.default_success == "surfside" and ds.default_perturbation == ""
    ids = ds.pair_ids()
    assert len(ids) == 20 == len(set(ids))  # 5 epochs: every ordered pair, as Surfside's 20
    assert ids[:5] == ["e1-to-e0", "e2-to-e0", "e3-to-e0", "e4-to-e0", "e0-to-e1"]
    assert len(SfMEpochsDataset(epochs=3).pair_ids()) == 6
    assert SfMEpochsDataset(pairs=4).pair_ids() == ids[:4]


def test_pair_contents(ds: SfMEpochsDataset) -> None:
    pair = ds.load("e2-to-e0")
    assert len(pair.source) == len(pair.target) == POINTS
    assert pair.meta["source_epoch"] == 2 and pair.meta["target_epoch"] == 0
    assert pair.meta["n_floaters"] == round(0.03 * POINTS) == int(np.sum(pair.source.labels == LABEL_FLOATER))
    assert 0.0 < pair.meta["changed_fraction"] < 0.5
    assert pair.T_init is not None and np.array_equal(pair.T_init, np.eye(4))
    cams = pair.extras["source_cameras"]
    assert len(cams) == 9 and {"name", "T_world_cam", "position"} <= set(cams[0])
    e2 = ds.epoch(2)
    for cam, site_position in zip(cams, e2.state.cameras, strict=True):
        assert np.allclose(cam["position"], transform_points(e2.state.offset, site_position[None])[0])
        assert cam["T_world_cam"][:3, 2] @ transform_points(e2.state.offset, np.eye(3))[2] < 0  # looks down
        assert site_position[2] > 0.8 * ds.site_size


def test_gt_maps_source_onto_target_exactly(ds: SfMEpochsDataset) -> None:
    """T_gt = T_i·T_j⁻¹: the noise-free source positions land on the target's frame to 1e-9, and the static
    structure of the GT-posed source lies on the target's structure surfaces within the noise."""
    boxes = ds.site().structures
    for pid in ("e1-to-e0", "e0-to-e3", "e4-to-e2"):
        pair = ds.load(pid)
        src, tgt = ds.epoch(pair.meta["source_epoch"]), ds.epoch(pair.meta["target_epoch"])
        clean_in_source = transform_points(src.state.offset, src.clean)
        mapped = transform_points(pair.T_gt, clean_in_source)
        assert np.abs(mapped - transform_points(tgt.state.offset, src.clean)).max() < 1e-9
        static = src.classes == CLASS_STRUCTURE
        into_site = invert(tgt.state.offset)  # the target's frame → site frame, where the boxes live
        d_gt, d_none, d_inverse = (
            box_distance(transform_points(into_site @ T, pair.source.points[static]), boxes)
            for T in (pair.T_gt, np.eye(4), invert(pair.T_gt))
        )
        assert np.median(d_gt) < 0.25 * ds.noise  # most noise runs along the walls (rays are steep)
        assert d_none.mean() > 4 * d_gt.mean() and d_inverse.mean() > 4 * d_gt.mean()


def test_static_structure_agrees_between_epochs(ds: SfMEpochsDataset) -> None:
    pair = ds.load("e3-to-e1")
    s = pair.source.points[ds.epoch(3).classes == CLASS_STRUCTURE]
    t = cKDTree(pair.target.points[ds.epoch(1).classes == CLASS_STRUCTURE])
    posed = np.median(t.query(transform_points(pair.T_gt, s))[0])
    assert posed < np.median(t.query(s)[0])


def test_noise_is_anisotropic_along_view_rays(ds: SfMEpochsDataset) -> None:
    e = ds.epoch(1)
    surface = e.cloud.labels != LABEL_FLOATER
    d = (site_frame(ds, 1) - e.clean)[surface]
    rays = e.rays[surface]
    along = np.einsum("ij,ij->i", d, rays)
    across = d - along[:, None] * rays
    sigma_across = np.sqrt(np.mean(np.sum(across**2, axis=1)) / 2)  # per perpendicular axis
    assert np.std(along) > 5 * sigma_across
    assert 0.7 * ds.noise < np.std(along) < 1.5 * ds.noise
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)


def test_floaters_are_in_the_air(ds: SfMEpochsDataset) -> None:
    for floaters in (0.0, 0.1):
        e = SfMEpochsDataset(points=2000, floaters=floaters).epoch(0)
        assert np.sum(e.cloud.labels == LABEL_FLOATER) == round(floaters * 2000)
    e = ds.epoch(0)
    points = site_frame(ds, 0)
    fl = e.cloud.labels == LABEL_FLOATER
    assert np.sum(fl) == round(0.03 * POINTS)
    gap = cKDTree(points[~fl]).query(points[fl])[0]
    assert np.mean(gap > 0.5) > 0.85  # away from every surface point, up towards the cameras
    assert np.all(e.element[fl] == -1) and np.all(e.classes[fl] == CLASS_FLOATER)
    assert np.all(e.cloud.labels[~fl] == LABEL_SURFACE)  # 1 = a true surface point, as preprocess expects


def test_density_is_uneven(ds: SfMEpochsDataset) -> None:
    """The textured rubble pile holds more points per m² than the plain ground around it."""
    site, e = ds.site(), ds.epoch(0)
    xy = e.clean[e.classes == CLASS_TERRAIN, :2]
    cx, cy, a, b, _ = site.pile
    r2 = ((xy[:, 0] - cx) / a) ** 2 + ((xy[:, 1] - cy) / b) ** 2
    pile = np.sum(r2 < 0.5**2) / (np.pi * a * b * 0.25)
    ring = np.sum((r2 > 1.3**2) & (r2 < 1.8**2)) / (np.pi * a * b * (1.8**2 - 1.3**2))
    assert pile > 1.5 * ring


def test_dynamic_edits_between_epochs(ds: SfMEpochsDataset) -> None:
    site = ds.site()
    states = [ds.epoch(k).state for k in range(5)]
    assert [len(s.digs) for s in states] == [0, 1, 2, 3, 4]  # rubble removal accumulates
    assert all(set(b.blocks) >= set(a.blocks) for a, b in zip(states[1:], states[:-1], strict=True))
    x, y = states[4].digs[:, 0], states[4].digs[:, 1]
    lowered = site.height(x, y, states[0].digs) - site.height(x, y, states[4].digs)
    assert np.all(lowered > 0.5)  # metres of rubble gone at each excavation centre
    poses = [s.vehicles for s in states]
    assert any(p != poses[0] for p in poses[1:])  # vehicles moved or gone
    changed = [ds.load(f"e{j}-to-e0").meta["changed_fraction"] for j in range(1, 5)]
    assert changed[-1] > changed[0] > 0


@pytest.mark.parametrize("size", [100.0, 40.0])
def test_site_extent(size: float) -> None:
    ds = SfMEpochsDataset(points=3000, site_size=size)
    pair = ds.load("e1-to-e0")
    clean = ds.epoch(0).clean
    extent = clean[:, :2].max(axis=0) - clean[:, :2].min(axis=0)
    assert np.all(extent > 0.97 * size) and np.all(extent <= size + 1e-9)
    assert 0.95 * size < pair.scale < 1.1 * size
    offset = np.linalg.norm(ds.epoch(0).state.offset[:3, 3])
    assert 0.01 * size <= offset <= 0.03 * size + 1e-9  # "a few metres" at 100 m
    assert ds.default_tau() == pytest.approx(0.01 * size * np.sqrt(20000 / 3000))


def test_determinism_and_pair_independence() -> None:
    a = SfMEpochsDataset(points=2000, seed=5).load("e2-to-e1")
    b = SfMEpochsDataset(points=2000, seed=5, pairs=7, epochs=3).load("e2-to-e1")
    assert np.array_equal(a.source.points, b.source.points) and np.array_equal(
        a.target.points, b.target.points
    )
    assert np.array_equal(a.T_gt, b.T_gt) and a.meta == b.meta
    # Epoch 2 is the same cloud whichever pair it is in.
    c = SfMEpochsDataset(points=2000, seed=5).load("e2-to-e0")
    assert np.array_equal(a.source.points, c.source.points)
    d = SfMEpochsDataset(points=2000, seed=6).load("e2-to-e1")
    assert not np.allclose(a.source.points[:10], d.source.points[:10])
    # The site does not depend on the point count.
    s1, s2 = SfMEpochsDataset(points=500).site(), SfMEpochsDataset(points=4000).site()
    assert all(np.array_equal(p.pose, q.pose) for p, q in zip(s1.structures, s2.structures, strict=True))


def test_input_hash() -> None:
    base = SfMEpochsDataset(points=2000).input_hash()
    assert base == SfMEpochsDataset(points=2000, pairs=3, epochs=7).input_hash()
    assert base != SfMEpochsDataset(points=2000, seed=1).input_hash()
    assert base != SfMEpochsDataset(points=3000).input_hash()


@pytest.mark.parametrize(
    "options",
    [
        {"epochs": 1},
        {"points": 10},
        {"seed": -1},
        {"site_size": 0},
        {"floaters": 0.7},
        {"noise": -1.0},
        {"pairs": 0},
        {"epochs": 2.5},
    ],
)
def test_bad_options(options: dict) -> None:
    with pytest.raises(ConfigError, match="sfm-epochs"):
        SfMEpochsDataset(**options)


def test_unknown_pair_id() -> None:
    ds = SfMEpochsDataset(epochs=3)
    for pid in ("e3-to-e0", "e0-to-e0", "nonsense"):
        with pytest.raises(PairLoadError, match="unknown pair id"):
            ds.load(pid)
