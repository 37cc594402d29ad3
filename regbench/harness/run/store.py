"""The embedded SQLite record store of a run folder (``records.sqlite``).

Records are written as each job finishes, one transaction per record (record row + its metric rows), in
WAL mode, so an interrupted run loses nothing and ``--resume`` continues it. Two tables: ``records``
(one row per job) and the long ``metrics`` table (record, metric, value, unit, param). The schema version
is stored in ``meta``. CSV files are exports of this store.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

import numpy as np

from regbench.errors import ConfigError
from regbench.metrics import declare_values
from regbench.types import Record

if TYPE_CHECKING:
    import pandas as pd

SCHEMA_VERSION = 1

RECORD_COLUMNS: dict[str, str] = {
    "job_key": "TEXT PRIMARY KEY",
    "registrar_label": "TEXT NOT NULL",
    "registrar_name": "TEXT NOT NULL",
    "registrar_params": "TEXT",
    "preprocess": "TEXT",
    "dataset": "TEXT NOT NULL",
    "dataset_version": "TEXT",
    "input_hash": "TEXT",
    "pair_id": "TEXT NOT NULL",
    "cell": "TEXT",
    "perturbation": "TEXT",
    "repeat": "INTEGER",
    "seed": "INTEGER",
    "status": "TEXT NOT NULL",
    "error_type": "TEXT",
    "error_message": "TEXT",
    "T_init": "TEXT",
    "T_est": "TEXT",
    "T_gt": "TEXT",
    "scale": "REAL",
    "n_source": "INTEGER",
    "n_target": "INTEGER",
    "converged": "INTEGER",
    "iterations": "INTEGER",
    "time_setup_s": "REAL",
    "time_register_s": "REAL",
    "time_preprocess_s": "REAL",
    "stage_times": "TEXT",
    "diagnostics": "TEXT",
    "meta": "TEXT",
    "threads": "INTEGER",
    "device": "TEXT",
    "seq": "INTEGER",
}
JSON_COLUMNS = ("registrar_params", "perturbation", "stage_times", "diagnostics", "meta")
MATRIX_COLUMNS = ("T_init", "T_est", "T_gt")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def _number(value: Any) -> Any:
    """A numpy scalar as the Python number it holds (anything else unchanged)."""
    return value.item() if isinstance(value, np.generic) else value


def encode_matrix(T: np.ndarray | None) -> str | None:
    """A 4×4 matrix as JSON (16 numbers, row-major); Python's float repr round-trips exactly."""
    return None if T is None else json.dumps(np.asarray(T, dtype=np.float64).ravel().tolist())


def decode_matrix(text: object) -> np.ndarray | None:
    """Inverse of :func:`encode_matrix`."""
    if not isinstance(text, str):  # NULL comes back as None or, in a pandas column, NaN
        return None
    return np.array(json.loads(text), dtype=np.float64).reshape(4, 4)


def _loads_all(texts: pd.Series, missing: Callable[[], Any]) -> list[Any]:
    """``json.loads`` of each text of a column (``missing()`` where it is NULL), parsed as one JSON
    array: one C call instead of one Python call per record."""
    present = [isinstance(t, str) for t in texts]
    values = iter(json.loads("[" + ",".join(t for t, p in zip(texts, present, strict=True) if p) + "]"))
    return [next(values) if p else missing() for p in present]


def decode_matrices(texts: pd.Series) -> list[np.ndarray | None]:
    """:func:`decode_matrix` of each text of a column, vectorised (the same float64 values)."""
    parsed = _loads_all(texts, lambda: None)
    rows = [v for v in parsed if v is not None]
    stacked = iter(np.array(rows, dtype=np.float64).reshape(-1, 4, 4)) if rows else iter(())
    return [None if v is None else next(stacked) for v in parsed]


#: Meta key prefix of a registrar-declared value's direction (``value:NAME`` → ``lower`` / ``higher``).
VALUE_KEY = "value:"

#: The tables every regbench store holds (a read-only open checks for them instead of creating them).
TABLES = ("meta", "records", "metrics")


