"""Rigid CPD: regbench's ``cpd`` against probreg and pycpd on the same pairs (issue 3, Build item 6).

    python bench/cpd.py                      # 2k, 5k, 10k for all; 20k for ours only
    python bench/cpd.py --sizes 2000,5000 --peers pycpd --repeats 3

Like with like: scale estimation on, w = 0 and exactly 50 iterations for every library (early stops
disabled: the libraries' tolerances mean different things; probreg's fixed-scale branch is wrong and
pycpd always estimates scale). Then our default settings as their own rows. Each row: median time over
the repeats, iterations, time per iteration, rotation error against GT, and the peers' time divided by
ours (like-with-like rows only). A peer that is not installed is skipped with a note; peers run only up
to ``--peer-max`` points (at 20k they need minutes and up to 18 GB).

The pairs: two independent samplings of the conformance fixture (an asymmetric L-bracket, 1 m), the
target moved by 10° about a random axis and 5% of the size, plus Gaussian noise of 0.2% of the size.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from regbench.geometry import axis_angle_rotation, make_transform, random_unit_vector, rotation_error_deg
from regbench.methods.cpd import RigidCPD
from regbench.testing import asymmetric_fixture
from regbench.types import PointCloud

ITERATIONS = 50
Solver = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, int]]  # (source, target) → (R, iterations)


@dataclass
class Row:
    """One table row: a library/settings at one point count, medians over the repeats."""

    n: int
    library: str
    settings: str
    time_s: float
    iterations: int
    rre_deg: float
    like_with_like: bool


def make_pair(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(source (n,3), target (n,3), R_gt (3,3)) in metres."""
    rng = np.random.default_rng(seed)
    T = make_transform(
        axis_angle_rotation(random_unit_vector(rng), np.radians(10.0)), 0.05 * random_unit_vector(rng)
    )
    source = asymmetric_fixture(n, seed=2 * seed + 1).points
    target = asymmetric_fixture(n, seed=2 * seed + 2).transformed(T).points
    return source, target + rng.normal(scale=0.002, size=target.shape), T[:3, :3]


def ours(**params: object) -> Solver:
    def solve(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, int]:
        result = RigidCPD(**params).register(PointCloud(source), PointCloud(target), init=np.eye(4), rng=None)
        return result.T[:3, :3], int(result.iterations or 0)

    return solve


def pycpd_solver() -> Solver:
    pycpd = importlib.import_module("pycpd")

    def solve(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, int]:
        reg = pycpd.RigidRegistration(
            X=target, Y=source.copy(), max_iterations=ITERATIONS, tolerance=0.0, w=0.0
        )
        _, (_, R, _) = reg.register()
        return R.T, reg.iteration  # pycpd: TY = s·Y·R + t with row vectors, so its R is our Rᵀ

    return solve


def probreg_solver() -> Solver:
    cpd = importlib.import_module("probreg.cpd")

    def solve(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, int]:
        calls: list[int] = []
        # tol = −1: |Δq| < −1 never holds, so exactly maxiter iterations run; update_scale is its default.
        res = cpd.registration_cpd(
            source,
            target,
            tf_type_name="rigid",
            w=0.0,
            maxiter=ITERATIONS,
            tol=-1.0,
            callbacks=[lambda _: calls.append(1)],
        )
        return np.asarray(res.transformation.rot), len(calls)

    return solve


def measure(solver: Solver, n: int, repeats: int) -> tuple[float, int, float]:
    """Median time, iterations and median RRE over ``repeats`` pairs of n points."""
    times, errors, iterations = [], [], 0
    for k in range(repeats):
        source, target, R_gt = make_pair(n, seed=k)
        start = time.perf_counter()
        R, iterations = solver(source, target)
        times.append(time.perf_counter() - start)
        errors.append(rotation_error_deg(R, R_gt))
    return statistics.median(times), iterations, statistics.median(errors)


