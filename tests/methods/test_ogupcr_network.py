"""The learned og-upcr descriptor network and its unsupervised loss (docs/algorithms.md §6.6, §6.10)."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from regbench.datasets.rgbd_rooms import RGBDRoomsDataset
from regbench.methods.ogupcr.matching import top_k_both_ways
from regbench.methods.ogupcr.network import VARIANTS, DescriptorNet, normals_from_depth, parameter_count
from regbench.methods.ogupcr.procrustes import weighted_procrustes
from regbench.methods.ogupcr.unsupervised import (
    LossSettings,
    PairBatch,
    consistency_loss,
    differentiable_matches,
    unsupervised_loss,
)
from regbench.rgbd import RGBDFrame

DEVICES = [
    "cpu",
    pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA")),
]
SMALL = (8, 16, 16)  # widths of a cheap network for the loss tests


@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    """One torch thread: these are many small ops, which two threads on a shared machine slow down ~10×."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@cache
def _pair(seed: int, resolution: int = 32, bin: str = "high") -> tuple[RGBDFrame, RGBDFrame]:
    dataset = RGBDRoomsDataset(bin=bin, pairs=1, resolution=resolution, seed=seed)
    pair = dataset.load(dataset.pair_ids()[0])
    return pair.source_rgbd, pair.target_rgbd


def _batch(seeds: tuple[int, ...], resolution: int = 32, device: str = "cpu") -> PairBatch:
    return PairBatch.from_frames([_pair(s, resolution) for s in seeds], device=device)


def _net(variant: str = "urr", seed: int = 0, widths: tuple[int, int, int] = SMALL) -> DescriptorNet:
    torch.manual_seed(seed)
    return DescriptorNet(variant, widths=widths)


def _random_rgbd(B: int, H: int, W: int, device: str, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(B, H, W, 3, generator=g)
    depth = 0.5 + 3 * torch.rand(B, H, W, generator=g)
    depth[:, :3, :5] = 0.0  # some invalid pixels
    K = torch.tensor([[40.0, 0.0, (W - 1) / 2], [0.0, 50.0, (H - 1) / 2], [0.0, 0.0, 1.0]]).expand(B, 3, 3)
    return rgb.to(device), depth.to(device), K.to(device)


# -- the network -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("variant", VARIANTS)
def test_descriptors_are_unit_32d_float32_per_pixel_on_the_input_device(variant: str, device: str) -> None:
    H, W = 30, 38  # not a multiple of 4: the decoder must meet the encoder's sizes
    rgb, depth, K = _random_rgbd(2, H, W, device)
    net = _net(variant).to(device)
    out = net(rgb, depth, K)
    assert out.shape == (2, 32, H, W) and out.dtype == torch.float32 and out.device.type == device
    norms = torch.linalg.vector_norm(out, dim=1)
    assert torch.allclose(norms, torch.ones_like(norms), atol=1e-5)


def test_the_default_networks_fit_a_16_mb_checkpoint() -> None:
    for variant in VARIANTS:
        net = DescriptorNet(variant)
        assert parameter_count(net) > 1e5 and parameter_count(net) * 4 < 4e6, variant  # ≤ 4 MB of float32


def test_an_unknown_variant_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="kpconv"):
        DescriptorNet("kpconv")


def test_the_variants_see_what_they_claim() -> None:
    """urr-rgb ignores depth; urr and fusion-lite change with it; every variant changes with colour."""
    rgb, depth, K = _random_rgbd(1, 24, 24, "cpu")
    other_depth = depth * 1.5
    other_rgb = rgb.flip(1)
    for variant in VARIANTS:
        net = _net(variant)
        with torch.no_grad():
            base = net(rgb, depth, K)
            d_changed = not torch.equal(base, net(rgb, other_depth, K))
            c_changed = not torch.equal(base, net(other_rgb, depth, K))
        assert c_changed, variant
        assert d_changed == (variant != "urr-rgb"), variant