class RecordStore:
    """A run's SQLite store. Safe to reopen: existing records are kept and reported by :meth:`keys`.

    ``readonly`` (every command that only reads a run: report, compare, show, report --html) opens the
    file with SQLite's ``mode=ro`` (:meth:`_readonly_uri`): nothing is created or written (the file's
    bytes and mtime stay as they are, and a closed store gets no ``-wal`` / ``-shm`` beside it), and a
    file that is not a regbench store (empty, or without its tables) is a ConfigError naming it.
    """

    def __init__(self, path: Path, *, readonly: bool = False) -> None:
        self.path = Path(path)
        self.readonly = readonly
        try:
            if readonly:
                self._db = sqlite3.connect(self._readonly_uri(), uri=True, isolation_level=None)
            else:
                self._db = sqlite3.connect(self.path, isolation_level=None)  # explicit transactions below
        except sqlite3.Error as exc:  # missing (read-only), or a folder in the way
            raise ConfigError(f"{self.path} cannot be opened: {exc}") from exc
        try:
            self._check_tables() if readonly else self._open()
        except sqlite3.DatabaseError as exc:  # not SQLite, truncated, or not regbench's tables
            self._db.close()
            raise ConfigError(
                f"{self.path} is corrupt: {exc}", hint="it is not a readable record store"
            ) from exc
        except ConfigError:
            self._db.close()
            raise

    def _readonly_uri(self) -> str:
        """``mode=ro`` while a write-ahead log is beside the file (a writer has it open now, or one was
        killed: the log holds records the file does not, and SQLite reads them through its ``-shm``);
        else ``immutable=1``: no writer has the file open (WAL mode keeps the log while one does), every
        record is in the file itself, and SQLite then creates no ``-wal`` / ``-shm`` beside it."""
        uri = f"file:{quote(str(self.path.absolute()))}?mode=ro"
        wal = self.path.with_name(self.path.name + "-wal")
        return uri if wal.exists() else uri + "&immutable=1"

    def _check_tables(self) -> None:
        """A read-only open: the file holds regbench's tables and schema version (else ConfigError)."""
        names = {row[0] for row in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        missing = [t for t in TABLES if t not in names]
        if missing:
            what = (
                "an empty file"
                if self.path.stat().st_size == 0
                else f"it lacks the {'/'.join(missing)} table"
            )
            raise ConfigError(
                f"{self.path} is not a regbench record store ({what})",
                hint="a run folder's records.sqlite is written by regbench run, sweep or study",
            )
        self._check_version()

    def _open(self) -> None:
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        cols = ", ".join(f"{name} {decl}" for name, decl in RECORD_COLUMNS.items())
        with self._transaction():
            self._db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            self._db.execute(f"CREATE TABLE IF NOT EXISTS records ({cols})")
            self._db.execute(
                "CREATE TABLE IF NOT EXISTS metrics (job_key TEXT NOT NULL REFERENCES records(job_key), "
                "metric TEXT NOT NULL, value REAL, unit TEXT, param REAL)"
            )
            self._db.execute("CREATE INDEX IF NOT EXISTS metrics_job ON metrics(job_key)")
            # ``add`` numbers each record MAX(seq) + 1 and every read orders by seq: with this index both
            # are O(log n) per record (a COUNT(*) per insert made writing 10⁵ records quadratic).
            self._db.execute("CREATE INDEX IF NOT EXISTS records_seq ON records(seq)")
            self._db.execute(
                "INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),)
            )
        self._check_version()

    def _check_version(self) -> None:
        row = self._db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        if row is None:
            raise ConfigError(f"{self.path} is not a regbench record store (no schema version)")
        version = row[0]
        if int(version) != SCHEMA_VERSION:
            raise ConfigError(f"{self.path}: schema version {version}, this regbench reads {SCHEMA_VERSION}")

    @contextmanager
    def _transaction(self) -> Iterator[sqlite3.Connection]:
        """BEGIN IMMEDIATE … COMMIT, or ROLLBACK when the body raises (including KeyboardInterrupt)."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    def keys(self) -> set[str]:
        """The job keys already recorded."""
        return {row[0] for row in self._db.execute("SELECT job_key FROM records")}

    def __len__(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM records").fetchone()[0])

    def add(self, record: Record) -> None:
        """Write one record and its metric rows in one transaction."""
        row = {name: getattr(record, name, None) for name in RECORD_COLUMNS if name != "seq"}
        for name in JSON_COLUMNS:
            row[name] = json.dumps(row[name], default=_json_default, sort_keys=True)
        for name in MATRIX_COLUMNS:
            row[name] = encode_matrix(row[name])
        if row["converged"] is not None:
            row["converged"] = int(bool(row["converged"]))
        # sqlite3 stores a numpy scalar (np.int64(7)) as an 8-byte BLOB: store the number it holds.
        row = {name: _number(value) for name, value in row.items()}
        names = ", ".join(row) + ", seq"
        # Records are never deleted, so MAX(seq) + 1 is the record count (0, 1, 2, … in write order).
        marks = ", ".join("?" for _ in row) + ", (SELECT COALESCE(MAX(seq) + 1, 0) FROM records)"
        with self._transaction() as db:
            db.execute(f"INSERT INTO records ({names}) VALUES ({marks})", tuple(row.values()))
            db.executemany(
                "INSERT INTO metrics VALUES (?, ?, ?, ?, ?)",
                [
                    (record.job_key, m.metric, _number(m.value), m.unit, _number(m.param))
                    for m in record.metrics
                ],
            )
            # A registrar's declared value: its direction once per name (no row for any other metric).
            db.executemany(
                "INSERT OR IGNORE INTO meta VALUES (?, ?)",
                sorted({(VALUE_KEY + m.metric, m.direction) for m in record.metrics if m.direction}),
            )

    def records_frame(self, columns: Sequence[str] | None = None, *, decode: bool = True) -> pd.DataFrame:
        """Records as a DataFrame in write order: every column, or only ``columns`` (names of
        :data:`RECORD_COLUMNS`; reading fewer is what keeps a report of 10⁵ records fast).

        With ``decode`` (the default) JSON columns become dicts (``{}`` for NULL) and matrices 4×4 float64
        arrays (None for NULL); without it both stay the stored JSON text.
        """
        import pandas as pd

        if columns is None:
            selected = "*"
        else:
            unknown = [c for c in columns if c not in RECORD_COLUMNS]
            if unknown:
                raise ValueError(f"unknown record column(s): {', '.join(unknown)}")
            selected = ", ".join(columns)
        df = pd.read_sql_query(f"SELECT {selected} FROM records ORDER BY seq", self._db)
        if decode:
            for name in JSON_COLUMNS:
                if name in df.columns:
                    df[name] = pd.Series(_loads_all(df[name], dict), index=df.index, dtype=object)
            for name in MATRIX_COLUMNS:
                if name in df.columns:
                    df[name] = pd.Series(decode_matrices(df[name]), index=df.index, dtype=object)
        return df

    def metrics_frame(self, columns: Sequence[str] | None = None) -> pd.DataFrame:
        """The long metrics table: job_key, metric, value, unit, param (or only ``columns`` of them)."""
        import pandas as pd

        names = ("job_key", "metric", "value", "unit", "param")
        unknown = [c for c in columns or () if c not in names]
        if unknown:
            raise ValueError(f"unknown metric column(s): {', '.join(unknown)}")
        selected = "*" if columns is None else ", ".join(columns)
        frame = pd.read_sql_query(f"SELECT {selected} FROM metrics", self._db)
        declare_values(self.value_directions())  # so summaries show them, whichever run they read
        return frame

    def value_directions(self) -> dict[str, str]:
        """The registrar-declared values (``Result.values``) these records hold: name → direction."""
        rows = self._db.execute("SELECT key, value FROM meta WHERE key LIKE ?", (VALUE_KEY + "%",))
        return {key[len(VALUE_KEY) :]: direction for key, direction in rows}

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> RecordStore:
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()
