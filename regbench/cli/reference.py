"""The docs site's generated reference pages: every command's ``--help`` and every plug-in's ``info``.

The MkDocs hook (docs/hooks/reference.py) calls :func:`reference_pages` at build time, so the command
reference is the Typer app's own help, rendered as a terminal of :data:`WIDTH` columns shows it, and cannot
drift from the code. Each page is Markdown: a heading per command (or registrar / dataset) and its text in
a code block, exactly as ``regbench … --help`` / ``regbench info NAME`` prints it, trailing blanks trimmed.
"""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Iterator

#: Columns of the rendered help: what a wide terminal shows, and what fits a docs page's code block.
WIDTH = 100


@contextlib.contextmanager
def _plain_terminal(width: int) -> Iterator[None]:
    """A terminal of ``width`` columns without colour, for rich (which reads these at each render)."""
    saved = {key: os.environ.get(key) for key in ("COLUMNS", "NO_COLOR", "TERM")}
    os.environ.update({"COLUMNS": str(width), "NO_COLOR": "1", "TERM": "dumb"})
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def render(argv: list[str], width: int = WIDTH) -> str:
    """What ``regbench ARGV`` prints to stdout (run in this process), trailing blanks trimmed."""
    from regbench.cli.main import main

    out = io.StringIO()
    with _plain_terminal(width), contextlib.redirect_stdout(out):
        try:
            code = main(list(argv))
        except SystemExit as exc:  # --help exits through click
            code = exc.code
    if code not in (0, None):
        raise RuntimeError(f"regbench {' '.join(argv)} exited {code}")
    lines = [line.rstrip() for line in out.getvalue().splitlines()]
    return "\n".join(lines).strip("\n")


def command_names() -> list[str]:
    """``regbench`` commands and group subcommands (``data fetch``), in the app's order."""
    import typer.main

    from regbench.cli.main import app

    root = typer.main.get_command(app)
    context = type(root).context_class
    names: list[str] = []
    for name in root.list_commands(context(root)):
        names.append(name)
        cmd = root.get_command(context(root), name)
        if hasattr(cmd, "list_commands"):  # a group (typer vendors its own click classes)
            names += [f"{name} {sub}" for sub in cmd.list_commands(context(cmd))]
    return names


def _block(title: str, text: str, level: str = "##") -> str:
    return f"{level} {title}\n\n```text\n{text}\n```\n"


def commands_page() -> str:
    """reference/commands.md: ``regbench --help`` and each command's ``--help``."""
    parts = [
        "# Command reference\n",
        f"Generated when the site is built, from the installed `regbench` (each command's `--help` at "
        f"{WIDTH} columns), so it always matches the code.\n",
        _block("regbench", render(["--help"])),
    ]
    parts += [_block(f"regbench {name}", render([*name.split(), "--help"])) for name in command_names()]
    return "\n".join(parts)


def plugins_page() -> str:
    """reference/plugins.md: ``regbench list`` and ``regbench info`` of every registrar and dataset."""
    from regbench.harness.spec.registry import dataset_entries, registrar_entries

    parts = [
        "# Registrars, datasets and metrics\n",
        "Generated when the site is built, from the plug-ins installed with it (`regbench list`, then "
        "`regbench info NAME` for each registrar and dataset); a plug-in you install shows in your own "
        "`regbench list`.\n",
        _block("regbench list", render(["list"])),
        "## Registrars\n",
    ]
    parts += [_block(name, _info(name), "###") for name in sorted(registrar_entries())]
    parts.append("## Datasets\n")
    parts += [_block(name, _info(name), "###") for name in sorted(dataset_entries())]
    return "\n".join(parts)


def _info(name: str) -> str:
    """``regbench info NAME``, or why the environment that built the site could not load it."""
    try:
        return render(["info", name])
    except RuntimeError:
        return f"{name}: not loadable where this site was built (see `regbench list` above for why)"


def reference_pages() -> dict[str, str]:
    """Site path → Markdown of each generated page."""
    return {"reference/commands.md": commands_page(), "reference/plugins.md": plugins_page()}
