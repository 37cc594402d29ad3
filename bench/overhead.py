"""regbench's own cost: ``icp``, ``fgr`` and ``cpd`` inside ``regbench run`` beside the direct library call.

    python bench/overhead.py                          # 8000 points, 11 repeats, --threads 1
    python bench/overhead.py --points 20000 --threads 2 --repeats 7

One pair (two independent samplings of the conformance fixture scaled to 3 m, the target moved by 10° and
5 cm, noise 2 mm) is written to a pair list. Then, in one run of this script:

1. **direct**: each method's library call in this process, from numpy arrays, with the registrar's own
   default settings and the same thread count: Open3D's ``registration_icp``; Open3D's voxel/normals/FPFH +
   ``registration_fgr_based_on_feature_matching``; for ``cpd`` (regbench's own torch code, it has no other
   library) the registrar object called directly, outside the harness.
2. **alone**: one ``regbench run --methods icp,fgr,cpd --threads T`` process; its recorded
   ``time_register_s``.
3. **two at once**: two such processes started together (the case that pinning to the first cores broke).

Each cell is the median over the repeats; ``ratio`` = regbench's median / the direct median. The wall column
is each process's whole wall time (start-up included). Run it on an idle machine: the targets are ratio ≤ 1.1
alone and each of two concurrent ``--threads 1`` processes within 1.3× of one alone (on ≥ 2 cores).

Measured on an idle 2-core machine (11 repeats): ratio icp 1.09, fgr 1.02, cpd 1.04; two at once, wall
1.07× and 1.08× of one alone.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from regbench.geometry import axis_angle_rotation, make_transform, random_unit_vector
from regbench.testing import asymmetric_fixture

METHODS = ("icp", "fgr", "cpd")


def write_pair(folder: Path, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Source and target (n,3) in metres, saved with a pair list ``pairs.csv`` (GT included)."""
    rng = np.random.default_rng(7)
    T = make_transform(
        axis_angle_rotation(random_unit_vector(rng), np.radians(10.0)), 0.05 * random_unit_vector(rng)
    )
    source = 3.0 * asymmetric_fixture(n, seed=1).points
    target = 3.0 * asymmetric_fixture(n, seed=2).transformed(T).points + rng.normal(scale=0.002, size=(n, 3))
    np.save(folder / "src.npy", source)
    np.save(folder / "tgt.npy", target)
    gt = " ".join(f"{v:.17g}" for v in T.ravel())
    (folder / "pairs.csv").write_text(f"source,target,gt\nsrc.npy,tgt.npy,{gt}\n")
    return source, target


