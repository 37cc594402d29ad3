"""Paired comparison of registrars (within a run, or the same registrar across runs).

Two sides are compared record by record: a record of one side is paired with the record of the other
that has the same (dataset, pair, cell, preprocess, repeat). On the paired records, per statistic:

- the difference ``side − baseline`` of the statistic (a success rate, or the median or mean of an
  error over records that are ok on both sides) and the relative change ``side / baseline − 1``, each
  with a bootstrap interval that resamples pairs (:mod:`regbench.harness.stats.bootstrap`);
- a test of "no difference": McNemar's exact test on success (a binomial test on the discordant
  pairs), the Wilcoxon signed-rank test on an error (on per-pair mean differences); with one record per
  pair both are the textbook record-level tests, and with repeats or cells a pair still counts once,
  as the independent unit it is;
- the Holm-adjusted p-value over every test of the comparison table.

Records of one side that have no partner on the other are counted and named, never silently dropped.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from regbench.errors import ConfigError, UnknownNameError
from regbench.harness.run.runfolder import run_labels
from regbench.harness.stats import bootstrap as bs
from regbench.harness.stats.summaries import RunData, load_run, success_column, wide_table
from regbench.metrics import METRICS
from regbench.success import SuccessCriterion, parse_success
from regbench.suggest import did_you_mean

#: A record is paired with the record of the other side that agrees on all of these.
PAIR_KEYS = ("dataset", "pair_id", "cell", "preprocess", "repeat")
#: Time columns a statistic can name (``time_s_median``): registration time, seconds.
_TIME_COLUMN = "time_register_s"
_BARE = re.compile(r"^[a-z_][a-z0-9_]*(?:@[0-9.eE+-]+)?$")
_STAT = re.compile(r"^(?P<key>[a-z_][a-z0-9_]*(?:@[0-9.eE+-]+)?)_(?P<kind>median|mean)$")


@dataclass(frozen=True)
class StatSpec:
    """A compared statistic: ``success`` (a rate) or ``<metric>_median`` / ``<metric>_mean``.

    ``column`` is the wide-table column it reads; ``direction`` is ``higher`` or ``lower`` (better).
    """

    name: str
    column: str
    kind: str
    direction: str


def parse_stat(text: str) -> StatSpec:
    """``success``, ``rre_deg_median``, ``hit_rate@0.05_mean``, ``time_s_median``; a bare metric name
    means its median. Unknown names raise UnknownNameError with a "did you mean" hint."""
    name = text.strip()
    if name == "success":
        return StatSpec("success", "success", "rate", "higher")
    if _BARE.match(name) and name.split("@", 1)[0] in METRICS:
        name = f"{name}_median"
    m = _STAT.match(name)
    metric = m["key"].split("@", 1)[0] if m else ""
    if m and m["key"] == "time_s":
        return StatSpec(name, _TIME_COLUMN, m["kind"], "lower")
    if not m or metric not in METRICS:
        known = ["success", *(f"{k}_median" for k in METRICS), "time_s_median"]
        raise UnknownNameError(
            f"unknown statistic {text.strip()!r}",
            hint=f"{did_you_mean(text.strip(), known)}; one of success, METRIC_median, METRIC_mean",
        )
    return StatSpec(name, m["key"], m["kind"], METRICS[metric].direction)


def default_stats(criterion: SuccessCriterion) -> list[StatSpec]:
    """Success, then the median of each metric the success criterion reads."""
    keys = dict.fromkeys(rule.key for rule in criterion.rules)
    return [parse_stat("success"), *(parse_stat(f"{key}_median") for key in keys)]


@dataclass(frozen=True)
class Side:
    """The records of one registrar label in one run (one row per record, success as 1.0 / 0.0 / NaN)."""

    run: str
    label: str
    records: pd.DataFrame

    def name(self, several_runs: bool) -> str:
        return f"{self.run}:{self.label}" if several_runs else self.label


@dataclass(frozen=True)
class Unpaired:
    """Records of one comparison without a partner on the other side, named ``pair_id[cell]#repeat``."""

    side: str
    baseline: str
    only_side: list[str]
    only_baseline: list[str]

    def describe(self, limit: int = 5) -> str:
        """One line: the counts and the first ``limit`` names of each."""
        parts = []
        for who, names in ((self.side, self.only_side), (self.baseline, self.only_baseline)):
            if names:
                shown = ", ".join(names[:limit]) + (", …" if len(names) > limit else "")
                parts.append(f"{len(names)} only in {who} ({shown})")
        return f"{self.side} vs {self.baseline}: " + "; ".join(parts)


