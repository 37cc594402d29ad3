"""RO: random overlapping-region prediction re-weights the correspondences (docs/algorithms.md §6.4).

N random subsets of the correspondences each give a weighted-SVD pose; a pose under which the clouds
overlap (O ≥ O_thr) rewards its subset's weights by w_r, any other punishes them by 1/w_r.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from regbench.methods.ogupcr.procrustes import weighted_procrustes

OVERLAP_SIDES = ("source", "target", "symmetric")
RO_MODES = ("parallel", "sequential")


def _moved(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ T[:3, :3].T + T[:3, 3]


def overlap_ratio(
    source: np.ndarray, target: np.ndarray, T: np.ndarray, tau: float, side: str = "source"
) -> np.ndarray:
    """Overlap of the clouds under each pose: the fraction of points with a neighbour within ``tau`` (m).

    Args:
        source: (Ns, 3), target: (Nt, 3) valid points in metres; T: (B, 4, 4) poses target ← source.
        side: ``source`` — the share of moved source points near the target (the paper); ``target`` — the
            share of target points near the moved source (the released code); ``symmetric`` — their mean.

    Returns:
        (B,) fractions in [0, 1].
    """
    if side not in OVERLAP_SIDES:
        raise ValueError(f"overlap side must be one of {OVERLAP_SIDES}, got {side!r}")
    out = np.zeros(len(T))
    tgt_tree = cKDTree(target) if side != "target" else None
    for b, Tb in enumerate(np.asarray(T, dtype=np.float64)):
        moved = _moved(Tb, source)
        parts = []
        if tgt_tree is not None:
            d, _ = tgt_tree.query(moved, k=1, distance_upper_bound=tau)
            parts.append(float(np.mean(d < tau)))
        if side != "source":
            d, _ = cKDTree(moved).query(target, k=1, distance_upper_bound=tau)
            parts.append(float(np.mean(d < tau)))
        out[b] = float(np.mean(parts))
    return out


@dataclass(frozen=True)
class ROResult:
    """Outcome of :func:`random_overlap`.

    Attributes:
        weights: (M,) updated correspondence weights.
        overlaps: (N,) overlap of each subset's pose.
        poses: (N, 4, 4) float64 subset poses.
        accepted: (N,) bool, O ≥ O_thr.
        consensus_pose: (4, 4) weighted-SVD pose of all M correspondences under the updated weights.
        consensus_overlap: the overlap under that pose, RO's estimate of the pair's overlap. (The best
            subset's overlap is a maximum over N noisy poses and runs high when the pose that maximises the
            overlap is not the true one.)
    """

    weights: torch.Tensor
    overlaps: np.ndarray
    poses: torch.Tensor
    accepted: np.ndarray
    consensus_pose: torch.Tensor
    consensus_overlap: float

    @property
    def best_overlap(self) -> float:
        """The largest subset overlap (a maximum over noisy poses, so it runs high; see consensus_overlap)."""
        return float(self.overlaps.max())


def random_overlap(
    p: torch.Tensor,
    q: torch.Tensor,
    w: torch.Tensor,
    source: np.ndarray,
    target: np.ndarray,
    rng: np.random.Generator,
    n_subsets: int = 10,
    ratio: float = 0.2,
    tau: float = 0.05,
    threshold: float | None = 0.1,
    reward: float = 2.0,
    side: str = "source",
    mode: str = "parallel",
) -> ROResult:
    """Re-weight M correspondences by the overlap their random subsets imply.

    Args:
        p, q: (M, 3) matched source / target points (m); w: (M,) initial weights.
        source, target: the whole valid clouds (m) the overlap is measured on.
        rng: draws the subsets (on the CPU: every device sees the same ones).
        n_subsets, ratio: N subsets of ⌊ratio · M⌋ indices each, drawn with replacement (as the code does);
            a correspondence drawn twice in one subset is updated once.
        tau, side: as in :func:`overlap_ratio`.
        threshold: O_thr; ``None`` uses the median of the N overlaps (rewards the better half).
        reward: w_r; the penalty is w_p = 1 / w_r.
        mode: ``parallel`` — every subset is fitted with the initial weights, then all updates applied (the
            code); ``sequential`` — each subset is fitted with the weights as updated so far. With the
            median threshold the updates must wait for all N overlaps, so both modes update in parallel.
    """
    if mode not in RO_MODES:
        raise ValueError(f"RO mode must be one of {RO_MODES}, got {mode!r}")
    m = int(p.shape[0])
    size = max(3, int(ratio * m))
    idx = torch.as_tensor(rng.integers(0, m, size=(n_subsets, size)), device=p.device)
    weights = w.clone()
    if mode == "parallel":
        poses = weighted_procrustes(p[idx], q[idx], w[idx])
        overlaps = overlap_ratio(source, target, poses.cpu().numpy(), tau, side)
    else:
        pose_list, overlap_list = [], []
        for n in range(n_subsets):
            pose = weighted_procrustes(p[idx[n]], q[idx[n]], weights[idx[n]])
            overlap_list.append(overlap_ratio(source, target, pose[None].cpu().numpy(), tau, side)[0])
            pose_list.append(pose)
            if threshold is not None:
                weights = _update(weights, idx[n], overlap_list[-1] >= threshold, reward)
        poses, overlaps = torch.stack(pose_list), np.array(overlap_list)
    thr = float(np.median(overlaps)) if threshold is None else float(threshold)
    accepted = overlaps >= thr
    if mode == "parallel" or threshold is None:
        weights = w.clone()
        for n in range(n_subsets):
            weights = _update(weights, idx[n], bool(accepted[n]), reward)
    consensus = weighted_procrustes(p, q, weights)
    consensus_overlap = float(overlap_ratio(source, target, consensus[None].cpu().numpy(), tau, side)[0])
    return ROResult(weights, overlaps, poses, accepted, consensus, consensus_overlap)


def _update(weights: torch.Tensor, members: torch.Tensor, accepted: bool, reward: float) -> torch.Tensor:
    factor = torch.ones_like(weights)
    factor[members] = reward if accepted else 1.0 / reward
    return weights * factor
