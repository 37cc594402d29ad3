"""``regbench`` command line: parse, call one library function, print.

One error boundary (:func:`main`): a user error (a known :class:`RegbenchError`, or a usage error of the
command line itself: an unknown flag or command, a value of the wrong type, a missing argument) prints one
``error:`` line with a hint and exits 1; an unexpected one writes its traceback to the run's ``run.log``
(or ``regbench-crash.log``) and exits 2; Ctrl-C says how to resume and exits 130. Data goes to stdout,
progress and chatter to stderr.
"""

from __future__ import annotations

import logging
import sys
import traceback
from pathlib import Path
from typing import Annotated

import typer
import typer.core

from regbench import __version__
from regbench.cli.console import err, escape, out
from regbench.cli.helptext import HelpCommand, HelpGroup
from regbench.errors import RegbenchError

app = typer.Typer(
    name="regbench",
    help="Benchmark rigid point-cloud registration methods on your data.\n\n"
    "Run the built-in default suite:  regbench run\n\n"
    "Compare ICP variants on your own pairs:\n\n"
    "  regbench run --methods icp,icp-plane --dataset files:pairs.csv",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
    cls=HelpGroup,
)

#: Recent typer releases bundle their own copy of click, so ``click.ClickException`` is not what they raise;
#: the base class of its public ``BadParameter`` is, whichever click typer uses.
_USAGE_ERROR: type[Exception] = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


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
    from regbench.cli import (
        compare_cmd,
        data_cmd,
        inspect_cmds,
        report_cmd,
        run_cmd,
        show_cmd,
        study_cmd,
        sweep_cmd,
        train_cmd,
    )

    app.command("run", help=run_cmd.HELP)(run_cmd.run_command)
    app.command("report", help=report_cmd.HELP)(report_cmd.report_command)
    app.command("compare", help=compare_cmd.HELP)(compare_cmd.compare_command)
    app.command("sweep", help=sweep_cmd.HELP)(sweep_cmd.sweep_command)
    app.command("study", help=study_cmd.HELP)(study_cmd.study_command)
    app.command("train", help=train_cmd.HELP)(train_cmd.train_command)
    app.command("show", help=show_cmd.HELP)(show_cmd.show_command)
    app.command("list", help=inspect_cmds.LIST_HELP)(inspect_cmds.list_command)
    app.command("info", help=inspect_cmds.INFO_HELP)(inspect_cmds.info_command)
    app.add_typer(data_cmd.app, name="data", help=data_cmd.HELP)


_register_commands()


def _help_that_reads_well() -> None:
    """Every command (those above and any registered later in this module) renders its help through
    :class:`~regbench.cli.helptext.HelpCommand`: paragraphs unwrapped, no flag metavars, option panels."""
    for info in app.registered_commands:
        if info.cls in (None, typer.core.TyperCommand):  # a command that chose its own class keeps it
            info.cls = HelpCommand


_help_that_reads_well()


def _setup_console_logging(quiet: bool) -> None:
    """Warnings (skipped pairs, failed jobs) go to stderr as one line each."""
    logger = logging.getLogger("regbench")
    logger.setLevel(logging.DEBUG)
    for old in [h for h in logger.handlers if getattr(h, "regbench_console", False)]:
        logger.removeHandler(old)  # main() called again in one process (tests, notebooks): one handler
    handler = logging.StreamHandler(sys.stderr)
    handler.regbench_console = True  # type: ignore[attr-defined]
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
    args = sys.argv[1:] if argv is None else argv
    _setup_console_logging(quiet="--quiet" in args or "-q" in args)
    try:
        code = app(args=args, prog_name="regbench", standalone_mode=False)
    except (Exception, KeyboardInterrupt) as exc:
        return _exit_code(exc)
    return int(code or 0)  # click returns the code of a `typer.Exit` (e.g. after --help) in this mode


def _interrupt_in_context(exc: BaseException, kind: type[BaseException]) -> BaseException | None:
    """The first exception of type ``kind`` that ``exc`` was raised while handling, if any."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, kind):
            return exc
        seen.add(id(exc))
        exc = exc.__context__  # type: ignore[assignment]
    return None


def _exit_code(exc: BaseException) -> int:
    """Say what went wrong in one line and return the exit code (see the module doc)."""
    # The run lifecycle's errors live in the harness, which imports pandas; `--help` must not import it,
    # and when it was never imported none of its errors can have been raised.
    session = sys.modules.get("regbench.harness.run.session")
    if session is not None and isinstance(exc, KeyboardInterrupt):
        # A Ctrl-C while an interrupted run was being closed (its workers reaped): the run's own interrupt,
        # with its resume command, is what the user needs to read.
        exc = _interrupt_in_context(exc, session.RunInterrupted) or exc
    if session is not None and isinstance(exc, session.RunInterrupted):
        err.print(f"[yellow]{escape(exc.message)}[/yellow]", highlight=False)
        err.print(f"continue with: [bold]{escape(exc.resume_command)}[/bold]", highlight=False)
        return 130
    if isinstance(exc, RegbenchError):
        _print_error(exc.message, exc.hint)
        return 1
    if session is not None and isinstance(exc, session.UnexpectedError):
        err.print(
            f"[red]unexpected error:[/red] {escape(str(exc))}; the traceback is in {exc.run_dir / 'run.log'}",
            highlight=False,
        )
        return 2
    if isinstance(exc, typer.Exit):
        return int(exc.exit_code or 0)
    if isinstance(exc, typer.Abort):
        err.print("aborted")
        return 130
    if isinstance(exc, KeyboardInterrupt):
        err.print("interrupted")
        return 130
    if isinstance(exc, _USAGE_ERROR):
        return _usage_error(exc)
    crash = Path("regbench-crash.log")  # anything else is a bug
    crash.write_text("".join(traceback.format_exception(exc)))
    err.print(
        f"[red]unexpected error:[/red] {escape(f'{type(exc).__name__}: {exc}')}; the traceback is in {crash}",
        highlight=False,
    )
    return 2


def _print_error(message: str, hint: str | None) -> None:
    """The one ``error:`` line of a user error (newlines folded: one message, one line)."""
    text = " ".join(message.split())
    shown = f" [dim](hint: {escape(' '.join(hint.split()))})[/dim]" if hint else ""
    err.print(f"[red]error:[/red] {escape(text)}{shown}", highlight=False)


def _usage_error(exc: Exception) -> int:
    """A usage error of the command line itself (unknown flag or command, bad value, missing argument)."""
    ctx = getattr(exc, "ctx", None)
    if type(exc).__name__ == "NoArgsIsHelpError":  # bare `regbench`: its help, which is no error
        text = exc.format_message()  # rich help is printed while the error is made, and this is empty
        if text.strip():
            out.print(text, highlight=False, markup=False)
        return 0
    command = getattr(ctx, "command_path", None) or "regbench"
    message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    _print_error(f"{command}: {message}", f"{command} --help")
    return 1


if __name__ == "__main__":
    sys.exit(main())
