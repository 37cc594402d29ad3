"""``regbench data``: the catalogue of public benchmarks, checksummed downloads, verification of copies."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

HELP = """Public benchmark data: list the catalogue, fetch (checksummed, resumable), verify, path.

Downloads go to the cache folder (REGBENCH_DATA, else the platform's data folder); a dataset given no root
(e.g. --dataset 3dmatch) reads the fetched copy. Datasets whose licence allows no scripted download print
the steps to obtain them; `fetch NAME --from COPY` then registers your copy after verifying it.

[bold]Examples[/bold]

  regbench data list
  regbench data fetch 3dmatch
  regbench data fetch modelnet40 --from ~/Downloads/modelnet40_ply_hdf5_2048.zip
  regbench data verify 3dmatch
"""

app = typer.Typer(no_args_is_help=True, add_completion=False, rich_markup_mode="rich")


def _size(n: int | None) -> str:
    if n is None:
        return "?"
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000  # type: ignore[assignment]
    return "?"


@app.command("list")
def list_command() -> None:
    """List the catalogue: name, size, licence, what it holds, and whether it is in the cache."""
    from rich.table import Table

    from regbench.cli.console import escape, out
    from regbench.datacache import cache_root, catalogue, fetched_root

    table = Table(
        title=f"data catalogue (cache: {escape(str(cache_root()))})",
        title_justify="left",
        caption="size ?: not published upstream; manual: the licence allows no scripted download",
        caption_justify="left",
    )
    for col in ("name", "size", "licence", "holds", "present"):
        table.add_column(col, overflow="fold")
    for name, entry in catalogue().items():
        present = "yes" if fetched_root(name) is not None else "no" if entry.auto else "manual"
        table.add_row(name, _size(entry.size), escape(entry.licence), escape(entry.title), present)
    out.print(table)


@app.command("fetch")
def fetch_command(
    name: Annotated[str, typer.Argument(help="A catalogue name (regbench data list).")],
    source: Annotated[
        Path | None,
        typer.Option(
            "--from", help="Register a copy you already have (a file or folder), after verifying it."
        ),
    ] = None,
    dest: Annotated[
        Path | None,
        typer.Option("--dest", help="Download into DIR/NAME instead of the cache (the cache records where)."),
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Download NAME into the cache (mirrors in order, checksums checked, a cut download resumed), or
    register your copy with --from."""
    from regbench.cli.console import err, escape, out
    from regbench.harness import api

    if source is not None:
        root, checks = api.register_dataset(name, source)
        _print_checks(checks)
        if checks and all(c.status == "missing" for c in checks):
            err.print(
                f"warning: {escape(str(source))} holds none of the catalogue's files (an unpacked copy?): "
                "registered in place without a checksum check",
                highlight=False,
            )
        out.print(f"registered {name}: {escape(str(root))}", highlight=False)
        return
    entry = api.find_entry(name)
    if not entry.auto:
        err.print(f"{name}: no automatic download ({escape(entry.licence)}).", highlight=False)
        for number, step in enumerate(entry.steps, 1):
            err.print(f"  {number}. {escape(step)}", highlight=False)
        raise typer.Exit(1)
    with _DownloadBar(quiet) as bar:
        root = api.fetch_dataset(name, progress=bar.update, dest=dest)
    out.print(f"fetched {name}: {escape(str(root))}", highlight=False)


@app.command("verify")
def verify_command(
    target: Annotated[
        str, typer.Argument(help="A catalogue name (checks the cached copy) or a file/folder.")
    ],
    name: Annotated[
        str | None, typer.Option("--as", help="The catalogue entry a PATH is a copy of (default: guessed).")
    ] = None,
) -> None:
    """Check a copy file by file against the catalogue's checksums: one table of which files match, differ,
    are missing or have no published checksum. Exits 1 when any file differs or is missing."""
    from regbench.harness import api

    entry, where = api.copy_to_verify(target, name)
    checks = api.verify_dataset(entry, where)
    _print_checks(checks, title=f"{entry.name}: {where}")
    if any(c.bad for c in checks):
        raise typer.Exit(1)


@app.command("path")
def path_command(name: Annotated[str, typer.Argument(help="A catalogue name.")]) -> None:
    """Print the folder a fetched NAME is read from (the root its dataset uses)."""
    from regbench.cli.console import out
    from regbench.harness.api import fetched_path

    out.print(str(fetched_path(name)), highlight=False, soft_wrap=True)


def _print_checks(checks: list[Any], title: str | None = None) -> None:
    from rich.table import Table

    from regbench.cli.console import escape, out

    style = {"ok": "green", "differs": "red", "missing": "red", "unchecked": "yellow"}
    table = Table(title=None if title is None else escape(title), title_justify="left")
    for col in ("file", "status", "size", "expected", "actual"):
        table.add_column(col, overflow="fold")
    for c in checks:
        table.add_row(
            escape(c.name),
            f"[{style[c.status]}]{c.status}[/{style[c.status]}]",
            _size(c.size),
            c.expected or "none published",
            c.actual or "-",
        )
    out.print(table)


class _DownloadBar:
    """A rich bar per file on stderr, plus one ``downloaded NAME (N bytes)`` line when a file is done."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.bar: Any = None
        self.tasks: dict[str, Any] = {}
        self.last: dict[str, tuple[int, int | None]] = {}

    def __enter__(self) -> _DownloadBar:
        if not self.quiet:
            from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TransferSpeedColumn

            from regbench.cli.console import err

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                DownloadColumn(),
                TransferSpeedColumn(),
                console=err,
            )
            self.bar.start()
        return self

    def update(self, name: str, done: int, total: int | None) -> None:
        self.last[name] = (done, total)
        if self.bar is None:
            return
        if name not in self.tasks:
            self.tasks[name] = self.bar.add_task(name, total=total)
        self.bar.update(self.tasks[name], completed=done, total=total)

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.stop()
        if not self.quiet:
            from regbench.cli.console import err

            for name, (done, total) in self.last.items():
                err.print(
                    f"downloaded {name}: {done} of {total if total is not None else '?'} bytes",
                    highlight=False,
                )
