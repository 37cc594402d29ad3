"""Finds registrars and datasets through entry points, built-ins and third-party plug-ins alike.

Entry-point groups: ``regbench.registrars`` and ``regbench.datasets``. Targets are ``module:attr``
strings loaded lazily, so ``regbench list`` never imports Open3D or torch. Unknown names get a
"did you mean" hint.
"""

from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass
from functools import cache
from importlib.metadata import entry_points
from typing import Any

from regbench.dataset import Dataset
from regbench.errors import ConfigError, UnknownNameError
from regbench.registrar import PLUGIN_API, Registrar, RegistrarInfo
from regbench.suggest import did_you_mean

log = logging.getLogger("regbench")

REGISTRAR_GROUP = "regbench.registrars"
DATASET_GROUP = "regbench.datasets"


@dataclass(frozen=True)
class PluginEntry:
    """One entry point: its name, its ``module:attr`` target and the distribution that declared it."""

    name: str
    target: str
    group: str
    distribution: str

    def load(self) -> Any:
        """Import the target; a broken plug-in raises ConfigError naming it and its distribution."""
        module_name, _, attr = self.target.partition(":")
        try:
            obj: Any = importlib.import_module(module_name)
            for part in attr.split("."):
                obj = getattr(obj, part)
        except Exception as exc:  # any import failure in a plug-in is the plug-in's, not ours
            raise ConfigError(
                f"{self.group} entry {self.name!r} from {self.distribution} failed to load: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        return obj


@cache
def _entries(group: str) -> dict[str, PluginEntry]:
    found: dict[str, PluginEntry] = {}
    for ep in entry_points(group=group):
        dist = ep.dist
        origin = f"{dist.metadata['Name']} {dist.version}" if dist is not None else "unknown distribution"
        entry = PluginEntry(ep.name, ep.value, group, origin)
        kept = found.get(ep.name)
        if kept is None:
            found[ep.name] = entry
            continue
        # A plug-in never replaces a built-in (sys.path order must not decide what `icp` means); between
        # two plug-ins the first on the path wins. Either way the user is told.
        winner = entry if _is_builtin(entry) and not _is_builtin(kept) else kept
        loser = kept if winner is entry else entry
        found[ep.name] = winner
        if (winner.distribution, winner.target) != (loser.distribution, loser.target):
            log.warning(
                "%s %r is declared by %s and by %s; using %s's",
                group,
                ep.name,
                winner.distribution,
                loser.distribution,
                winner.distribution,
            )
    return dict(sorted(found.items()))


def _is_builtin(entry: PluginEntry) -> bool:
    return entry.distribution.split(" ", 1)[0] == "regbench"


#: Entry tables handed down by a parent process (see :func:`adopt_entry_tables`).
_adopted: dict[str, dict[str, PluginEntry]] = {}


def entry_tables() -> dict[str, dict[str, PluginEntry]]:
    """Both groups' tables as this process finds them (small and picklable: for its worker processes)."""
    return {group: _lookup(group) for group in (REGISTRAR_GROUP, DATASET_GROUP)}


def adopt_entry_tables(tables: dict[str, dict[str, PluginEntry]]) -> None:
    """In a worker process: use the parent's tables instead of scanning every distribution on sys.path
    again (0.3–0.7 s per worker, most of a worker's start-up), so both see the same plug-ins."""
    _adopted.update(tables)


def _lookup(group: str) -> dict[str, PluginEntry]:
    return _adopted[group] if group in _adopted else _entries(group)


def registrar_entries() -> dict[str, PluginEntry]:
    """Every registered registrar name → entry, sorted by name."""
    return _lookup(REGISTRAR_GROUP)


def dataset_entries() -> dict[str, PluginEntry]:
    """Every registered dataset name → entry, sorted by name."""
    return _lookup(DATASET_GROUP)


def registrar_class(name: str) -> type[Registrar]:
    """The registrar class registered as ``name``."""
    entries = registrar_entries()
    if name not in entries:
        raise UnknownNameError(f"unknown registrar {name!r}", hint=did_you_mean(name, entries))
    cls = entries[name].load()
    if not (isinstance(cls, type) and issubclass(cls, Registrar)):
        raise ConfigError(f"registrar entry {name!r} ({entries[name].target}) is not a Registrar subclass")
    if not isinstance(getattr(cls, "info", None), RegistrarInfo):  # `info = None` or a plain dict
        raise ConfigError(
            f"registrar {name!r} from {entries[name].distribution} has no valid `info` "
            f"(a RegistrarInfo), got {getattr(cls, 'info', None)!r}"
        )
    if getattr(cls, "plugin_api", PLUGIN_API) > PLUGIN_API:
        raise ConfigError(
            f"registrar {name!r} from {entries[name].distribution} needs plug-in API {cls.plugin_api}, "
            f"this regbench provides {PLUGIN_API}",
            hint="upgrade regbench",
        )
    return cls


def dataset_class(name: str) -> type[Dataset]:
    """The dataset class registered as ``name``."""
    entries = dataset_entries()
    if name not in entries:
        raise UnknownNameError(f"unknown dataset {name!r}", hint=did_you_mean(name, entries))
    cls = entries[name].load()
    if not (isinstance(cls, type) and issubclass(cls, Dataset)):
        raise ConfigError(f"dataset entry {name!r} ({entries[name].target}) is not a Dataset subclass")
    return cls
