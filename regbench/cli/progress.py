"""A rich progress bar with ETA on stderr, shared by the commands that run jobs."""

from __future__ import annotations

from typing import Any


class Progress:
    """A rich progress bar with ETA on stderr (nothing when quiet or when stderr is not a terminal)."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.bar: Any = None
        self.task: Any = None

    def start(self, prepared: Any, todo: int) -> None:
        self.begin(todo, f"{todo} jobs to run ({len(prepared.jobs)} in the run); threads {prepared.threads}")

    def begin(self, total: int, header: str) -> None:
        """Print ``header`` and show a bar for ``total`` jobs (nothing when quiet)."""
        if self.quiet:
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        from regbench.cli.console import err

        self.stop()
        err.print(f"[dim]{header}[/dim]", highlight=False)
        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=err,
            transient=True,
        )
        self.bar.start()
        self.task = self.bar.add_task("registering", total=total)

    def advance(self, job: Any, record: Any) -> None:
        if self.bar is not None:
            self.bar.update(self.task, advance=1, description=f"{job.label} {job.pair_id}")

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None
