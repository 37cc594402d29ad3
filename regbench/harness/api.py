"""The public face of the harness: ``run``, ``resume``, ``report`` and ``run_state``.

Each is callable from Python; the CLI only parses flags, calls one of these and prints. This module holds
no logic and nothing in the harness imports it: each name lives in its room (docs/architecture.md).
"""

from __future__ import annotations

from regbench.harness.campaigns.runs import RunResult, resume, run
from regbench.harness.report.exports import write_records_csv
from regbench.harness.report.rerender import report
from regbench.harness.run.session import RunInterrupted, UnexpectedError
from regbench.harness.run.state import run_state

__all__ = [
    "RunInterrupted",
    "RunResult",
    "UnexpectedError",
    "report",
    "resume",
    "run",
    "run_state",
    "write_records_csv",
]
