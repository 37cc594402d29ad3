"""The one progress observer of runs, sweeps and studies.

Whatever runs jobs tells a :class:`ProgressObserver` what it does, so a caller shows one kind of bar for
all of them (the CLI: :mod:`regbench.cli.progress`): a study announces each of its runs and sweeps
(:meth:`~ProgressObserver.section`), a run its jobs and a sweep each round's
(:meth:`~ProgressObserver.begin`), the executors every record (:meth:`~ProgressObserver.advance`), and
each section's end (:meth:`~ProgressObserver.end`). The default, :data:`SILENT`, shows nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from regbench.harness.run.plan import Job
    from regbench.types import Record


class ProgressObserver(Protocol):
    """What a run, a sweep or a study tells about its progress, in this order: ``section`` (a study's
    run or sweep only), then per run or sweep round ``begin`` and an ``advance`` per record, then ``end``."""

    def section(self, title: str) -> None:
        """A study starts (or resumes) one of its runs or sweeps, e.g. ``sweep breakdown``."""

    def begin(self, total: int, header: str) -> None:
        """``total`` jobs are about to run: a run's, or one sweep round's; ``header`` says which."""

    def advance(self, job: Job, record: Record) -> None:
        """``job`` was recorded (whatever its status)."""

    def end(self) -> None:
        """The run or sweep ended (however it ended): close what ``begin`` opened."""


class Silent(ProgressObserver):
    """The observer that shows nothing (the protocol's methods, which do nothing)."""


SILENT: ProgressObserver = Silent()


def run_header(todo: int, planned: int, threads: int) -> str:
    """The line a run's bar starts with."""
    return f"{todo} jobs to run ({planned} in the run); threads {threads}"


def round_header(round_no: int, jobs: int) -> str:
    """The line each sweep round's bar starts with."""
    return f"round {round_no}: {jobs} jobs"
