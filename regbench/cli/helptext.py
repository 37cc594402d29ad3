"""Help text that wraps at any width: docstrings are written as paragraphs, rendered as paragraphs.

Docstrings and help strings are hard-wrapped in the source (at ~110 columns); rich re-wraps what it is given,
so a source line break inside a paragraph shows as a ragged break mid-sentence in an 80-column terminal.
:func:`unwrap` joins the lines of each paragraph and keeps what is laid out on purpose: blank lines, list
items and ``Args:`` entries (one per line, their hanging continuation lines joined onto them), indented
example lines, and verbatim blocks (after a line ending in ``::``, or a click ``\\b`` paragraph).

:class:`HelpCommand` is the Typer command class of every ``regbench`` command: before rendering its help it
unwraps the command's and its options' help texts, drops the type metavar of flags (``<bool>``) and of
repeatable options (``<list[str]>`` becomes ``<str>``), and puts each option in its panel (:data:`PANELS`).
"""

from __future__ import annotations

import inspect
import re
from typing import Any

import typer.core

#: A line that starts a list item: ``- x``, ``* x``, ``• x``, ``1. x``, ``(a) x``.
_LIST_ITEM = re.compile(r"^(?:[-*•]\s|\d+[.)]\s|\([a-z0-9]+\)\s)")


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


def unwrap(text: str | None) -> str:
    """``text`` (a docstring or help string; dedented first) with each paragraph on one line.

    A line is joined onto the line before it when both belong to one paragraph or one item: a prose line
    (indent 0) continues a prose line; a line indented deeper than the item it follows (a hanging indent)
    continues that item. A line at the indent of an indented item starts a new one (examples, ``Args:``
    entries), as does a list marker. Blank lines, ``::`` blocks and ``\\b`` paragraphs stay as written.
    """
    if not text:
        return ""
    out: list[str] = []
    item_indent: int | None = None  # indent of the line the current paragraph/item started with
    item_is_list = False
    verbatim_above: int | None = None  # inside a `::` block: lines deeper than this stay as written
    keep = False  # inside a `\b` paragraph
    for line in inspect.cleandoc(text).split("\n"):
        if not line.strip():
            out.append("")
            item_indent, keep = None, False
            continue
        indent = _indent(line)
        if verbatim_above is not None and indent > verbatim_above:
            out.append(line)
            continue
        verbatim_above = None
        if line.startswith("\b") and item_indent is None:
            keep = True
        body = line.strip()
        joins = (
            not keep
            and item_indent is not None
            and not _LIST_ITEM.match(body)
            and (indent == item_indent == 0 or (indent > item_indent and (item_indent > 0 or item_is_list)))
        )
        if joins:
            out[-1] = f"{out[-1]} {body}"
        else:
            out.append(line.rstrip())
            item_indent, item_is_list = indent, bool(_LIST_ITEM.match(body))
        if out[-1].endswith("::"):
            verbatim_above, item_indent = _indent(out[-1]), None
    return "\n".join(out)


#: The help panel of each option, by parameter name (the same name means the same thing in every command).
PANELS: dict[str, str] = {
    **dict.fromkeys(
        (
            "dataset",
            "dataset_option",
            "option",
            "pairs",
            "points",
            "perturb",
            "preprocess",
            "normalize",
            "axes",
            "vary",
            "train_pairs",
            "val_pairs",
            "val_perturb",
            "config",
            "max_jobs",
            "bisections",
            "quick",
            "study",
        ),
        "Data",
    ),
    **dict.fromkeys(("methods", "param", "registrar", "name", "a", "b", "weights"), "Methods"),
    **dict.fromkeys(
        (
            "seed",
            "repeats",
            "threads",
            "pin_cores",
            "device",
            "jobs",
            "timeout",
            "max_memory",
            "recycle_workers",
            "in_process",
            "executor",
            "scheduler",
            "resume",
            "epochs",
            "batch_size",
            "lr",
            "weight_decay",
            "max_minutes",
        ),
        "Execution",
    ),
    **dict.fromkeys(
        (
            "success",
            "tau",
            "ci",
            "ci_method",
            "metric",
            "metrics",
            "gate",
            "alpha",
            "margin",
            "paired",
            "test",
            "correction",
            "by",
            "group",
        ),
        "Statistics",
    ),
}
#: Options no panel above names (--out, --label, --format, --quiet, --strict, --help) are about the output.
OUTPUT_PANEL = "Output"
PANEL_ORDER = ("Data", "Methods", "Execution", "Statistics", OUTPUT_PANEL)


class HelpCommand(typer.core.TyperCommand):
    """A Typer command whose help reads well at any width (see the module doc)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.help = unwrap(self.help)  # also what the root's command list shows
        for param in self.params:
            if getattr(param, "help", None):
                param.help = unwrap(param.help)

    def format_help(self, ctx: Any, formatter: Any) -> None:
        panelled = any(isinstance(p, typer.core.TyperOption) and p.name in PANELS for p in self.params)
        for param in self.params:
            _tidy_metavar(param, ctx)
            if panelled and isinstance(param, typer.core.TyperOption) and param.rich_help_panel is None:
                param.rich_help_panel = PANELS.get(param.name or "", OUTPUT_PANEL)
        params = self.params
        if panelled:  # panels show in the order of their first option: data, methods, ..., output
            self.params = sorted(params, key=_panel_rank)
        try:
            super().format_help(ctx, formatter)
        finally:
            self.params = params

    def get_help_option(self, ctx: Any) -> Any:
        option = super().get_help_option(ctx)
        if option is not None:
            option.metavar = ""
            if any(p.name in PANELS for p in self.params):
                option.rich_help_panel = OUTPUT_PANEL
        return option


class HelpGroup(typer.core.TyperGroup):
    """The root ``regbench`` group: its flags (``--version``, the completion ones) show no ``<bool>``."""

    def format_help(self, ctx: Any, formatter: Any) -> None:
        for param in self.params:
            _tidy_metavar(param, ctx)
        super().format_help(ctx, formatter)

    def get_help_option(self, ctx: Any) -> Any:
        option = super().get_help_option(ctx)
        if option is not None:
            option.metavar = ""
        return option


def _panel_rank(param: Any) -> int:
    return PANEL_ORDER.index(getattr(param, "rich_help_panel", None) or OUTPUT_PANEL)


def _tidy_metavar(param: Any, ctx: Any) -> None:
    """No metavar on a flag (it takes no value: no ``<bool>``); a repeatable option shows its element."""
    if not isinstance(param, typer.core.TyperOption):
        return
    if param.is_flag:
        param.metavar = ""
    elif param.multiple and param.metavar is None:
        param.metavar = _element_metavar(param, ctx)


def _element_metavar(param: Any, ctx: Any) -> str | None:
    """``<str>`` for a repeatable ``list[str]`` option (the help says it repeats), not ``<list[str]>``."""
    shown = param.display_type(ctx)
    match = re.fullmatch(r"<?list\[(.+)\]>?", shown or "")
    return f"<{match.group(1)}>" if match else None


def render(text: str | None) -> Any:
    """A rich renderable of :func:`unwrap`'s text in which each indented line (an ``Args:`` entry, an
    example) wraps under its own indent, not back at column 0."""
    from rich.console import Group
    from rich.padding import Padding
    from rich.text import Text

    lines = unwrap(text).split("\n")
    return Group(*(Padding(Text(line.strip()), (0, 0, 0, _indent(line))) for line in lines))
