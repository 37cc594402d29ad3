"""The interval flags of ``run``, ``sweep`` and ``report``: ``--ci LEVEL`` and ``--ci-method``."""

from __future__ import annotations

from typing import Annotated

import typer

Ci = Annotated[
    float | None,
    typer.Option(
        "--ci",
        help="Level of the bootstrap intervals over pairs on every rate, median and mean "
        "(CSV: <col>_lo/_hi columns); 0 for none. Default 0.95 (report, --resume: the run's own).",
        show_default=False,
    ),
]
CiMethod = Annotated[
    str | None,
    typer.Option(
        "--ci-method",
        help="Interval method: bca (default) or percentile.",
        show_default=False,
    ),
]


def check_ci(level: float | None, method: str | None) -> None:
    """ConfigError for a level outside [0, 1) or an unknown method, before anything runs."""
    from regbench.harness.stats.intervals import ci_spec

    ci_spec(level, method, seed=0)
