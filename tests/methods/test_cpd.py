"""Rigid CPD (``cpd``): pycpd agreement, EM monotonicity, σ² updates, scale, outliers, fast vs exact,
params, conventions and the shared conformance suite."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch

from regbench.errors import ConfigError, InvalidInputError
from regbench.geometry import (
    axis_angle_rotation,
    make_transform,
    random_unit_vector,
    rotation_error_deg,
    transform_points,
    translation_error,
)
from regbench.methods.cpd import RigidCPD
from regbench.methods.cpd.estep import DenseEStep, Posterior, TruncatedEStep, nll_offset
from regbench.methods.cpd.mstep import initial_sigma2, m_step
from regbench.methods.cpd.solver import coarse_index
from regbench.testing import asymmetric_fixture, parametrize_checks, pytest_params
from regbench.types import PointCloud

FACTORIES: dict[str, Callable[[], Any]] = {
    "cpd": RigidCPD,
    "cpd-scale-f64": lambda: RigidCPD(with_scale=True, w=0.0, dtype="float64"),
    "cpd-exact": lambda: RigidCPD(mode="exact"),
}
# The accuracy checks are K-trial statistics (5 × 10 000-point pairs for known_transform, ~6 s of CPU
# per trial for the fast mode on 2 cores), so they run on the default factory only; the variants share its
# code and get the contract checks. Their accuracy has direct tests: test_recovers_a_known_scale (scale on,
# both modes), test_float32_and_float64_agree, test_fast_agrees_with_exact (the exact mode's dense
# 10k × 10k E-steps would cost ~10 s a trial).
ACCURACY = {"identity_pair", "known_transform"}
CHECKS = [
    c for c in parametrize_checks(FACTORIES) if c[0].startswith("cpd:") or c[0].split(":")[1] not in ACCURACY
]
RNG = np.random.default_rng(0)


@pytest.mark.parametrize(("check_id", "check"), pytest_params(CHECKS))
def test_conformance(check_id: str, check: Callable[[], None]) -> None:
    check()


def _motion(deg: float, shift: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return make_transform(
        axis_angle_rotation(random_unit_vector(rng), np.radians(deg)), shift * random_unit_vector(rng)
    )


def _pair(
    n: int, deg: float = 10.0, shift: float = 0.05, seed: int = 0
) -> tuple[PointCloud, PointCloud, np.ndarray]:
    """Independent samplings of the fixture, the target moved by a known rigid T."""
    T = _motion(deg, shift, seed)
    return asymmetric_fixture(n, seed=10 + seed), asymmetric_fixture(n, seed=20 + seed).transformed(T), T


# --- agreement with pycpd --------------------------------------------------------------------------


def test_matches_pycpd_exactly() -> None:
    """float64 exact mode, w = 0, scale on, 50 iterations: the same R, t, s as pycpd to 1e-5.

    pycpd's ``RigidRegistration(X=target, Y=source)`` moves Y as TY = s·Y·R_p + t_p with row vectors, so
    its R_p is our Rᵀ and its t_p our t. Our shared normaliser x' = (x − c)/a applies one similarity to
    both sets; with w = 0 CPD is equivariant under it (P is unchanged, σ² scales by 1/a², s and R are
    unchanged, t maps back exactly), so the match is to round-off, not just to 1e-5.
    """
    pycpd = pytest.importorskip("pycpd")
    rng = np.random.default_rng(7)
    source = asymmetric_fixture(300, seed=3)
    R = axis_angle_rotation(np.array([0.2, 1.0, -0.4]), np.radians(15.0))
    t, s = np.array([0.1, -0.05, 0.2]), 1.15
    target_pts = s * asymmetric_fixture(300, seed=4).points @ R.T + t + rng.normal(scale=0.005, size=(300, 3))
    reg = pycpd.RigidRegistration(
        X=target_pts, Y=source.points.copy(), max_iterations=50, tolerance=0.0, w=0.0
    )
    TY, (s_p, R_p, t_p) = reg.register()
    assert reg.iteration == 50
    ours = RigidCPD(mode="exact", dtype="float64", w=0.0, with_scale=True, tol=0.0, max_iter=50)
    run = ours.solve(source, PointCloud(target_pts), init=np.eye(4))
    T = run.result.T
    assert run.result.iterations == 50 and run.result.converged is False
    np.testing.assert_allclose(T[:3, :3], R_p.T, atol=1e-5)
    np.testing.assert_allclose(T[:3, 3], np.ravel(t_p), atol=1e-5)
    assert run.scale == pytest.approx(s_p, abs=1e-5)
    assert run.result.diagnostics["scale"] == run.scale
    np.testing.assert_allclose(
        run.scale * transform_points(T, source.points) - (run.scale - 1) * T[:3, 3], TY, atol=1e-5
    )
    assert run.result.diagnostics["sigma2"] == pytest.approx(reg.sigma2, rel=1e-5)


# --- EM behaviour ----------------------------------------------------------------------------------


@pytest.mark.parametrize("with_scale", [False, True])
@pytest.mark.parametrize("w", [0.0, 0.1])
def test_exact_nll_never_rises(with_scale: bool, w: float) -> None:
    """EM is monotone: the mixture NLL (with its outlier term) never rises, to 1e-9 relative."""
    source, target, _ = _pair(400, deg=20.0, shift=0.1, seed=1)
    outliers = np.random.default_rng(1).uniform(-0.5, 0.5, size=(60, 3))
    target = PointCloud(np.vstack([target.points, outliers]))
    cpd = RigidCPD(mode="exact", dtype="float64", w=w, with_scale=with_scale, tol=0.0, max_iter=60)
    (stage,) = cpd.solve(source, target, init=np.eye(4)).stages
    nll = np.array(stage.trace.nll)
    assert len(nll) == 60
    rises = np.diff(nll) / np.abs(nll[:-1])
    assert rises.max() <= 1e-9, f"NLL rose by {rises.max():.3g} (relative) at iteration {rises.argmax() + 1}"
    assert nll[-1] < nll[0]


def _dense_reference(X: np.ndarray, TY: np.ndarray, sigma2: float, w: float) -> tuple[np.ndarray, float]:
    """P (M,N) and NLL by the textbook formula in float64 with a log-sum-exp."""
    M, N = len(TY), len(X)
    logk = -((TY[:, None, :] - X[None, :, :]) ** 2).sum(-1) / (2 * sigma2)
    c = (2 * np.pi * sigma2) ** 1.5 * w / (1 - w) * M / N
    lead = logk.max(0)
    log_den = np.logaddexp(np.log(np.exp(logk - lead).sum(0)) + lead, np.log(c) if c > 0 else -np.inf)
    P = np.exp(logk - log_den)
    return P, float(-log_den.sum() + nll_offset(sigma2, w, M, N))


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("w", [0.0, 0.2])
def test_dense_estep_matches_the_formula(dtype: torch.dtype, w: float) -> None:
    """Blocked E-step = the formula, including far targets (exponents ≪ −87) that underflow naively."""
    rng = np.random.default_rng(3)
    TY = rng.uniform(-0.5, 0.5, size=(70, 3))
    X = np.vstack(
        [TY[:40] + rng.normal(scale=0.01, size=(40, 3)), [[3.0, 3.0, 3.0]], rng.uniform(-0.5, 0.5, (9, 3))]
    )
    sigma2 = 1e-3  # the far target's exponents are about −10⁴: every term underflows without the shift
    P, nll = _dense_reference(X, TY, sigma2, w)
    post = DenseEStep(torch.from_numpy(X), dtype, w, block_size=16)(torch.from_numpy(TY), sigma2)
    tol = 1e-10 if dtype == torch.float64 else 2e-4
    np.testing.assert_allclose(post.P1.numpy(), P.sum(1), atol=tol * len(X))
    np.testing.assert_allclose(post.Pt1.numpy(), P.sum(0), atol=tol)
    np.testing.assert_allclose(post.PX.numpy(), P @ X, atol=tol * len(X))
    assert post.nll == pytest.approx(nll, rel=tol)
    if w == 0.0:  # every target is fully explained by the sources: the far one goes to its nearest
        np.testing.assert_allclose(post.Pt1.numpy(), 1.0, atol=1e-6)


def test_truncated_estep_matches_dense_at_small_sigma() -> None:
    """Pairs beyond ρ carry < ε of a term, so the truncated statistics match the dense ones to ~ε."""
    X = torch.from_numpy(asymmetric_fixture(3000, seed=1).points.copy())
    TY = torch.from_numpy(asymmetric_fixture(3000, seed=2).points.copy())
    dense = DenseEStep(X, torch.float64, 0.1, block_size=1024)
    sigma2, eps = 4e-4, 1e-6
    truncated = TruncatedEStep(X, 0.1, eps, fallback=dense)
    a, b = dense(TY, sigma2), truncated(TY, sigma2)
    assert not b.dense and 0 < b.n_pairs < 0.05 * 3000 * 3000
    for name in ("P1", "Pt1"):
        np.testing.assert_allclose(getattr(b, name).numpy(), getattr(a, name).numpy(), atol=1e-4)
    np.testing.assert_allclose(b.PX.numpy(), a.PX.numpy(), atol=1e-4)
    assert b.nll == pytest.approx(a.nll, rel=1e-5)
    # A σ so large that nearly every pair is inside ρ: the truncated step falls back to the dense one.
    big = truncated(TY, 0.5)
    assert big.dense and big.n_pairs == 3000 * 3000


@pytest.mark.parametrize("with_scale", [False, True])
def test_sigma2_update_is_the_weighted_residual(with_scale: bool) -> None:
    """σ² from the M-step = Σ P_mn ‖x_n − (sRy_m + t)‖² / (N_P·D) at the new (R, s, t).

    This is what the −2·tr(AᵀR) + tr(Ŷᵀdiag(P1)Ŷ) form gives with s fixed at 1; probreg's −tr(AᵀR)
    would not satisfy it.
    """
    rng = np.random.default_rng(5)
    Y = rng.normal(size=(50, 3))
    X = (
        1.2 * Y[:40] @ axis_angle_rotation(np.array([1.0, 2.0, 0.5]), 0.3).T
        + 0.3
        + rng.normal(scale=0.05, size=(40, 3))
    )
    P, _ = _dense_reference(X, Y, 0.5, 0.1)
    post = Posterior(
        P1=torch.from_numpy(P.sum(1)),
        Pt1=torch.from_numpy(P.sum(0)),
        PX=torch.from_numpy(P @ X),
        nll=0.0,
        n_pairs=0,
    )
    step = m_step(post, torch.from_numpy(X), torch.from_numpy(Y), with_scale)
    TY = step.T.s * Y @ step.T.R.T + step.T.t
    residual = (P * ((TY[:, None, :] - X[None, :, :]) ** 2).sum(-1)).sum() / (P.sum() * 3)
    assert step.sigma2 == pytest.approx(residual, rel=1e-12)
    assert np.linalg.det(step.T.R) == pytest.approx(1.0)
    assert (step.T.s != 1.0) == with_scale


def test_initial_sigma2_closed_form() -> None:
    rng = np.random.default_rng(2)
    X, Y = rng.normal(size=(30, 3)), rng.normal(size=(20, 3)) + 1.0
    brute = ((X[None] - Y[:, None]) ** 2).sum() / (3 * 30 * 20)
    assert initial_sigma2(torch.from_numpy(X), torch.from_numpy(Y)) == pytest.approx(brute, rel=1e-12)


def test_reflection_guard() -> None:
    """A mirrored target: the best orthogonal map is a reflection, yet R stays a rotation (det +1)."""
    source = asymmetric_fixture(500, seed=1)
    mirrored = PointCloud(source.points * np.array([1.0, 1.0, -1.0]))
    result = RigidCPD(mode="exact").register(source, mirrored, init=np.eye(4), rng=RNG)
    assert np.linalg.det(result.T[:3, :3]) == pytest.approx(1.0)


# --- scale, outliers, fast vs exact ----------------------------------------------------------------


@pytest.mark.parametrize("mode", ["exact", "fast"])
def test_recovers_a_known_scale(mode: str) -> None:
    """x_t = 1.3·R·x_s + t: s to 1e-4, and Result.T holds the rigid part (R, t)."""
    source = asymmetric_fixture(3000, seed=6)
    T = _motion(12.0, 0.05, seed=6)
    target = PointCloud(1.3 * source.points @ T[:3, :3].T + T[:3, 3])
    result = RigidCPD(with_scale=True, mode=mode).register(source, target, init=np.eye(4), rng=RNG)
    assert result.diagnostics["scale"] == pytest.approx(1.3, abs=1e-4)
    assert rotation_error_deg(result.T[:3, :3], T[:3, :3]) < 0.01
    assert translation_error(result.T, T) < 1e-3
    assert result.converged


def test_outlier_weight_absorbs_outliers() -> None:
    """10 seeded pairs, 20° about a random axis, 800 points of which 20% in the target are outliers
    drawn uniformly in the target's bounding box: w = 0.2 has median RRE < 0.5°, w = 0 > 2°."""
    errors: dict[float, list[float]] = {0.0: [], 0.2: []}
    for k in range(10):
        rng = np.random.default_rng(100 + k)
        source = asymmetric_fixture(800, seed=100 + k)
        T = make_transform(
            axis_angle_rotation(random_unit_vector(rng), np.radians(20.0)), 0.05 * random_unit_vector(rng)
        )
        inliers = source.transformed(T).points[:640]
        lo, hi = inliers.min(axis=0), inliers.max(axis=0)
        target = PointCloud(np.vstack([inliers, lo + rng.random((160, 3)) * (hi - lo)]))
        for w, errs in errors.items():
            result = RigidCPD(w=w).register(source, target, init=np.eye(4), rng=rng)
            errs.append(rotation_error_deg(result.T[:3, :3], T[:3, :3]))
    assert np.median(errors[0.2]) < 0.5, errors
    assert np.median(errors[0.0]) > 2.0, errors


