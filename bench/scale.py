"""The store, the summaries and ``regbench report`` at 10⁴–10⁵ records (issue 11, Build item 6).

    python bench/scale.py                          # 10 000 jobs: identity on 200-point generated pairs
    python bench/scale.py --jobs 2000 --synth 100000
    python bench/scale.py --reuse RUN_DIR --synth 100000   # skip the run, synthesise from RUN_DIR

1. **run**: one ``regbench run --methods identity --pairs N --points 200 --threads 1`` process (with
   ``--jobs 2`` when this regbench has a process pool), timed end to end (start-up and exports included).
2. **write**: the run's records copied one by one through ``RecordStore.add`` (one transaction per
   record, as a run writes them) into a fresh store: the store's own write rate, records/s.
3. **report**: ``regbench report RUN`` as a process (start-up and imports included), the median of 3;
   and ``api.report`` inside this process (no start-up), with its default intervals (``--ci 0.95``) and
   without (``--ci 0``): the difference is what the intervals cost.
4. ``--synth M``: a store of M records *synthesised* from the run's records through ``RecordStore.add``
   (each real record copied under new pair ids and 4 registrar labels; running M jobs would take hours),
   then steps 2–3 on it.

Each time is printed as wall and CPU seconds (user + system, children included): on a shared machine
the wall time is an upper bound and the CPU time the steadier number. Pin with ``taskset -c 1``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from regbench.harness import api
from regbench.harness.run.store import RecordStore
from regbench.types import MetricValue, Record

#: The console script of the interpreter running this (its own regbench).
REGBENCH = str(Path(sys.executable).with_name("regbench"))
_RECORD_FIELDS = {f.name for f in dataclasses.fields(Record)} - {"metrics"}


class Clock:
    """Wall and CPU seconds (this process's, plus its finished children's) since it was made."""

    def __init__(self) -> None:
        self.wall0, self.cpu0 = time.perf_counter(), self._cpu()

    @staticmethod
    def _cpu() -> float:
        t = os.times()
        return t.user + t.system + t.children_user + t.children_system

    def read(self) -> tuple[float, float]:
        return time.perf_counter() - self.wall0, self._cpu() - self.cpu0


def run_jobs(n: int, out: Path) -> tuple[Path, tuple[float, float]]:
    """``regbench run`` of n identity jobs on 200-point generated pairs; (run folder, (wall, CPU) s)."""
    exe = [REGBENCH]
    help_text = subprocess.run([*exe, "run", "--help"], capture_output=True, text=True).stdout
    pool = ["--jobs", "2"] if "--jobs" in help_text else []
    argv = ["run", "--methods", "identity", "--pairs", str(n), "--points", "200", "--threads", "1"]
    argv += [*pool, "--out", str(out), "--quiet"]
    print(f"$ regbench {' '.join(argv)}", flush=True)
    clock = Clock()
    subprocess.run([*exe, *argv], check=True, stdout=subprocess.DEVNULL)
    (run_dir,) = [p for p in out.iterdir() if p.is_dir() and not p.is_symlink()]
    return run_dir, clock.read()


def read_records(run_dir: Path) -> list[Record]:
    """The run's records as :class:`Record` objects (with their metric rows), in write order."""
    with RecordStore(run_dir / "records.sqlite") as store:
        frame, metrics = store.records_frame(), store.metrics_frame()
    by_job: dict[str, list[MetricValue]] = {}
    for m in metrics.itertuples(index=False):
        param = None if m.param is None or np.isnan(m.param) else float(m.param)
        by_job.setdefault(m.job_key, []).append(MetricValue(m.metric, m.value, m.unit, param))
    records = []
    for row in frame.to_dict("records"):
        fields = {k: (None if _missing(v) else v) for k, v in row.items() if k in _RECORD_FIELDS}
        fields["preprocess"] = fields["preprocess"] or ""
        records.append(Record(**fields, metrics=by_job.get(row["job_key"], [])))
    return records


def _missing(value: object) -> bool:
    return value is None or (isinstance(value, float) and np.isnan(value))


