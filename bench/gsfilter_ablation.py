"""The gsfilter ablation on gs-scenes (docs/algorithms.md §9): full filter and each switch off, on the
source cloud of one pair (default e1-to-e0) of several seeds, 3DGS (7 features) and plain SfM (5 features).

    python bench/gsfilter_ablation.py --seeds 0 1 --floaters 0.1
    python bench/gsfilter_ablation.py --seeds 5 6 --ceiling 0.02 --ceiling-rise 12 --kind 3dgs --per-cloud
    python bench/gsfilter_ablation.py --seeds 0 1 2 7 8 9 --kind 3dgs --variants full --min-ratio 0.01

Generator options not given keep gs-scenes' defaults. ``--min-ratio`` sets connectivity's ratio (keep
components ≥ that share of the largest) for every variant, so the fitting grid of docs §9.4.5 can be
rerun. Prints one Markdown table per kind (mean over the clouds), with the kept share of each noise class
(``floater``, ``sky``, ``ceiling``: 0 % = all removed); ``--per-cloud`` adds one row per cloud and variant
with the ceiling cut found (m above ground, ``-`` none).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from regbench.cleaning import GSFilterConfig, ablation_table, cleaning_scores, gsfilter, markdown_table
from regbench.datasets.gs_scenes import GSScenesDataset
from regbench.gaussians import CEILING, CLASS_NAMES, FLOATER, GS_CLASS, SKY, is_primary

VARIANTS = {
    "full": {},
    "ground=0": {"ground": False},
    "labels=0": {"labels": False},
    "mlp=0": {"mlp": False},
    "connect=0": {"connect": False},
    "ceil=0": {"ceil": False},
}
#: Generator options the command line can set (None: gs-scenes' default).
_GENERATOR = ("points", "floaters", "sky", "ceiling", "site_size", "tilt", "noise", "ceiling_rise")


def _class_kept(keep: np.ndarray, classes: np.ndarray) -> dict[str, str]:
    out = {}
    for c in (FLOATER, SKY, CEILING):
        m = classes == c
        out[CLASS_NAMES[c]] = f"{100 * keep[m].mean():.1f}%" if m.any() else "-"
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--pair", default="e1-to-e0")
    ap.add_argument("--kind", choices=("both", "3dgs", "plain"), default="both")
    ap.add_argument("--variants", nargs="+", choices=tuple(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--per-cloud", action="store_true")
    ap.add_argument("--min-ratio", type=float, default=GSFilterConfig.min_ratio)
    for name in _GENERATOR:
        ap.add_argument("--" + name.replace("_", "-"), type=int if name == "points" else float)
    args = ap.parse_args()
    torch.set_num_threads(1)  # the MLP's small batches run ~2× faster on one thread than on two
    gen = {k: getattr(args, k) for k in _GENERATOR if getattr(args, k) is not None}
    kinds = {"both": (False, True), "3dgs": (False,), "plain": (True,)}[args.kind]
    for plain in kinds:
        rows, per_cloud = [], []
        for seed in args.seeds:
            ds = GSScenesDataset(seed=seed, plain=plain, **gen)
            pair = ds.load(args.pair)
            cloud = pair.source
            cams = np.array([c["position"] for c in pair.extras["source_cameras"]])
            classes = np.asarray(cloud.attributes[GS_CLASS])
            primary = is_primary(classes)
            for name in args.variants:
                t0 = time.perf_counter()
                r = gsfilter(
                    cloud,
                    GSFilterConfig(**VARIANTS[name], min_ratio=args.min_ratio),
                    rng=np.random.default_rng(seed),
                    camera_centres=cams,
                )
                scores = cleaning_scores(r.keep, primary)
                row = {"variant": name, **scores, "time_s": time.perf_counter() - t0}
                row |= _class_kept(r.keep, classes)
                rows.append(row)
                cut = "-" if r.ceiling_m is None else f"{r.ceiling_m:.1f}"
                per_cloud.append(
                    f"| {seed} | {name} | {100 * scores['iou']:.1f}% | {100 * scores['noise_kept']:.1f}% "
                    f"| {row['floater']} | {row['sky']} | {row['ceiling']} | {cut} |"
                )
        table = ablation_table(rows)
        for entry in table:
            mine = [r for r in rows if r["variant"] == entry["variant"]]
            for c in ("floater", "sky", "ceiling"):
                vals = [float(r[c].rstrip("%")) for r in mine if r[c] != "-"]
                entry[c] = f"{np.mean(vals):.1f}%" if vals else "-"
            entry["time_s"] = f"{np.mean([r['time_s'] for r in mine]):.1f}"
        print(
            f"\n{'plain SfM, 5 features' if plain else '3DGS, 7 features'}; seeds {args.seeds}, pair "
            f"{args.pair}, generator {gen or 'defaults'}, min_ratio {args.min_ratio}"
        )
        print(markdown_table(table))
        if args.per_cloud:
            print("\n| seed | variant | IoU | noise_kept | floater | sky | ceiling | cut_m |")
            print("|---|---|---|---|---|---|---|---|")
            print("\n".join(per_cloud))


if __name__ == "__main__":
    main()
