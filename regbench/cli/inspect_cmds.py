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
    from regbench.errors import ConfigError
    from regbench.harness.spec.preprocess import STAGES
    from regbench.harness.spec.registry import dataset_class, dataset_entries, registrar_entries
    from regbench.metrics import METRICS
    from regbench.perturb import SPEC_KEYS
    from regbench.success import PRESETS

    reg = Table(title="registrars", title_justify="left")
    for col in ("name", "kind", "presets", "from"):
        reg.add_column(col)
    for name, entry in registrar_entries().items():
        kind, presets = _registrar_summary(name)
        reg.add_row(name, kind, presets, entry.distribution)
    out.print(reg)

    ds = Table(title="datasets", title_justify="left")
    for col in ("name", "modality", "default success", "from"):
        ds.add_column(col)
    for name, entry in dataset_entries().items():
        try:
            cls = dataset_class(name)
            ds.add_row(name, str(cls.modality), str(cls.default_success), entry.distribution)
        except ConfigError as exc:  # a broken plug-in must not hide the others
            ds.add_row(name, "[red]broken[/red]", escape(exc.message[:60]), entry.distribution)
    out.print(ds)

    mt = Table(title="metrics", title_justify="left")
    for col in ("name", "unit", "better", "needs GT", "definition"):
        mt.add_column(col)
    for m in METRICS.values():
        mt.add_row(m.name, m.unit, m.direction, "yes" if m.needs_gt else "no", m.doc)
    out.print(mt)

    sp = Table(title="success presets", title_justify="left")
    sp.add_column("name")
    sp.add_column("rules")
    sp.add_column("meaning")
    for p in PRESETS.values():
        sp.add_row(p.name, ", ".join(str(r) for r in p.rules), p.doc)
    out.print(sp)

    pt = Table(title="perturbations (--perturb KEY=VALUE,...)", title_justify="left")
    pt.add_column("key")
    pt.add_column("meaning")
    for key, doc in SPEC_KEYS.items():
        pt.add_row(key, doc)
    out.print(pt)

    pre = Table(
        title="preprocessing stages (--preprocess NAME:KEY=VALUE:on=source|target|both,...)",
        title_justify="left",
    )
    pre.add_column("stage")
    pre.add_column("changes (default on=)")
    pre.add_column("what it does")
    for name, stage in STAGES.items():
        pre.add_row(name, stage.default_on, stage.doc)
    out.print(pre)


def _registrar_summary(name: str) -> tuple[str, str]:
    """(kind, presets) of a registrar for the list; a broken plug-in says why instead."""
    from regbench.cli.console import escape
    from regbench.errors import ConfigError
    from regbench.harness.spec.registry import registrar_class

    try:
        cls = registrar_class(name)
    except ConfigError as exc:
        return "[red]broken[/red]", escape(exc.message[:60])
    reason = cls.unavailable()
    if reason:  # an optional peer library is missing: say so instead of the presets
        return "[yellow]unavailable[/yellow]", escape(reason)
    return str(cls.info.kind), ", ".join(cls.presets) or "–"


def info_command(name: Annotated[str, typer.Argument(help="A registrar or dataset name.")]) -> None:
    from regbench.cli.console import escape, out
    from regbench.cli.helptext import render
    from regbench.errors import UnknownNameError
    from regbench.harness.spec.registry import (
        dataset_class,
        dataset_entries,
        registrar_class,
        registrar_entries,
    )
    from regbench.suggest import did_you_mean

    if name in registrar_entries():
        cls = registrar_class(name)
        entry = registrar_entries()[name]
        out.print(
            f"[bold]{name}[/bold]  registrar ({cls.info.kind}) from {entry.distribution}, {entry.target}"
        )
        reason = cls.unavailable()
        if reason:
            out.print(f"[yellow]unavailable here[/yellow]: {escape(reason)}")
        out.print(render(cls.__doc__))
        flags = {k: v for k, v in vars(cls.info).items() if k not in ("kind", "values")}
        out.print("info: " + ", ".join(f"{k}={v}" for k, v in flags.items()))
        for value in cls.info.values:  # what its records carry besides the metrics
            better = f"{value.unit}, {value.direction} is better"
            out.print(f"value [bold]{value.name}[/bold] ({better}): {value.doc}")
        _print_params(cls.param_defaults())
        for preset_name, preset in cls.presets.items():
            out.print(f"preset [bold]{name}@{preset_name}[/bold]: {preset.doc} {dict(preset.params)}")
        return
    if name in dataset_entries():
        cls = dataset_class(name)
        entry = dataset_entries()[name]
        out.print(
            f"[bold]{name}[/bold]  dataset ({cls.modality}, version {cls.version}) from "
            f"{entry.distribution}, {entry.target}"
        )
        out.print(render(cls.__doc__))
        out.print(
            f"default success: {cls.default_success}; default perturbation: "
            f"{cls.default_perturbation or 'none'}"
        )
        sig = inspect.signature(cls.__init__)
        _print_params(
            {
                p.name: p.default
                for p in sig.parameters.values()
                if p.name != "self" and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
            }
        )
        return
    known = [*registrar_entries(), *dataset_entries()]
    raise UnknownNameError(f"no registrar or dataset named {name!r}", hint=did_you_mean(name, known))


def _print_params(defaults: dict[str, Any]) -> None:
    from regbench.cli.console import out

    out.print()  # the table title starts a section of its own
    table = Table(title="parameters", title_justify="left")
    table.add_column("name")
    table.add_column("default")
    for key, value in defaults.items():
        table.add_row(key, "required" if value is inspect.Parameter.empty else repr(value))
    out.print(table)
