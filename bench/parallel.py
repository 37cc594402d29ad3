"""Throughput of the ``local`` executor: ``--jobs 2 --threads 1`` against ``--jobs 1 --threads 1``.

    python bench/parallel.py                        # icp,fgr on 40 generated pairs of 5000 points, 3 repeats
    python bench/parallel.py --pairs 4 --points 500 --repeats 1     # a quick check that it works

A method-bound run (``icp,fgr`` on generated 5k-point pairs, default perturbation) through the library
(``regbench.harness.api.run``), the two settings interleaved, repeat by repeat, in one process (so both
share the one fork server and the same machine state). For each run:

* **jobs phase**: from the first job handed out to the last record written (``on_start`` → last
  ``on_record``); throughput = jobs / that time. The whole run's wall (planning, worker start-up with each
  registrar's ``setup``, exports) is shown beside it.
* **harness cost per job** (``--jobs 1``): (jobs phase − Σ registrar time − Σ metric time) / jobs, in ms:
  what regbench adds per job — making the pair (generation, perturbation), handing the job to the worker
  and the record back, validating, writing the store. The metric time is measured apart: the same metrics
  recomputed here on the same pairs and estimates.

Targets (issue 11), on an idle machine with ≥ 2 cores: the ratio of throughputs ≥ 1.8. Timings on a busy
machine are upper bounds and say nothing about the ratio.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from regbench.harness import api
from regbench.harness.run.executors import Execution
from regbench.harness.run.plan import prepare
from regbench.harness.run.progress import Silent
from regbench.harness.spec.runspec import RunSpec
from regbench.harness.stats.summaries import load_run
from regbench.metrics import compute_metrics
from regbench.perturb import job_rng


def one_run(spec: RunSpec, jobs: int, out: Path) -> dict[str, Any]:
    """Run ``spec`` with ``jobs`` workers; the jobs-phase and whole-run seconds, and the run folder."""
    marks: dict[str, float] = {}

    class Marks(Silent):  # a progress observer that notes when the jobs start and the last one ends
        def begin(self, total: int, header: str) -> None:
            marks["first"] = time.perf_counter()

        def advance(self, job: Any, record: Any) -> None:
            marks["last"] = time.perf_counter()

    t0 = time.perf_counter()
    result = api.run(spec, out_root=out, execution=Execution(jobs=jobs), progress=Marks())
    wall = time.perf_counter() - t0
    return {"phase": marks["last"] - marks["first"], "wall": wall, "run_dir": result.run_dir}


def metric_seconds(spec: RunSpec, run_dir: Path) -> float:
    """Σ seconds of computing each ok record's metrics again, on the same pairs (as the runner makes them)."""
    prepared = prepare(spec)
    ds, cells = prepared.dataset, {c.canonical(): c for c in prepared.cells}
    taus = spec.taus or ds.default_taus()
    records = load_run(run_dir).records
    pairs: dict[tuple[str, str, int], Any] = {}
    total = 0.0
    for rec in records.itertuples():
        if rec.status != "ok":
            continue
        key = (rec.pair_id, rec.cell, rec.repeat)
        if key not in pairs:
            pairs[key] = cells[rec.cell].apply(ds.load(rec.pair_id), job_rng(spec.seed, *key))
        t0 = time.perf_counter()
        compute_metrics(pairs[key], rec.T_est, taus=taus)
        total += time.perf_counter() - t0
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", default="icp,fgr")
    # 40 pairs: with a dozen, the last pair's two jobs are a tenth of the --jobs 2 phase (measured: ratio
    # 1.72 at 12 pairs, 1.96 at 40, on the same idle 2-core machine).
    parser.add_argument("--pairs", type=int, default=40)
    parser.add_argument("--points", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    spec = RunSpec(methods=args.methods.split(","), pairs=args.pairs, points=args.points, threads=1, seed=1)
    n = len(spec.methods) * args.pairs
    results: dict[int, list[dict[str, Any]]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        api.run(spec, out_root=Path(tmp) / "warm", execution=Execution(jobs=2))  # starts the fork server
        for r in range(args.repeats):
            for jobs in (1, 2):
                res = one_run(spec, jobs, Path(tmp) / f"j{jobs}-r{r}")
                records = load_run(res["run_dir"]).records
                res["register"] = float(records["time_register_s"].sum())
                res["metrics"] = metric_seconds(spec, res["run_dir"]) if jobs == 1 else float("nan")
                results[jobs].append(res)
                print(
                    f"repeat {r} --jobs {jobs}: {n} jobs, phase {res['phase']:.2f} s "
                    f"({n / res['phase']:.2f} jobs/s), run wall {res['wall']:.2f} s, "
                    f"Σ register {res['register']:.2f} s",
                    flush=True,
                )
    throughput = {j: statistics.median(n / res["phase"] for res in rs) for j, rs in results.items()}
    cost = statistics.median((r["phase"] - r["register"] - r["metrics"]) / n for r in results[1])
    print(
        f"\n{args.methods} on {args.pairs} pairs × {args.points} points, --threads 1, {args.repeats} repeats"
    )
    print(f"throughput --jobs 1: {throughput[1]:.2f} jobs/s   --jobs 2: {throughput[2]:.2f} jobs/s")
    print(f"ratio --jobs 2 / --jobs 1: {throughput[2] / throughput[1]:.2f}   (target ≥ 1.8 on 2 idle cores)")
    print(f"harness cost per job at --jobs 1 (phase − Σ register − Σ metrics): {1000 * cost:.1f} ms")


if __name__ == "__main__":
    main()
