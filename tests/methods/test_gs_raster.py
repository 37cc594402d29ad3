"""The Gaussian rasteriser, point renderer and GRPA pose refinement of methods/_gs (docs/algorithms.md §6.5).

References here are written independently of the package: per-pixel loops in numpy over all Gaussians (or
points), each sorting its own contributions by depth and compositing them one by one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from regbench.methods._gs.gaussians import Gaussians, backproject, from_rgbd
from regbench.methods._gs.points import render_points
from regbench.methods._gs.raster import (
    RasterSettings,
    _alpha,
    _window_alpha,
    project,
    rasterize,
    splat_pairs,
    window_grid,
)
from regbench.methods._gs.refine import (
    adapt,
    cross_render,
    inverse_rigid,
    refine_pose,
    render_agreement,
    verdict_of,
)
from regbench.methods._lk.se3 import se3_exp

H, W = 24, 32


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """One intra-op thread: on a loaded 2-core machine torch's OpenMP pool slows these small ops ~10×."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


K_NP = np.array([[30.0, 0.0, 15.5], [0.0, 28.0, 11.5], [0.0, 0.0, 1.0]])


def _k(dtype: torch.dtype = torch.float64, device: str = "cpu") -> torch.Tensor:
    return torch.tensor(K_NP, dtype=dtype, device=device)


def random_gaussians(seed: int, n: int = 300, max_opacity: float = 1.0, near_few: bool = True) -> Gaussians:
    """Gaussians in the right part of the 24×32 frustum at 1–3 m, 2-D stds ~0.4–3.5 px (some hit the cap)."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(1.0, 3.0, n)
    if near_few:
        z[:5] = rng.uniform(0.05, 0.19, 5)  # culled by near = 0.2 m
    u = rng.uniform(9, W + 2, n)  # columns 0–2 stay empty: windows reach at most 6 px
    v = rng.uniform(-2, H + 2, n)
    x = (u - K_NP[0, 2]) / K_NP[0, 0] * z
    y = (v - K_NP[1, 2]) / K_NP[1, 1] * z
    r2d = rng.uniform(0.4, 3.5, n)
    radii = r2d * z / K_NP[0, 0]
    return Gaussians(
        means=torch.tensor(np.stack((x, y, z), 1)),
        colors=torch.tensor(rng.uniform(0, 1, (n, 3))),
        opacities=torch.tensor(rng.uniform(0.3, max_opacity, n)),
        radii=torch.tensor(radii),
    )


def reference_render(g: Gaussians, K: np.ndarray, s: RasterSettings) -> tuple[np.ndarray, ...]:
    """Per-pixel brute force: each Gaussian's α at the pixel, its window rule, depth sort, compositing."""
    mu, col = g.means.numpy(), g.colors.numpy()
    op, r3 = g.opacities.numpy(), g.radii.numpy()
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x, y, z = mu.T
    valid = z > s.near
    u, v = fx * x / z + cx, fy * y / z + cy
    n = len(z)
    conics = np.zeros((n, 2, 2))
    var_max = np.zeros(n)
    for i in range(n):
        if s.exact_ewa:
            J = np.array([[fx / z[i], 0, -fx * x[i] / z[i] ** 2], [0, fy / z[i], -fy * y[i] / z[i] ** 2]])
            cov = r3[i] ** 2 * J @ J.T + s.dilation * np.eye(2)
        else:
            cov = ((0.5 * (fx + fy) * r3[i] / z[i]) ** 2 + s.dilation) * np.eye(2)
        conics[i] = np.linalg.inv(cov)
        var_max[i] = np.linalg.eigvalsh(cov)[-1]
    R = np.minimum(np.ceil(s.support * np.sqrt(var_max)), s.max_radius)
    cu, cv = np.floor(u + 0.5), np.floor(v + 0.5)
    color, depth, sil = np.zeros((H, W, col.shape[1])), np.zeros((H, W)), np.zeros((H, W))
    for py in range(H):
        for px in range(W):
            d = np.stack((px - u, py - v), 1)
            power = -0.5 * np.einsum("ni,nij,nj->n", d, conics, d)
            alpha = np.minimum(s.alpha_max, op * np.exp(power))
            cand = valid & (np.abs(px - cu) <= R) & (np.abs(py - cv) <= R) & (alpha >= s.alpha_min)
            idx = np.nonzero(cand)[0]
            T = 1.0
            for i in idx[np.argsort(z[idx], kind="stable")]:
                test = T * (1 - alpha[i])
                if test < s.t_min:
                    break
                color[py, px] += col[i] * alpha[i] * T
                depth[py, px] += z[i] * alpha[i] * T
                sil[py, px] += alpha[i] * T
                T = test
    return color, depth, sil


