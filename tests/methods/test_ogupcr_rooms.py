"""og-upcr's switches, GRPA's guard and RO's overlap estimate on a fixed low-overlap ``rgbd-rooms`` set.

The same checks as on the real SUN3D pairs (test_ogupcr.py, test_ogupcr_overlap.py), here on generated views
with exact ground truth and the photometric inconsistency on, so they run without the shared data. The set is
fixed: seed 0 of the low bin (15–45°, 0.3–1 m, overlap 0.1–0.4). Frames are 64×64 for the switches (GRPA
3 steps at 32 px, as in test_ogupcr.py) and 128×128 for the overlap estimate (point spacing below τ).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
import torch

from regbench.datasets.rgbd_rooms import RGBDRoomsDataset
from regbench.geometry import nn_tree
from regbench.methods.ogupcr import OGUPCR
from regbench.methods.ogupcr.overlap import overlap_ratio, random_overlap
from regbench.types import Pair, Result

FAST = {"image_size": 64, "voxel_size": 0.05, "grpa_iterations": 3, "grpa_size": 32}
LOW_SET = 4  # pairs of the fixed set (the switch test takes the first two: ~3 s of one core per pair)


@cache
def _low_pairs(resolution: int) -> tuple[Pair, ...]:
    dataset = RGBDRoomsDataset(bin="low", pairs=LOW_SET, resolution=resolution, photometric=True, seed=0)
    return tuple(dataset.load(pair_id) for pair_id in dataset.pair_ids())


def _run(pair: Pair, **params: object) -> Result:
    reg = OGUPCR(**{**FAST, **params})  # type: ignore[arg-type]
    reg.check_params()
    reg.setup("cpu")
    assert pair.source_rgbd is not None and pair.target_rgbd is not None
    return reg.register_rgbd(
        pair.source,
        pair.target,
        pair.source_rgbd,
        pair.target_rgbd,
        init=np.eye(4),
        rng=np.random.default_rng(0),
    )


def _changed(a: Result, b: Result) -> bool:
    return not np.allclose(a.T, b.T, atol=1e-6)


@pytest.mark.slow
def test_each_switch_changes_the_result_and_grpa_keeps_its_guard_on_the_low_rooms_set() -> None:
    changes = {"ro": 0, "gl": 0, "grpa": 0}
    for pair in _low_pairs(64)[:2]:
        ocid = _run(pair, grpa=False)
        changes["ro"] += _changed(ocid, _run(pair, ro=False, grpa=False))
        changes["gl"] += _changed(ocid, _run(pair, gl=False, grpa=False))
        full = _run(pair)
        d = full.diagnostics
        # The guard: GRPA either lowered L_gs and moved the pose, or kept the OCID pose exactly.
        assert d["grpa_loss_final"] <= d["grpa_loss_initial"] or not d["grpa_accepted"], pair.pair_id
        if d["grpa_accepted"]:
            assert d["grpa_loss_final"] < d["grpa_loss_initial"], pair.pair_id
            changes["grpa"] += _changed(full, ocid)
        else:
            np.testing.assert_array_equal(full.T, ocid.T)
    # RO re-weights only when a random subset reaches the overlap threshold, so it need not move every pair.
    assert min(changes.values()) >= 1, f"pairs (of 2) whose estimate each switch changed: {changes}"


def _camera_frame_gt(pair: Pair) -> np.ndarray:
    """The GT motion source camera → target camera (the pair's T_gt is in cloud coordinates)."""
    assert pair.T_gt is not None and pair.source_rgbd is not None and pair.target_rgbd is not None
    return np.linalg.inv(pair.target_rgbd.T_cloud_cam) @ pair.T_gt @ pair.source_rgbd.T_cloud_cam


@pytest.mark.parametrize("index", range(LOW_SET))
def test_ro_overlap_estimate_is_within_5_points_of_the_true_overlap_on_the_low_rooms_set(index: int) -> None:
    pair = _low_pairs(128)[index]
    assert pair.source_rgbd is not None and pair.target_rgbd is not None
    src_f, tgt_f = pair.source_rgbd, pair.target_rgbd
    src = src_f.camera_points()[src_f.valid.reshape(-1)]
    tgt = tgt_f.camera_points()[tgt_f.valid.reshape(-1)]
    G = _camera_frame_gt(pair)
    tau = 0.05
    true = overlap_ratio(src, tgt, G[None], tau, "source")[0]
    moved = src @ G[:3, :3].T + G[:3, 3]
    dist, _ = nn_tree(tgt).query(moved)
    overlapping = np.flatnonzero(dist < tau)
    errors = []
    for seed in range(5):
        rng = np.random.default_rng(seed)
        # 400 correspondences: 85 % GT inliers (an overlapping source point and its GT position plus 5 mm
        # noise) with Lowe-like high weights, 15 % random pairs with low weights.
        n_in = 340
        i_in = rng.choice(overlapping, n_in)
        p = np.concatenate([src[i_in], src[rng.integers(0, len(src), 60)]])
        q = np.concatenate(
            [moved[i_in] + rng.normal(scale=0.005, size=(n_in, 3)), tgt[rng.integers(0, len(tgt), 60)]]
        )
        w = np.concatenate([rng.uniform(0.5, 1.0, n_in), rng.uniform(0.0, 0.05, 60)])
        ro = random_overlap(
            torch.from_numpy(p),
            torch.from_numpy(q),
            torch.from_numpy(w),
            src,
            tgt,
            rng,
            tau=tau,
            side="source",
        )
        errors.append(ro.consensus_overlap - true)
    assert 0.1 <= true <= 0.45  # a low-overlap pair (the bin's 0.1–0.4, measured on the rendered views)
    assert np.max(np.abs(errors)) < 0.05, f"true overlap {true:.3f}, estimate errors {np.round(errors, 3)}"
