"""The ``gsfilter`` preprocessing stage: :func:`regbench.cleaning.gsfilter` on one cloud of a pair.

It keeps the points the filter keeps and reports, per side, the kept fraction, its time, the pseudo-label
and training facts and, when the cloud has ground-truth classes (the ``gs_class`` attribute), the cleaning
scores — each becomes a record metric ``gs_NAME_SIDE`` (e.g. ``gs_iou_source``). regbench.cleaning (and
torch) load on first use, so runs without the stage do not pay for them.
"""

from __future__ import annotations

import time
from typing import Any

from regbench.harness.spec.stage_context import StageContext
from regbench.types import PointCloud


def gsfilter_stage(
    cloud: PointCloud,
    *,
    context: StageContext,
    ground: bool = True,
    labels: bool = True,
    mlp: bool = True,
    connect: bool = True,
    ceil: bool = True,
    features: str = "auto",
    k: int = 20,
    connect_radius: float = 5.0,
    min_ratio: float = 0.006,
    ceil_cover: float = 0.05,
    max_train: int = 10000,
    batch: int = 1024,
    lr: float = 0.001,
    epochs: int = 50,
    device: str = "cpu",
) -> tuple[PointCloud, dict[str, float]]:
    """Clean ``cloud`` (switches and lengths as :class:`regbench.cleaning.GSFilterConfig`: lengths are
    multiples of the cloud's point spacing) and report what was done (module docstring)."""
    from regbench.cleaning import GSFilterConfig, cleaning_scores, gsfilter
    from regbench.gaussians import GS_CLASS, is_primary

    cfg = GSFilterConfig(
        ground=ground, labels=labels, mlp=mlp, connect=connect, ceil=ceil, features=features, k=k,
        connect_radius=connect_radius, min_ratio=min_ratio, ceil_cover=ceil_cover, max_train=max_train,
        batch=batch, lr=lr, epochs=epochs, device=device,
    )  # fmt: skip
    t0 = time.perf_counter()
    result = gsfilter(cloud, cfg, rng=context.rng, camera_centres=context.cameras)
    seconds = time.perf_counter() - t0
    values: dict[str, Any] = {
        "gs_time": seconds,
        "gs_kept": float(result.keep.mean()),
        "gs_features": result.n_features,
        "gs_spacing": result.frame.spacing,
        "gs_ground_inliers": result.frame.inlier_ratio,
        "gs_ambiguous": result.counts["ambiguous"] / len(cloud),
        "gs_ceiling_found": float(result.ceiling_m is not None),
    }
    if result.train is not None:
        values |= {"gs_n_train": result.train.n_train, "gs_batch": result.train.batch,
                   "gs_epochs": result.train.epochs_run}  # fmt: skip
    classes = cloud.attributes.get(GS_CLASS)
    if classes is not None:
        scores = cleaning_scores(result.keep, is_primary(classes))
        values |= {f"gs_{name}": v for name, v in scores.items() if name != "kept"}
    return cloud.subset(result.keep), values