@pytest.mark.parametrize(
    "settings",
    [RasterSettings(), RasterSettings(exact_ewa=True), RasterSettings(dilation=0.0, max_radius=4)],
    ids=["isotropic", "exact-ewa", "no-dilation-cap4"],
)
def test_forward_matches_per_pixel_reference(settings: RasterSettings) -> None:
    g = random_gaussians(0)
    out = rasterize(g, _k(), H, W, settings=settings)
    color, depth, sil = reference_render(g, K_NP, settings)
    np.testing.assert_allclose(out.color.numpy(), color, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.depth.numpy(), depth, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.silhouette.numpy(), sil, rtol=0, atol=1e-9)
    # The scene exercises the cut-offs: saturated pixels (T stop), clamped α, and some empty pixels.
    assert sil.max() > 0.999 and (sil == 0).any() and out.silhouette.max() < 1 - 1e-4 + 1e-12
    assert out.n_pairs > 1000


def test_transform_argument_equals_moved_means() -> None:
    g = random_gaussians(1)
    T = se3_exp(torch.tensor([0.02, -0.03, 0.01, 0.05, -0.02, 0.1], dtype=torch.float64))
    a = rasterize(g, _k(), H, W, T=T)
    b = rasterize(g.transformed(T), _k(), H, W)
    assert torch.allclose(a.color, b.color, atol=1e-12) and torch.allclose(a.depth, b.depth, atol=1e-12)


def test_float32_agrees_with_float64() -> None:
    g = random_gaussians(2)
    g32 = Gaussians(g.means.float(), g.colors.float(), g.opacities.float(), g.radii.float())
    a = rasterize(g, _k(), H, W)
    b = rasterize(g32, _k(torch.float32), H, W)
    assert b.color.dtype == torch.float32
    # Pixels whose pair set flips on float32 rounding would differ by far more; none do here.
    assert torch.allclose(b.color.double(), a.color, atol=1e-5)
    assert torch.allclose(b.depth.double(), a.depth, atol=1e-5)


def test_single_gaussian_closed_form_footprint() -> None:
    z, r2d, o = 2.0, 1.5, 0.8
    mu = np.array([0.1, -0.05, z])
    g = Gaussians(
        means=torch.tensor(mu[None]),
        colors=torch.tensor([[0.2, 0.5, 0.9]], dtype=torch.float64),
        opacities=torch.tensor([o], dtype=torch.float64),
        radii=torch.tensor([r2d * z / 29.0], dtype=torch.float64),  # f̄ = (30 + 28) / 2 = 29
    )
    out = rasterize(g, _k(), H, W, settings=RasterSettings(dilation=0.0))
    u = K_NP[0, 0] * mu[0] / z + K_NP[0, 2]
    v = K_NP[1, 1] * mu[1] / z + K_NP[1, 2]
    py, px = np.mgrid[0:H, 0:W]
    alpha = o * np.exp(-((px - u) ** 2 + (py - v) ** 2) / (2 * r2d**2))
    window = (np.abs(px - np.floor(u + 0.5)) <= 5) & (np.abs(py - np.floor(v + 0.5)) <= 5)  # ⌈3 · 1.5⌉
    alpha = np.where(window & (alpha >= 1 / 255), alpha, 0.0)
    np.testing.assert_allclose(out.silhouette.numpy(), alpha, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.depth.numpy(), z * alpha, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.color.numpy(), alpha[..., None] * np.array([0.2, 0.5, 0.9]), atol=1e-12)
    assert float(out.silhouette.max()) == pytest.approx(o * math.exp(-((u - 17) ** 2 + (v - 11) ** 2) / 4.5))