def synthesised(records: list[Record], n: int) -> Iterator[Record]:
    """n records copied from ``records``: copy k gets pair ids suffixed ``~k`` and one of 4 labels."""
    for i in range(n):
        k, j = divmod(i, len(records))
        base = records[j]
        label = f"{base.registrar_label}-{k % 4}" if k else base.registrar_label
        pair = f"{base.pair_id}~{k}" if k else base.pair_id
        key = "|".join([label, base.dataset, pair, base.cell, base.preprocess, f"r{base.repeat}"])
        yield dataclasses.replace(base, job_key=key, registrar_label=label, pair_id=pair)


def write_store(
    records: Iterator[Record], run_dir: Path, info: dict[str, object]
) -> tuple[int, tuple[float, float]]:
    """Write ``records`` one transaction each into ``run_dir/records.sqlite``; (count, (wall, CPU) s)."""
    run_dir.mkdir(parents=True)
    n = 0
    with RecordStore(run_dir / "records.sqlite") as store:
        clock = Clock()
        for record in records:
            store.add(record)
            n += 1
        seconds = clock.read()
    (run_dir / "run.json").write_text(json.dumps({**info, "n_jobs": n, "status": "complete"}))
    return n, seconds


def time_report(
    run_dir: Path, repeats: int = 3, ci: float | None = None
) -> tuple[tuple[float, float], tuple[float, float]]:
    """Median (wall, CPU) of ``regbench report RUN [--ci CI]`` as a process, and (wall, CPU) of
    ``api.report`` in this process."""
    exe = [REGBENCH, "report", str(run_dir), *([] if ci is None else ["--ci", str(ci)])]
    walls, cpus = [], []
    for _ in range(repeats):
        clock = Clock()
        subprocess.run(exe, check=True, stdout=subprocess.DEVNULL)
        wall, cpu = clock.read()
        walls.append(wall)
        cpus.append(cpu)
    clock = Clock()
    api.report([run_dir], ci=ci)
    return (statistics.median(walls), statistics.median(cpus)), clock.read()


def rate(n: int, seconds: tuple[float, float], unit: str) -> str:
    wall, cpu = seconds
    return f"{wall:.1f} s wall = {n / wall:.0f} {unit}/s ({cpu:.1f} s CPU = {n / cpu:.0f} {unit}/s)"


def measure(run_dir: Path, label: str) -> None:
    with RecordStore(run_dir / "records.sqlite") as store:
        n = len(store)
    size = (run_dir / "records.sqlite").stat().st_size / 2**20
    for ci in (None, 0.0):
        (cli, cli_cpu), (inproc, inproc_cpu) = time_report(run_dir, ci=ci)
        flag = " --ci 0" if ci == 0 else ""
        print(
            f"{label}: {n} records, store {size:.0f} MiB; `regbench report{flag}` {cli:.2f} s wall "
            f"({cli_cpu:.2f} s CPU), api.report {inproc:.2f} s wall ({inproc_cpu:.2f} s CPU)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--jobs", type=int, default=10_000, help="jobs of the real run (default 10000)")
    parser.add_argument("--synth", type=int, default=0, help="also synthesise a store of this many records")
    parser.add_argument("--reuse", type=Path, help="an existing run folder instead of a new run")
    parser.add_argument("--keep", type=Path, help="keep the folders here (default: a temporary folder)")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="regbench-scale-"))
    try:
        if args.reuse:
            run_dir = args.reuse
        else:
            run_dir, seconds = run_jobs(args.jobs, root / "run")
            print(f"run: {args.jobs} jobs end to end in {rate(args.jobs, seconds, 'jobs')}")
        records = read_records(run_dir)
        info = json.loads((run_dir / "run.json").read_text())
        n, seconds = write_store(iter(records), root / "copy", info)
        print(f"write: {n} records through RecordStore.add in {rate(n, seconds, 'records')}")
        measure(run_dir, "report of the run")
        if args.synth:
            n, seconds = write_store(synthesised(records, args.synth), root / "synth", info)
            print(f"write (synthesised): {n} records in {rate(n, seconds, 'records')}")
            measure(root / "synth", "report of the synthesised store")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
