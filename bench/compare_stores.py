"""The bit-identical guard of a refactor: write a fixed set of run folders, then compare two such sets.

    python bench/compare_stores.py produce OUT [--checkout DIR] [--regbench EXE] [--skip-studies]
    python bench/compare_stores.py compare A B

``produce`` runs, from ``--checkout`` (default: this repository) with that checkout's ``.venv/bin/regbench``
(or ``--regbench``, or the ``regbench`` on PATH), into ``OUT``:

- ``run``: the default ``regbench run``;
- ``sweep``: a small ``regbench sweep`` (identity and icp, rotation, 2 pairs);
- ``study-NAME``: every ``studies/*.toml --quick`` of the checkout;
- ``resumed``: a run stopped by a real SIGINT (sent to its process group, as Ctrl-C does) after its first
  records, then ``regbench run --resume``; the script fails if the SIGINT did not leave it ``interrupted``.

Every command runs on one core (``--core``, default: the first this process may use): the jobs then get
one thread each. With more, Open3D's ICP sums its correspondences in parallel, in an order that changes
from run to run, and two runs of main differ in the last bits of T_est, inlier_rmse and the metrics
(measured: 10 of 13 stores differ at 2 threads, none at 1), so bit-identity is only defined at 1 thread.

``compare`` pairs the record stores (``records.sqlite``) of two such folders by their path with the
run-folder timestamps taken out, and compares them record by record (``job_key``) and field by field,
metrics per (job, metric, param), and the store's ``meta`` table. It prints one verdict line per store and
exits 1 on any difference, a missing store or a missing/extra record. Only the record fields and metrics
in ``EXCLUDED_*`` below are left out, each with its reason; paths, pids, hosts and the git commit live
in run.json, not in the store, so they need no exclusion. Floats are compared by ``repr`` (bit-identical;
NaN equals NaN).
Everything else in a folder (run.json, CSVs, plots) is not compared: it holds times, paths and argv.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

#: Record columns that legitimately differ between two runs of the same spec on the same machine (measured
#: on main: these four and nothing else). ``seq`` (write order) is compared: every command here runs one
#: job at a time, so a change in it is a change in the order jobs are planned or run.
EXCLUDED_RECORD_FIELDS = {
    "time_setup_s": "wall time of the registrar's setup",
    "time_register_s": "wall time of the registration",
    "time_preprocess_s": "wall time of the preprocessing",
    "stage_times": "per-stage wall times (JSON of seconds)",
}
#: Metrics whose values are wall times: the gsfilter stage records its cleaning time per side.
EXCLUDED_METRICS = {
    "gs_time_source": "wall time of the gsfilter stage on the source",
    "gs_time_target": "wall time of the gsfilter stage on the target",
}
#: The JSON text columns, compared as parsed values (no key of theirs is left out: none holds a time,
#: pid, path or host today; add such a key here, with its reason, if one ever does).
JSON_FIELDS = ("registrar_params", "perturbation", "diagnostics", "meta")
#: Run-folder names start with a UTC timestamp (``20261224T200739Z_label``); stores are paired without it.
TIMESTAMP = re.compile(r"\d{8}T\d{6}Z_")

SWEEP_ARGS = ["--methods", "identity,icp", "--vary", "rotation", "--pairs", "2", "--points", "1000"]
SWEEP_ARGS += ["--bisections", "2", "--ci", "0"]
RESUMED_ARGS = ["--methods", "identity,icp", "--pairs", "8", "--points", "2000", "--ci", "0"]
INTERRUPT_AFTER = 4  # records written before the SIGINT


# ---------------------------------------------------------------------------------------------- produce


def regbench_exe(checkout: Path, given: str | None) -> str:
    """The checkout's own venv's ``regbench`` if it has one, else ``given`` or the one on PATH."""
    if given:
        return given
    own = checkout / ".venv" / "bin" / "regbench"
    return str(own) if own.is_file() else (shutil.which("regbench") or "regbench")


CORE: set[int] = set()  # the one core every command runs on (set by produce)


def _pinned() -> None:
    """In the child before exec: one usable core, so regbench's default thread count is 1."""
    os.sched_setaffinity(0, CORE)


