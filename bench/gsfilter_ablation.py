"""The gsfilter ablation on gs-scenes (docs/algorithms.md §9): full filter and each switch off, on the
source cloud of pair e1-to-e0 of several seeds, 3DGS (7 features) and plain SfM (5 features).

    python bench/gsfilter_ablation.py --seeds 0 1 --floaters 0.1

Prints one Markdown table per variant (mean over the clouds) and the per-cloud time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from regbench.cleaning import GSFilterConfig, ablation_table, cleaning_scores, gsfilter, markdown_table
from regbench.datasets.gs_scenes import GSScenesDataset
from regbench.gaussians import GS_CLASS, is_primary

VARIANTS = {
    "full": {},
    "ground=0": {"ground": False},
    "labels=0": {"labels": False},
    "mlp=0": {"mlp": False},
    "connect=0": {"connect": False},
    "ceil=0": {"ceil": False},
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--floaters", type=float, default=0.10)
    ap.add_argument("--points", type=int, default=30000)
    args = ap.parse_args()
    for plain in (False, True):
        rows = []
        for seed in args.seeds:
            ds = GSScenesDataset(seed=seed, plain=plain, floaters=args.floaters, points=args.points)
            pair = ds.load("e1-to-e0")
            cloud = pair.source
            cams = np.array([c["position"] for c in pair.extras["source_cameras"]])
            primary = is_primary(cloud.attributes[GS_CLASS])
            for name, switches in VARIANTS.items():
                t0 = time.perf_counter()
                r = gsfilter(
                    cloud, GSFilterConfig(**switches), rng=np.random.default_rng(seed), camera_centres=cams
                )
                rows.append(
                    {"variant": name, **cleaning_scores(r.keep, primary), "time_s": time.perf_counter() - t0}
                )
        table = ablation_table(rows)
        for entry in table:
            entry["time_s"] = (
                f"{np.mean([r['time_s'] for r in rows if r['variant'] == entry['variant']]):.1f}"
            )
        print(
            f"\n{'plain SfM, 5 features' if plain else '3DGS, 7 features'}; seeds {args.seeds}, "
            f"floaters {args.floaters}, {args.points} points"
        )
        print(markdown_table(table))


if __name__ == "__main__":
    main()
