"""``regbench list`` and ``regbench info NAME``: what registrars, datasets, metrics and presets exist."""

from __future__ import annotations

import inspect
from typing import Annotated, Any

import typer
from rich.table import Table

LIST_HELP = """List registrars (with their kind, presets and the distribution that declared them), datasets,
metrics and success presets. Plug-ins installed in the same environment show up here."""

INFO_HELP = """Describe one registrar or dataset: its parameters with defaults, presets and documentation.

[bold]Examples[/bold]

  regbench info icp
  regbench info synthetic
"""


def list_command() -> None:
    from regbench.cli.console import escape, out
    from regbench.harness import api

    found = api.catalogue()
    reg = Table(title="registrars", title_justify="left")
    for col in ("name", "kind", "presets", "from"):
        reg.add_column(col)
    for row in found.registrars:
        if row.status == "broken":
            kind, presets = "[red]broken[/red]", escape(row.reason[:60])
        elif row.status == "unavailable":  # an optional peer library is missing: say so, not the presets
            kind, presets = "[yellow]unavailable[/yellow]", escape(row.reason)
        else:
            kind, presets = row.kind, ", ".join(row.presets) or "–"
        reg.add_row(row.name, kind, presets, row.distribution)
    out.print(reg)

    ds = Table(title="datasets", title_justify="left")
    for col in ("name", "modality", "default success", "from"):
        ds.add_column(col)
    for d in found.datasets:
        if d.status == "broken":  # a broken plug-in must not hide the others
            ds.add_row(d.name, "[red]broken[/red]", escape(d.reason[:60]), d.distribution)
        else:
            ds.add_row(d.name, d.modality, d.default_success, d.distribution)
    out.print(ds)

    mt = Table(title="metrics", title_justify="left")
    for col in ("name", "unit", "better", "needs GT", "definition"):
        mt.add_column(col)
    for name, unit, better, needs_gt, doc in found.metrics:
        mt.add_row(name, unit, better, "yes" if needs_gt else "no", doc)
    out.print(mt)

    sp = Table(title="success presets", title_justify="left")
    for col in ("name", "rules", "meaning"):
        sp.add_column(col)
    for row_ in found.success_presets:
        sp.add_row(*row_)
    out.print(sp)

    pt = Table(title="perturbations (--perturb KEY=VALUE,...)", title_justify="left")
    pt.add_column("key")
    pt.add_column("meaning")
    for key, doc in found.perturbations:
        pt.add_row(key, doc)
    out.print(pt)

    pre = Table(
        title="preprocessing stages (--preprocess NAME:KEY=VALUE:on=source|target|both,...)",
        title_justify="left",
    )
    for col in ("stage", "changes (default on=)", "what it does"):
        pre.add_column(col)
    for row_ in found.stages:
        pre.add_row(*row_)
    out.print(pre)


def info_command(name: Annotated[str, typer.Argument(help="A registrar or dataset name.")]) -> None:
    from regbench.cli.console import escape, out
    from regbench.cli.helptext import render
    from regbench.harness import api

    d = api.describe(name)
    if d.what == "registrar":
        out.print(f"[bold]{d.name}[/bold]  registrar ({d.summary}) from {d.distribution}, {d.target}")
        if d.unavailable:
            out.print(f"[yellow]unavailable here[/yellow]: {escape(d.unavailable)}")
        out.print(render(d.doc))
        out.print("info: " + ", ".join(f"{k}={v}" for k, v in d.flags.items()))
        for value, unit, direction, doc in d.values:  # what its records carry besides the metrics
            out.print(f"value [bold]{value}[/bold] ({unit}, {direction} is better): {doc}")
        _print_params(d.params)
        for label, doc, params in d.presets:
            out.print(f"preset [bold]{label}[/bold]: {doc} {params}")
        return
    out.print(f"[bold]{d.name}[/bold]  dataset ({d.summary}) from {d.distribution}, {d.target}")
    out.print(render(d.doc))
    out.print(
        f"default success: {d.default_success}; default perturbation: {d.default_perturbation or 'none'}"
    )
    _print_params(d.params)


def _print_params(defaults: dict[str, Any]) -> None:
    from regbench.cli.console import out

    out.print()  # the table title starts a section of its own
    table = Table(title="parameters", title_justify="left")
    table.add_column("name")
    table.add_column("default")
    for key, value in defaults.items():
        table.add_row(key, "required" if value is inspect.Parameter.empty else repr(value))
    out.print(table)