def test_fast_agrees_with_exact() -> None:
    """3000 points (over the 2000-point coarse size, so fast runs both stages): the two estimates within
    0.15° and 1 mm, fast within 0.5° of the truth (the suite's local tolerance), on two draws.

    Measured over draws 0–9: fast vs exact 0.004–0.073° and ≤ 0.42 mm, fast vs the truth 0.09–0.32°
    (CPD's own error between independent samplings), so the bounds are 2× and 1.5× past the worst."""
    for seed in (0, 1):
        _fast_agrees_with_exact(*_pair(3000, seed=seed))


def _fast_agrees_with_exact(source: PointCloud, target: PointCloud, T: np.ndarray) -> None:
    exact = RigidCPD(mode="exact").register(source, target, init=np.eye(4), rng=RNG)
    fast = RigidCPD().register(source, target, init=np.eye(4), rng=RNG)
    d = fast.diagnostics
    assert d["iterations_coarse"] > 0 and d["iterations_fine"] > 0
    assert d["iterations"] == d["iterations_coarse"] + d["iterations_fine"] == fast.iterations
    assert fast.converged and exact.converged
    assert rotation_error_deg(fast.T[:3, :3], exact.T[:3, :3]) < 0.15
    assert translation_error(fast.T, exact.T) < 1e-3
    assert rotation_error_deg(fast.T[:3, :3], T[:3, :3]) < 0.5


