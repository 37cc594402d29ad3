"""Checks of the paths a command will write or resume, made before anything runs.

Each failure is a one-line :class:`~regbench.errors.ConfigError` naming the flag and the path, so a bad
``--out`` or a corrupt run folder stops the command before a job runs (and before anything is written).
"""

from __future__ import annotations

import os
from pathlib import Path

from regbench.errors import ConfigError


def _existing_ancestor(path: Path) -> Path:
    """``path`` itself or its nearest existing parent (the folder a ``mkdir -p`` would write into)."""
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_out_folder(folder: Path, flag: str = "--out") -> None:
    """``folder`` is an existing writable folder, or can be made as one."""
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{flag} {folder}: is a file, not a folder")
    base = _existing_ancestor(folder)
    if not base.is_dir():
        raise ConfigError(f"{flag} {folder}: {base} is a file, so no folder can be made under it")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {folder}: {base} is not writable")


def make_out_folder(
    folder: Path, flag: str, *, names: tuple[str, ...] = (), folders: tuple[str, ...] = ()
) -> None:
    """Make ``folder`` (and its parents) and prove it can be written, before anything is computed:
    ``os.access`` says yes to root everywhere, but /proc, /sys, read-only mounts and names too long
    refuse the write itself. ``names`` are files the command will write there (each must not be a
    folder) and ``folders`` sub-folders it will make (each must not be a file). ConfigError naming the
    path otherwise."""
    import tempfile

    try:
        check_out_folder(folder, flag)  # a name too long raises OSError from the mere look-up
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise ConfigError(f"{flag} {folder}: cannot write there: {exc.strerror or exc}") from None
    for name in names:
        if (folder / name).is_dir():
            raise ConfigError(f"{flag} {folder}: {folder / name} is a folder, so it cannot be written")
    for name in folders:
        if (folder / name).exists() and not (folder / name).is_dir():
            raise ConfigError(f"{flag} {folder}: {folder / name} is a file, so no folder can be made there")


def write_error(flag: str, folder: Path, exc: OSError) -> ConfigError:
    """The one-line error of a write under ``flag``'s ``folder`` that failed anyway (naming the file)."""
    where = exc.filename if exc.filename is not None else folder
    return ConfigError(f"{flag} {folder}: cannot write {where}: {exc.strerror or exc}")


def check_out_file(path: Path, flag: str = "--out") -> None:
    """``path`` names a file (not a folder) that can be written in an existing or makeable folder."""
    if path.is_dir():
        raise ConfigError(f"{flag} {path}: is a folder; name the file to write, e.g. {path / 'model.pt'}")
    check_out_folder(path.parent, flag)
    if path.exists() and not os.access(path, os.W_OK):
        raise ConfigError(f"{flag} {path}: is not writable")


def check_run_folder(run_dir: Path, flag: str = "--resume") -> None:
    """A run folder to continue: its run.json and records.sqlite can be read (else which one is corrupt)."""
    from regbench.harness.run.runfolder import RUN_JSON, STORE, read_run_json
    from regbench.harness.run.store import RecordStore
    from regbench.harness.spec.runspec import RunSpec

    if not run_dir.is_dir():
        raise ConfigError(f"{flag} {run_dir}: not a folder", hint="e.g. --resume results/latest")
    info = read_run_json(run_dir)
    try:
        RunSpec.from_dict(info.get("spec", {}))
    except ConfigError as exc:  # hand-edited or from another version: say which file
        raise ConfigError(f"{run_dir / RUN_JSON} is corrupt: {exc.message}") from exc
    if (run_dir / STORE).is_file():  # read-only: a file that is no record store is refused, never rewritten
        RecordStore(run_dir / STORE, readonly=True).close()


def check_study_file(path: Path) -> None:
    """The shape of a study file: ``[[runs]]``, ``[[sweeps]]`` and ``[[tables]]`` are arrays of tables
    with string names (the harness checks each table's keys and values when it reads them)."""
    from regbench.harness.spec.runspec import read_toml

    data = read_toml(path)
    for key in ("runs", "sweeps", "tables"):
        tables = data.get(key, [])
        if not (isinstance(tables, list) and all(isinstance(t, dict) for t in tables)):
            raise ConfigError(f"study {path}: {key} must be [[{key}]] tables, got {tables!r}")
        for table in tables:
            if not isinstance(table.get("name", ""), str):
                raise ConfigError(f"study {path}: a [[{key}]] name must be a string, got {table['name']!r}")
