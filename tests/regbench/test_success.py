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


def test_urr_presets_parse_with_the_seed_thresholds() -> None:
    expected = {
        "urr-rot5": ("rre_deg", 5.0),
        "urr-rot10": ("rre_deg", 10.0),
        "urr-rot45": ("rre_deg", 45.0),
        "urr-trans5": ("rte_m", 0.05),
        "urr-trans10": ("rte_m", 0.10),
        "urr-trans25": ("rte_m", 0.25),
        "urr-chamfer1": ("chamfer_urr_x1e3", 1.0),
        "urr-chamfer5": ("chamfer_urr_x1e3", 5.0),
        "urr-chamfer10": ("chamfer_urr_x1e3", 10.0),
    }
    for name, (metric, threshold) in expected.items():
        (rule,) = parse_success(name).rules
        assert (rule.metric, rule.op, rule.threshold) == (metric, "<", pytest.approx(threshold)), name
    urr = parse_success("urr")
    assert [str(r) for r in urr.rules] == ["rre_deg<5", "rte_m<0.05"]
    assert [c.name for c in urr.columns] == [
        *("acc_rot5", "acc_rot10", "acc_rot45", "rre_deg_mean", "rre_deg_median"),
        *("acc_trans5", "acc_trans10", "acc_trans25", "rte_m_mean", "rte_m_median"),
        *(
            "acc_chamfer1",
            "acc_chamfer5",
            "acc_chamfer10",
            "chamfer_urr_x1e3_mean",
            "chamfer_urr_x1e3_median",
        ),
    ]
    assert parse_success("urr-chamfer1").evaluate({"chamfer_urr_x1e3": 0.99}) is True
    assert parse_success("urr-chamfer1").evaluate({"chamfer_urr_x1e3": 1.0}) is False


def test_unknown_urr_preset_gets_did_you_mean() -> None:
    with pytest.raises(UnknownNameError, match="urr-rot7") as exc:
        parse_success("urr-rot7")
    assert "urr-rot5" in exc.value.hint