def test_window_radius_cap_truncates_footprint() -> None:
    # σ = 4 px would need R = 12; capped at 6, pixels 7.5 px from the centre stay black though α ≈ 0.09 there.
    g = Gaussians(
        means=torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64),
        colors=torch.ones(1, 3, dtype=torch.float64),
        opacities=torch.tensor([0.5], dtype=torch.float64),
        radii=torch.tensor([4.0 * 2.0 / 29.0], dtype=torch.float64),
    )
    sil = rasterize(g, _k(), H, W, settings=RasterSettings(dilation=0.0)).silhouette.numpy()
    cu, cv = 16, 12  # round(15.5) by floor(x + ½), round(11.5)
    assert sil[cv, cu + 6] > 0.1 and sil[cv, cu + 7] == 0 and sil[cv - 7, cu] == 0
    assert np.count_nonzero(sil) == 13 * 13


def test_near_plane_culls() -> None:
    g = Gaussians(
        means=torch.tensor([[0.0, 0.0, 0.2], [0.0, 0.0, 0.2001]], dtype=torch.float64),
        colors=torch.ones(2, 3, dtype=torch.float64),
        opacities=torch.full((2,), 0.5, dtype=torch.float64),
        radii=torch.full((2,), 0.01, dtype=torch.float64),
    )
    both = rasterize(g, _k(), H, W)
    second = rasterize(Gaussians(g.means[1:], g.colors[1:], g.opacities[1:], g.radii[1:]), _k(), H, W)
    assert torch.equal(both.depth, second.depth) and float(second.silhouette.max()) > 0.1


def _fd_scene() -> tuple[Gaussians, torch.Tensor, torch.Tensor]:
    g = random_gaussians(3, n=200, max_opacity=0.9, near_few=False)
    rng = np.random.default_rng(33)
    w = torch.tensor(rng.normal(size=(H, W, 5)))
    T0 = se3_exp(torch.tensor([0.01, 0.02, -0.01, 0.03, 0.01, -0.05], dtype=torch.float64))
    return g, w, T0


@pytest.mark.parametrize("exact_ewa", [False, True], ids=["isotropic", "exact-ewa"])
def test_gradients_match_central_differences(exact_ewa: bool) -> None:
    """d/d(ξ, α, β) of a random linear functional of colour (adapted), depth and silhouette.

    The scene keeps the discrete choices fixed under the step: opacities ≤ 0.9 (the 0.99 clamp never binds),
    no Gaussian near the cull plane, and the test asserts that the contributing (pixel, Gaussian) pair set —
    window membership, the α ≥ 1/255 cut and the T ≥ 1e-4 stop — is identical at every ±h.
    """
    g, w, T0 = _fd_scene()
    s = RasterSettings(exact_ewa=exact_ewa)
    K = _k()

    def f(params: torch.Tensor) -> torch.Tensor:
        T = se3_exp(params[:6]) @ T0
        out = rasterize(g, K, H, W, T=T, settings=s)
        rgb = adapt(out.color, params[6], params[7])
        return (rgb * w[..., :3]).sum() + (out.depth * w[..., 3]).sum() + (out.silhouette * w[..., 4]).sum()

    x0 = torch.tensor([0.003, -0.002, 0.001, 0.004, 0.002, -0.003, 0.1, 0.05], dtype=torch.float64)
    x = x0.clone().requires_grad_(True)
    f(x).backward()
    grad = x.grad.numpy()
    pairs0 = splat_pairs(g, K, H, W, T=se3_exp(x0[:6]) @ T0, settings=s)
    h = 1e-6
    fd = np.zeros(8)
    for i in range(8):
        e = torch.zeros(8, dtype=torch.float64)
        e[i] = h
        for sign in (1, -1):
            p = splat_pairs(g, K, H, W, T=se3_exp((x0 + sign * e)[:6]) @ T0, settings=s)
            assert torch.equal(p.point, pairs0.point) and torch.equal(p.pixel, pairs0.pixel)
            assert torch.equal(p.alive, pairs0.alive)
        with torch.no_grad():
            fd[i] = (float(f(x0 + e)) - float(f(x0 - e))) / (2 * h)
    assert np.all(np.abs(fd) > 1e-2)  # every derivative is far from 0, so the relative test means something
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=0)


