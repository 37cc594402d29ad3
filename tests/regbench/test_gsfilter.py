"""The MLP, the whole gsfilter on gs-scenes, and the ``gsfilter`` preprocessing stage."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.cleaning import GSFilterConfig, cleaning_scores, gsfilter
from regbench.cleaning.classifier import train_classifier
from regbench.datasets.gs_scenes import GSScenesDataset
from regbench.errors import ConfigError, InvalidInputError
from regbench.gaussians import GS_CLASS, is_primary
from regbench.harness.spec.preprocess import Pipeline


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mlp_learns_a_separable_rule_and_is_seeded(seed: int) -> None:
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(3000, 7))
    y = (X[:, 0] + 0.5 * X[:, 5] > 0.2).astype(int)
    kw = {"max_train": 2000, "epochs": 30, "batch": 128, "lr": 3e-3}
    clf = train_classifier(X, y, rng=np.random.default_rng(seed), **kw)
    acc = np.mean((clf.probability(X) >= 0.5) == y)
    assert acc > 0.95
    assert clf.info.n_train + clf.info.n_val == 2000 and clf.info.batch == 128
    again = train_classifier(X, y, rng=np.random.default_rng(seed), **kw)
    assert np.array_equal(again.probability(X[:50]), clf.probability(X[:50]))


@pytest.fixture(scope="module")
def scene():
    pair = GSScenesDataset(points=5000, epochs=2, seed=0, floaters=0.2).load("e1-to-e0")
    cams = np.array([c["position"] for c in pair.extras["source_cameras"]])
    return pair, cams


@pytest.mark.slow
def test_full_filter_halves_the_noise_and_connectivity_helps(scene) -> None:
    pair, cams = scene
    cloud = pair.source
    primary = is_primary(cloud.attributes[GS_CLASS])
    for draw in range(2):
        full = cleaning_scores(
            gsfilter(cloud, rng=np.random.default_rng(draw), camera_centres=cams).keep, primary
        )
        loose = gsfilter(
            cloud, GSFilterConfig(connect=False), rng=np.random.default_rng(draw), camera_centres=cams
        )
        assert full["noise_kept"] < 0.5 * full["noise_raw"]
        assert full["recall"] > 0.7
        assert full["noise_kept"] < cleaning_scores(loose.keep, primary)["noise_kept"]


def test_stage_parses_switches_and_reports_scores(scene) -> None:
    pipe = Pipeline.parse("gsfilter:mlp=0:ground=false")
    assert pipe.canonical() == "gsfilter:ground=0:mlp=0:on=both"
    pair, _ = scene
    ready, times, values = pipe.run(pair, seed=1)
    for side in ("source", "target"):
        assert len(getattr(ready, side)) == round(values[f"gs_kept_{side}"] * len(getattr(pair, side)))
        assert 0 < values[f"gs_iou_{side}"] <= 1 and values[f"gs_features_{side}"] == 7
        assert values[f"gs_time_{side}"] > 0
    assert set(times) == {"0:gsfilter"}
    again = pipe.run(pair, seed=1)[2]
    assert again["gs_iou_source"] == values["gs_iou_source"]  # its own seeded stream
    assert "gs_n_train_source" not in values  # no MLP, nothing trained
    with pytest.raises(ConfigError, match="mlp must be 0 or 1"):
        Pipeline.parse("gsfilter:mlp=2")
    with pytest.raises(ConfigError, match="unknown parameter 'seeds'"):
        Pipeline.parse("gsfilter:seeds=1")
    with pytest.raises(InvalidInputError, match="features=7 needs the cloud's opacity"):
        Pipeline.parse("gsfilter:features=7").run(
            GSScenesDataset(points=2000, epochs=2, plain=True).load("e1-to-e0")
        )
