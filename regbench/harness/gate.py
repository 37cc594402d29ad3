"""The regression gate: does a new run do significantly worse than a stored one, beyond a margin?

A gate is a comma-separated list of rules ``STAT OP MARGIN``:

- ``STAT``: ``success`` or ``<metric>_median`` / ``<metric>_mean`` (``rre_deg_median``,
  ``hit_rate@0.05_mean``, ``time_s_median``), as :func:`regbench.harness.compare.parse_stat` reads it;
- ``OP``: ``>`` for a statistic where higher is better (success), ``<`` where lower is better (errors);
- ``MARGIN``: the allowed change ``new − old``, signed, in the statistic's own unit (``-0.02`` is two
  points of success rate), or with ``%`` relative to the old value (``+10%``: ``new / old − 1``).

``success>-0.02`` reads "the success rate may drop by up to 0.02"; ``rre_deg_median<+10%`` "the median
rotation error may grow by up to 10%". A rule fails only when the bootstrap interval of the change lies
entirely beyond its margin, i.e. when the data show, at the interval's confidence, that the new run is
worse by more than the margin; an undecidable rule (no paired records) fails too.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import pandas as pd

from regbench.errors import ConfigError, RegbenchError
from regbench.harness.compare import Comparison, StatSpec, parse_stat

_RULE = re.compile(
    r"^(?P<stat>[a-z_][a-z0-9_]*(?:@[0-9.eE+-]+)?(?:_[a-z]+)?)\s*(?P<op>[<>])\s*"
    r"(?P<margin>[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)(?P<pct>%?)$"
)
GRAMMAR = 'RULE[,RULE…], RULE = STAT>MARGIN or STAT<MARGIN, e.g. "success>-0.02,rre_deg_median<+10%"'


@dataclass(frozen=True)
class GateRule:
    """One rule: the statistic, ``op`` (``>`` or ``<``), the margin, and whether it is relative (%)."""

    text: str
    stat: StatSpec
    op: str
    margin: float
    relative: bool

    def margin_text(self) -> str:
        return f"{100 * self.margin:+g}%" if self.relative else f"{self.margin:+g}"


def parse_gate(spec: str) -> list[GateRule]:
    """Parse a gate; a malformed rule raises ConfigError naming it."""
    rules = []
    for item in filter(None, (s.strip() for s in spec.split(","))):
        m = _RULE.match(item.replace(" ", ""))
        if not m:
            raise ConfigError(
                f"gate rule {item!r} is not of the form STAT>MARGIN or STAT<MARGIN", hint=GRAMMAR
            )
        try:
            stat = parse_stat(m["stat"])
        except RegbenchError as exc:
            raise ConfigError(f"gate rule {item!r}: {exc.message}", hint=exc.hint) from None
        want = ">" if stat.direction == "higher" else "<"
        if m["op"] != want:
            better = "higher" if stat.direction == "higher" else "lower"
            raise ConfigError(
                f"gate rule {item!r}: {better} {stat.name} is better, so its rule bounds a "
                f"{'drop' if want == '>' else 'rise'} and is written {stat.name}{want}MARGIN",
                hint=GRAMMAR,
            )
        margin = float(m["margin"])
        relative = m["pct"] == "%"
        rules.append(GateRule(item, stat, m["op"], margin / 100 if relative else margin, relative))
    if not rules:
        raise ConfigError("empty gate", hint=GRAMMAR)
    return rules


@dataclass(frozen=True)
class GateResult:
    """One rule on one registrar: whether it passed, and the one line that says why."""

    rule: GateRule
    registrar: str
    passed: bool
    line: str


def evaluate(comparison: Comparison, rules: list[GateRule]) -> list[GateResult]:
    """Each rule on each registrar the comparison holds (new run = side, old run = baseline)."""
    table = comparison.table
    level = f"{100 * comparison.level:g}%"
    results = []
    for rule in rules:
        rows = table[table["statistic"] == rule.stat.name] if not table.empty else table
        for _, row in rows.iterrows():
            results.append(_decide(rule, row, level))
    return results


def _decide(rule: GateRule, row: pd.Series, level: str) -> GateResult:
    col = "rel" if rule.relative else "diff"
    est, lo, hi = (float(row[c]) for c in (col, f"{col}_lo", f"{col}_hi"))
    shown = (lambda v: f"{100 * v:+.1f}%") if rule.relative else (lambda v: f"{v:+.4g}")
    what = "new/old − 1" if rule.relative else "new − old"
    worse = "below" if rule.op == ">" else "above"
    head = f"{rule.text} [{row['registrar']}]: "
    if any(math.isnan(v) for v in (est, lo, hi)):
        why = (
            "the old value is 0, so a relative change is undefined (give the margin without %)"
            if rule.relative and float(row["value_baseline"]) == 0
            else f"{int(row['n_records'])} paired records with a value"
        )
        line = f"FAIL {head}cannot be decided: {why}"
        return GateResult(rule, str(row["registrar"]), False, line)
    failed = hi < rule.margin if rule.op == ">" else lo > rule.margin
    verdict = "significantly" if failed else "not significantly"
    line = (
        f"{'FAIL' if failed else 'PASS'} {head}{what} = {shown(est)} [{shown(lo)}, {shown(hi)}] "
        f"({level} CI, {int(row['n_pairs'])} pairs); {verdict} {worse} {rule.margin_text()}"
    )
    return GateResult(rule, str(row["registrar"]), not failed, line)
