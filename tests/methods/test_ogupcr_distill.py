"""og-upcr's label-free distillation (methods/ogupcr/distill.py): pixel pairs from a pose, the InfoNCE loss,
and the teacher poses of a training batch."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from regbench.datasets.rgbd_rooms import RGBDRoomsDataset
from regbench.errors import ConfigError
from regbench.harness.spec.specs import resolve
from regbench.methods.ogupcr.distill import DistillSettings, contrastive_loss, pose_matches
from regbench.methods.ogupcr.learned import _camera_gt, pose_errors

LEARNED_DISTILL = {"descriptors": "learned", "weights": "random", "train_objective": "distill"}
K = torch.tensor([[50.0, 0.0, 15.5], [0.0, 50.0, 11.5], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _random_rigid(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-3, 3, 3)
    return T


def _plane(depth_m: float = 2.0, shape: tuple[int, int] = (24, 32)) -> torch.Tensor:
    return torch.full(shape, depth_m, dtype=torch.float64)


def test_a_sideways_move_shifts_every_pixel_of_a_plane_by_its_disparity() -> None:
    """A fronto-parallel plane at 2 m, the camera Q 0.08 m to the left of P (x_Q = x_P + 0.08): each pixel
    lands fx · 0.08 / 2 = 2 columns to the right; the last two columns leave the image."""
    T = torch.eye(4, dtype=torch.float64)
    T[0, 3] = 0.08
    src, tgt = pose_matches(_plane(), K, _plane(), K, T)
    H, W = 24, 32
    assert src.numel() == H * (W - 2)
    assert torch.equal(tgt, src + 2)  # same row, two columns on
    assert torch.unique(tgt).numel() == tgt.numel()


def test_occluded_and_holed_pixels_are_not_pairs() -> None:
    """Q's depth disagrees (an occluder at 1 m) on one block and is missing on another: neither block's
    pixels pair up; under the identity every other valid pixel pairs with itself."""
    depth_q = _plane()
    depth_q[:5, :5] = 1.0  # a nearer surface hides the plane there
    depth_q[10:15, 10:15] = 0.0  # no depth
    depth_p = _plane()
    depth_p[20:, :] = 0.0  # P's own holes
    src, tgt = pose_matches(depth_p, K, depth_q, K, torch.eye(4, dtype=torch.float64))
    assert torch.equal(src, tgt)
    kept = torch.zeros(24 * 32, dtype=torch.bool)
    kept[src] = True
    grid = kept.view(24, 32)
    assert not grid[:5, :5].any() and not grid[10:15, 10:15].any() and not grid[20:].any()
    assert int(grid.sum()) == 20 * 32 - 25 - 25


def test_the_loss_is_lowest_when_the_positives_share_a_descriptor() -> None:
    """Descriptors where each positive pair is the same random unit vector score far below shuffled ones,
    too few pairs give None, and the loss carries gradients to both views."""
    g = torch.Generator().manual_seed(0)
    n = 400
    fp = torch.nn.functional.normalize(torch.randn(n, 16, generator=g), dim=1).requires_grad_(True)
    src = torch.arange(n)
    tgt = torch.randperm(n, generator=g)
    fq = torch.zeros(n, 16)
    fq[tgt] = fp.detach()
    fq.requires_grad_(True)
    settings = DistillSettings(samples=256)
    matched = contrastive_loss(fp, fq, src, tgt, torch.Generator().manual_seed(1), settings)
    shuffled = contrastive_loss(fp, fq, src, tgt.flip(0), torch.Generator().manual_seed(1), settings)
    assert matched is not None and shuffled is not None
    assert float(matched.detach()) < 0.5 * float(shuffled.detach())
    matched.backward()
    assert fp.grad is not None and fq.grad is not None and float(fp.grad.abs().sum()) > 0
    few = DistillSettings(min_matches=n + 1)
    assert contrastive_loss(fp, fq, src, tgt, torch.Generator().manual_seed(1), few) is None


@pytest.mark.slow
def test_teacher_poses_are_label_free_and_mostly_right_on_rooms() -> None:
    """The training batch's teacher poses come from the frames alone (the pairs' T_gt is never read: the same
    poses with every T_gt replaced) and, over three seeded draws of 4 rooms pairs, most accepted ones lie
    within 5° and 10 cm of the truth; a rejected pose is NaN."""
    accurate, accepted, total = 0, 0, 0
    for seed in (1, 2, 3):
        rooms = RGBDRoomsDataset(pairs=4, seed=seed, resolution=64, rooms=4)
        pairs = [rooms.load(i) for i in rooms.pair_ids()]
        spec = resolve("og-upcr")
        for key, value in LEARNED_DISTILL.items():
            spec.set_param(key, value)
        registrar = spec.build()
        registrar.image_size = 64
        batch = registrar.training_batch(pairs, np.random.default_rng(0))
        garbage = [dataclasses.replace(p, T_gt=_random_rigid(k)) for k, p in enumerate(pairs)]
        again = spec.build()
        again.image_size = 64
        assert torch.equal(
            torch.nan_to_num(again.training_batch(garbage, np.random.default_rng(0)).teacher, 7.0),
            torch.nan_to_num(batch.teacher, 7.0),
        )
        gt = torch.tensor(np.stack([_camera_gt(p) for p in pairs]))
        ok = ~torch.isnan(batch.teacher).any(dim=(1, 2))
        total += len(pairs)
        accepted += int(ok.sum())
        if ok.any():
            _, rre, rte = pose_errors(batch.teacher[ok], gt[ok])
            accurate += int(((rre < 5) & (rte < 0.1)).sum())
    assert accepted >= total // 2
    assert accurate >= 0.8 * accepted


def test_an_unknown_objective_is_refused_by_name() -> None:
    spec = resolve("og-upcr")
    spec.set_param("train_objective", "labels")
    with pytest.raises(ConfigError, match="train_objective: expected one of render, distill, render"):
        spec.build().check_params()