@pytest.mark.parametrize("exact_ewa", [False, True], ids=["isotropic", "exact-ewa"])
def test_fused_backward_equals_autograd(exact_ewa: bool) -> None:
    """rasterize's hand-written compositing backward against plain autograd through splat_pairs' weights:
    the same renders bit for bit, and the same gradients w.r.t. means, colours, opacities and radii to
    rounding, with opacities up to 1 so that the 0.99 clamp binds for some pairs."""
    s = RasterSettings(exact_ewa=exact_ewa)
    rng = np.random.default_rng(11)
    wc, wd, ws = (torch.tensor(rng.normal(size=shape)) for shape in ((H * W, 3), (H * W,), (H * W,)))
    for seed in (0, 1):
        base = random_gaussians(seed, n=300, max_opacity=1.0)
        results = []
        for fused in (True, False):
            leaves = [
                x.clone().requires_grad_(True) for x in (base.means, base.colors, base.opacities, base.radii)
            ]
            g = Gaussians(*leaves)
            if fused:
                out = rasterize(g, _k(), H, W, settings=s)
                color, depth, sil = (
                    out.color.reshape(-1, 3),
                    out.depth.reshape(-1),
                    out.silhouette.reshape(-1),
                )
            else:
                p = splat_pairs(g, _k(), H, W, settings=s)
                zeros = torch.zeros(H * W, dtype=torch.float64)
                color = torch.zeros(H * W, 3, dtype=torch.float64).index_add(
                    0, p.pixel, p.weight[:, None] * p.color
                )
                depth = zeros.index_add(0, p.pixel, p.weight * p.z)
                sil = zeros.index_add(0, p.pixel, p.weight)
            ((color * wc).sum() + (depth * wd).sum() + (sil * ws).sum()).backward()
            results.append(([color.detach(), depth.detach(), sil.detach()], [x.grad for x in leaves]))
        (renders, grads), (renders_ref, grads_ref) = results
        assert all(torch.equal(a, b) for a, b in zip(renders, renders_ref, strict=True))
        assert all(float(b.abs().max()) > 0 for b in grads_ref)
        for a, b in zip(grads, grads_ref, strict=True):
            np.testing.assert_allclose(a.numpy(), b.numpy(), rtol=0, atol=1e-10 * float(b.abs().max()))


@pytest.mark.parametrize("exact_ewa", [False, True], ids=["isotropic", "exact-ewa"])
def test_separable_window_grid_equals_dense_grid(exact_ewa: bool) -> None:
    """The rasteriser decides the windows and the α ≥ alpha_min cut on (N, S) tables broadcast to
    (N, S, S); the dense (N, S²) grid of window_grid and _alpha gives the same mask, and inside the windows
    the same α and pixels, bit for bit (Gaussians near the border and culled ones included)."""
    s = RasterSettings(exact_ewa=exact_ewa)
    for seed in (2, 3):
        g = random_gaussians(seed, n=300, max_opacity=1.0)
        proj = project(g.means, g.radii, _k(), s)
        geometry = torch.cat((proj.uv, proj.conic, proj.z[:, None]), 1)
        keep, raw, rows, cols = _window_alpha(geometry, g.opacities, proj.radius, proj.valid, H, W, s)
        pu, pv, in_window = window_grid(proj.uv, proj.radius, proj.valid, H, W)
        f64 = torch.float64
        alpha = _alpha(geometry[:, None, :5], g.opacities[:, None], pu.to(f64), pv.to(f64), 0.99, exact_ewa)
        n, side = len(g), rows.shape[1]
        dense_keep = in_window & (alpha >= s.alpha_min)
        assert 0 < int(dense_keep.sum()) < int(in_window.sum())  # the cut removes some window pixels
        assert torch.equal(keep.reshape(n, -1), dense_keep)
        inside = torch.clamp(raw, max=s.alpha_max).reshape(n, -1)[in_window]
        assert torch.equal(inside, alpha[in_window])
        assert torch.equal(rows[:, :, None].expand(n, side, side).reshape(n, -1)[in_window], pv[in_window])
        assert torch.equal(cols[:, None, :].expand(n, side, side).reshape(n, -1)[in_window], pu[in_window])


