"""Success criteria, applied at report time to stored metrics (never frozen into records).

A criterion is a conjunction of strict or non-strict threshold rules. Named presets cover the seed
protocols; a custom criterion is written as ``"rre_deg<5,rte_m<0.1"``; a rule on a metric that carries a
parameter names it after ``@``, e.g. ``"hit_rate@0.05>0.6"``.
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from regbench.errors import ConfigError, UnknownNameError
from regbench.metrics import METRICS, metric_key
from regbench.suggest import did_you_mean

_OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le,
    ">=": operator.ge,
    "<": operator.lt,
    ">": operator.gt,
}
_RULE = re.compile(r"^\s*([a-z_][a-z0-9_]*)(?:@([0-9.eE+-]+))?\s*(<=|>=|<|>)\s*([0-9.eE+-]+)\s*$")


@dataclass(frozen=True)
class Rule:
    """``metric op threshold``; ``param`` selects one parameter value (e.g. τ) of the metric."""

    metric: str
    op: str
    threshold: float
    param: float | None = None

    @property
    def key(self) -> str:
        """The metric column this rule reads: ``name`` or ``name@param``."""
        return metric_key(self.metric, self.param)

    def __str__(self) -> str:
        return f"{self.key}{self.op}{self.threshold:g}"


@dataclass(frozen=True)
class SummaryColumn:
    """An extra summary column a criterion asks for, in its table order.

    Either an accuracy column (``rule`` set: the fraction of counted records meeting it, in [0, 1], with
    failed records as misses, like ``success``) or a statistic (``metric`` and ``stat``, ``mean`` or
    ``median``, over ok records) named ``<metric>_<stat>``; with ``successful``, over the ok records that
    are successes under the criterion only (named ``<metric>_success_<stat>``: the 3DMatch papers' RRE and
    RTE of the registered pairs).
    """

    name: str
    rule: Rule | None = None
    metric: str | None = None
    stat: str | None = None
    successful: bool = False


@dataclass(frozen=True)
class SuccessCriterion:
    """All rules must hold for a record to count as a success; ``columns`` adds summary columns."""

    name: str
    rules: tuple[Rule, ...]
    doc: str = ""
    columns: tuple[SummaryColumn, ...] = ()

    def evaluate(self, values: Mapping[str, float]) -> bool | None:
        """Success of one ok record from its metric values; ``None`` when a needed metric is missing."""
        for rule in self.rules:
            value = values.get(rule.key)
            if value is None or (isinstance(value, float) and math.isnan(value)):
                return None
            if not _OPS[rule.op](float(value), rule.threshold):
                return False
        return True

    def describe(self) -> str:
        """``name (rule, rule…)`` for tables and logs."""
        rules = ", ".join(str(r) for r in self.rules)
        same = self.name.replace(" ", "") == rules.replace(" ", "")
        return rules if same else f"{self.name} ({rules})"


def _preset(name: str, spec: str, doc: str) -> SuccessCriterion:
    return SuccessCriterion(name, parse_rules(spec), doc)


def parse_rules(spec: str) -> tuple[Rule, ...]:
    """Parse ``"rre_deg<5,rte_m<0.1"`` into rules; unknown metrics get a "did you mean" hint."""
    rules = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        m = _RULE.match(item)
        if not m:
            raise ConfigError(
                f"success rule {item!r} is not of the form METRIC<VALUE", hint='e.g. "rre_deg<5,rte_m<0.1"'
            )
        metric, param, op, threshold = m.groups()
        if metric not in METRICS:
            raise UnknownNameError(
                f"success rule {item!r}: unknown metric {metric!r}", hint=did_you_mean(metric, METRICS)
            )
        rules.append(Rule(metric, op, float(threshold), None if param is None else float(param)))
    if not rules:
        raise ConfigError("empty success criterion")
    return tuple(rules)


#: UR&R / PointMBF / OG-UPCR accuracy thresholds (seed 000 Tables 1–2): (label, metric, threshold).
#: Translation in metres (5/10/25 cm); chamfer on the ×10³ scale the tables print (10⁻³ m²).
URR_THRESHOLDS: tuple[tuple[str, str, tuple[float, ...], tuple[str, ...]], ...] = (
    ("rot", "rre_deg", (5.0, 10.0, 45.0), ("5", "10", "45")),
    ("trans", "rte_m", (0.05, 0.10, 0.25), ("5", "10", "25")),
    ("chamfer", "chamfer_urr_x1e3", (1.0, 5.0, 10.0), ("1", "5", "10")),
)


def _urr_presets() -> list[SuccessCriterion]:
    """``urr-rot5`` … ``urr-chamfer10``, one threshold each, and ``urr``, whose summary carries all nine
    accuracies plus mean and median of each error in the seed's column order. ``urr``'s own success is
    RRE < 5° and RTE < 5 cm, the strictest pose thresholds of the table (UR&R itself has no joint one)."""
    out: list[SuccessCriterion] = []
    columns: list[SummaryColumn] = []
    for label, metric, thresholds, names in URR_THRESHOLDS:
        unit = {"rot": "°", "trans": " cm", "chamfer": " ×10⁻³ m²"}[label]
        for threshold, suffix in zip(thresholds, names, strict=True):
            rule = Rule(metric, "<", threshold)
            doc = f"UR&R/OG-UPCR accuracy: {metric} < {threshold:g}" + (
                f" ({suffix}{unit})" if label != "rot" else unit
            )
            out.append(SuccessCriterion(f"urr-{label}{suffix}", (rule,), doc))
            columns.append(SummaryColumn(f"acc_{label}{suffix}", rule=rule))
        columns += [
            SummaryColumn(f"{metric}_{stat}", metric=metric, stat=stat) for stat in ("mean", "median")
        ]
    headline = parse_rules("rre_deg<5,rte_m<0.05")
    doc = "UR&R table: success = RRE < 5° and RTE < 5 cm; columns acc_rot5 … acc_chamfer10, mean, median"
    out.append(SuccessCriterion("urr", headline, doc, tuple(columns)))
    return out


PRESETS: dict[str, SuccessCriterion] = {
    p.name: p
    for p in (
        _preset(
            "synthetic", "rre_deg<5,rte_norm<0.02", "the default suite's: RRE < 5° and RTE < 2% of the scale"
        ),
        _preset(
            "surfside", "rre_deg<5,rte_norm<0.01", "Surfside (seed 001): RRE < 5° and normalised RTE < 0.01"
        ),
        _preset("3dmatch", "rre_deg<15,rte_m<0.3", "DGR/PointDSC style recall: RRE < 15° and RTE < 0.3 m"),
        SuccessCriterion(
            "3dmatch-rr",
            parse_rules("rmse_3dmatch_m<0.2"),
            "classic 3DMatch recall: gt.info RMSE < 0.2 m; RRE / RTE of the recalled pairs",
            tuple(
                SummaryColumn(f"{metric}_success_{stat}", metric=metric, stat=stat, successful=True)
                for metric in ("rre_deg", "rte_m")
                for stat in ("mean", "median")
            ),
        ),
        _preset("kitti", "rre_deg<5,rte_m<2", "KITTI odometry pairs: RRE < 5° and RTE < 2 m"),
        *_urr_presets(),
    )
}


def parse_success(spec: str) -> SuccessCriterion:
    """A preset name or a custom rule list → criterion; unknown names get a "did you mean" hint."""
    spec = spec.strip()
    if spec in PRESETS:
        return PRESETS[spec]
    if not any(op in spec for op in _OPS):
        raise UnknownNameError(
            f"unknown success preset {spec!r}",
            hint=f"{did_you_mean(spec, PRESETS)}; or rules like rre_deg<5",
        )
    return SuccessCriterion(spec, parse_rules(spec))