def _run(cmd: list[str], cwd: Path, log: Path) -> None:
    t0 = time.perf_counter()
    with log.open("a") as fh:
        fh.write("$ " + " ".join(cmd) + "\n")
        fh.flush()
        res = subprocess.run(cmd, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, preexec_fn=_pinned)
    print(f"  {time.perf_counter() - t0:6.1f} s  {' '.join(cmd[1:4])} …  rc={res.returncode}", flush=True)
    if res.returncode != 0:
        sys.exit(f"failed (rc {res.returncode}): {' '.join(cmd)}; see {log}")


def _count(store: Path) -> int:
    try:
        with sqlite3.connect(f"file:{store}?mode=ro", uri=True, timeout=1) as db:
            return db.execute("SELECT COUNT(*) FROM records").fetchone()[0]
    except sqlite3.Error:
        return 0


def interrupted_run(exe: str, cwd: Path, out: Path, log: Path) -> None:
    """Start a run, SIGINT its process group after ``INTERRUPT_AFTER`` records, then resume it."""
    cmd = [exe, "run", *RESUMED_ARGS, "--out", str(out), "--label", "resumed", "-q"]
    with log.open("a") as fh:
        fh.write("$ " + " ".join(cmd) + f"  (SIGINT after {INTERRUPT_AFTER} records)\n")
        fh.flush()
        proc = subprocess.Popen(
            cmd, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=_pinned
        )
        deadline = time.monotonic() + 600
        while proc.poll() is None and time.monotonic() < deadline:
            stores = list(out.glob("*/records.sqlite"))
            if stores and _count(stores[0]) >= INTERRUPT_AFTER:
                os.killpg(proc.pid, signal.SIGINT)
                break
            time.sleep(0.05)
        proc.wait(timeout=300)
    run_dir = next(p for p in out.iterdir() if TIMESTAMP.match(p.name) and p.is_dir())
    status = json.loads((run_dir / "run.json").read_text()).get("status")
    print(f"  interrupted after {_count(run_dir / 'records.sqlite')} records: status {status}", flush=True)
    if status != "interrupted":
        sys.exit(f"{run_dir}: the SIGINT left status {status!r}, not 'interrupted' (the run was too quick?)")
    _run([exe, "run", "--resume", str(run_dir), "-q"], cwd, log)


def produce(out: Path, checkout: Path, exe: str, *, studies: bool, core: int | None = None) -> None:
    """Write the guard's run folders into ``out`` (which must not exist yet), every command on ``core``."""
    CORE.clear()
    CORE.add(min(os.sched_getaffinity(0)) if core is None else core)
    out.mkdir(parents=True)
    log = out / "produce.log"
    print(f"producing into {out} with {exe} (cwd {checkout}, core {min(CORE)})", flush=True)
    _run([exe, "run", "--out", str(out / "run"), "-q"], checkout, log)
    _run([exe, "sweep", *SWEEP_ARGS, "--out", str(out / "sweep"), "-q"], checkout, log)
    interrupted_run(exe, checkout, out / "resumed", log)
    for study in sorted((checkout / "studies").glob("*.toml")) if studies else []:
        target = out / f"study-{study.stem}"
        _run([exe, "study", str(study), "--quick", "--ci", "0", "--out", str(target), "-q"], checkout, log)


# ---------------------------------------------------------------------------------------------- compare


def stores_of(folder: Path) -> dict[str, Path]:
    """Every records.sqlite under ``folder`` (symlinks such as ``latest`` not followed), keyed by its
    relative path with the run-folder timestamps removed."""
    found: dict[str, Path] = {}
    for dirpath, _dirs, files in os.walk(folder):  # os.walk does not follow symlinked folders
        if "records.sqlite" in files:
            path = Path(dirpath) / "records.sqlite"
            found[TIMESTAMP.sub("", str(path.relative_to(folder)))] = path
    return found


