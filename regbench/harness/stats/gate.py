"""The regression gate: does a new run do significantly worse than a stored one, beyond a margin?

A gate is a comma-separated list of rules ``STAT OP MARGIN``:

- ``STAT``: ``success`` or ``<metric>_median`` / ``<metric>_mean`` (``rre_deg_median``,
  ``hit_rate@0.05_mean``, ``time_s_median``), as :func:`regbench.harness.stats.compare.parse_stat` reads it;
- ``OP``: ``>`` for a statistic where higher is better (success), ``<`` where lower is better (errors);
- ``MARGIN``: the allowed change ``new − old``, signed, in the statistic's own unit (``-0.02`` is two
  points of success rate), or with ``%`` relative to the old value (``+10%``: ``new / old − 1``).

``success>-0.02`` reads "the success rate may drop by up to 0.02"; ``rre_deg_median<+10%`` "the median
rotation error may grow by up to 10%". A rule fails only when the bootstrap interval of the change lies
entirely beyond its margin, i.e. when the data show, at the interval's confidence, that the new run is
worse by more than the margin; an undecidable rule (no paired records) fails too.

Before any rule, both runs are checked (:func:`run_problems`), because a gate is what CI trusts and a
statistic of a broken run says nothing about the method:

- **incomplete**: a run whose status is not ``complete`` (interrupted, failed, crashed, capped, still
  running, or left ``running`` by a killed process) or that recorded fewer jobs than it planned;
- **mismatch**: runs that measure other jobs: another dataset (name, version, options other than its
  ``root`` path, inputs by hash, number of pairs), points, seed, perturbation cells, repeats,
  preprocessing pipelines or normalisation (for sweeps, other sweep settings), or a registrar of the base
  run that the new run does not have. Registrar parameters may differ (that is what a gate measures),
  and the new run may add registrars. Runs scored under different success criteria are refused by
  :func:`regbench.harness.stats.compare.criterion_of` unless ``--success`` scores them alike.

Each problem is one line; ``--allow-incomplete`` / ``--allow-mismatch`` let the gate go on, the lines
printed as warnings.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from regbench.errors import ConfigError, RegbenchError
from regbench.harness.run.runfolder import RUN_JSON, STORE, read_run_json
from regbench.harness.run.store import RecordStore
from regbench.harness.stats.compare import Comparison, StatSpec, parse_stat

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


#: Problem kind → the flag that lets the gate go on despite it.
ALLOW_FLAGS = {"incomplete": "--allow-incomplete", "mismatch": "--allow-mismatch"}


@dataclass(frozen=True)
class RunProblem:
    """Why a side of the gate cannot be trusted as it is: ``kind`` (a key of :data:`ALLOW_FLAGS`) and
    one line saying what and where."""

    kind: str
    text: str

    @property
    def flag(self) -> str:
        return ALLOW_FLAGS[self.kind]


def run_problems(base: Path, new: Path) -> list[RunProblem]:
    """What makes ``base`` vs ``new`` no fair gate: each run's incompleteness, then every difference in
    what they measure (see the module doc), one :class:`RunProblem` per reason."""
    base_info, problems = completeness(Path(base), "base")
    new_info, more = completeness(Path(new), "new")
    problems += more
    if base_info is not None and new_info is not None:
        problems += [RunProblem("mismatch", line) for line in mismatches(base_info, new_info)]
    return problems


def completeness(run_dir: Path, role: str) -> tuple[dict[str, Any] | None, list[RunProblem]]:
    """The run.json of ``run_dir`` (None without one) and why the run is incomplete (empty when it
    is complete); ``role`` (base, new) names it in the lines. The store is opened read-only."""
    from regbench.harness.run.session import lock_holder  # the lock is the session's

    head = f"{role} run {run_dir}"
    if not (run_dir / STORE).is_file():  # as compare's own loading would say
        raise ConfigError(f"{run_dir} is not a run folder (no {STORE})", hint="pass a folder under results/")
    if not (run_dir / RUN_JSON).is_file():
        return None, [
            RunProblem("incomplete", f"{head}: {RUN_JSON} is missing, so whether it is complete is unknown")
        ]
    info = read_run_json(run_dir)
    with RecordStore(run_dir / STORE, readonly=True) as store:
        recorded = len(store)
    status = str(info.get("status", "complete"))
    sweep = "sweep" in info
    planned = None if sweep else info.get("n_jobs")
    counts = (
        f"{recorded} of {planned} planned jobs recorded"
        if planned is not None
        else f"{recorded} jobs recorded"
    )
    if status == "running":
        pid = lock_holder(run_dir)
        status = (
            f"still running (being written by regbench process {pid or '?'})"
            if pid is not None
            else "stopped: run.json says running but no process writes it (killed, or its machine went down)"
        )
    elif status == "capped":
        cap, left = info["sweep"].get("max_jobs"), info.get("left_out_jobs", "?")
        status = f"capped at --max-jobs {cap} ({left} planned jobs left out)"
    elif status == "crashed":
        status = f"crashed (the traceback is in {run_dir / 'run.log'})"
    if status != "complete":
        return info, [RunProblem("incomplete", f"{head} is incomplete: {status}; {counts}")]
    if planned is not None and recorded < int(planned):
        return info, [
            RunProblem("incomplete", f"{head} is incomplete: its status says complete but {counts}")
        ]
    return info, []


#: Dataset options that name where the data are, not what they are (the input hash covers the data).
_PATH_OPTIONS = ("root",)


def _measured(info: dict[str, Any]) -> dict[str, Any]:
    """What decides which jobs a run measures, by the name a mismatch line gives it."""
    spec = info.get("spec") or {}
    dataset = info.get("dataset") or {}
    options = dict(dataset.get("options") or {})
    fields: dict[str, Any] = {
        "dataset": dataset.get("name", spec.get("dataset")),
        "dataset version": dataset.get("version"),
        "pairs": dataset.get("n_pairs", options.get("pairs")),
        "points": options.get("points", spec.get("points")),
        "seed": info.get("seed", spec.get("seed")),
    }
    for key in sorted(options):
        if key not in ("pairs", "points", "seed", *_PATH_OPTIONS):
            fields[f"dataset option {key}"] = options[key]
    if "sweep" in info:  # a sweep's cells follow its records; its settings say what it measures
        sweep = info["sweep"]
        fields |= {f"sweep {k}": sweep.get(k) for k in ("axes", "vary", "point_counts", "bisections")}
    else:
        fields["perturbation cells"] = info.get("cells")
    fields |= {
        "repeats": info.get("repeats", spec.get("repeats")),
        "preprocessing": spec.get("preprocess"),
        "normalize": spec.get("normalize"),
    }
    return fields


def _shown(value: Any) -> str:
    if isinstance(value, list):
        return "[" + "; ".join(map(str, value)) + "]" if value else "none"
    return "none" if value is None else str(value)


def mismatches(base: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """One line per difference between two run.json files in what the runs measure (module doc)."""
    a, b = _measured(base), _measured(new)
    other_dataset = a["dataset"] != b["dataset"]  # then its version and options differ as a matter of course
    lines = [
        f"the runs differ in {name}: {_shown(a.get(name))} (base) vs {_shown(b.get(name))} (new)"
        for name in dict.fromkeys([*a, *b])
        if a.get(name) != b.get(name)
        and not (other_dataset and name.startswith(("dataset version", "dataset option")))
    ]
    dataset_lines = [line for line in lines if " dataset" in line or " pairs:" in line or " points:" in line]
    hashes = ((base.get("dataset") or {}).get("input_hash"), (new.get("dataset") or {}).get("input_hash"))
    if hashes[0] != hashes[1] and not dataset_lines:  # the same settings, other data (files changed)
        lines.append(
            f"the runs differ in the dataset's inputs: input hash {hashes[0]} (base) vs {hashes[1]} (new)"
        )
    new_labels = set(new.get("registrars") or {})
    lines += [
        f"registrar {label} of the base run is not in the new run"
        for label in base.get("registrars") or {}
        if label not in new_labels
    ]
    return lines