def run(sizes: list[int], peers: list[str], repeats: int, peer_max: int, exact_max: int) -> list[Row]:
    like = {"with_scale": True, "w": 0.0, "tol": 0.0, "max_iter": ITERATIONS}
    available: dict[str, Solver] = {}
    for name, factory in {"pycpd": pycpd_solver, "probreg": probreg_solver}.items():
        if name in peers:
            try:
                available[name] = factory()
            except ImportError as exc:
                print(f"note: {name} is not installed ({exc}); its rows are skipped", file=sys.stderr)
    rows: list[Row] = []
    for n in sizes:
        cases: list[tuple[str, str, Solver, bool]] = [
            ("cpd", "fast, like-with-like", ours(mode="fast", **like), True)
        ]
        if n <= exact_max:
            cases.append(("cpd", "exact, like-with-like", ours(mode="exact", **like), True))
        if n <= peer_max:
            cases += [(name, "like-with-like", solver, True) for name, solver in available.items()]
        cases.append(("cpd", "fast, defaults", ours(), False))
        if n <= exact_max:
            cases.append(("cpd", "exact, defaults", ours(mode="exact"), False))
        for library, settings, solver, lwl in cases:
            t, it, rre = measure(solver, n, repeats)
            rows.append(Row(n, library, settings, t, it, rre, lwl))
            print(f"  {n:>6} {library:<8} {settings:<24} {t:8.2f} s  {rre:.4f}°", file=sys.stderr)
    return rows


def table(rows: list[Row]) -> str:
    """Markdown table with the peers' time / ours on the like-with-like rows."""
    peers = sorted({r.library for r in rows if r.library != "cpd"})
    head = [
        "n",
        "library",
        "settings",
        "median s",
        "iterations",
        "ms / iter",
        "RRE °",
        *[f"{p} / ours" for p in peers],
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        ratios = []
        for p in peers:
            peer = next((q for q in rows if q.library == p and q.n == r.n), None)
            ok = r.library == "cpd" and r.like_with_like and peer is not None
            ratios.append(f"{peer.time_s / r.time_s:.1f}×" if ok and peer else "")
        per_iter = 1000 * r.time_s / max(r.iterations, 1)
        cells = [
            str(r.n),
            r.library,
            r.settings,
            f"{r.time_s:.2f}",
            str(r.iterations),
            f"{per_iter:.1f}",
            f"{r.rre_deg:.4f}",
        ]
        lines.append("| " + " | ".join(cells + ratios) + " |")
    return "\n".join(lines)


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def goals(rows: list[Row]) -> list[str]:
    """The issue's goals, each as a PASS/FAIL line (only those the rows can decide)."""
    out = []
    pick = {(r.n, r.library, r.settings): r for r in rows}
    for n in (5000, 10000):
        fast, exact = (
            pick.get((n, "cpd", "fast, like-with-like")),
            pick.get((n, "cpd", "exact, like-with-like")),
        )
        peer = pick.get((n, "probreg", "like-with-like"))
        if fast and peer:
            ratio = peer.time_s / fast.time_s
            out.append(
                f"{_verdict(ratio >= 10)}: {n} points, fast is {ratio:.1f}× faster than probreg (≥ 10×)"
            )
        if fast and exact:
            d = abs(fast.rre_deg - exact.rre_deg)
            out.append(f"{_verdict(d <= 0.05)}: {n} points, |RRE fast − RRE exact| = {d:.4f}° (≤ 0.05°)")
    default = pick.get((20000, "cpd", "fast, defaults"))
    if default:
        out.append(
            f"{_verdict(default.time_s < 30)}: 20000 points, defaults in {default.time_s:.1f} s (< 30 s)"
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sizes", default="2000,5000,10000,20000", help="point counts, comma-separated")
    parser.add_argument("--peers", default="pycpd,probreg", help="peer libraries to run, comma-separated")
    parser.add_argument("--repeats", type=int, default=1, help="pairs per size (the median is reported)")
    parser.add_argument("--peer-max", type=int, default=10000, help="largest point count the peers run at")
    parser.add_argument(
        "--exact-max", type=int, default=20000, help="largest point count for mode=exact rows"
    )
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    peers = [p for p in args.peers.split(",") if p]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads", file=sys.stderr)
    rows = run(sizes, peers, args.repeats, args.peer_max, args.exact_max)
    print(table(rows))
    print()
    print("\n".join(goals(rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
