"""The gs-scenes generator and 3DGS PLY files (write, then read with the ordinary reader)."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.datasets.gs_scenes import GSScenesDataset
from regbench.datasets.io.clouds import read_cloud
from regbench.errors import ConfigError
from regbench.gaussians import CEILING, FLOATER, GS_CLASS, OPACITY, PRIMARY, ROTATION, SCALE, SKY


@pytest.fixture(scope="module")
def small() -> GSScenesDataset:
    return GSScenesDataset(points=4000, epochs=2, seed=3)


def test_classes_fractions_attributes_and_labels(small: GSScenesDataset) -> None:
    pair = small.load("e1-to-e0")
    c = pair.source
    cls = c.attributes[GS_CLASS]
    assert len(c) == 4000
    assert np.mean(cls == FLOATER) == pytest.approx(0.10, abs=0.002)
    assert np.mean(cls == SKY) == pytest.approx(0.03, abs=0.002)
    assert np.mean(cls == CEILING) == pytest.approx(0.05, abs=0.002)
    assert np.array_equal(c.labels == 1, cls == PRIMARY)
    a = c.attributes[OPACITY]
    assert a[cls == PRIMARY].mean() == pytest.approx(0.8, abs=0.03)  # Beta(6, 1.5)
    assert a[cls == SKY].mean() == pytest.approx(0.44, abs=0.08)  # Beta(2, 2.5), 120 draws
    assert c.attributes[SCALE].shape == (4000, 3) and c.attributes[ROTATION].shape == (4000, 4)
    assert len(pair.extras["source_cameras"]) == 9 and pair.meta["noise_fraction_source"] == pytest.approx(
        0.18
    )


def test_ground_truth_maps_the_static_sky_and_cameras_frame(small: GSScenesDataset) -> None:
    """F_i F_j⁻¹ is exact: the sfm-epochs site frame maps through both epochs' frames."""
    pair = small.load("e1-to-e0")
    src, tgt = small.epoch(1), small.epoch(0)
    site = np.array([[10.0, -5.0, 3.0], [0.0, 0.0, 0.0]])
    from regbench.geometry import transform_points

    assert transform_points(pair.T_gt, transform_points(src.frame, site)) == pytest.approx(
        transform_points(tgt.frame, site)
    )


def test_deterministic_and_plain_variant() -> None:
    a = GSScenesDataset(points=2000, epochs=2, seed=5).load("e0-to-e1")
    b = GSScenesDataset(points=2000, epochs=2, seed=5).load("e0-to-e1")
    assert np.array_equal(a.source.points, b.source.points)
    plain = GSScenesDataset(points=2000, epochs=2, seed=5, plain=True).load("e0-to-e1").source
    assert set(plain.attributes) == {GS_CLASS} and plain.colors is not None
    with pytest.raises(ConfigError, match="floaters"):
        GSScenesDataset(floaters=0.9)


def test_3dgs_ply_round_trip(small: GSScenesDataset, tmp_path) -> None:
    path = tmp_path / "epoch0.ply"
    small.write_epoch(0, path)
    c, back = small.epoch(0).cloud, read_cloud(path)
    assert back.points == pytest.approx(c.points, abs=1e-4)
    assert back.attributes[OPACITY] == pytest.approx(c.attributes[OPACITY], rel=1e-4, abs=1e-6)
    assert back.attributes[SCALE] == pytest.approx(c.attributes[SCALE], rel=1e-5)
    assert np.abs(np.abs(np.sum(back.attributes[ROTATION] * c.attributes[ROTATION], 1)) - 1).max() < 1e-6
    assert np.array_equal(back.attributes[GS_CLASS], c.attributes[GS_CLASS])
    assert back.attributes["f_rest"].shape == (len(c), 9) and back.colors is not None
    assert read_cloud(path, unit_scale=0.001).attributes[SCALE] == pytest.approx(
        c.attributes[SCALE] * 0.001, rel=1e-5
    )


def test_ceiling_rise_lifts_the_layer_and_is_checked() -> None:
    """The same site with the layer 10 m and 20 m above its tallest structure: the layer's median height
    (in the site frame) differs by 10 m, the rest of the cloud not at all; the default hash is unchanged."""
    from regbench.geometry import invert, transform_points

    heights, others = [], []
    for rise in (10.0, 20.0):
        ep = GSScenesDataset(points=2000, epochs=2, seed=4, ceiling_rise=rise).epoch(0)
        site = transform_points(invert(ep.frame), ep.cloud.points)
        cls = ep.cloud.attributes[GS_CLASS]
        heights.append(np.median(site[cls == CEILING, 2]))
        others.append(site[cls != CEILING])
    assert heights[1] - heights[0] == pytest.approx(10.0, abs=0.3)
    assert np.array_equal(others[0], others[1])
    assert GSScenesDataset(seed=4).input_hash() != GSScenesDataset(seed=4, ceiling_rise=6.0).input_hash()
    with pytest.raises(ConfigError, match="gs-scenes: ceiling_rise"):
        GSScenesDataset(ceiling_rise=-1.0)
