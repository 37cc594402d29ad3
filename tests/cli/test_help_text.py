"""Help that reads well at 80 columns: paragraphs wrap cleanly, flags show no metavar, options sit in
panels, shell completion is offered (``regbench --help``, each command's ``--help``, ``regbench info``)."""

from __future__ import annotations

import itertools
import os
import re
import subprocess
from pathlib import Path

import pytest

from regbench.cli.helptext import unwrap

from .conftest import regbench_argv

WIDTH = 80
_SENTENCE_END = tuple(".:;!?)]}")
_BOX = tuple("│┃╭╰┏┡┗└┌├")


def render(*args: str, cwd: Path, width: int = WIDTH) -> str:
    """What a user sees: the console script's stdout at ``width`` columns."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(COLUMNS=str(width), TERM="dumb", NO_COLOR="1")
    res = subprocess.run(regbench_argv(*args), cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return res.stdout


def _cells(lines: list[str]) -> list[tuple[str, str, int]]:
    """(line, next line, room) for each pair of consecutive lines of one text block or one panel cell.

    Outside panels a block is the text between blank lines; inside a panel (``│ … │`` rows) the next line
    continues the cell it is aligned with; ``room`` is the width that cell's text may fill.
    """
    pairs = []
    for a, b in itertools.pairwise(lines):
        if not a.strip() or not b.strip():
            continue
        if a.startswith("│") and b.startswith("│") and a.rstrip().endswith("│"):
            inner_a, inner_b = a.rstrip()[1:-1], b.rstrip()[1:-1]
            if "│" in inner_a or "│" in inner_b:
                continue  # a table of several columns (``info``'s parameters), not a help cell
            x = 1 + len(inner_b) - len(inner_b.lstrip(" "))  # where the continuation's text starts
            if x <= 3 or x >= len(b.rstrip()) - 1:
                continue  # a row of its own (an option's first line), not a continuation
            right = len(a.rstrip()) - 2  # the border and its padding
            pairs.append((a[x:right].rstrip(), b[x:].rstrip().rstrip("│").rstrip(), right - x - 1))
        elif not a.startswith(_BOX) and not b.startswith(_BOX):
            pairs.append((a.rstrip(), b.rstrip(), WIDTH - 1))
    return pairs


def ragged_breaks(text: str) -> list[str]:
    """Lines that end mid-sentence although the next line's first word would have fitted on them.

    That is a source line break that survived rendering (rich breaks a line only where the next word does
    not fit). A next line at the same indent as the line before, deeper than the text around it, is a new
    list item or example line, laid out on purpose; one that starts in upper case or with a symbol starts a
    new sentence, name or value, so only lower-case continuations count.
    """
    found = []
    for a, b, room in _cells(text.splitlines()):
        body_a, body_b = a.strip(), b.strip()
        ind_a, ind_b = len(a) - len(a.lstrip()), len(b) - len(b.lstrip())
        if not body_b[:1].islower() or body_a.endswith(_SENTENCE_END):
            continue
        if ind_a == ind_b and ind_a > 1:  # an item or example line of its own
            continue
        if len(a.rstrip()) + 1 + len(body_b.split()[0]) <= room:
            found.append(f"{a.rstrip()!r} / {b.strip()!r}")
    return found


HELPS = [
    ("run", "--help"),
    ("sweep", "--help"),
    ("study", "--help"),
    ("report", "--help"),
    ("compare", "--help"),
    ("train", "--help"),
    ("info", "og-upcr"),
    ("info", "icp"),
    ("info", "rgbd"),
]


@pytest.mark.parametrize("args", HELPS, ids=[" ".join(a) for a in HELPS])
def test_paragraphs_wrap_without_ragged_breaks(args: tuple[str, ...], tmp_path: Path) -> None:
    text = render(*args, cwd=tmp_path)
    assert ragged_breaks(text) == []


def test_the_ragged_break_check_catches_a_hard_wrapped_paragraph() -> None:
    # The rendering of a source paragraph hard-wrapped at ~110 columns, as `run --help` showed it before.
    shown = (
        " With no arguments it runs the built-in default suite: identity, icp and        \n"
        " icp-plane on 24 synthetic                                                      \n"
        " pairs of 5k points (rotation 0–20° about random axes, translation up to 5% of  \n"
    )
    cell = (
        "│ --seed      <int>  Seed of data generation, perturbations  │\n"
        "│                    and                                     │\n"
        "│                    registrars.                             │\n"
    )
    assert len(ragged_breaks(shown)) == 1 and len(ragged_breaks(cell)) == 1
    wrapped = (
        " With no arguments it runs the built-in default suite: identity, icp and        \n"
        " icp-plane on 24 synthetic pairs of 5k points (rotation 0–20° about random      \n"
    )
    assert ragged_breaks(wrapped) == []


@pytest.mark.parametrize("command", ["run", "sweep", "study", "report", "compare", "train", "show"])
def test_no_bool_or_list_metavars(command: str, tmp_path: Path) -> None:
    text = render(command, "--help", cwd=tmp_path)
    assert "<bool>" not in text and "<list[str]>" not in text
    assert re.search(r"--quiet\s+-q\s+No progress", text) or "--quiet" not in text


PANELS = {
    "run": ["Data", "Methods", "Execution", "Statistics", "Output"],
    "sweep": ["Data", "Methods", "Execution", "Statistics", "Output"],
    "study": ["Data", "Execution", "Statistics", "Output"],
    "report": ["Statistics", "Output"],
    "compare": ["Execution", "Statistics", "Output"],
    "train": ["Data", "Methods", "Execution", "Output"],
}


@pytest.mark.parametrize("command", list(PANELS))
def test_options_sit_in_panels_in_order(command: str, tmp_path: Path) -> None:
    text = render(command, "--help", cwd=tmp_path)
    shown = re.findall(r"^╭─ (\w+) ", text, flags=re.M)
    assert [p for p in shown if p != "Arguments"] == PANELS[command]


def test_run_panels_hold_the_right_options(tmp_path: Path) -> None:
    text = render("run", "--help", cwd=tmp_path)
    panels = dict(re.findall(r"^╭─ (\w+) .*?\n(.*?)^╰", text, flags=re.M | re.S))
    assert "--dataset-option" in panels["Data"] and "--methods" in panels["Methods"]
    assert "--jobs" in panels["Execution"] and "--ci-method" in panels["Statistics"]
    assert "--out" in panels["Output"] and "--help" in panels["Output"]
    assert "[dataset] table" in " ".join(panels["Data"].split())  # markup-like text is shown, not eaten


def test_shell_completion_is_offered(tmp_path: Path) -> None:
    text = render("--help", cwd=tmp_path)
    assert "--install-completion" in text and "--show-completion" in text
    # Typer detects the shell from the process's ancestors (shellingham), which a test runner may lack
    # (nohup, timeout, CI agents); its own test switch makes --show-completion take the shell as a value.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["_TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION"] = "1"
    res = subprocess.run(
        regbench_argv("--show-completion", "bash"), cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    assert "_REGBENCH_COMPLETE" in res.stdout and "complete" in res.stdout
    # The completion itself: `regbench ru<TAB>` offers run.
    env.update(_REGBENCH_COMPLETE="complete_bash", COMP_WORDS="regbench ru", COMP_CWORD="1")
    res = subprocess.run(regbench_argv(), cwd=tmp_path, env=env, capture_output=True, text=True)
    assert "run" in res.stdout.split()


@pytest.mark.parametrize(
    ("source", "shown"),
    [
        ("One paragraph\nwrapped here.\n\nTwo.", "One paragraph wrapped here.\n\nTwo."),
        (
            "Doc\n    string.\n\n    Args:\n        a: first\n            more.\n        b: second.",
            "Doc string.\n\nArgs:\n    a: first more.\n    b: second.",
        ),
        (
            "Run it.\n\nExamples\n\n  regbench run\n  regbench run -m icp",
            "Run it.\n\nExamples\n\n  regbench run\n  regbench run -m icp",
        ),
        ("Items:\n\n- one\n  more\n- two", "Items:\n\n- one more\n- two"),
        ("Layout::\n\n    a = 1\n    b = 2\nAfter\nit.", "Layout::\n\n    a = 1\n    b = 2\nAfter it."),
        ("\bkeep\nthese lines", "\bkeep\nthese lines"),
    ],
)
def test_unwrap(source: str, shown: str) -> None:
    assert unwrap(source) == shown


def _commands() -> dict[str, object]:
    """``regbench …`` prefix → click command, for every command and group subcommand of the app."""
    import typer.main

    from regbench.cli.main import app

    root = typer.main.get_command(app)
    context = type(root).context_class
    out: dict[str, object] = {}
    for name in root.list_commands(context(root)):
        cmd = root.get_command(context(root), name)
        out[name] = cmd
        if hasattr(cmd, "list_commands"):  # a group (typer vendors its own click classes)
            for sub in cmd.list_commands(context(cmd)):
                out[f"{name} {sub}"] = cmd.get_command(context(cmd), sub)
    return out


def _wrong_flags(lines: list[str], commands: dict[str, object]) -> list[str]:
    """Each ``regbench CMD …`` line's flags that CMD lacks, as ``"CMD: FLAG in LINE"``; a line is checked
    against the longest command prefix it starts with (``regbench data fetch …`` against ``fetch``)."""
    import shlex

    wrong = []
    for line in lines:
        words = line.strip().split()
        if words[:1] != ["regbench"]:
            continue
        prefix = next((" ".join(words[1:n]) for n in (3, 2) if " ".join(words[1:n]) in commands), None)
        if prefix is None:
            continue
        target = commands[prefix]
        known = {opt for p in target.params for opt in (*p.opts, *p.secondary_opts)} | {"--help"}
        try:
            tokens = shlex.split(line, comments=True)
        except ValueError:  # an unclosed quote: a line continued below; check what can be split
            tokens = line.split("#", 1)[0].split()
        for token in tokens:
            flag = token.split("=", 1)[0]
            if flag.startswith("-") and flag not in known:
                wrong.append(f"{prefix}: {flag} in {line.strip()!r}")
    return wrong


def test_every_example_in_the_help_uses_only_options_its_command_has() -> None:
    """An example line ``regbench CMD …`` in any help text names no flag that CMD lacks (``study``'s
    showed ``--threads``, which it does not take)."""
    commands = _commands()
    lines = [
        line
        for cmd in commands.values()
        for line in "\n".join(filter(None, (cmd.help, cmd.epilog))).splitlines()
    ]
    assert _wrong_flags(lines, commands) == []


def test_every_command_line_of_the_readme_and_the_docs_uses_real_flags() -> None:
    """The same for every ``regbench …`` line in the README's and the docs' code blocks (a line continued
    with a backslash is joined first), so a renamed flag cannot stay in a copy-paste example."""
    import re

    root = Path(__file__).resolve().parents[2]
    lines = []
    for doc in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        for block in re.findall(r"```(?:bash|sh|console)?\n(.*?)```", doc.read_text(), flags=re.S):
            lines += [line.lstrip("$ ") for line in block.replace("\\\n", " ").splitlines()]
    assert sum(line.startswith("regbench ") for line in lines) > 25  # the blocks are found
    assert _wrong_flags(lines, _commands()) == []
