"""Success presets and custom rules."""

from __future__ import annotations

import math

import pytest

from regbench.errors import ConfigError, UnknownNameError
from regbench.success import PRESETS, parse_success


def test_presets_have_the_documented_thresholds() -> None:
    assert [str(r) for r in PRESETS["surfside"].rules] == ["rre_deg<5", "rte_norm<0.01"]
    assert [str(r) for r in PRESETS["3dmatch"].rules] == ["rre_deg<15", "rte_m<0.3"]
    assert [str(r) for r in PRESETS["3dmatch-rr"].rules] == ["rmse_3dmatch_m<0.2"]
    assert [str(r) for r in PRESETS["kitti"].rules] == ["rre_deg<5", "rte_m<2"]
    assert [str(r) for r in PRESETS["synthetic"].rules] == ["rre_deg<5", "rte_norm<0.02"]


def test_strict_inequalities_at_the_threshold() -> None:
    c = parse_success("surfside")
    assert c.evaluate({"rre_deg": 4.999, "rte_norm": 0.0099}) is True
    assert c.evaluate({"rre_deg": 5.0, "rte_norm": 0.0}) is False
    assert c.evaluate({"rre_deg": 1.0, "rte_norm": 0.01}) is False


def test_custom_rules_with_parameters() -> None:
    c = parse_success("rre_deg<5, rte_m<=0.1, hit_rate@0.05>0.6")
    assert c.evaluate({"rre_deg": 1, "rte_m": 0.1, "hit_rate@0.05": 0.7}) is True
    assert c.evaluate({"rre_deg": 1, "rte_m": 0.1, "hit_rate@0.05": 0.6}) is False


def test_missing_metric_is_not_evaluable() -> None:
    c = parse_success("3dmatch")
    assert c.evaluate({"rre_deg": 1.0}) is None
    assert c.evaluate({"rre_deg": 1.0, "rte_m": math.nan}) is None


def test_unknown_names_get_a_hint() -> None:
    with pytest.raises(UnknownNameError) as exc:
        parse_success("surfsid")
    assert "surfside" in exc.value.hint
    with pytest.raises(UnknownNameError) as exc:
        parse_success("rre_dg<5")
    assert "rre_deg" in exc.value.hint
    with pytest.raises(ConfigError):
        parse_success("rre_deg<<5")