def test_fast_equals_exact_on_small_clouds() -> None:
    source, target, _ = _pair(1500, seed=2)
    a = RigidCPD(mode="exact").register(source, target, init=np.eye(4), rng=RNG)
    b = RigidCPD(mode="fast").register(source, target, init=np.eye(4), rng=RNG)
    np.testing.assert_array_equal(a.T, b.T)
    assert b.diagnostics["iterations_coarse"] == 0


def test_float32_and_float64_agree() -> None:
    source, target, _ = _pair(1500, seed=3)
    a = RigidCPD(dtype="float32").register(source, target, init=np.eye(4), rng=RNG)
    b = RigidCPD(dtype="float64").register(source, target, init=np.eye(4), rng=RNG)
    assert rotation_error_deg(a.T[:3, :3], b.T[:3, :3]) < 0.01
    assert translation_error(a.T, b.T) < 1e-4


def test_coarse_index_is_fixed() -> None:
    assert coarse_index(100, 200) is None
    idx = coarse_index(5000, 2000)
    assert idx is not None and len(np.unique(idx)) == 2000 and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(idx, coarse_index(5000, 2000))


# --- iterations and convergence --------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["exact", "fast"])
def test_tol_zero_runs_exactly_max_iter(mode: str) -> None:
    source, target, _ = _pair(2500, seed=4)
    result = RigidCPD(mode=mode, tol=0.0, max_iter=12).register(source, target, init=np.eye(4), rng=RNG)
    assert result.iterations == 12 and result.diagnostics["iterations"] == 12
    assert result.converged is False and result.diagnostics["stop"] == "max_iter"


