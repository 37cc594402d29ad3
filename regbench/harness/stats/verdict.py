"""``regbench compare`` as one call: runs compared pair by pair, and with a gate, the gate's verdict.

:func:`compare` checks the options against each other, checks the two sides of a gate
(:func:`regbench.harness.stats.gate.run_problems`) before any statistic, compares
(:func:`regbench.harness.stats.compare.compare_runs`) and evaluates the gate's rules. It returns every line
the command prints (:class:`Verdict`), so the CLI only prints them and exits.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from regbench.errors import ConfigError
from regbench.harness.stats.compare import Comparison, compare_runs
from regbench.harness.stats.gate import GateResult, completeness, evaluate, parse_gate, run_problems


@dataclass
class Verdict:
    """What ``compare`` found.

    ``warnings`` are lines about the runs themselves: each incomplete run of a plain comparison, and each
    gate problem its flag allows. ``refusals`` are the gate problems no flag allows. With any refusal the
    runs were not compared (``comparison`` is None) and the gate fails. ``gate`` holds one result per
    rule and registrar (None without a gate).
    """

    comparison: Comparison | None
    warnings: list[str] = field(default_factory=list)
    refusals: list[str] = field(default_factory=list)
    gate: list[GateResult] | None = None

    @property
    def passed(self) -> bool:
        """False when a gate refused the runs or one of its rules failed; True otherwise."""
        return not self.refusals and all(result.passed for result in self.gate or [])


def compare(
    runs: Sequence[Path],
    *,
    gate: str | None = None,
    baseline: str | None = None,
    stats: Sequence[str] | None = None,
    success: str | None = None,
    level: float = 0.95,
    n_resamples: int = 2000,
    seed: int = 0,
    method: str = "bca",
    allow_incomplete: bool = False,
    allow_mismatch: bool = False,
) -> Verdict:
    """Compare ``runs`` (:func:`~regbench.harness.stats.compare.compare_runs`: ``baseline``, ``stats``,
    ``success``, ``level``, ``n_resamples``, ``seed``, ``method``), or gate NEW = ``runs[1]`` against
    OLD = ``runs[0]`` on the statistics of the ``gate`` rules. ``allow_incomplete`` and
    ``allow_mismatch`` let a gate go on over such runs, and the reasons become warnings."""
    runs = [Path(r) for r in runs]
    rules = parse_gate(gate) if gate is not None else None
    verdict = Verdict(None)
    if rules is not None:
        if len(runs) != 2:
            raise ConfigError(
                f"--gate compares two runs, OLD_RUN NEW_RUN ({len(runs)} given)",
                hint='regbench compare OLD_RUN NEW_RUN --gate "success>-0.02"',
            )
        if baseline is not None or stats:
            raise ConfigError(
                "--gate compares NEW_RUN against OLD_RUN on the statistics its rules name",
                hint="leave out --baseline and --metric",
            )
        stats = list(dict.fromkeys(r.stat.name for r in rules))
        allowed = {"incomplete": allow_incomplete, "mismatch": allow_mismatch}
        for problem in run_problems(runs[0], runs[1]):
            if allowed[problem.kind]:
                verdict.warnings.append(f"{problem.text} (gated anyway: {problem.flag})")
            else:
                verdict.refusals.append(f"{problem.text} ({problem.flag} gates it anyway)")
        if verdict.refusals:
            verdict.gate = []
            return verdict
    elif allow_incomplete or allow_mismatch:
        raise ConfigError("--allow-incomplete and --allow-mismatch are options of --gate")
    else:
        for run in runs:
            if (run / "run.json").is_file():
                verdict.warnings += [problem.text for problem in completeness(run, "the")[1]]
    verdict.comparison = compare_runs(
        runs,
        baseline=baseline,
        stats=stats or None,
        success=success,
        level=level,
        n_resamples=n_resamples,
        seed=seed,
        method=method,  # type: ignore[arg-type]  # checked by compare_runs
    )
    if rules is not None:
        verdict.gate = evaluate(verdict.comparison, rules)
    return verdict
