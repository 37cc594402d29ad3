"""The two consoles of the CLI (data on stdout, chatter on stderr) and markup escaping.

A leaf module: every command module prints through it, and it imports nothing of regbench, so no command
module needs :mod:`regbench.cli.main` (which imports them all).
"""

from __future__ import annotations

from rich.console import Console
from rich.markup import escape as _rich_escape

out = Console()
err = Console(stderr=True, soft_wrap=True)  # one message, one line, however long


def escape(text: str) -> str:
    """``text`` with rich markup (``[red]`` …) escaped, so user text (paths, names) prints verbatim."""
    return _rich_escape(text)