def test_converges_on_tol() -> None:
    source, target, _ = _pair(1000, seed=5)
    result = RigidCPD().register(source, target, init=np.eye(4), rng=RNG)
    assert result.converged is True and result.diagnostics["stop"] == "tol"
    assert 1 < result.iterations < 150
    assert set(result.diagnostics) >= {"scale", "sigma2", "nll", "iterations", "stop"}
    assert result.diagnostics["scale"] == 1.0


def test_same_cloud_stops_on_sigma2() -> None:
    cloud = asymmetric_fixture(1000, seed=1)
    result = RigidCPD(w=0.0).register(cloud, cloud, init=np.eye(4), rng=RNG)
    assert result.diagnostics["stop"] == "sigma2" and result.converged is True
    np.testing.assert_allclose(result.T, np.eye(4), atol=1e-4)


# --- conventions: metres, init, no mutation --------------------------------------------------------


def test_convention_and_denormalisation_far_from_the_origin() -> None:
    """Same points moved by T, the whole scene 1 km from the origin and 50× the fixture's size."""
    offset = np.array([1000.0, -2000.0, 300.0])
    source = PointCloud(50.0 * asymmetric_fixture(1500, seed=7).points + offset)
    T = _motion(8.0, 2.5, seed=7)
    T[:3, 3] += offset - T[:3, :3] @ offset  # rotate about the scene, not about the far origin
    result = RigidCPD().register(source, source.transformed(T), init=np.eye(4), rng=RNG)
    assert rotation_error_deg(result.T[:3, :3], T[:3, :3]) < 1e-3
    assert translation_error(result.T, T) < 1e-3  # metres, on a 50 m scene


