"""Commands that only read a run (report, report --html, compare, show) never write its records.sqlite,
and a store that is empty or not a regbench store is a one-line error naming the file, exit 1."""

from __future__ import annotations

import hashlib
import shutil
import signal
import sqlite3
from pathlib import Path

import pytest

from .conftest import RunCli, kill_after_env, run_dirs

RUN = ("run", "--methods", "identity,icp", "--pairs", "2", "--points", "300", "--in-process", "--quiet")
PAIR = "0000-primitives"


def _readers(run: Path, other: Path) -> dict[str, tuple[str, ...]]:
    """Each read-only command on ``run`` (``other``: a second, good run to compare with)."""
    return {
        "report": ("report", str(run)),
        "report-csv": ("report", str(run), "--format", "csv"),
        "report-html": ("report", str(run), "--html", "page"),
        "compare": ("compare", str(run), "--baseline", "identity", "--resamples", "100"),
        "compare-gate": ("compare", str(other), str(run), "--gate", "success>-0.5", "--resamples", "100"),
        "show": ("show", str(run), "--pair", PAIR, "--registrar", "icp", "--out", "figs"),
    }


def _state(path: Path) -> tuple[str, int, int]:
    """The file's sha256, size and mtime (ns)."""
    st = path.stat()
    return hashlib.sha256(path.read_bytes()).hexdigest(), st.st_size, st.st_mtime_ns


@pytest.fixture
def good_runs(cli: RunCli, tmp_path: Path) -> tuple[Path, Path]:
    assert cli(*RUN).returncode == 0
    (run,) = run_dirs(tmp_path / "results")
    other = shutil.copytree(run, tmp_path / "other" / run.name)
    return run, other


COMMANDS = ["report", "report-csv", "report-html", "compare", "compare-gate", "show"]


@pytest.mark.parametrize("killed", [False, True], ids=["complete", "killed"])
@pytest.mark.parametrize("command", COMMANDS)
def test_a_reader_leaves_a_good_store_byte_for_byte_as_it_was(
    command: str, killed: bool, good_runs: tuple[Path, Path], cli: RunCli, tmp_path: Path
) -> None:
    """Also a run SIGKILLed after 3 of its 4 records: its records are still in SQLite's write-ahead log,
    which a writable open would fold into records.sqlite (a checkpoint) when it closes."""
    run, other = good_runs
    if killed:
        res = cli(*RUN, "--out", "killed", env=kill_after_env(3))
        assert res.returncode == -signal.SIGKILL, res.stderr
        (run,) = run_dirs(tmp_path / "killed")
        assert (run / "records.sqlite-wal").stat().st_size > 0
    store = run / "records.sqlite"
    before, files = _state(store), sorted(p.name for p in run.iterdir())
    args = _readers(run, other)[command]
    res = cli(*args, *(["--allow-incomplete"] if killed and "--gate" in args else []))
    assert res.returncode == 0, res.stderr
    assert _state(store) == before
    assert sorted(p.name for p in run.iterdir()) == files  # no -wal / -shm left beside a closed store


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _tableless(path: Path) -> None:
    path.unlink()
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE notes (text TEXT)")
    db.commit()
    db.close()


def _no_records_table(path: Path) -> None:
    """The run's own store with its records and metrics tables dropped (meta kept)."""
    db = sqlite3.connect(path)
    db.execute("DROP TABLE metrics")
    db.execute("DROP TABLE records")
    db.commit()
    db.close()


BAD = {
    "empty": (_empty, "an empty file"),
    "tableless": (_tableless, "it lacks the meta/records/metrics table"),
    "no-records-table": (_no_records_table, "it lacks the records/metrics table"),
}


@pytest.mark.parametrize("bad", list(BAD))
@pytest.mark.parametrize("command", COMMANDS)
def test_a_reader_refuses_a_store_that_is_not_one_and_leaves_it_unchanged(
    command: str, bad: str, good_runs: tuple[Path, Path], cli: RunCli
) -> None:
    run, other = good_runs
    store = run / "records.sqlite"
    make, says = BAD[bad]
    make(store)
    for extra in run.glob("records.sqlite-*"):  # SQLite's companions: a bare file, as a user hands it over
        extra.unlink()
    before = _state(store)
    res = cli(*_readers(run, other)[command])
    assert res.returncode == 1, res.stdout + res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"error: {store} is not a regbench record store ({says})"), line
    assert _state(store) == before


@pytest.mark.parametrize("bad", list(BAD))
@pytest.mark.parametrize("command", ["run", "sweep"])
def test_a_resume_refuses_a_store_that_is_not_one_and_leaves_it_unchanged(
    command: str, bad: str, cli: RunCli, tmp_path: Path
) -> None:
    """``--resume`` writes the store, so it must check it first: a file that is no record store (emptied,
    another program's SQLite file, its tables dropped) is refused in one line, not re-initialised."""
    if command == "run":
        assert cli(*RUN).returncode == 0
    else:
        args = ("sweep", "--methods", "identity", "--vary", "rotation", "--pairs", "2", "--points", "300")
        assert cli(*args, "--bisections", "0", "--in-process", "--quiet").returncode == 0, "sweep"
    (run,) = run_dirs(tmp_path / "results")
    store = run / "records.sqlite"
    make, says = BAD[bad]
    make(store)
    for extra in run.glob("records.sqlite-*"):
        extra.unlink()
    before = _state(store)
    res = cli(command, "--resume", str(run), "--quiet")
    assert res.returncode == 1, res.stdout + res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"error: {store} is not a regbench record store ({says})"), line
    assert _state(store) == before