def test_gradients_reach_colours_and_means() -> None:
    g = random_gaussians(4, n=50, max_opacity=0.9, near_few=False)
    means = g.means.clone().requires_grad_(True)
    colors = g.colors.clone().requires_grad_(True)
    out = rasterize(Gaussians(means, colors, g.opacities, g.radii), _k(), H, W)
    (out.color.sum() + out.depth.sum()).backward()
    assert means.grad.abs().sum() > 0 and colors.grad.abs().sum() > 0
    assert torch.isfinite(means.grad).all()


def reference_points(
    pts: np.ndarray, col: np.ndarray, K: np.ndarray, radius: float, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    u = K[0, 0] * pts[:, 0] / pts[:, 2] + K[0, 2]
    v = K[1, 1] * pts[:, 1] / pts[:, 2] + K[1, 2]
    valid = pts[:, 2] > 0.2
    color, depth = np.zeros((H, W, col.shape[1])), np.zeros((H, W))
    cover = np.zeros((H, W), bool)
    most = 0
    for py in range(H):
        for px in range(W):
            d2 = (px - u) ** 2 + (py - v) ** 2
            idx = np.nonzero(valid & (d2 < radius**2))[0]
            most = max(most, len(idx))
            if len(idx) == 0:
                continue
            idx = idx[np.argsort(pts[idx, 2], kind="stable")][:k]
            wgt = np.clip(np.exp(-d2[idx] / radius**2), 0, 0.99)
            color[py, px] = (wgt[:, None] * col[idx]).sum(0) / wgt.sum()
            depth[py, px] = (wgt * pts[idx, 2]).sum() / wgt.sum()
            cover[py, px] = True
    return color, depth, cover, most


def test_point_renderer_matches_reference() -> None:
    rng = np.random.default_rng(5)
    n = 500
    z = rng.uniform(1.0, 3.0, n)
    # Half the points crowd a 6×6 px patch so that some pixels see more than k = 16 of them.
    u = np.where(np.arange(n) < 250, rng.uniform(10, 16, n), rng.uniform(-3, W + 3, n))
    v = np.where(np.arange(n) < 250, rng.uniform(8, 14, n), rng.uniform(-3, H + 3, n))
    z[:4] = 0.1
    pts = np.stack(((u - K_NP[0, 2]) / K_NP[0, 0] * z, (v - K_NP[1, 2]) / K_NP[1, 1] * z, z), 1)
    col = rng.uniform(0, 1, (n, 3))
    out = render_points(torch.tensor(pts), torch.tensor(col), _k(), H, W)
    color, depth, cover, most = reference_points(pts, col, K_NP, 2.0, 16)
    assert most > 30  # the k-nearest truncation is exercised
    assert cover.any() and not cover.all()
    np.testing.assert_array_equal(out.coverage.numpy(), cover)
    np.testing.assert_allclose(out.color.numpy(), color, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.depth.numpy(), depth, rtol=0, atol=1e-9)


# --- refinement on a synthetic textured scene ------------------------------------------------------------

RH, RW = 24, 32
RK = torch.tensor([[29.0, 0.0, 15.5], [0.0, 29.0, 11.5], [0.0, 0.0, 1.0]], dtype=torch.float64)
PLANE_N = np.array([0.15, -0.1, 1.0]) / np.linalg.norm([0.15, -0.1, 1.0])
PLANE_D = 2.2


def texture(X: np.ndarray) -> np.ndarray:
    """Smooth colour texture on the plane: sinusoids of ~0.7–1 m wavelength (≥ 10 px in the 24×32 views)."""
    x, y = X[..., 0], X[..., 1]
    r = 0.5 + 0.25 * np.sin(7 * x + 1.0) + 0.2 * np.cos(6 * y)
    g = 0.5 + 0.3 * np.sin(5 * x - 6 * y)
    b = 0.5 + 0.2 * np.cos(8 * x + 0.5) * np.sin(6 * y + 0.3)
    return np.clip(np.stack((r, g, b), -1), 0, 1)


def view_of_plane(T_cam_world: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Ray-cast the textured plane n·X = d (world = camera P) into a camera, x_cam = T_cam_world x_world."""
    Kn = RK.numpy()
    v, u = np.mgrid[0:RH, 0:RW].astype(float)
    rays = np.stack(((u - Kn[0, 2]) / Kn[0, 0], (v - Kn[1, 2]) / Kn[1, 1], np.ones_like(u)), -1)
    R_wc = T_cam_world[:3, :3].T
    t_wc = -R_wc @ T_cam_world[:3, 3]
    s = (PLANE_D - PLANE_N @ t_wc) / (rays @ R_wc.T @ PLANE_N)  # camera depth along each ray
    X_world = s[..., None] * rays @ R_wc.T + t_wc
    return torch.tensor(texture(X_world)), torch.tensor(s)


def _rigid(rotvec: np.ndarray, t: np.ndarray) -> np.ndarray:
    return se3_exp(torch.tensor(np.concatenate((rotvec, np.zeros(3))))).numpy() @ np.block(
        [[np.eye(3), t[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]
    )


def pose_error(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) of T against T_true."""
    D = T @ np.linalg.inv(T_true)
    angle = math.degrees(math.acos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1)))
    return angle, float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))