def test_init_is_applied_first_and_composed() -> None:
    """A 120° motion CPD cannot undo from identity is solved from an init 5° off it."""
    source = asymmetric_fixture(1500, seed=8)
    T = make_transform(axis_angle_rotation(np.array([0.0, 0.0, 1.0]), np.radians(120.0)), [0.2, 0.1, 0.0])
    target = source.transformed(T)
    init = (
        make_transform(axis_angle_rotation(np.array([1.0, 0.0, 0.0]), np.radians(5.0)), [0.02, 0.0, 0.0]) @ T
    )
    init.setflags(write=False)
    from_init = RigidCPD().register(source, target, init=init, rng=RNG)
    assert rotation_error_deg(from_init.T[:3, :3], T[:3, :3]) < 0.01
    from_identity = RigidCPD().register(source, target, init=np.eye(4), rng=RNG)
    assert rotation_error_deg(from_identity.T[:3, :3], T[:3, :3]) > 10.0


def test_with_scale_composes_init_with_the_scale() -> None:
    """x_t = s·R·x_s + t with a non-identity init: (R, t) come out of the composition exactly."""
    source = asymmetric_fixture(1500, seed=9)
    T = _motion(10.0, 0.05, seed=9)
    target = PointCloud(0.8 * source.points @ T[:3, :3].T + T[:3, 3])
    init = make_transform(axis_angle_rotation(np.array([0.0, 1.0, 0.0]), np.radians(4.0)), [0.03, 0.0, 0.01])
    result = RigidCPD(with_scale=True).register(source, target, init=init, rng=RNG)
    assert result.diagnostics["scale"] == pytest.approx(0.8, abs=1e-4)
    np.testing.assert_allclose(result.T[:3, :3], T[:3, :3], atol=1e-5)
    np.testing.assert_allclose(result.T[:3, 3], T[:3, 3], atol=1e-4)


