"""``--normalize unit-cube``: registrars see normalised clouds; lengths keep their meaning in metres."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.errors import ConfigError
from regbench.harness import api
from regbench.harness.spec.specs import resolve
from regbench.harness.stats.summaries import load_run
from regbench.metrics import rte_m


def test_length_params_are_divided_by_the_scale() -> None:
    spec = resolve("icp-plane")
    spec.set_param("max_correspondence_distance", 2.0)
    spec.set_param("normal_radius", 0.5)
    scaled = spec.build(length_scale=1 / 100)
    assert scaled.max_correspondence_distance == pytest.approx(0.02)
    assert scaled.normal_radius == pytest.approx(0.005)
    assert scaled.max_iteration == 30  # counts are not lengths
    frr = resolve("frr-icp").build(length_scale=0.5)
    assert frr.voxel_size == pytest.approx(0.025) and frr.icp_distance_factor == 0.4  # factors unchanged
    assert spec.params()["max_correspondence_distance"] == 2.0  # the recorded param stays in metres


def run(tmp_path, **kw):
    return api.run(
        methods=["icp"],
        params=["icp.max_correspondence_distance=3.0"],
        pairs=4,
        points=1500,
        dataset_options={"size": 100.0},
        out_root=tmp_path,
        **kw,
    )


def test_normalised_run_gives_the_same_estimates_in_metres(tmp_path) -> None:
    """ICP is scale-equivariant: with its 3 m threshold divided by s, the normalised run must agree."""
    raw, norm = run(tmp_path / "raw"), run(tmp_path / "norm", normalize="unit-cube")
    a, b = load_run(raw.run_dir).records, load_run(norm.run_dir).records
    for Ta, Tb in zip(a["T_est"], b["T_est"], strict=True):
        np.testing.assert_allclose(Tb, Ta, rtol=1e-6, atol=1e-6)
    # Errors are in metres either way; rte_norm is in units of the normalisation scale s.
    data = load_run(norm.run_dir)
    m = data.metrics.pivot_table(index="job_key", columns="metric", values="value")
    rec = data.records.set_index("job_key")
    for key, row in rec.iterrows():
        s = row["meta"]["normalize_scale"]
        assert row["scale"] == pytest.approx(s) and 50 < s < 110  # the target's largest extent (size 100)
        assert m.loc[key, "rte_m"] == pytest.approx(rte_m(row["T_est"], row["T_gt"]))
        assert m.loc[key, "rte_norm"] == pytest.approx(m.loc[key, "rte_m"] / s)


def test_unknown_normaliser_fails_before_any_job(tmp_path) -> None:
    with pytest.raises(ConfigError, match="unit-cube"):
        run(tmp_path, normalize="unit-box")
    assert not tmp_path.exists() or not any(tmp_path.iterdir())


def test_normalisation_scales_3dgs_scales_with_the_coordinates() -> None:
    """Under --normalize a Gaussian's per-axis scale (metres) is divided by s like its position (in the
    file's log scales: shifted by −log s); opacity, rotation and classes are untouched."""
    from regbench.datasets.gs_scenes import GSScenesDataset
    from regbench.gaussians import GS_CLASS, OPACITY, ROTATION, SCALE
    from regbench.harness.run.execute import _normalized

    pair = GSScenesDataset(points=600, pairs=1).load("e1-to-e0")
    seen, norm = _normalized(pair, "unit-cube")
    assert norm.scale > 50  # the sky sphere included: a few hundred metres
    for raw, moved in ((pair.source, seen.source), (pair.target, seen.target)):
        np.testing.assert_allclose(moved.points, (raw.points - norm.center) / norm.scale)
        np.testing.assert_allclose(moved.attributes[SCALE], raw.attributes[SCALE] / norm.scale)
        np.testing.assert_allclose(
            np.log(moved.attributes[SCALE]), np.log(raw.attributes[SCALE]) - np.log(norm.scale)
        )
        for name in (OPACITY, ROTATION, GS_CLASS):
            np.testing.assert_array_equal(moved.attributes[name], raw.attributes[name])
