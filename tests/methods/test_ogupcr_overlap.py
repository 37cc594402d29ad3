"""RO's overlap estimate against the true overlap of real RGB-D pairs (docs/algorithms.md §6.4)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from regbench.methods.ogupcr.overlap import overlap_ratio, random_overlap
from regbench.rgbd import RGBDFrame, relative_pose

from .ogupcr_frames import sun3d


def _valid(frame: RGBDFrame) -> np.ndarray:
    return frame.camera_points()[frame.valid.reshape(-1)]


def ro_overlap_errors(src: np.ndarray, tgt: np.ndarray, G: np.ndarray, side: str, tau: float = 0.05):
    """(true overlap under the (4, 4) GT motion G, RO's estimate − true over 5 seeds) for (N, 3) source and
    (M, 3) target camera points, from 400 correspondences with known GT inliers: 85 % are a source point
    in the overlap and its GT position plus 5 mm noise, with Lowe-like high weights, 15 % random pairs with
    low weights. The target's nearest point is not used: a real GT pose is itself a few cm off, and the
    overlap is defined under it."""
    true = overlap_ratio(src, tgt, G[None], tau, side)[0]
    moved = src @ G[:3, :3].T + G[:3, 3]
    dist, _ = cKDTree(tgt).query(moved)
    overlapping = np.flatnonzero(dist < tau)
    errors = []
    for seed in range(5):
        rng = np.random.default_rng(seed)
        n_in = 340
        i_in = rng.choice(overlapping, n_in)
        p = np.concatenate([src[i_in], src[rng.integers(0, len(src), 60)]])
        q_in = moved[i_in] + rng.normal(scale=0.005, size=(n_in, 3))
        q = np.concatenate([q_in, tgt[rng.integers(0, len(tgt), 60)]])
        w = np.concatenate([rng.uniform(0.5, 1.0, n_in), rng.uniform(0.0, 0.05, 60)])
        ro = random_overlap(
            torch.from_numpy(p), torch.from_numpy(q), torch.from_numpy(w), src, tgt, rng, tau=tau, side=side
        )
        errors.append(ro.consensus_overlap - true)
    return true, np.array(errors)


@pytest.mark.parametrize(("a", "b"), [(0, 2), (0, 116)])
@pytest.mark.parametrize("side", ["source", "target"])
def test_ro_overlap_estimate_is_within_5_points_of_the_true_overlap(a: int, b: int, side: str) -> None:
    src_f, tgt_f = sun3d(a), sun3d(b)  # 128×128: point spacing (~2.7 cm) below τ
    true, errors = ro_overlap_errors(_valid(src_f), _valid(tgt_f), relative_pose(src_f, tgt_f), side)
    assert np.max(np.abs(errors)) < 0.05, f"true overlap {true:.3f}, estimate errors {np.round(errors, 3)}"