@dataclass
class Comparison:
    """The comparison table (one row per compared side × statistic) and what it could not pair."""

    table: pd.DataFrame
    unpaired: list[Unpaired]
    notes: list[str] = field(default_factory=list)
    level: float = 0.95
    success: str = ""


def run_sides(
    runs: Sequence[RunData], criterion: SuccessCriterion, names: Sequence[str] | None = None
) -> list[Side]:
    """Every (run, registrar label) of the runs, in order, with its success column derived; each run
    named by ``names`` (default :func:`run_names`)."""
    sides = []
    for data, name in zip(runs, names or run_names(runs), strict=True):
        wide = wide_table(data.records, data.metrics)
        if wide.empty:
            continue
        missing = [r.key for r in criterion.rules if r.key not in wide.columns]
        if missing:
            raise ConfigError(
                f"{data.run_dir}: success {criterion.describe()} needs {', '.join(missing)}, "
                "which its records do not hold",
                hint="pass --success with rules on metrics the run recorded",
            )
        wide["success"] = success_column(wide, criterion).astype(float)
        wide["preprocess"] = wide["preprocess"].fillna("")
        wide["cell"] = wide["cell"].fillna("")
        keep = [*PAIR_KEYS, "registrar_label", "status", "seed", "success", _TIME_COLUMN]
        keep += [c for c in wide.columns if c.split("@", 1)[0] in METRICS]
        wide = wide[[c for c in dict.fromkeys(keep) if c in wide.columns]]
        for label, part in wide.groupby("registrar_label", sort=False):
            sides.append(Side(name, str(label), part.reset_index(drop=True)))
    return sides


def run_names(runs: Sequence[RunData]) -> list[str]:
    """How the runs are named in tables: each resolved folder's name (``results/latest`` is the run it
    links to), with parent folders where two are named alike (``a/RUN``, ``b/RUN``;
    :func:`regbench.harness.run.runfolder.run_labels`). ConfigError for a folder given twice."""
    dirs = [Path(r.run_dir) for r in runs]
    # Not distinct_runs, which shows a repeated folder once: comparing a run with itself is a mistake.
    if len({d.resolve() for d in dirs}) < len(dirs):
        given = ", ".join(map(str, dirs))
        raise ConfigError(f"a run is given twice ({given})", hint="pass each run once")
    return run_labels(dirs)


def choose_pairs(
    sides: list[Side], runs: Sequence[RunData], baseline: str | None, names: Sequence[str] | None = None
) -> list[tuple[Side, Side]]:
    """(side, baseline side) comparisons for a ``baseline`` that names a registrar label (every other
    label of the same run against it) or a run — its name in ``names`` (default :func:`run_names`) or
    its folder as given — (each label of the other runs against the same label of that run; the default
    with several runs is the first run)."""
    names = list(names or run_names(runs))
    given = {str(r.run_dir): n for r, n in zip(runs, names, strict=True)}
    labels = sorted({s.label for s in sides})
    if baseline is None:
        if len(runs) == 1:
            raise ConfigError(
                "compare within one run needs --baseline LABEL",
                hint=f"registrars in the run: {', '.join(labels)}",
            )
        baseline = names[0]
    base_run = given.get(str(Path(baseline)), baseline if baseline in names else None)
    if base_run is not None and baseline in labels:
        raise ConfigError(
            f"--baseline {baseline!r} names both a run and a registrar",
            hint="rename the run folder or pass the other as a path",
        )
    if base_run is not None and len(runs) > 1:
        base = {s.label: s for s in sides if s.run == base_run}
        return [(s, base[s.label]) for s in sides if s.run != base_run and s.label in base]
    if baseline not in labels:
        raise UnknownNameError(
            f"--baseline {baseline!r} is neither a registrar of the runs nor a run",
            hint=f"{did_you_mean(baseline, [*labels, *names])}; registrars: {', '.join(labels)}",
        )
    pairs = []
    for run in dict.fromkeys(s.run for s in sides):
        in_run = {s.label: s for s in sides if s.run == run}
        if baseline in in_run:
            pairs += [(s, in_run[baseline]) for label, s in in_run.items() if label != baseline]
    return pairs


def _record_name(row: pd.Series) -> str:
    cell = f"[{row['cell']}]" if row["cell"] else ""
    pre = f"<{row['preprocess']}>" if row["preprocess"] else ""
    return f"{row['pair_id']}{cell}{pre}#{row['repeat']}"