T_TRUE = _rigid(np.array([0.02, -0.06, -0.01]), np.array([-0.15, 0.03, 0.05]))  # P-frame → Q-frame


def _scene() -> tuple[torch.Tensor, ...]:
    rgb_p, depth_p = view_of_plane(np.eye(4))
    rgb_q, depth_q = view_of_plane(T_TRUE)
    return rgb_p, depth_p, rgb_q, depth_q


def test_cross_render_at_true_pose_reproduces_views() -> None:
    rgb_p, depth_p, rgb_q, depth_q = _scene()
    gp, gq = from_rgbd(rgb_p, depth_p, RK), from_rgbd(rgb_q, depth_q, RK)
    in_p, in_q = cross_render(gp, gq, torch.tensor(T_TRUE), RK, RK, (RH, RW), (RH, RW))
    # Where P is well covered, the silhouette-normalised render of Q's Gaussians matches P's own depth. With
    # o = 0.5 and ~1.1 px footprints the silhouette of a dense surface saturates near 0.98, hence 0.95 here.
    covered = in_p.silhouette > 0.95
    assert covered.float().mean() > 0.5
    assert torch.allclose(in_p.depth[covered] / in_p.silhouette[covered], depth_p[covered], rtol=2e-2)
    assert (in_q.silhouette > 0.95).float().mean() > 0.5
    # backproject is the inverse of the projection convention: pixel centres at integer (u, v).
    X = backproject(depth_p, RK)
    assert torch.allclose(X[5, 7, 0] / X[5, 7, 2] * 29 + 15.5, torch.tensor(7.0, dtype=torch.float64))
    assert torch.allclose(inverse_rigid(torch.tensor(T_TRUE)), torch.tensor(np.linalg.inv(T_TRUE)))


def scene_point_error(T: np.ndarray, points: np.ndarray) -> float:
    """RMS distance (m) between P's surface points mapped by T and by the true pose.

    On a textured plane, a rotation about an in-plane axis and a translation along the plane move the image
    nearly alike, so rotation and translation errors trade off; the scene-point error measures what counts.
    """
    diff = points @ (T[:3, :3] - T_TRUE[:3, :3]).T + (T[:3, 3] - T_TRUE[:3, 3])
    return float(np.sqrt((diff**2).sum(1).mean()))


