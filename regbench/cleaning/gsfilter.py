"""The whole cleaning of seed 002 §4 on one cloud: ground frame → features → pseudo-labels → MLP →
ceiling removal → connectivity, with the ablation switches of :class:`GSFilterConfig`.

:func:`gsfilter` returns which points to keep and what it did; the harness stage ``gsfilter`` wraps it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from regbench.cleaning.classifier import TrainInfo, train_classifier
from regbench.cleaning.features import Features, compute_features
from regbench.cleaning.ground import GroundFrame, ground_frame, level_frame
from regbench.cleaning.pseudo_labels import NEGATIVE, POSITIVE, pseudo_labels, threshold_rule
from regbench.cleaning.structure import ceiling_layer, largest_components
from regbench.errors import InvalidInputError
from regbench.gaussians import OPACITY
from regbench.types import PointCloud


@dataclass(frozen=True)
class GSFilterConfig:
    """Switches and parameters (lengths in multiples of the cloud's spacing unless named in metres).

    Ablation switches (seed 002 §6.2): ``ground`` (RANSAC + PCA plane and local frame; off: world z up,
    ground at the 1st height percentile), ``labels`` (three-way pseudo-labels with ambiguous points left
    out; off: positives against everything else), ``mlp`` (the classifier; off: the seed's multi-feature
    thresholding), ``connect`` (largest radius-graph component), ``ceil`` (ceiling removal).
    """

    ground: bool = True
    labels: bool = True
    mlp: bool = True
    connect: bool = True
    ceil: bool = True
    features: str = "auto"  # auto (7 with opacity, else 5) | 7 | 5
    k: int = 20
    ransac_iterations: int = 500
    zh_radius: float = 5.0  # the seed's 0.5 m sphere at 0.1 m spacing
    min_height: float = 1.0  # the seed's 0.1 m above ground
    connect_radius: float = 5.0  # seed 1.2 (see docs/algorithms.md §9.4: below percolation on random sets)
    min_ratio: float = 0.006  # also keep components ≥ 0.6 % of the largest (docs §9.4; 0: the largest only)
    ceil_cover: float = 0.05
    ceil_band: float = 10.0
    max_train: int = 10000
    batch: int = 1024
    lr: float = 1e-3
    epochs: int = 50
    patience: int = 5
    device: str = "cpu"


@dataclass
class GSFilterResult:
    """What :func:`gsfilter` found.

    Attributes:
        keep: (N,) bool, the points kept (primary).
        frame: the ground frame used.
        n_features: 7 or 5.
        counts: pseudo-label counts (``positive``, ``negative``, ``ambiguous``) and points kept after each
            step (``after_classifier``, ``after_ceiling``, ``after_connect``).
        ceiling_m: the bottom of the ceiling band (ground frame, m), None when none was found or ``ceil`` is
            off.
        train: the MLP's :class:`TrainInfo` (None without the MLP).
        times: seconds per step.
    """

    keep: np.ndarray
    frame: GroundFrame
    n_features: int
    counts: dict[str, int] = field(default_factory=dict)
    ceiling_m: float | None = None
    train: TrainInfo | None = None
    times: dict[str, float] = field(default_factory=dict)


def gsfilter(
    cloud: PointCloud,
    config: GSFilterConfig | None = None,
    *,
    rng: np.random.Generator,
    camera_centres: np.ndarray | None = None,
) -> GSFilterResult:
    """Clean one cloud (docs/algorithms.md §9). Opacity comes from the ``opacity`` attribute when present.

    Args:
        cloud: the cloud (world coordinates, metres), N ≥ 30.
        config: switches and parameters.
        rng: the random stream (RANSAC samples, training subsample, network initialisation).
        camera_centres: optional (C,3) camera positions, used to orient the ground normal.
    """
    cfg = config or GSFilterConfig()
    if len(cloud) < 30:
        raise InvalidInputError(f"gsfilter: needs at least 30 points, got {len(cloud)}")
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    if cfg.ground:
        frame = ground_frame(
            cloud.points, camera_centres=camera_centres, rng=rng, iterations=cfg.ransac_iterations
        )
    else:
        frame = level_frame(cloud.points)
    local = frame.local(cloud.points)
    times["ground"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    opacity = _opacity(cloud, cfg.features)
    tree = cKDTree(local)
    f = compute_features(local, opacity=opacity, k=cfg.k, zh_radius=cfg.zh_radius * frame.spacing, tree=tree)
    times["features"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    labels = pseudo_labels(f, spacing=frame.spacing, min_height=cfg.min_height)
    ground = frame.inliers  # primary by rule: the positive rule excludes ground (docs/algorithms.md §9.3)
    counts = {
        "positive": int(np.count_nonzero(labels == POSITIVE)),
        "negative": int(np.count_nonzero(labels == NEGATIVE)),
        "ambiguous": int(np.count_nonzero((labels != POSITIVE) & (labels != NEGATIVE))),
        "ground": int(np.count_nonzero(ground)),
    }
    train = None
    if cfg.mlp:
        candidates, train = _classify(f, labels, ground, cfg, rng)
    else:
        candidates = threshold_rule(f) | ground
    counts["after_classifier"] = int(np.count_nonzero(candidates))
    times["classify"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    ceiling = None
    if cfg.ceil:
        cut = ceiling_layer(local, candidates, frame.spacing, cover=cfg.ceil_cover, band=cfg.ceil_band)
        ceiling = cut.height
        candidates = candidates & ~cut.drop
    counts["after_ceiling"] = int(np.count_nonzero(candidates))
    if cfg.connect:
        candidates = largest_components(local, candidates, cfg.connect_radius * frame.spacing, cfg.min_ratio)
    counts["after_connect"] = int(np.count_nonzero(candidates))
    times["structure"] = time.perf_counter() - t0
    return GSFilterResult(candidates, frame, len(f.names), counts, ceiling, train, times)


def _opacity(cloud: PointCloud, features: str) -> np.ndarray | None:
    if features not in ("auto", "7", "5"):
        raise InvalidInputError(f"gsfilter: features must be auto, 7 or 5, got {features!r}")
    alpha = cloud.attributes.get(OPACITY)
    if features == "7" and alpha is None:
        raise InvalidInputError("gsfilter: features=7 needs the cloud's opacity attribute (a 3DGS export)")
    return None if features == "5" or alpha is None else np.asarray(alpha, dtype=np.float64)


def _classify(
    f: Features, labels: np.ndarray, ground: np.ndarray, cfg: GSFilterConfig, rng: np.random.Generator
) -> tuple[np.ndarray, TrainInfo | None]:
    """Candidates from the MLP trained on the pseudo-labels (ground points added as positives)."""
    X = f.matrix()
    y = np.where(labels == POSITIVE, 1, np.where(labels == NEGATIVE, 0, -1))
    y[ground] = 1
    if not cfg.labels:  # the naive labels: positives (and ground) against everything else
        y = np.where(y == 1, 1, 0)
    use = y >= 0
    if len(np.unique(y[use])) < 2:  # one class only: nothing to learn; fall back to the labels
        return (y == 1) | ground, None
    clf = train_classifier(
        X[use],
        y[use],
        rng=rng,
        max_train=cfg.max_train,
        batch=cfg.batch,
        lr=cfg.lr,
        epochs=cfg.epochs,
        patience=cfg.patience,
        device=cfg.device,
    )
    return (clf.probability(X) >= 0.5) | ground, clf.info