def test_normals_from_depth_of_a_tilted_plane() -> None:
    """A plane z = 2 + 0.5 x back-projects to normals ∝ (−0.5, 0, 1), turned towards the camera."""
    H, W = 20, 24
    K = torch.tensor([[30.0, 0.0, 11.5], [0.0, 30.0, 9.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
    u = torch.arange(W, dtype=torch.float64)
    # On the ray of column u, x = (u − cx)/fx · z, so z = 2 + 0.5 x gives z = 2 / (1 − 0.5 (u − cx)/fx).
    z = (2.0 / (1.0 - 0.5 * (u - K[0, 2]) / K[0, 0])).expand(H, W).clone()
    z[5, 7] = 0.0
    n = normals_from_depth(z[None], K[None])[0]
    want = torch.tensor([0.5, 0.0, -1.0], dtype=torch.float64) / np.sqrt(1.25)
    inner = n[1:-1, 1:-1].reshape(-1, 3)
    ok = torch.linalg.vector_norm(inner, dim=1) > 0
    assert torch.allclose(inner[ok], want.expand_as(inner[ok]), atol=1e-9)
    # The hole and its four neighbours have no normal; the border has none either.
    assert not n[5, 7].any() and not n[4, 7].any() and not n[5, 8].any() and not n[0].any()
    assert int((~ok).sum()) == 5


@pytest.mark.parametrize("variant", VARIANTS)
def test_the_network_is_deterministic_under_a_seed(variant: str) -> None:
    rgb, depth, K = _random_rgbd(1, 24, 28, "cpu")
    a, b, c = _net(variant, 3), _net(variant, 3), _net(variant, 4)
    with torch.no_grad():
        assert torch.equal(a(rgb, depth, K), b(rgb, depth, K))
        assert not torch.equal(a(rgb, depth, K), c(rgb, depth, K))


def test_loss_and_gradients_are_bitwise_repeatable_under_deterministic_algorithms() -> None:
    batch = _batch((0,))
    previous = torch.are_deterministic_algorithms_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        runs = []
        for _ in range(2):
            net = _net("fusion-lite", 1)
            loss, _ = unsupervised_loss(batch, net, LossSettings(num_corres=64), np.random.default_rng(5))
            loss.backward()
            runs.append((loss.detach(), [p.grad.clone() for p in net.parameters()]))
    finally:
        torch.use_deterministic_algorithms(previous)
    assert torch.equal(runs[0][0], runs[1][0])
    assert all(torch.equal(g0, g1) for g0, g1 in zip(runs[0][1], runs[1][1], strict=True))


@pytest.mark.parametrize(
    "variant,renderer,fit",
    [
        ("urr-rgb", "points", "randomized"),
        ("urr", "gaussians", "procrustes"),
        ("fusion-lite", "points", "procrustes"),
        ("fusion-lite", "gaussians", "randomized"),
    ],
)
def test_gradients_of_the_loss_reach_every_parameter(variant: str, renderer: str, fit: str) -> None:
    net = _net(variant, 2)
    settings = LossSettings(num_corres=64, renderer=renderer, fit=fit)
    loss, parts = unsupervised_loss(_batch((1,)), net, settings, np.random.default_rng(0))
    loss.backward()
    assert torch.isfinite(loss) and float(loss.detach()) > 0
    missing = [n for n, p in net.named_parameters() if p.grad is None or not bool((p.grad != 0).any())]
    assert not missing
    assert all(bool(torch.isfinite(p.grad).all()) for p in net.parameters())
    assert parts["T"].shape == (1, 4, 4) and float(parts["n_matches"]) == 128


# -- the loss's building blocks ---------------------------------------------------------------------------


def test_differentiable_matches_are_the_registrars_selection_with_its_weights() -> None:
    g = torch.Generator().manual_seed(0)
    fp = torch.nn.functional.normalize(torch.randn(300, 8, generator=g), dim=1).requires_grad_()
    fq = torch.nn.functional.normalize(torch.randn(280, 8, generator=g), dim=1).requires_grad_()
    vp, vq = torch.rand(300, generator=g) > 0.2, torch.rand(280, generator=g) > 0.2
    m = differentiable_matches(fp, fq, vp, vq, 40)
    ref = top_k_both_ways(fp.detach(), fq.detach(), vp, vq, 40, "cosine")
    assert torch.equal(m.src, ref.src) and torch.equal(m.tgt, ref.tgt)
    assert torch.allclose(m.weight.detach(), ref.weight, atol=1e-5)
    m.weight.sum().backward()
    assert bool((fp.grad != 0).any()) and bool((fq.grad != 0).any())


def _rigid(rng: np.random.Generator, angle: float, shift: float) -> torch.Tensor:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) / np.sqrt(3) * np.radians(angle)).as_matrix()
    v = rng.normal(size=3)
    T[:3, 3] = shift * v / np.linalg.norm(v)
    return torch.from_numpy(T)


@pytest.mark.parametrize("seed", range(4))
def test_weighted_procrustes_recovers_a_known_pose_exactly(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T = _rigid(rng, 120.0, 2.0)
    p = torch.from_numpy(rng.normal(size=(50, 3)))
    q = p @ T[:3, :3].T + T[:3, 3]
    q[40:] += torch.from_numpy(rng.normal(size=(10, 3)))  # outliers, weighted 0 below
    w = torch.from_numpy(rng.uniform(0.1, 1.0, size=50))
    w[40:] = 0.0
    assert torch.allclose(weighted_procrustes(p, q, w), T, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_weighted_procrustes_gradient_in_the_weights_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    T = _rigid(rng, 60.0, 1.0)
    p = torch.from_numpy(rng.normal(size=(12, 3)))
    q = p @ T[:3, :3].T + T[:3, 3] + 0.1 * torch.from_numpy(rng.normal(size=(12, 3)))
    w = torch.from_numpy(rng.uniform(0.1, 1.0, size=12)).requires_grad_()
    assert torch.autograd.gradcheck(lambda w: weighted_procrustes(p, q, w), (w,), eps=1e-6, atol=1e-7)


@pytest.mark.slow
@pytest.mark.parametrize("renderer", ["points", "gaussians"])
def test_the_rendering_loss_is_lower_at_the_true_pose_than_near_it(renderer: str) -> None:
    """On three high-overlap rooms pairs (64 px) every 5°/5 cm perturbation of T_gt costs ≥ 10 % more.

    Measured on seeds 0–3, the smallest ratio over 3 perturbations: 1.89–2.92 (points), 1.21–1.87
    (Gaussians). At 48 px the Gaussians' margin shrinks to 1.11 on seed 0, hence 64 px.
    """
    settings = LossSettings(renderer=renderer, point_radius=1.0)
    for seed in range(3):
        src, tgt = _pair(seed, 64)
        b = PairBatch.from_frames([(src, tgt)])
        views = (b.rgb_p[0], b.depth_p[0], b.K_p[0], b.rgb_q[0], b.depth_q[0], b.K_q[0])
        at_truth = sum(consistency_loss(*views, b.T_gt[0], settings))
        rng = np.random.default_rng(seed)
        for _ in range(3):
            moved = _rigid(rng, 5.0, 0.05) @ b.T_gt[0]
            assert sum(consistency_loss(*views, moved, settings)) > 1.1 * at_truth, (seed, renderer)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))
def test_a_few_adam_steps_on_one_pair_lower_the_loss(seed: int) -> None:
    """5 Adam steps (lr 1e-4, 32 px) lower the loss, re-evaluated with the same subsets, by ≥ 10 %.

    Measured on seeds 0–7: final / initial 0.59–0.81 (seeds 0–2: 0.59–0.79).
    """
    batch = _batch((seed,))
    net = _net("urr", seed, widths=(16, 32, 48))
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-4)
    settings = LossSettings(num_corres=100, fit="procrustes")
    losses = []
    for step in range(6):
        optimiser.zero_grad()
        loss, _ = unsupervised_loss(batch, net, settings, np.random.default_rng(0))
        losses.append(float(loss.detach()))
        if step < 5:
            loss.backward()
            optimiser.step()
    assert losses[-1] < 0.9 * losses[0], losses


