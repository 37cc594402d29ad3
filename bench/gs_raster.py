"""Forward + backward time of the windowed-pair Gaussian rasteriser (docs/algorithms.md §6.5).

    python bench/gs_raster.py                       # 128×128, one Gaussian per pixel (16384), 5 repeats
    python bench/gs_raster.py --size 128 --repeats 9 --threads 2 --dtype float64

The scene: a 128×128 RGB-D view of a textured, tilted plane at ~2 m (f = 1.1 · size px), one Gaussian per
pixel as GRPA builds them (opacity 0.5, r₃D = d/f̄), rendered into a second camera 3° and 10 cm away; the
backward pass is taken w.r.t. the pose twist ξ and the photometric (α, β). Prints the pair count and the
median forward and forward+backward seconds over the repeats (after one warm-up). The notes' target is
~0.1–0.3 s per forward+backward on 2 cores; on a shared, loaded machine the numbers are upper bounds.
Measured on a nearly idle 2-core machine (load 0.8), float32, 2 threads: 626k pairs, forward 0.21 s,
forward+backward 0.41 s. On a busy one (load ~5) a forward+backward of a real SUN3D 128×128 frame
(567k pairs) took 2.1 s at 2 threads and 1.0 s at 1: every parallel op waits for the slower thread.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from regbench.methods._gs.gaussians import from_rgbd
from regbench.methods._gs.raster import rasterize
from regbench.methods._gs.refine import adapt
from regbench.methods._lk.se3 import se3_exp


def plane_view(size: int, dtype: torch.dtype, device: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(rgb (S, S, 3), depth (S, S) metres, K (3, 3)) of a tilted textured plane, z = 2 + 0.3 x − 0.2 y."""
    f = 1.1 * size
    K = torch.tensor([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]], dtype=dtype, device=device)
    v, u = np.mgrid[0:size, 0:size].astype(float)
    rx, ry = (u - (size - 1) / 2) / f, (v - (size - 1) / 2) / f
    depth = 2.0 / (1 - 0.3 * rx + 0.2 * ry)
    x, y = rx * depth, ry * depth
    rgb = np.stack(
        (0.5 + 0.4 * np.sin(20 * x), 0.5 + 0.4 * np.cos(17 * y), 0.5 + 0.3 * np.sin(9 * (x + y))), -1
    )
    as_t = lambda a: torch.tensor(a, dtype=dtype, device=device)  # noqa: E731
    return as_t(rgb), as_t(depth), K


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    rgb, depth, K = plane_view(args.size, dtype, args.device)
    g = from_rgbd(rgb, depth, K)
    xi0 = torch.tensor([0.02, -0.045, 0.01, 0.1, 0.02, 0.03], dtype=torch.float64, device=args.device)

    def step(backward: bool) -> int:
        xi = xi0.clone().requires_grad_(backward)
        ab = torch.zeros(2, dtype=dtype, device=args.device, requires_grad=backward)
        out = rasterize(g, K, args.size, args.size, T=se3_exp(xi).to(dtype))
        loss = (adapt(out.color, ab[0], ab[1]) - rgb).abs().mean() + (out.depth - depth).abs().mean()
        if backward:
            loss.backward()
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        return out.n_pairs

    n_pairs = step(True)  # warm-up
    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.repeats):
        for backward in (False, True):
            start = time.perf_counter()
            step(backward)
            times[backward].append(time.perf_counter() - start)
    print(
        f"size {args.size}x{args.size}  gaussians {len(g)}  pairs {n_pairs}  dtype {args.dtype}  "
        f"threads {args.threads}  device {args.device}"
    )
    print(f"forward           median {statistics.median(times[False]):.3f} s  min {min(times[False]):.3f} s")
    print(f"forward+backward  median {statistics.median(times[True]):.3f} s  min {min(times[True]):.3f} s")


if __name__ == "__main__":
    main()
