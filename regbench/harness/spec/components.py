"""What is registered, as plain rows and descriptions: the data behind ``regbench list`` and ``info``.

The CLI prints these; nothing here prints. A plug-in that fails to import or is unavailable (an optional
peer library missing) becomes a row that says why, so one broken entry never hides the others.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Any

from regbench.errors import ConfigError, UnknownNameError
from regbench.harness.spec.preprocess import STAGES
from regbench.harness.spec.registry import dataset_class, dataset_entries, registrar_class, registrar_entries
from regbench.metrics import METRICS
from regbench.perturb import SPEC_KEYS
from regbench.success import PRESETS
from regbench.suggest import did_you_mean

#: A row's status: usable, failed to load, or loaded but missing an optional dependency.
STATUSES = ("ok", "broken", "unavailable")


@dataclass(frozen=True)
class RegistrarRow:
    """One registrar of ``regbench list``: ``kind`` and ``presets`` when ``status`` is ok, else ``reason``."""

    name: str
    distribution: str
    status: str
    kind: str = ""
    presets: tuple[str, ...] = ()
    reason: str = ""


@dataclass(frozen=True)
class DatasetRow:
    """One dataset of ``regbench list``: ``modality`` and ``default_success`` unless ``status`` is broken."""

    name: str
    distribution: str
    status: str
    modality: str = ""
    default_success: str = ""
    reason: str = ""


@dataclass(frozen=True)
class Catalogue:
    """Everything ``regbench list`` shows: plug-ins, and the built-in metrics, success presets,
    perturbation keys and preprocessing stages as (name, …) tuples of strings."""

    registrars: tuple[RegistrarRow, ...]
    datasets: tuple[DatasetRow, ...]
    metrics: tuple[tuple[str, str, str, bool, str], ...]  # name, unit, better, needs GT, definition
    success_presets: tuple[tuple[str, str, str], ...]  # name, rules, meaning
    perturbations: tuple[tuple[str, str], ...]  # key, meaning
    stages: tuple[tuple[str, str, str], ...]  # name, default on=, what it does


@dataclass(frozen=True)
class Description:
    """``regbench info NAME``: one registrar or dataset.

    Attributes:
        name, what: the name and ``registrar`` | ``dataset``.
        summary: the header's facts (registrar: kind; dataset: modality and version), distribution and
            entry-point target.
        doc: the class docstring as written (the CLI reflows it).
        params: parameter → default (``inspect.Parameter.empty`` where required).
        unavailable: why a registrar cannot run here ('' when it can).
        flags: a registrar's info flags (needs_init, devices, …); values: (name, unit, direction, doc)
            of what its records carry besides the metrics; presets: (label, doc, params).
        default_success, default_perturbation: a dataset's.
    """

    name: str
    what: str
    summary: str
    distribution: str
    target: str
    doc: str
    params: dict[str, Any]
    unavailable: str = ""
    flags: dict[str, Any] = field(default_factory=dict)
    values: tuple[tuple[str, str, str, str], ...] = ()
    presets: tuple[tuple[str, str, dict[str, Any]], ...] = ()
    default_success: str = ""
    default_perturbation: str = ""


def _registrar_row(name: str, distribution: str) -> RegistrarRow:
    try:
        cls = registrar_class(name)
    except ConfigError as exc:
        return RegistrarRow(name, distribution, "broken", reason=exc.message)
    reason = cls.unavailable()
    if reason:
        return RegistrarRow(name, distribution, "unavailable", reason=reason)
    return RegistrarRow(name, distribution, "ok", str(cls.info.kind), tuple(cls.presets))


def _dataset_row(name: str, distribution: str) -> DatasetRow:
    try:
        cls = dataset_class(name)
    except ConfigError as exc:
        return DatasetRow(name, distribution, "broken", reason=exc.message)
    return DatasetRow(name, distribution, "ok", str(cls.modality), str(cls.default_success))


def catalogue() -> Catalogue:
    """Every registered plug-in and built-in name, in registration order."""
    return Catalogue(
        registrars=tuple(_registrar_row(n, e.distribution) for n, e in registrar_entries().items()),
        datasets=tuple(_dataset_row(n, e.distribution) for n, e in dataset_entries().items()),
        metrics=tuple((m.name, m.unit, m.direction, m.needs_gt, m.doc) for m in METRICS.values()),
        success_presets=tuple((p.name, ", ".join(str(r) for r in p.rules), p.doc) for p in PRESETS.values()),
        perturbations=tuple(SPEC_KEYS.items()),
        stages=tuple((name, stage.default_on, stage.doc) for name, stage in STAGES.items()),
    )


def describe(name: str) -> Description:
    """The registrar or dataset ``name``; UnknownNameError with a did-you-mean for anything else (a broken
    plug-in raises its own ConfigError)."""
    registrars, datasets = registrar_entries(), dataset_entries()
    if name in registrars:
        cls = registrar_class(name)
        entry = registrars[name]
        return Description(
            name=name,
            what="registrar",
            summary=str(cls.info.kind),
            distribution=entry.distribution,
            target=entry.target,
            doc=cls.__doc__ or "",
            params=dict(cls.param_defaults()),
            unavailable=cls.unavailable() or "",
            flags={k: v for k, v in vars(cls.info).items() if k not in ("kind", "values")},
            values=tuple((v.name, v.unit, v.direction, v.doc) for v in cls.info.values),
            presets=tuple(
                (f"{name}@{p}", preset.doc, dict(preset.params)) for p, preset in cls.presets.items()
            ),
        )
    if name in datasets:
        cls = dataset_class(name)
        entry = datasets[name]
        sig = inspect.signature(cls.__init__)
        params = {
            p.name: p.default
            for p in sig.parameters.values()
            if p.name != "self" and p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
        }
        return Description(
            name=name,
            what="dataset",
            summary=f"{cls.modality}, version {cls.version}",
            distribution=entry.distribution,
            target=entry.target,
            doc=cls.__doc__ or "",
            params=params,
            default_success=str(cls.default_success),
            default_perturbation=cls.default_perturbation or "",
        )
    known = [*registrars, *datasets]
    raise UnknownNameError(f"no registrar or dataset named {name!r}", hint=did_you_mean(name, known))