def _garbage_poses(frame: RGBDFrame, rng: np.random.Generator) -> RGBDFrame:
    return dataclasses.replace(frame, T_world_cam=_rigid(rng, 170.0, 50.0).numpy())


@pytest.mark.parametrize("renderer", ["points", "gaussians"])
def test_the_loss_never_reads_a_ground_truth_pose(renderer: str) -> None:
    """Frames with garbage camera poses, and a batch whose T_gt is NaN: the same loss and gradients."""
    pairs = [_pair(0), _pair(2)]
    rng = np.random.default_rng(9)
    garbage = [(_garbage_poses(s, rng), _garbage_poses(t, rng)) for s, t in pairs]
    true_batch = PairBatch.from_frames(pairs)
    bad = PairBatch.from_frames(garbage)
    bad = dataclasses.replace(bad, T_gt=torch.full_like(bad.T_gt, float("nan")))
    assert not torch.allclose(true_batch.T_gt, PairBatch.from_frames(garbage).T_gt)
    settings = LossSettings(num_corres=64, renderer=renderer)
    results = []
    for batch in (true_batch, bad, dataclasses.replace(true_batch, T_gt=None)):
        net = _net("fusion-lite", 7)
        loss, parts = unsupervised_loss(batch, net, settings, np.random.default_rng(3))
        loss.backward()
        results.append((loss.detach(), parts, [p.grad for p in net.parameters()]))
    for loss, parts, grads in results[1:]:
        assert torch.equal(loss, results[0][0])
        assert all(torch.equal(parts[k], results[0][1][k]) for k in parts)
        assert all(torch.equal(a, b) for a, b in zip(grads, results[0][2], strict=True))


def test_a_batch_of_frames_of_two_sizes_is_refused() -> None:
    small, big = _pair(0, 32), _pair(0, 64)
    with pytest.raises(ValueError, match="one size"):
        PairBatch.from_frames([small, big])
