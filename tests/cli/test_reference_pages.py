"""The docs site's generated reference (regbench/cli/reference.py): every command's help and every plug-in's
``info``, as the CLI prints them. CI also builds the whole site with ``mkdocs build --strict``."""

from __future__ import annotations

import re

from regbench.cli.reference import command_names, commands_page, plugins_page, render
from regbench.harness.spec.registry import dataset_entries, registrar_entries


def test_the_command_reference_is_each_commands_help() -> None:
    page = commands_page()
    names = command_names()
    assert {"run", "sweep", "report", "compare", "study", "train", "data", "data fetch"} <= set(names)
    headings = re.findall(r"^## (.+)$", page, flags=re.M)
    assert headings == ["regbench", *(f"regbench {name}" for name in names)]
    run_help = render(["run", "--help"])
    assert run_help in page and "--dataset-option" in run_help and "Usage: regbench run" in run_help
    assert max(len(line) for line in run_help.splitlines()) <= 100  # rendered at the reference's width
    assert "\x1b[" not in page  # no colour codes in the page


def test_the_plugin_reference_describes_every_registrar_and_dataset() -> None:
    page = plugins_page()
    headings = set(re.findall(r"^### (.+)$", page, flags=re.M))
    assert headings == set(registrar_entries()) | set(dataset_entries())
    assert render(["info", "icp"]) in page
