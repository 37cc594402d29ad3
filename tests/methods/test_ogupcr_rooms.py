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

from regbench.datasets.rgbd_rooms import RGBDRoomsDataset
from regbench.methods.ogupcr import OGUPCR
from regbench.types import Pair, Result

from .test_ogupcr_overlap import ro_overlap_errors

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
        # The acceptance bounds hold for GRPA's default 25 steps at 64 px; after FAST's 3 steps the loss is
        # still high (the photometric gains have barely adapted), so only the guard is checked here
        # (the bounds: test_ogupcr_grpa.py).
        full = _run(pair, grpa_max_loss=None, grpa_min_inliers=None, grpa_min_coverage=None)
        d = full.diagnostics
        # The guard: GRPA either lowered L_gs and moved the pose, or kept the OCID pose exactly.
        assert d["grpa_loss_final"] <= d["grpa_loss_initial"] or not d["grpa_accepted"], pair.pair_id
        if d["grpa_accepted"]:
            assert d["grpa_loss_final"] < d["grpa_loss_initial"], pair.pair_id
            changes["grpa"] += _changed(full, ocid)
        else:
            np.testing.assert_array_equal(full.T, ocid.T)
    # A switch need not move every pair (RO's re-weighting may keep the same consensus, GRPA's guard may
    # refuse), but each must move some. Measured at writing: each switch changed both pairs.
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
    true, errors = ro_overlap_errors(src, tgt, _camera_frame_gt(pair), "source")
    assert 0.1 <= true <= 0.45  # a low-overlap pair (the bin's 0.1–0.4, measured on the rendered views)
    assert np.max(np.abs(errors)) < 0.05, f"true overlap {true:.3f}, estimate errors {np.round(errors, 3)}"