def _scrub(value: Any) -> Any:
    """A parsed JSON value with its floats as ``repr`` (bit-exact, NaN equal to NaN)."""
    if isinstance(value, dict):
        return {k: _scrub(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_scrub(v) for v in value]
    return repr(value) if isinstance(value, float) else value


def _field(name: str, value: Any) -> Any:
    if name in JSON_FIELDS and isinstance(value, str):
        try:
            return _scrub(json.loads(value))
        except ValueError:
            return value
    return repr(value) if isinstance(value, float) else value


def load_store(path: Path) -> tuple[dict[str, dict[str, Any]], dict[str, list[tuple]], dict[str, str]]:
    """(records by job key with excluded fields dropped, metric rows per job key, meta table)."""
    with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
        db.row_factory = sqlite3.Row
        records = {
            row["job_key"]: {k: _field(k, v) for k, v in dict(row).items() if k not in EXCLUDED_RECORD_FIELDS}
            for row in db.execute("SELECT * FROM records")
        }
        metrics: dict[str, list[tuple]] = {}
        for row in db.execute("SELECT job_key, metric, param, unit, value FROM metrics"):
            if row["metric"] not in EXCLUDED_METRICS:
                metrics.setdefault(row["job_key"], []).append(
                    (row["metric"], repr(row["param"]), row["unit"], repr(row["value"]))
                )
        meta = dict(db.execute("SELECT key, value FROM meta").fetchall())
    return records, {k: sorted(v) for k, v in metrics.items()}, meta


def diff_stores(a: Path, b: Path, limit: int = 5, *, write_order: bool = True) -> list[str]:
    """Differences between two stores, one line each (empty: identical up to the exclusions).

    ``write_order=False`` leaves ``seq`` out: for a killed and resumed run against an uninterrupted one,
    whose records must be equal but whose write order need not be (a resumed sweep plans the rest of
    the interrupted round together with the next magnitudes)."""
    ra, ma, meta_a = load_store(a)
    rb, mb, meta_b = load_store(b)
    out = [f"meta {k}: {meta_a.get(k)!r} != {meta_b.get(k)!r}" for k in sorted(meta_a.keys() | meta_b.keys())
           if meta_a.get(k) != meta_b.get(k)]  # fmt: skip
    out += [f"record only in A: {k}" for k in sorted(ra.keys() - rb.keys())]
    out += [f"record only in B: {k}" for k in sorted(rb.keys() - ra.keys())]
    for key in sorted(ra.keys() & rb.keys()):
        for name in ra[key]:
            if name == "seq" and not write_order:
                continue
            if ra[key][name] != rb[key].get(name):
                out.append(f"{key}: {name}: {str(ra[key][name])[:120]} != {str(rb[key].get(name))[:120]}")
        if ma.get(key, []) != mb.get(key, []):
            left, right = set(ma.get(key, [])), set(mb.get(key, []))
            out.append(f"{key}: metrics: A has {sorted(left - right)[:3]}, B has {sorted(right - left)[:3]}")
    return out


def compare(a: Path, b: Path) -> int:
    """Print one verdict per store; 1 if anything differs or a store is missing on one side."""
    sa, sb = stores_of(a), stores_of(b)
    if not sa and not sb:
        print(f"no records.sqlite under {a} or {b}")
        return 1
    bad = 0
    for name in sorted(sa.keys() | sb.keys()):
        if name not in sa or name not in sb:
            print(f"MISSING    {name}: only in {'A' if name in sa else 'B'}")
            bad += 1
            continue
        diffs = diff_stores(sa[name], sb[name])
        n = len(load_store(sa[name])[0])
        if diffs:
            bad += 1
            print(f"DIFFERENT  {name}: {len(diffs)} difference(s) over {n} records; first: {diffs[0]}")
            for line in diffs[1:5]:
                print(f"           {line}")
        else:
            print(f"IDENTICAL  {name}: {n} records")
    print(f"{'FAIL' if bad else 'OK'}: {bad} of {len(sa.keys() | sb.keys())} store(s) differ")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="mode", required=True)
    p = sub.add_parser("produce", help="write the guard's run folders into OUT")
    p.add_argument("out", type=Path)
    p.add_argument("--checkout", type=Path, default=ROOT, help="repository to run from (its studies/)")
    p.add_argument("--regbench", help="regbench executable (default: CHECKOUT/.venv/bin/regbench)")
    p.add_argument("--skip-studies", action="store_true", help="leave out the studies (a quick check)")
    p.add_argument("--core", type=int, help="the core every command runs on (default: the first usable)")
    c = sub.add_parser("compare", help="compare the record stores of two produced folders")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = parser.parse_args(argv)
    if args.mode == "compare":
        return compare(args.a, args.b)
    checkout = args.checkout.resolve()
    t0 = time.perf_counter()
    exe = regbench_exe(checkout, args.regbench)
    produce(args.out.resolve(), checkout, exe, studies=not args.skip_studies, core=args.core)
    print(f"produced in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
