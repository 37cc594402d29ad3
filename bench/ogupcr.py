"""Per-stage time of the ``og-upcr`` registrar on real RGB-D pairs (issue 12, item 4).

    python bench/ogupcr.py                          # all on (@full), 128×128, the four SUN3D pairs, both
                                                    # backbones (FPFH ‖ colour and the learned network)
    python bench/ogupcr.py --backbone handcrafted   # the hand-crafted one alone, as before
    python bench/ogupcr.py --preset ocid --threads 2 --repeats 2
    python bench/ogupcr.py --grpa-iterations 10 --grpa-size 64

Reads the SUN3D studyroom frames of the shared data (``$REGBENCH_SHARED_DATA``, else ``../shared/data``
beside the repository; folder ``3dmatch-rgbd-sun3d-studyroom-nvblox``) and exits with a message when they
are absent. Each pair runs ``--repeats`` times with seeds 0, 1, …; the table lists every run's stage
seconds (``descriptors``, ``matching``, ``ro``, ``gl``, ``grpa``), its total and its rotation (°) and
translation (m) errors against the frames' poses, then the median of every column. On a shared, loaded
machine the times are upper bounds. ``--clock process`` reports this process's CPU seconds instead: with
``--threads 1`` on a loaded machine that is closer to what an idle core takes than wall time (it excludes
the time the process waits for the core), though still inflated by the other jobs' cache and memory
traffic, so compare variants only within one session, interleaved.

Measured (@full, 128×128, GRPA 25 steps at 64 px), medians over the four pairs in seconds — descriptors,
matching, ro, gl, grpa, total:
    idle 2-core machine, --threads 2:   2.04  1.30  0.25  0.02  3.74  7.23   (before the fused backward)
    the same, --threads 1:              1.95  1.60  0.15  0.02  3.77  7.73   (likewise)
    (earlier, load 3–5, --threads 1:    2.72  6.19  0.33  0.05  9.00  18.23)
Then the rasteriser's fused compositing backward and FPFH from the shared neighbour query, measured as
``--threads 1 --clock process`` does (CPU seconds) on a shared 2-core machine, pinned to its busier core, the
code before and after run back to back in one session (an earlier pair of runs, at higher load, gave
3.27 2.41 0.29 0.05 6.56 12.47 before and 3.11 2.50 0.30 0.04 5.31 11.30 after):
    before:                             2.18  1.71  0.14  0.02  3.92  8.00
    after:                              1.75  1.71  0.15  0.02  3.11  6.77
Then the next round (matching's top-2 without topk and its padded tile buffers; FPFH's and the colour
histograms' gathers by np.repeat / np.take; the rasteriser's CSR compositing and separable window grid:
every descriptor, match and pose bit-identical), ``--threads 1 --clock process``, the code before and after
interleaved in one sitting on the shared 2-core machine at load 6–7 (another sitting at load 6–10:
3.46 / 3.49 s before, 2.51 / 2.38 s after):
    before, first run:                  0.94  1.00  0.08  0.02  1.59  3.69
    after, first run:                   0.82  0.65  0.08  0.02  1.09  2.67
    before, second run:                 0.89  0.98  0.08  0.01  1.43  3.39
    after, second run:                  0.86  0.65  0.08  0.02  1.00  2.62
RRE/RTE unchanged (0-1 0.47° 0.4 cm, 0-2 0.76° 1.4 cm; the GL failures 0-116 8.27° and 116-422 7.16°).
``--threads 2`` wall on that loaded machine (load 6–7, two threads per op waiting on the slower one) is
far worse and says nothing about an idle one: after 29.56 s median over 8 runs (--repeats 2), before
25.85 s over 4 (run just after it).
Then on the idle 2-core machine (load 1.2, nothing else running), wall seconds, this round's code:
    --threads 2:                        0.94  0.63  0.09  0.02  1.23  2.86   (first pair 3.34: warm-up)
    --threads 1:                        0.81  0.71  0.08  0.02  1.10  2.71
The ≤ 5 s bar (median at ``--threads 2`` on an idle 2-core machine) holds; see docs/algorithms.md §6.5.
Both backbones (``--backbone both``, the default), ``--threads 1`` wall, pinned to one core of the 2-core
machine while its other core trained og-upcr; the shipped checkpoint (the weights' values do not change the
time), medians over the four pairs:
    hand-crafted (@full):               0.84  0.58  0.10  0.01  0.97  2.57
    learned (@learned):                 0.13  0.44  0.08  0.02  1.00  1.64
    ratio learned / hand-crafted:       0.15  0.77  0.82  1.03  1.03  0.64
The network's descriptors cost a seventh of FPFH ‖ colour, matching about three quarters (not explained here);
GRPA is the same code either way.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

from regbench.geometry import rotation_error_deg
from regbench.harness.spec.specs import apply_param_overrides, resolve
from regbench.harness.spec.threads import apply_threads
from regbench.methods.ogupcr.learned import shipped_weights
from regbench.rgbd import RGBDFrame, relative_pose

FOLDER = "3dmatch-rgbd-sun3d-studyroom-nvblox"
PAIRS = ((0, 1), (0, 2), (0, 116), (116, 422))
STAGES = ("descriptors", "matching", "ro", "gl", "grpa")


def shared_root() -> Path:
    env = os.environ.get("REGBENCH_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "data"


def load(root: Path, frame: int) -> RGBDFrame:
    """One SUN3D frame: uint16 mm depth, 8-bit colour, camera-to-world 4×4 pose."""
    stem = root / "seq-01" / f"frame-{frame:06d}"
    rgb = np.asarray(Image.open(f"{stem}.color.png").convert("RGB"), dtype=np.float64) / 255.0
    depth = np.asarray(Image.open(f"{stem}.depth.png"), dtype=np.float64) / 1000.0
    K = np.loadtxt(root / "camera-intrinsics.txt")
    return RGBDFrame(rgb, depth, K, np.loadtxt(f"{stem}.pose.txt"), frame_id=f"{frame:06d}")


def build(label: str, args: argparse.Namespace):
    """The registrar of ``label`` with the run's size, GRPA settings and (learned backbone) weights."""
    spec = resolve(label)
    if "learned" in label and args.weights is not None:
        apply_param_overrides({label: spec}, [f"{label}.weights={args.weights}"])
    reg = spec.build()
    reg.image_size = args.size
    if args.grpa_iterations is not None:
        reg.grpa_iterations = args.grpa_iterations
    if args.grpa_size is not None:
        reg.grpa_size = args.grpa_size
    reg.check_params()
    reg.setup(args.device)
    return reg