def test_refinement_moves_towards_truth() -> None:
    rgb_p, depth_p, rgb_q, depth_q = (x.float() for x in _scene())
    points = backproject(depth_p.double(), RK).reshape(-1, 3).numpy()
    rng = np.random.default_rng(2024)
    improved = 0
    for _ in range(5):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        T0 = _rigid(math.radians(2.0) * axis, 0.02 * direction) @ T_TRUE
        res = refine_pose(rgb_p, depth_p, rgb_q, depth_q, RK, torch.tensor(T0), iterations=20)
        assert res.accepted and res.losses[-1] < res.losses[0]
        assert len(res.losses) == res.iterations + 1 and res.seconds > 0
        # The losses fall overall (Adam is not monotone step by step, so compare the two halves).
        assert np.mean(res.losses[len(res.losses) // 2 :]) < np.mean(res.losses[: len(res.losses) // 2])
        # A 2°/2 cm start is 5–8 cm RMS off at ~2.2 m. The refined poses land at 3–5 cm (0.4–0.7 of the start
        # on this machine): fixed-opacity Gaussians composite with a depth-order bias that leaves a floor.
        after, before = scene_point_error(res.T.numpy(), points), scene_point_error(T0, points)
        print(f"scene-point error {100 * before:.2f} cm -> {100 * after:.2f} cm in {res.seconds:.2f} s")
        if after < 0.8 * before:
            improved += 1
    assert improved >= 4


def test_refinement_guard_returns_initial_pose() -> None:
    rgb_p, depth_p, rgb_q, depth_q = (x.float() for x in _scene())
    T0 = torch.tensor(_rigid(np.array([0.0, 0.03, 0.0]), np.array([0.01, 0.0, 0.0])) @ T_TRUE)
    res = refine_pose(rgb_p, depth_p, rgb_q, depth_q, RK, T0, iterations=0)
    assert not res.accepted and torch.equal(res.T, T0) and res.iterations == 0
    # Absurd learning rates throw the pose far off in one step: the loss rises and the guard keeps T⁰.
    res = refine_pose(rgb_p, depth_p, rgb_q, depth_q, RK, T0, iterations=1, lr_rot=0.5, lr_trans=1.0)
    assert res.losses[-1] >= res.losses[0]
    assert not res.accepted and torch.equal(res.T, T0)


def test_photometric_adaptation_absorbs_exposure_change() -> None:
    rgb_p, depth_p, rgb_q, depth_q = (x.float() for x in _scene())
    dim_q = 0.7 * rgb_q + 0.05  # Q was exposed differently
    res = refine_pose(
        rgb_p, depth_p, dim_q, depth_q, RK, torch.tensor(T_TRUE), iterations=15, per_channel=True
    )
    a_p, _, a_q, _ = res.photometric
    assert a_p.shape == (3,)
    # Q's Gaussians (dim) render into P (bright): exp(α_P) > 1; P's into Q: exp(α_Q) < 1.
    assert bool((a_p > 0).all()) and bool((a_q < 0).all())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu() -> None:
    g = random_gaussians(0)
    cpu = rasterize(g, _k(), H, W)
    gc = Gaussians(g.means.cuda(), g.colors.cuda(), g.opacities.cuda(), g.radii.cuda())
    gpu = rasterize(gc, _k(device="cuda"), H, W)
    assert gpu.color.is_cuda
    assert torch.allclose(gpu.color.cpu(), cpu.color, atol=1e-9)
    assert torch.allclose(gpu.depth.cpu(), cpu.depth, atol=1e-9)
    pts = render_points(g.means.cuda(), g.colors.cuda(), _k(device="cuda"), H, W)
    ref = render_points(g.means, g.colors, _k(), H, W)
    assert torch.allclose(pts.color.cpu(), ref.color, atol=1e-9)
    rgb_p, depth_p, rgb_q, depth_q = (x.cuda().float() for x in _scene())
    res = refine_pose(rgb_p, depth_p, rgb_q, depth_q, RK, torch.tensor(T_TRUE), iterations=3)
    assert res.T.is_cuda and res.T.dtype == torch.float64


def test_grpa_adam_follows_torch_adam() -> None:
    """GRPA's own Adam (no torch.optim: its first use imports torch._dynamo, seconds per process) takes
    the steps torch.optim.Adam takes, over parameter groups with their own learning rates."""
    from regbench.torchops import Adam

    target = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)

    def run(make):
        a = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        b = torch.ones(2, dtype=torch.float64, requires_grad=True)
        opt = make(a, b)
        for _ in range(30):
            opt.zero_grad()
            loss = ((a - target) ** 2).sum() + (b**4).sum() + (a[0] * b[1]).sin()
            loss.backward()
            opt.step()
        return torch.cat((a, b)).detach()

    ours = run(lambda a, b: Adam([([a], 1e-2), ([b], 3e-2)]))
    for foreach in (False, True):
        theirs = run(
            lambda a, b, f=foreach: torch.optim.Adam(
                [{"params": [a], "lr": 1e-2}, {"params": [b], "lr": 3e-2}], foreach=f
            )
        )
        torch.testing.assert_close(ours, theirs, rtol=1e-12, atol=1e-14)
    assert not torch.equal(ours, torch.cat((torch.zeros(3), torch.ones(2))).double())  # it moved
    # The L2 weight decay of `regbench train` (torch's: λ·p added to the gradient).
    decayed = run(lambda a, b: Adam([([a, b], 1e-2)], weight_decay=0.05))
    theirs = run(lambda a, b: torch.optim.Adam([a, b], lr=1e-2, weight_decay=0.05))
    torch.testing.assert_close(decayed, theirs, rtol=1e-12, atol=1e-14)
    assert not torch.allclose(decayed, run(lambda a, b: Adam([([a, b], 1e-2)])))  # and it acts


def test_refinement_from_views_that_do_not_overlap_returns_initial_pose() -> None:
    """A start so wrong that neither view lands in the other (empty masks) is rejected, not a crash."""
    rgb_p, depth_p, rgb_q, depth_q = (x.float() for x in _scene())
    T0 = torch.tensor(_rigid(np.array([0.0, math.pi / 2, 0.0]), np.array([50.0, 0.0, 0.0])) @ T_TRUE)
    for bounds in ({}, {"min_coverage": 0.05, "max_loss": 1.0, "min_inliers": 0.5}):
        res = refine_pose(rgb_p, depth_p, rgb_q, depth_q, RK, T0, iterations=5, **bounds)
        assert not res.accepted and torch.equal(res.T, T0) and res.iterations == 0
        assert res.coverage_initial == res.coverage_final == 0.0 and res.inliers_final == 0.0
        assert res.verdict == ("no-overlap" if bounds else "no-decrease")


def test_render_agreement_tells_the_true_pose_from_a_wrong_one() -> None:
    """At the true pose most of the plane is covered and agrees in depth; 25 cm along the view axis,
    the coverage stays but hardly a pixel agrees (the tolerance is 3 cm + 3 % of ~2.2 m, ~10 cm)."""
    rgb_p, depth_p, rgb_q, depth_q = _scene()
    gp, gq = from_rgbd(rgb_p, depth_p, RK), from_rgbd(rgb_q, depth_q, RK)
    size = tuple(depth_p.shape)
    coverage, inliers = render_agreement(
        *cross_render(gp, gq, torch.tensor(T_TRUE), RK, RK, size, size), depth_p, depth_q
    )
    assert coverage > 0.6 and inliers > 0.95
    shifted = torch.tensor(_rigid(np.zeros(3), np.array([0.0, 0.0, 0.25])) @ T_TRUE)
    far_cov, far_in = render_agreement(*cross_render(gp, gq, shifted, RK, RK, size, size), depth_p, depth_q)
    assert far_cov > 0.5 and far_in < 0.1


@pytest.mark.parametrize(
    ("losses", "coverage", "inliers", "verdict"),
    [
        ([1.0, 0.4], 0.5, 0.8, "accepted"),
        ([1.0, 0.4], 0.01, 0.8, "no-overlap"),
        ([0.4, 0.4], 0.5, 0.8, "no-decrease"),
        ([1.0, 0.7], 0.5, 0.8, "loss"),
        ([1.0, 0.4], 0.5, 0.3, "inliers"),
    ],
)
def test_each_acceptance_check_can_reject(
    losses: list[float], coverage: float, inliers: float, verdict: str
) -> None:
    assert verdict_of(losses, coverage, inliers, max_loss=0.6, min_inliers=0.5, min_coverage=0.05) == verdict
    # Without bounds only the decrease is checked.
    assert verdict_of(losses, coverage, inliers) == (
        "no-decrease" if verdict == "no-decrease" else "accepted"
    )
