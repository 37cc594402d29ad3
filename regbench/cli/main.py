"""``regbench`` command line: parse, call one library function, print.

One error boundary (:func:`main`): a known error prints one red line with a hint and exits 1; an
unexpected one writes its traceback to the run's ``run.log`` (or ``regbench-crash.log``) and exits 2;
Ctrl-C says how to resume and exits 130. Data goes to stdout, progress and chatter to stderr.
"""

from __future__ import annotations

import logging
import sys
import traceback
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from regbench import __version__
from regbench.errors import RegbenchError

app = typer.Typer(
    name="regbench",
    help="Benchmark rigid point-cloud registration methods on your data.\n\n"
    "Run the built-in default suite:  regbench run\n\n"
    "Compare ICP variants on your own pairs:  regbench run --methods icp,icp-plane --dataset files:pairs.csv",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)
out = Console()
err = Console(stderr=True, soft_wrap=True)  # one message, one line, however long


def _version(value: bool) -> None:
    if value:
        out.print(f"regbench {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """Benchmark rigid point-cloud registration methods on your data."""


def _register_commands() -> None:
    # Command modules import the harness lazily inside their functions, so `--help` stays fast.
    from regbench.cli import inspect_cmds, report_cmd, run_cmd, study_cmd, sweep_cmd, train_cmd

    app.command("run", help=run_cmd.HELP)(run_cmd.run_command)
    app.command("report", help=report_cmd.HELP)(report_cmd.report_command)
    app.command("sweep", help=sweep_cmd.HELP)(sweep_cmd.sweep_command)
    app.command("study", help=study_cmd.HELP)(study_cmd.study_command)
    app.command("train", help=train_cmd.HELP)(train_cmd.train_command)
    app.command("list", help=inspect_cmds.LIST_HELP)(inspect_cmds.list_command)
    app.command("info", help=inspect_cmds.INFO_HELP)(inspect_cmds.info_command)


_register_commands()


def _setup_console_logging(quiet: bool) -> None:
    """Warnings (skipped pairs, failed jobs) go to stderr as one line each."""
    logger = logging.getLogger("regbench")
    logger.setLevel(logging.DEBUG)
    handler = logging.StreamHandler(sys.stderr)
    handler.setLevel(logging.ERROR if quiet else logging.WARNING)
    handler.setFormatter(logging.Formatter("%(levelname_lower)s: %(message)s"))
    handler.addFilter(_console_filter)
    logger.addHandler(handler)


def _console_filter(record: logging.LogRecord) -> bool:
    """One line per message on the console: tracebacks go to run.log only."""
    if record.exc_info:
        return False
    record.levelname_lower = record.levelname.lower()
    return True


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``regbench`` console script; returns the exit code."""
    from regbench.harness.api import RunInterrupted, UnexpectedError

    args = sys.argv[1:] if argv is None else argv
    _setup_console_logging(quiet="--quiet" in args or "-q" in args)
    try:
        app(args=args, prog_name="regbench", standalone_mode=False)
    except RunInterrupted as exc:
        err.print(f"[yellow]{exc.message}[/yellow]", highlight=False)
        err.print(f"continue with: [bold]{_escape(exc.resume_command)}[/bold]", highlight=False)
        return 130
    except RegbenchError as exc:
        hint = f" [dim](hint: {exc.hint})[/dim]" if exc.hint else ""
        err.print(f"[red]error:[/red] {_escape(exc.message)}{hint}", highlight=False)
        return 1
    except UnexpectedError as exc:
        err.print(
            f"[red]unexpected error:[/red] {_escape(str(exc))}; the traceback is in "
            f"{exc.run_dir / 'run.log'}",
            highlight=False,
        )
        return 2
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        err.print("aborted")
        return 130
    except KeyboardInterrupt:
        err.print("interrupted")
        return 130
    except Exception as exc:  # click's usage errors are handled below; anything else is a bug
        import click

        if isinstance(exc, click.ClickException):
            exc.show(file=sys.stderr)
            return 1
        crash = Path("regbench-crash.log")
        crash.write_text(traceback.format_exc())
        err.print(
            f"[red]unexpected error:[/red] {_escape(f'{type(exc).__name__}: {exc}')}; "
            f"the traceback is in {crash}",
            highlight=False,
        )
        return 2
    return 0


def _escape(text: str) -> str:
    from rich.markup import escape

    return escape(text)


if __name__ == "__main__":
    sys.exit(main())