def labels(preset: str, backbone: str) -> list[str]:
    """The og-upcr labels to time: ``preset`` on the hand-crafted backbone, on the learned one, or both."""
    learned = "learned" if preset == "full" else f"learned-{preset}"
    if preset.startswith("learned"):
        return [f"og-upcr@{preset}"]
    return {
        "handcrafted": [f"og-upcr@{preset}"],
        "learned": [f"og-upcr@{learned}"],
        "both": [f"og-upcr@{preset}", f"og-upcr@{learned}"],
    }[backbone]


def main() -> int:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    parser.add_argument(
        "--preset", default="full", help="a Table 3 preset: full, baseline, ocid, gl, ro, grpa"
    )
    parser.add_argument(
        "--backbone",
        choices=("handcrafted", "learned", "both"),
        default="both",
        help="both: the preset on FPFH ‖ colour and on the learned net, interleaved per pair, with ratios",
    )
    parser.add_argument(
        "--weights",
        default=None,
        help="the learned backbone's weights: default (the shipped checkpoint), random, or a path; "
        "the times do not depend on them (default: the shipped file, else random)",
    )
    parser.add_argument("--size", type=int, default=128, help="image_size (square, K rescaled)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--grpa-iterations", type=int, default=None)
    parser.add_argument(
        "--grpa-size", type=int, default=None, help="render GRPA at this size (default: preset's)"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--clock",
        choices=("wall", "process"),
        default="wall",
        help="process: CPU seconds of this process instead of wall seconds (see the docstring)",
    )
    args = parser.parse_args()
    if args.clock == "process":
        # The registrar's stage times and the total read time.perf_counter; swap the clock under them.
        time.perf_counter = time.process_time
    root = shared_root() / FOLDER
    if not root.exists():
        print(f"bench/ogupcr.py: the SUN3D frames are not present at {root} (set REGBENCH_SHARED_DATA)")
        return 1
    if args.weights is None and not shipped_weights().is_file():
        args.weights = "random"
    regs = {label: build(label, args) for label in labels(args.preset, args.backbone)}
    apply_threads(args.threads)  # torch, Open3D (FPFH), BLAS/OpenMP pools (all loaded by now), as a run does
    frames = {i: load(root, i).resized(args.size) for i in sorted({i for pair in PAIRS for i in pair})}
    header = f"{'pair':>9} {'seed':>4} " + " ".join(f"{s:>11}" for s in STAGES) + "   total   RRE°    RTE m"
    for label, reg in regs.items():
        weights = f"  weights {reg.weights}" if reg.descriptors == "learned" else ""
        print(
            f"{label}  {args.size}×{args.size}  grpa {reg.grpa_iterations} iterations at "
            f"{reg.grpa_size or args.size} px  threads {args.threads}  device {args.device}  "
            f"clock {args.clock}{weights}"
        )
    print(header)
    rows: dict[str, list[list[float]]] = {label: [] for label in regs}
    for a, b in PAIRS:
        src, tgt = frames[a], frames[b]
        G = relative_pose(src, tgt)
        assert G is not None
        for seed in range(args.repeats):
            for label, reg in regs.items():  # interleaved, so a drift of the machine's speed hits both
                start = time.perf_counter()
                res = reg.register_rgbd(
                    src.to_cloud(), tgt.to_cloud(), src, tgt, init=np.eye(4), rng=np.random.default_rng(seed)
                )
                total = time.perf_counter() - start
                rre = rotation_error_deg(res.T[:3, :3], G[:3, :3])
                rte = float(np.linalg.norm(res.T[:3, 3] - G[:3, 3]))
                row = [res.stage_times.get(s, 0.0) for s in STAGES] + [total, rre, rte]
                rows[label].append(row)
                cells = " ".join(f"{v:11.2f}" for v in row[: len(STAGES)])
                tag = f"  {label}" if len(regs) > 1 else ""
                print(f"{a:>4}-{b:<4} {seed:>4} {cells} {total:7.2f} {rre:6.2f} {rte:8.3f}{tag}", flush=True)
    medians = {label: [statistics.median(col) for col in zip(*r, strict=True)] for label, r in rows.items()}
    print(header)
    for label, med in medians.items():
        cells = " ".join(f"{v:11.2f}" for v in med[: len(STAGES)])
        print(f"{'median':>14} {cells} {med[-3]:7.2f} {med[-2]:6.2f} {med[-1]:8.3f}  {label}")
    if len(medians) == 2:
        (base, base_med), (other, other_med) = medians.items()
        ratios = [
            o / b if b > 0 else float("nan") for o, b in zip(other_med[:-2], base_med[:-2], strict=True)
        ]
        cells = " ".join(f"{v:11.2f}" for v in ratios[: len(STAGES)])
        print(f"{'ratio':>14} {cells} {ratios[-1]:7.2f}  {other} / {base} (median seconds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
