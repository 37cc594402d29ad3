"""Registrar specs: NAME, NAME@PRESET, chains, TOML variants and --param overrides."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.errors import ConfigError, UnknownNameError
from regbench.harness.spec.chain import Chain
from regbench.harness.spec.specs import apply_param_overrides, parse_value, resolve
from regbench.types import PointCloud


def test_plain_name_has_defaults() -> None:
    spec = resolve("icp")
    assert spec.name == "icp" and spec.kind == "local"
    assert spec.params()["max_iteration"] == 30


def test_chain_refines_from_first_estimate() -> None:
    spec = resolve("identity+icp")
    assert spec.name == "identity+icp" and spec.kind == "baseline"
    reg = spec.build()
    assert isinstance(reg, Chain)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * [1.0, 0.5, 0.2]
    src, tgt = PointCloud(pts), PointCloud(pts + [0.05, 0.0, 0.0])
    result = reg.register(src, tgt, init=np.eye(4), rng=rng)
    np.testing.assert_allclose(result.T[:3, 3], [0.05, 0, 0], atol=1e-6)
    assert set(result.stage_times) == {"0:identity", "1:icp"}
    assert set(spec.params()) == {"0:identity", "1:icp"}


def test_variants_and_overrides() -> None:
    variants = {
        "tight": {"use": "icp", "max_correspondence_distance": 0.05},
        "two": {"use": "tight+icp-plane"},
    }
    specs = {label: resolve(label, variants) for label in ("icp", "tight", "two")}
    apply_param_overrides(
        specs, ["tight.max_iteration=5", "two.icp-plane.max_iteration=7", "icp.relative_rmse=0"]
    )
    assert specs["tight"].params()["max_correspondence_distance"] == 0.05
    assert specs["tight"].params()["max_iteration"] == 5
    assert specs["two"].params()["1:icp-plane"]["max_iteration"] == 7
    assert specs["two"].params()["0:tight"]["max_correspondence_distance"] == 0.05
    assert specs["icp"].params()["relative_rmse"] == 0


def test_errors_name_the_problem() -> None:
    with pytest.raises(UnknownNameError, match="icpp") as exc:
        resolve("icpp")
    assert "icp" in exc.value.hint
    with pytest.raises(UnknownNameError, match="no preset"):
        resolve("icp@fast")
    with pytest.raises(ConfigError, match="empty step"):
        resolve("icp+")
    with pytest.raises(ConfigError, match="needs use"):
        resolve("v", {"v": {"max_iteration": 3}})
    specs = {"icp+icp-plane": resolve("icp+icp-plane")}
    with pytest.raises(ConfigError, match="several steps"):
        apply_param_overrides(specs, ["icp+icp-plane.max_iteration=3"])
    with pytest.raises(ConfigError, match=r"LABEL\.KEY=VALUE"):
        apply_param_overrides(specs, ["icp.max_iteration"])
    with pytest.raises(ConfigError, match="expected a positive integer"):
        resolve("icp", {}).steps[0].params.update(max_iteration=0) or _build(resolve("icp"), max_iteration=0)


def _build(spec, **params):
    spec.steps[0].params.update(params)
    return spec.build()


def test_repeated_steps_keep_their_own_params() -> None:
    specs = {"icp+icp": resolve("icp+icp")}
    with pytest.raises(ConfigError, match="several 'icp' steps"):
        apply_param_overrides(specs, ["icp+icp.icp.max_iteration=3"])
    apply_param_overrides(specs, ["icp+icp.1.max_iteration=3"])
    params = specs["icp+icp"].params()
    assert params["0:icp"]["max_iteration"] == 30 and params["1:icp"]["max_iteration"] == 3
    built = specs["icp+icp"].build().get_params()  # a chain's own params are flat: <step>__<param>
    assert built["icp__max_iteration"] == 30 and built["icp_2__max_iteration"] == 3


def test_parse_value_reads_toml_literals() -> None:
    assert parse_value("0.05") == 0.05
    assert parse_value("30") == 30
    assert parse_value("true") is True
    assert parse_value("none") is None
    assert parse_value("[1, 2]") == [1, 2]
    assert parse_value("point-to-plane") == "point-to-plane"