def pair_records(side: Side, base: Side) -> tuple[pd.DataFrame, list[str], list[str]]:
    """The records of ``side`` joined to their partners in ``base`` (``_base`` suffix), and the names
    of the records of each side that have none."""
    keys = list(PAIR_KEYS)
    merged = side.records.merge(base.records, on=keys, how="outer", suffixes=("", "_base"), indicator=True)
    only_a = [_record_name(r) for _, r in merged[merged["_merge"] == "left_only"].iterrows()]
    only_b = [_record_name(r) for _, r in merged[merged["_merge"] == "right_only"].iterrows()]
    both = merged[merged["_merge"] == "both"].drop(columns="_merge").reset_index(drop=True)
    return both, only_a, only_b


def holm(pvalues: np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values (NaN entries are not part of the family and stay NaN)."""
    p = np.asarray(pvalues, dtype=float)
    out = np.full(len(p), np.nan)
    idx = np.flatnonzero(~np.isnan(p))
    order = idx[np.argsort(p[idx], kind="stable")]
    m = len(order)
    out[order] = np.maximum.accumulate(np.minimum(1.0, (m - np.arange(m)) * p[order]))
    return out


def mcnemar(a: np.ndarray, b: np.ndarray, codes: np.ndarray, k: int) -> float:
    """Two-sided exact McNemar p-value for paired 0/1 outcomes (N,) of records in clusters ``codes``.

    The discordant units are pairs, not records: a pair counts for ``a`` when ``a`` succeeds on more of
    its records than ``b``, and the reverse; a binomial test of those counts against 1/2 (the exact
    sign test). With one record per pair this is McNemar's exact test on the records; with repeats it
    does not treat a pair's repeats as independent evidence. 1 when no pair differs.
    """
    per_pair = np.bincount(codes, weights=a - b, minlength=k)
    wins, losses = int(np.sum(per_pair > 0)), int(np.sum(per_pair < 0))
    if wins + losses == 0:
        return 1.0
    from scipy import stats as sps  # here, not at the top: scipy.stats costs every command ~0.9 s

    return float(sps.binomtest(wins, wins + losses, 0.5).pvalue)


def wilcoxon(diff: np.ndarray, codes: np.ndarray, k: int) -> float:
    """Two-sided Wilcoxon signed-rank p-value of paired differences (N,), on the per-pair means when a
    pair holds several records (its records are not independent); 1 when every difference is 0."""
    per_pair = np.bincount(codes, weights=diff, minlength=k) / np.maximum(np.bincount(codes, minlength=k), 1)
    units = per_pair[np.bincount(codes, minlength=k) > 0] if len(codes) else np.empty(0)
    if not np.any(units != 0):
        return 1.0
    from scipy import stats as sps

    with warnings.catch_warnings():  # small samples: scipy says it uses the exact or normal method
        warnings.simplefilter("ignore")
        return float(sps.wilcoxon(units).pvalue)


def _paired_values(both: pd.DataFrame, spec: StatSpec) -> tuple[np.ndarray, np.ndarray]:
    """(side, baseline) values of a statistic on the paired records, NaN where a record does not count
    on either side (success: not counted; an error: a side not ok or without the metric)."""
    if spec.column not in both.columns or f"{spec.column}_base" not in both.columns:
        nan = np.full(len(both), np.nan)
        return nan, nan.copy()
    a = pd.to_numeric(both[spec.column], errors="coerce").to_numpy(dtype=float)
    b = pd.to_numeric(both[f"{spec.column}_base"], errors="coerce").to_numpy(dtype=float)
    valid = ~np.isnan(a) & ~np.isnan(b)
    if spec.kind != "rate":
        valid &= (both["status"] == "ok").to_numpy() & (both["status_base"] == "ok").to_numpy()
    return np.where(valid, a, np.nan), np.where(valid, b, np.nan)


def compare_sides(
    pairs: list[tuple[Side, Side]],
    specs: Sequence[StatSpec],
    *,
    several_runs: bool,
    level: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
    method: bs.Method = "bca",
) -> Comparison:
    """The comparison table of each (side, baseline) pair over ``specs``; see the module doc."""
    rows: list[dict[str, object]] = []
    unpaired: list[Unpaired] = []
    notes: list[str] = []
    for side, base in pairs:
        side_name, base_name = side.name(several_runs), base.name(several_runs)
        both, only_a, only_b = pair_records(side, base)
        if only_a or only_b:
            unpaired.append(Unpaired(side_name, base_name, only_a, only_b))
        if several_runs and "seed_base" in both.columns:
            differ = int((both["seed"] != both["seed_base"]).sum())
            if differ:
                notes.append(
                    f"{side_name} vs {base_name}: {differ} paired records were drawn with other seeds "
                    "(other perturbations); they are paired by pair, cell and repeat only"
                )
        codes, k = bs.cluster_codes((both["dataset"] + "\x1f" + both["pair_id"]).to_numpy())
        statistics = []
        values = []
        for spec in specs:
            a, b = _paired_values(both, spec)
            make = bs.median if spec.kind == "median" else bs.mean
            sa, sb = make(a, codes, k), make(b, codes, k)
            statistics.append(bs.change(sa, sb))  # columns 2i (difference) and 2i + 1 (relative)
            values.append((a, b, sa, sb))
        found = bs.bootstrap_many(
            bs.stack(statistics), k, level=level, n_resamples=n_resamples, seed=seed, method=method
        )
        ones = np.ones((1, k))
        for i, (spec, (a, b, sa, sb)) in enumerate(zip(specs, values, strict=True)):
            counted = ~np.isnan(a)
            if spec.kind == "rate":
                test, p = "mcnemar", mcnemar(a[counted], b[counted], codes[counted], k)
            else:
                test, p = "wilcoxon", wilcoxon((a - b)[counted], codes[counted], k)
            diff, rel = found[2 * i], found[2 * i + 1]
            row: dict[str, object] = {"registrar": side.label, "baseline": base.label}
            if several_runs:
                row = {"run": side.run, **row, "baseline_run": base.run}
            row.update(
                statistic=spec.name,
                direction=spec.direction,
                n_pairs=len(np.unique(codes[counted])),
                n_records=int(counted.sum()),
                value_baseline=float(sb(ones)[0]) if k and counted.any() else np.nan,
                value=float(sa(ones)[0]) if k and counted.any() else np.nan,
                diff=diff.estimate,
                diff_lo=diff.lo,
                diff_hi=diff.hi,
                rel=rel.estimate,
                rel_lo=rel.lo,
                rel_hi=rel.hi,
                interval=diff.method,
                test=test,
                p=p if counted.any() else np.nan,
            )
            rows.append(row)
    table = pd.DataFrame(rows)
    if not table.empty:
        table["p_holm"] = holm(table["p"].to_numpy(dtype=float))
        table["significant"] = table["p_holm"] < 1.0 - level
    return Comparison(table, unpaired, notes, level)


def criterion_of(runs: Sequence[RunData], success: str | None) -> SuccessCriterion:
    """``success`` parsed, else the criterion every run was scored under (they must agree)."""
    if success is not None:
        return parse_success(success)
    unknown = [r.run_dir for r in runs if not r.info]
    if unknown:
        raise ConfigError(
            f"{unknown[0]}: run.json is missing, so its success criterion is unknown",
            hint="pass --success PRESET or rules, e.g. --success synthetic",
        )
    own = {str(r.info.get("success_spec") or "synthetic") for r in runs}
    if len(own) > 1:
        raise ConfigError(
            f"the runs were scored under different success criteria ({', '.join(sorted(own))})",
            hint="pass --success to score them alike",
        )
    return parse_success(own.pop())


def compare_runs(
    run_dirs: Sequence[Path | str],
    *,
    baseline: str | None = None,
    stats: Sequence[str] | None = None,
    success: str | None = None,
    level: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
    method: bs.Method = "bca",
) -> Comparison:
    """Load the runs and compare them (see :func:`choose_pairs` for what ``baseline`` selects).

    ``stats`` names the statistics (:func:`parse_stat`); default: success and the medians of the
    metrics the success criterion reads. Success is re-derived under ``success`` or the runs' own.
    """
    if not 0 < level < 1:
        raise ConfigError(f"--ci {level} is not a confidence level in (0, 1)", hint="e.g. --ci 0.95")
    if method not in bs.METHODS:
        raise ConfigError(f"unknown interval {method!r}", hint=f"one of {', '.join(bs.METHODS)}")
    if n_resamples < 100:
        raise ConfigError(f"--resamples {n_resamples} is too few for an interval", hint="e.g. 2000")
    runs = [load_run(Path(d)) for d in run_dirs]
    names = run_names(runs)
    criterion = criterion_of(runs, success)
    specs = [parse_stat(s) for s in stats] if stats else default_stats(criterion)
    sides = run_sides(runs, criterion, names)
    pairs = choose_pairs(sides, runs, baseline, names)
    alone = [s for s in sides if not any(s in pair for pair in pairs)]
    if not pairs:
        raise ConfigError(
            "nothing to compare: no registrar appears on both sides",
            hint=f"registrars: {', '.join(sorted({s.name(len(runs) > 1) for s in sides}))}",
        )
    result = compare_sides(
        pairs,
        specs,
        several_runs=len(runs) > 1,
        level=level,
        n_resamples=n_resamples,
        seed=seed,
        method=method,
    )
    result.success = criterion.describe()
    several = len(runs) > 1
    result.notes += [f"{s.name(several)} has no counterpart to compare with" for s in alone]
    return result
