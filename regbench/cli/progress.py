"""A rich progress bar with ETA on stderr, shared by the commands that run jobs."""

from __future__ import annotations

from collections import Counter
from typing import Any

from regbench.cli.console import err, escape

#: The record statuses, in the order the bar and the summary line show them.
STATUSES = ("ok", "failed", "timeout", "skipped")


class Progress:
    """The CLI's :class:`~regbench.harness.run.progress.ProgressObserver`: a rich progress bar on stderr
    per run or sweep round (nothing when quiet; no bar when stderr is not a terminal): jobs done of the
    total, the counts of each status so far, the rate and the ETA, under its header line; a study's runs
    and sweeps each get a bold title first. Records come from every worker through the parent, so one bar
    covers the whole pool. ``begun`` counts the bars begun (a resumed sweep with none ran nothing)."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.bar: Any = None
        self.task: Any = None
        self.counts: Counter[str] = Counter()
        self.begun = 0

    def section(self, title: str) -> None:
        """Print a study's run or sweep title (nothing when quiet)."""
        if not self.quiet:
            err.print(f"[bold]{escape(title)}[/bold]", highlight=False)

    def begin(self, total: int, header: str) -> None:
        """Print ``header`` and show a bar for ``total`` jobs (nothing when quiet)."""
        self.begun += 1
        if self.quiet:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        self.end()
        err.print(f"[dim]{header}[/dim]", highlight=False)
        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[counts]}"),
            TextColumn("{task.fields[rate]}"),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=err,
            transient=True,
        )
        self.bar.start()
        self.task = self.bar.add_task("registering", total=total, counts="", rate="")

    def advance(self, job: Any, record: Any) -> None:
        self.counts[record.status] += 1
        if self.bar is not None:
            task = self.bar.tasks[0]
            rate = task.speed
            self.bar.update(
                self.task,
                advance=1,
                description=f"{job.label} {job.pair_id}",
                counts=status_line(self.counts, markup=True),
                rate="" if not rate else f"{rate:.2f} jobs/s",
            )

    def end(self) -> None:
        """Close the bar of the run or round that ended."""
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


def status_line(counts: Counter[str] | dict[str, int], *, markup: bool = False) -> str:
    """``12 ok, 2 failed, 1 timeout`` (statuses with a count only, in :data:`STATUSES` order)."""
    colours = {"ok": "green", "failed": "red", "timeout": "yellow", "skipped": "dim"}
    parts = []
    for status in STATUSES:
        if counts.get(status):
            text = f"{counts[status]} {status}"
            parts.append(f"[{colours[status]}]{text}[/{colours[status]}]" if markup else text)
    return ", ".join(parts)
