"""The gsfilter cleaning on one real reconstruction without labels: what it keeps and what it removes.

    python bench/gsfilter_model.py PATH [--seeds 0 1 2] [--features auto|5|7]

PATH is anything ``regbench.datasets.io.sfm_models.read_model`` reads (a COLMAP text model folder, an
OpenSfM ``reconstruction.json``, a PLY cloud); its camera centres orient the ground normal. Without labels
nothing is scored: the script describes each step's removals (how many points, at what height above the
ground plane, how far from the scene centre, how dense) per seeded run, so a reader can judge them.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from regbench.cleaning import GSFilterConfig, gsfilter
from regbench.cleaning.features import compute_features
from regbench.datasets.io.sfm_models import read_model


def _describe(name: str, mask: np.ndarray, local: np.ndarray, density: np.ndarray, spacing: float) -> str:
    if not mask.any():
        return f"| {name} | 0 | - | - | - |"
    h = local[mask, 2] / spacing
    r = np.linalg.norm(local[mask, :2] - np.median(local[:, :2], axis=0), axis=1) / spacing
    rho = np.median(density[mask]) / np.median(density)
    return (
        f"| {name} | {np.count_nonzero(mask)} | {np.percentile(h, 10):.0f} / {np.median(h):.0f} / "
        f"{np.percentile(h, 90):.0f} | {np.median(r):.0f} | {rho:.2f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("path")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--features", default="auto", choices=("auto", "5", "7"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    model = read_model(args.path)
    cloud = model.points
    cams = np.array([c["position"] for c in model.cameras]) if model.cameras else None
    print(f"{args.path}: {len(cloud)} points, {0 if cams is None else len(cams)} cameras ({model.format})")
    for seed in args.seeds:
        r = gsfilter(
            cloud,
            GSFilterConfig(features=args.features),
            rng=np.random.default_rng(seed),
            camera_centres=cams,
        )
        local = r.frame.local(cloud.points)
        density = compute_features(local, opacity=None, k=20, zh_radius=5 * r.frame.spacing).density
        ceiling = "none" if r.ceiling_m is None else f"{r.ceiling_m:.2f} m"
        print(
            f"\nseed {seed}: {r.n_features} features, spacing {r.frame.spacing:.4g} m, kept "
            f"{r.keep.mean():.1%}; counts {r.counts}; ceiling {ceiling}; cameras at h = "
            f"{'-' if cams is None else np.array2string(r.frame.local(cams)[:, 2], precision=2)} m"
        )
        print("| set | points | h (spacings) p10 / p50 / p90 | radial (spacings) | density / median |")
        print("|---|---|---|---|---|")
        print(_describe("all", np.ones(len(cloud), bool), local, density, r.frame.spacing))
        print(_describe("kept", r.keep, local, density, r.frame.spacing))
        print(_describe("removed", ~r.keep, local, density, r.frame.spacing))
        print(_describe("ground inliers", r.frame.inliers, local, density, r.frame.spacing))


if __name__ == "__main__":
    main()