def direct_calls(threads: int) -> dict[str, Callable[[np.ndarray, np.ndarray], object]]:
    """The library call behind each registrar, with that registrar's default settings."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before the pools start
        os.environ[name] = str(threads)
    import open3d as o3d
    import torch

    from regbench.methods.cpd import RigidCPD
    from regbench.methods.fgr import FastGlobalRegistration
    from regbench.methods.icp import PointToPointICP, unbounded_distance
    from regbench.types import PointCloud

    o3d.utility.set_max_threads(threads)
    torch.set_num_threads(threads)
    reg = o3d.pipelines.registration
    icp, fgr = PointToPointICP(), FastGlobalRegistration()

    def cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))

    def run_icp(source: np.ndarray, target: np.ndarray) -> object:
        distance = icp.max_correspondence_distance
        if distance is None:
            distance = unbounded_distance(PointCloud(source), PointCloud(target), np.eye(4))
        criteria = reg.ICPConvergenceCriteria(icp.relative_fitness, icp.relative_rmse, icp.max_iteration)
        return reg.registration_icp(
            cloud(source),
            cloud(target),
            distance,
            np.eye(4),
            reg.TransformationEstimationPointToPoint(),
            criteria,
        )

    def features(points: np.ndarray) -> tuple[o3d.geometry.PointCloud, object]:
        v = fgr.voxel_size
        down = cloud(points).voxel_down_sample(v)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(fgr.normal_factor * v, fgr.normal_max_nn))
        param = o3d.geometry.KDTreeSearchParamHybrid(fgr.feature_factor * v, fgr.feature_max_nn)
        return down, reg.compute_fpfh_feature(down, param)

    def run_fgr(source: np.ndarray, target: np.ndarray) -> object:
        (s, sf), (t, tf) = features(source), features(target)
        o3d.utility.random.seed(0)
        return reg.registration_fgr_based_on_feature_matching(s, t, sf, tf, fgr.option())

    cpd = RigidCPD()
    cpd.setup("cpu")

    def run_cpd(source: np.ndarray, target: np.ndarray) -> object:
        return cpd.register(
            PointCloud(source), PointCloud(target), init=np.eye(4), rng=np.random.default_rng(0)
        )

    return {"icp": run_icp, "fgr": run_fgr, "cpd": run_cpd}


def time_direct(source: np.ndarray, target: np.ndarray, threads: int, repeats: int) -> dict[str, float]:
    calls = direct_calls(threads)
    medians = {}
    for name in METHODS:
        calls[name](source, target)  # warm-up: first-call costs are not what is compared
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            calls[name](source, target)
            times.append(time.perf_counter() - t0)
        medians[name] = statistics.median(times)
    return medians


def regbench_command(folder: Path, out: Path, threads: int, repeats: int) -> list[str]:
    script = Path(sys.executable).with_name("regbench")
    head = [str(script)] if script.exists() else [sys.executable, "-m", "regbench.cli.main"]
    # --repeats R + 1: the first repeat of each method is its warm-up, as for the direct calls.
    return [
        *head, "run", "--methods", ",".join(METHODS), "--dataset", f"files:{folder / 'pairs.csv'}",
        "--repeats", str(repeats + 1), "--threads", str(threads), "--out", str(out), "--quiet",
    ]  # fmt: skip


def recorded_medians(out: Path) -> dict[str, float]:
    """Median ``time_register_s`` per registrar of the run folder under ``out`` (warm-up repeat dropped)."""
    (run_dir,) = [p for p in out.iterdir() if p.is_dir() and not p.is_symlink()]
    with sqlite3.connect(run_dir / "records.sqlite") as db:
        rows = db.execute("SELECT registrar_label, repeat, time_register_s FROM records").fetchall()
    return {name: statistics.median(t for label, r, t in rows if label == name and r > 0) for name in METHODS}


def run_processes(
    folder: Path, count: int, threads: int, repeats: int
) -> list[tuple[dict[str, float], float]]:
    """Start ``count`` regbench processes together; (recorded medians, wall seconds) for each."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    outs = [Path(tempfile.mkdtemp(dir=folder)) for _ in range(count)]
    t0 = time.perf_counter()
    procs = [
        subprocess.Popen(regbench_command(folder, o, threads, repeats), env=env, stdout=subprocess.DEVNULL)
        for o in outs
    ]
    walls = []
    for proc in procs:
        if proc.wait() != 0:
            sys.exit(f"regbench exited with {proc.returncode}")
        walls.append(time.perf_counter() - t0)
    return [(recorded_medians(o), wall) for o, wall in zip(outs, walls, strict=True)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=8000)
    # 11: medians of 5 swung by ±20% between idle runs, too much for a 1.1 ratio bar.
    parser.add_argument("--repeats", type=int, default=11)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        source, target = write_pair(folder, args.points)
        direct = time_direct(source, target, args.threads, args.repeats)
        alone = run_processes(folder, 1, args.threads, args.repeats)
        both = run_processes(folder, 2, args.threads, args.repeats)
    print(
        f"{args.points} points per cloud, --threads {args.threads}, median of {args.repeats} repeats, "
        f"{os.cpu_count()} cores"
    )
    print(f"{'method':<6} {'direct s':>9} {'alone s':>9} {'ratio':>6} {'2 at once s':>24} {'vs alone':>16}")
    for name in METHODS:
        t_alone = alone[0][0][name]
        pair = [medians[name] for medians, _ in both]
        print(
            f"{name:<6} {direct[name]:>9.4f} {t_alone:>9.4f} {t_alone / direct[name]:>6.2f} "
            f"{pair[0]:>11.4f} {pair[1]:>11.4f} {pair[0] / t_alone:>7.2f} {pair[1] / t_alone:>7.2f}"
        )
    wall_alone = alone[0][1]
    walls = [wall for _, wall in both]
    print(
        f"{'wall':<6} {'':>9} {wall_alone:>9.2f} {'':>6} {walls[0]:>11.2f} {walls[1]:>11.2f} "
        f"{walls[0] / wall_alone:>7.2f} {walls[1] / wall_alone:>7.2f}"
    )


if __name__ == "__main__":
    main()
