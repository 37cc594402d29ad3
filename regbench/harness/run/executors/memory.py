"""``--max-memory``: the resident memory of each worker process, enforced from the parent.

A limit on address space (``RLIMIT_AS``) is not a limit on memory: an idle worker maps ~330 MB and every
thread's stack and every BLAS pool adds more, while it uses ~60 MB of RAM. What a user means is resident
memory, so the parent samples each worker's RSS (its own children's included) every :data:`SAMPLE_S`
seconds with psutil from one thread, and SIGKILLs a worker past the limit; the pool then records the job
``failed`` with the limit and the peak it saw. (This works everywhere psutil does, with or without a
writable cgroup.)

A worker is killed at the first sample past the limit, so it can overshoot it by what it touches in
:data:`SAMPLE_S` (at a fast machine's ~5 GB/s: ~100 MB; measured here, a 2 GiB ``numpy.ones`` under
``--max-memory 1G`` peaked at 1.00–1.10 GiB).

While a worker starts (imports, registrars, ``setup``, the dataset) it is held to a higher ceiling
(:func:`start_ceiling`) instead: when its peak while starting is over the limit, the pool refuses the
run and says the smallest limit that works (:func:`workable_limit` of that peak: the peak with some
headroom, rounded up), rather than only that the limit is too small.
"""

from __future__ import annotations

import math
import threading
from contextlib import suppress
from dataclasses import dataclass, field
from typing import Any

import psutil

#: Seconds between two samples of a worker's RSS.
SAMPLE_S = 0.02
#: Samples between two looks for a worker's child processes (listing them reads every process's stat).
_CHILDREN_EVERY = 10

_MIB = 1 << 20
_GIB = 1 << 30


def human_size(n: int) -> str:
    """``1.02 GiB``, ``48.8 MiB``, ``153 MiB``, ``512 B``: bytes for a message, to three figures."""
    for unit, size in (("GiB", _GIB), ("MiB", _MIB), ("KiB", 1 << 10)):
        if n >= size:
            value = n / size
            digits = 2 if value < 10 else 1 if value < 100 else 0  # 1.02 GiB over a 1G limit, not 1.0
            return f"{value:.{digits}f} {unit}"
    return f"{n} B"


def workable_limit(peak: int) -> int:
    """The smallest round ``--max-memory`` that holds ``peak`` bytes with 10 % headroom (at least 32 MiB,
    for a job's own allocations and the sampling's overshoot): a multiple of 64 MiB below 1 GiB, of
    256 MiB above."""
    need = peak + max(32 * _MIB, peak // 10)
    step = 64 * _MIB if need < _GIB else 256 * _MIB
    return math.ceil(need / step) * step


def start_ceiling(limit: int) -> int:
    """What a worker may use while it starts (then it is held to ``limit``): enough above the limit to
    measure what starting needs, bounded so that a runaway start-up cannot take the machine."""
    return max(2 * limit, limit + _GIB)


@dataclass
class Watched:
    """One worker as the memory watch sees it.

    Attributes:
        process: the worker (psutil checks its start time before a kill, so a reused pid is safe).
        threshold: bytes of RSS past which it is killed (the start ceiling, then the limit).
        peak: the highest RSS sampled since :meth:`MemoryWatch.reset_peak` (bytes, children included).
        killed_at: the RSS that got it killed (bytes); ``None`` while it has not been.
    """

    process: psutil.Process
    threshold: int
    peak: int = 0
    killed_at: int | None = None
    children: list[psutil.Process] = field(default_factory=list)
    samples: int = 0

    @property
    def killed(self) -> bool:
        return self.killed_at is not None


class MemoryWatch:
    """A thread sampling the RSS of each watched worker every :data:`SAMPLE_S` s; kills one past its
    threshold (the worker and its children, SIGKILL)."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._watched: list[Watched] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def watch(self, pid: int) -> Watched | None:
        """Start watching worker ``pid`` under the start ceiling (``None``: it is gone already)."""
        try:
            watched = Watched(psutil.Process(pid), start_ceiling(self.limit))
        except psutil.Error:
            return None
        with self._lock:
            self._watched.append(watched)
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="regbench-memory-watch", daemon=True)
            self._thread.start()
        return watched

    def arm(self, watched: Watched) -> None:
        """The worker has started: from now on it is held to the limit."""
        watched.threshold = self.limit

    def sample_now(self, watched: Watched) -> None:
        """Take a sample now, in the caller's thread (the thread's last one may be up to
        :data:`SAMPLE_S` old)."""
        if not watched.killed:
            self._sample(watched)

    def reset_peak(self, watched: Watched) -> None:
        """A job starts: its peak is counted from the worker's RSS now."""
        watched.peak = 0

    def forget(self, watched: Watched | None) -> None:
        with self._lock:
            if watched in self._watched:
                self._watched.remove(watched)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        self._thread = None
        self._stop = threading.Event()  # a later watch() starts a new thread
        with self._lock:
            self._watched = []

    def _loop(self) -> None:
        while not self._stop.wait(SAMPLE_S):
            with self._lock:
                watched = list(self._watched)
            for w in watched:
                if not w.killed:
                    self._sample(w)

    def _sample(self, w: Watched) -> None:
        if w.samples % _CHILDREN_EVERY == 0:
            with suppress(psutil.Error):
                w.children = w.process.children(recursive=True)
        w.samples += 1
        rss = _rss(w.process)
        if rss is None:  # the worker is gone: the pool sees it
            return
        rss += sum(r for c in w.children if (r := _rss(c)) is not None)
        w.peak = max(w.peak, rss)
        if rss > w.threshold:
            w.killed_at = rss  # set before the kill: the pool reads it when it sees the death
            for proc in (*w.children, w.process):
                with suppress(psutil.Error):
                    proc.kill()


def _rss(process: Any) -> int | None:
    try:
        return int(process.memory_info().rss)
    except psutil.Error:
        return None
