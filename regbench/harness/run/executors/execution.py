"""How the jobs of a run are executed (:class:`Execution`, the ``--jobs`` / ``--timeout`` / ``--executor``
settings) and the ``--max-memory`` sizes. A leaf of :mod:`regbench.harness.run.executors`: the package's
``__init__`` (the protocol and the in-process executor) and the executors it opens (``local``, ``dask``)
all import it, so no executor module imports the package that chooses it.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from typing import Any

from regbench.errors import ConfigError


@dataclass(frozen=True)
class Execution:
    """How the jobs of a run are executed (none of it changes what a finished job records).

    Attributes:
        jobs: worker processes running jobs at once (``--jobs``).
        timeout: seconds a job may take in its worker (``--timeout``) before the worker is killed and the
            job recorded as ``timeout``; ``None``: no limit.
        max_memory: resident-memory (RSS) limit of each worker in bytes (``--max-memory 4G``), kept by
            sampling (:mod:`~regbench.harness.run.executors.memory`); ``None``: none.
        in_process: run the jobs in this process (no isolation; ``--in-process``).
        recycle_workers: replace each worker by a fresh one after this many jobs (``--recycle-workers``).
        executor: ``local`` or ``dask`` (``--executor``).
        scheduler: the dask scheduler's address (``--scheduler tcp://HOST:PORT``); ``None`` with
            ``dask``: a LocalCluster of ``jobs`` workers on this machine.
    """

    jobs: int = 1
    timeout: float | None = None
    max_memory: int | None = None
    in_process: bool = False
    recycle_workers: int | None = None
    executor: str = "local"
    scheduler: str | None = None

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ConfigError(f"--executor {self.executor!r}: unknown", hint=f"one of {', '.join(EXECUTORS)}")
        if self.scheduler is not None and self.executor != "dask":
            raise ConfigError("--scheduler is the address of a dask scheduler", hint="add --executor dask")
        if self.executor == "dask" and self.in_process:
            raise ConfigError("--in-process runs the jobs in this process: it cannot take --executor dask")
        if self.scheduler is not None and self.jobs > 1:
            raise ConfigError(
                "--jobs sizes the LocalCluster of --executor dask; with --scheduler it cannot be given",
                hint="the cluster's workers decide how many jobs run at once (dask worker --nworkers N)",
            )
        if self.jobs < 1:
            raise ConfigError(f"--jobs must be ≥ 1, got {self.jobs}")
        if self.timeout is not None and not self.timeout > 0:
            raise ConfigError(f"--timeout must be a positive number of seconds, got {self.timeout}")
        if self.max_memory is not None and self.max_memory < 1:
            raise ConfigError(f"--max-memory must be positive, got {self.max_memory}")
        if self.recycle_workers is not None and self.recycle_workers < 1:
            raise ConfigError(f"--recycle-workers must be ≥ 1, got {self.recycle_workers}")
        if self.in_process and (self.jobs > 1 or self.timeout or self.max_memory or self.recycle_workers):
            raise ConfigError(
                "--in-process runs the jobs in this process, one at a time: it cannot take --jobs, "
                "--timeout, --max-memory or --recycle-workers",
                hint="drop --in-process (the default runs isolated workers)",
            )

    @property
    def concurrency(self) -> int:
        """Jobs running at once (what the default thread count per job is divided by)."""
        return 1 if self.in_process else self.jobs

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> Execution:
        known = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in (data or {}).items() if k in known})


#: The executors ``--executor`` names (``--in-process`` is the local one without worker processes).
EXECUTORS = ("local", "dask")

_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([KMGT]?)i?B?\s*$", re.IGNORECASE)


def parse_size(text: str, flag: str = "--max-memory") -> int:
    """Bytes of a size such as ``4G``, ``512M``, ``1.5GiB`` or ``1000000`` (binary multiples)."""
    match = _SIZE.match(text)
    if not match:
        raise ConfigError(f"{flag} {text!r}: expected a size such as 4G, 512M or 2.5G")
    number, unit = float(match.group(1)), match.group(2).upper()
    value = int(number * 1024 ** " KMGT".index(unit or " "))
    if value < 1:
        raise ConfigError(f"{flag} {text!r}: must be positive")
    return value


def format_size(value: int) -> str:
    """A byte count as the shortest of ``4G`` / ``512M`` / ``100K`` / bytes that is exact."""
    for unit, power in (("T", 4), ("G", 3), ("M", 2), ("K", 1)):
        if value % 1024**power == 0:
            return f"{value // 1024**power}{unit}"
    return str(value)