def test_respects_the_torch_thread_count() -> None:
    before = torch.get_num_threads()
    source, target, _ = _pair(2500, seed=4)
    RigidCPD(max_iter=5).register(source, target, init=np.eye(4), rng=RNG)
    assert torch.get_num_threads() == before


# --- params ----------------------------------------------------------------------------------------


def test_params_recorded_verbatim() -> None:
    assert RigidCPD().get_params() == {
        "w": 0.1,
        "max_iter": 150,
        "tol": 1e-5,
        "with_scale": False,
        "mode": "fast",
        "dtype": "float32",
        "device": None,
        "block_size": 4096,
        "coarse_points": 2000,
        "coarse_tol": 1e-4,
        "truncation_eps": 1e-4,
    }
    assert RigidCPD.param_defaults() == RigidCPD().get_params()
    assert RigidCPD(w=0, mode="exact").get_params()["w"] == 0


def test_info() -> None:
    assert RigidCPD.name == "cpd"
    info = RigidCPD.info
    assert (info.kind, info.needs_init, info.deterministic, info.devices) == (
        "local",
        True,
        True,
        ("cpu", "cuda"),
    )


@pytest.mark.parametrize(
    "params",
    [
        {"w": 1.0},
        {"w": -0.1},
        {"w": float("nan")},
        {"w": True},
        {"w": "0.1"},
        {"max_iter": 0},
        {"max_iter": 2.5},
        {"max_iter": True},
        {"tol": -1e-6},
        {"tol": float("inf")},
        {"with_scale": 1},
        {"mode": "fastest"},
        {"dtype": "float16"},
        {"dtype": torch.float32},
        {"device": "tpu"},
        {"device": "mps"},
        {"device": 3.5},
        {"block_size": 0},
        {"block_size": 512.0},
        {"coarse_points": 5},
        {"coarse_tol": float("nan")},
        {"truncation_eps": 0.0},
        {"truncation_eps": 1.0},
    ],
    ids=repr,
)
def test_check_params_rejects(params: dict[str, Any]) -> None:
    with pytest.raises(ConfigError, match=next(iter(params))):
        RigidCPD(**params).check_params()


def test_check_params_accepts_edge_values() -> None:
    RigidCPD(w=0, tol=0, max_iter=1, block_size=1, coarse_points=10, coarse_tol=0).check_params()
    RigidCPD(w=0.99, device="cpu", truncation_eps=0.5, dtype="float64", mode="exact").check_params()
    RigidCPD(device="cuda:1").check_params()  # a valid name; availability is checked at setup/register


def test_register_checks_params_first() -> None:
    cloud = asymmetric_fixture(300)
    with pytest.raises(ConfigError, match="max_iter"):
        RigidCPD(max_iter=0).register(cloud, cloud, init=np.eye(4), rng=RNG)


def test_rejects_a_non_rigid_init() -> None:
    cloud = asymmetric_fixture(300)
    with pytest.raises(InvalidInputError, match="init"):
        RigidCPD().register(cloud, cloud, init=np.diag([1.0, 1.0, 1.1, 1.0]), rng=RNG)


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is available here")
def test_cuda_unavailable_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="CUDA"):
        RigidCPD().setup("cuda")
    cloud = asymmetric_fixture(300)
    with pytest.raises(ConfigError, match="CUDA"):
        RigidCPD(device="cuda").register(cloud, cloud, init=np.eye(4), rng=RNG)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu() -> None:
    source, target, _ = _pair(4000, seed=0)
    cpu = RigidCPD(dtype="float64").register(source, target, init=np.eye(4), rng=RNG)
    gpu = RigidCPD(dtype="float64", device="cuda").register(source, target, init=np.eye(4), rng=RNG)
    assert rotation_error_deg(cpu.T[:3, :3], gpu.T[:3, :3]) < 1e-4
    assert translation_error(cpu.T, gpu.T) < 1e-6


def test_setup_device_is_used_when_device_is_none() -> None:
    cpd = RigidCPD()
    cpd.setup("cpu")
    cloud = asymmetric_fixture(300)
    assert cpd.register(cloud, cloud, init=np.eye(4), rng=RNG).T.dtype == np.float64
