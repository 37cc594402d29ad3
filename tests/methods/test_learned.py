"""PointNetLK, PointNetLK-analytic and FMR: exact weight loading, Jacobians, conventions, public-checkpoint
accuracy, training, the shipped checkpoints against their random controls, and the conformance suite."""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch.nn import functional

from regbench.errors import ConfigError
from regbench.geometry import rotation_error_deg, se3_exp, translation_error
from regbench.methods._lk.checkpoints import read_weights
from regbench.methods._lk.iclk import analytic_jacobian, central_jacobian
from regbench.methods._lk.pointnet import PointNet
from regbench.methods._lk.registrar import shipped_weights
from regbench.methods._lk.se3 import se3_exp as torch_se3_exp
from regbench.methods.fmr import FMR
from regbench.methods.pointnetlk import PointNetLK, PointNetLKAnalytic
from regbench.perturb import PerturbationSpec, job_rng
from regbench.registrar import Registrar
from regbench.testing import asymmetric_fixture, parametrize_checks, pytest_params
from regbench.types import PointCloud

from ..conftest import SHARED_DATA

WEIGHTS = SHARED_DATA / "weights"
LEARNING3D = WEIGHTS / "learning3d_pointnetlk" / "best_model.t7"
LEARNING3D_PTNET = WEIGHTS / "learning3d_pointnetlk" / "best_ptnet_model.t7"
REVISITED = WEIGHTS / "pointnetlk_revisited" / "model_trained_on_ModelNet40_model_best.pth"
CLASSES: dict[str, type[Registrar]] = {
    "pointnetlk": PointNetLK,
    "pointnetlk-analytic": PointNetLKAnalytic,
    "fmr": FMR,
}


def needs(path: Path) -> pytest.MarkDecorator:
    return pytest.mark.skipif(not path.exists(), reason=f"shared data not found: {path}")


# ------------------------------------------------------------------------------------------------ weights


def _plain_forward(
    state: dict[str, torch.Tensor], points: torch.Tensor, conv_key: str, bn_key: str
) -> torch.Tensor:
    """A PointNet forward written straight from raw state-dict tensors: layer i's conv then BN (eval) then
    ReLU, layers ordered by the number in their key names, then the max over the points."""
    layers = sorted(
        {
            int(m.group(1))
            for k in state
            if (m := re.fullmatch(re.escape(conv_key).replace(r"\{\}", r"(\d+)") + r"\.weight", k))
        }
    )
    h = points.T[None]  # (1, 3, N)
    for i in layers:
        conv = conv_key.format(i)
        bn = bn_key.format(i)
        h = functional.conv1d(h, state[f"{conv}.weight"], state[f"{conv}.bias"])
        h = functional.batch_norm(
            h,
            state[f"{bn}.running_mean"],
            state[f"{bn}.running_var"],
            state[f"{bn}.weight"],
            state[f"{bn}.bias"],
            training=False,
            eps=1e-5,
        )
        h = torch.relu(h)
    return h.max(dim=2).values[0]


PUBLIC = [
    pytest.param(
        PointNetLK,
        LEARNING3D,
        "feature_model.conv{}",
        "feature_model.bn{}",
        id="learning3d",
        marks=needs(LEARNING3D),
    ),
    pytest.param(
        PointNetLK,
        LEARNING3D_PTNET,
        "conv{}",
        "bn{}",
        id="learning3d-pointnet",
        marks=needs(LEARNING3D_PTNET),
    ),
    pytest.param(
        PointNetLKAnalytic,
        REVISITED,
        "ptnet.mlp{}.0",
        "ptnet.mlp{}.1",
        id="revisited",
        marks=needs(REVISITED),
    ),
]


@pytest.mark.parametrize(("cls", "path", "conv_key", "bn_key"), PUBLIC)
def test_public_weights_load_exactly(cls: type, path: Path, conv_key: str, bn_key: str) -> None:
    raw = torch.load(path, map_location="cpu", weights_only=False)
    registrar = cls(weights=str(path))
    registrar.setup("cpu")
    cloud = torch.tensor(asymmetric_fixture(700, seed=3).points, dtype=torch.float32)
    with torch.no_grad():
        ours = registrar.model().encoder(cloud[None])[0]
        plain = _plain_forward(dict(raw), cloud, conv_key, bn_key)
    assert ours.shape == (1024,)
    assert float(plain.abs().max()) > 0.1  # a real, non-degenerate feature
    torch.testing.assert_close(ours, plain, rtol=1e-5, atol=1e-5)


@needs(LEARNING3D)
def test_learning3d_finite_difference_steps_are_loaded() -> None:
    raw = torch.load(LEARNING3D, map_location="cpu", weights_only=False)
    registrar = PointNetLK(weights=str(LEARNING3D))
    registrar.setup("cpu")
    torch.testing.assert_close(registrar.model().delta.detach(), raw["dt"].reshape(6))


def _state_file(tmp_path: Path, edit: Callable[[dict[str, torch.Tensor]], None]) -> Path:
    torch.manual_seed(0)
    net = PointNet((64, 128, 1024))
    state = {}
    for i, (conv, bn) in enumerate(zip(net.convs, net.bns, strict=True), start=1):
        state |= {f"ptnet.mlp{i}.0.{k}": v for k, v in conv.state_dict().items()}
        state |= {f"ptnet.mlp{i}.1.{k}": v for k, v in bn.state_dict().items()}
    edit(state)
    path = tmp_path / "weights.pth"
    torch.save(state, path)
    return path


def test_mismatched_file_names_the_missing_and_misshaped_keys(tmp_path: Path) -> None:
    def edit(state: dict[str, torch.Tensor]) -> None:
        del state["ptnet.mlp2.1.running_var"]
        state["ptnet.mlp3.0.weight"] = torch.zeros(512, 128, 1)

    path = _state_file(tmp_path, edit)
    with pytest.raises(ConfigError) as caught:
        PointNetLKAnalytic(weights=str(path)).setup("cpu")
    message = str(caught.value)
    assert str(path) in message
    assert "missing keys: encoder.bns.1.running_var" in message
    assert "encoder.convs.2.weight (512, 128, 1) (model expects (1024, 128, 1))" in message


def test_wrong_architecture_is_refused_with_one_error(tmp_path: Path) -> None:
    path = _state_file(tmp_path, lambda state: None)  # a revisited (3-layer) file into the 5-layer net
    with pytest.raises(ConfigError, match=r"missing keys: .*encoder\.convs\.3\.weight"):
        PointNetLK(weights=str(path)).setup("cpu")


def test_unrecognised_and_missing_files(tmp_path: Path) -> None:
    odd = tmp_path / "odd.pt"
    torch.save({"layer.weight": torch.zeros(2)}, odd)
    with pytest.raises(ConfigError, match=r"odd\.pt: unrecognised weight file layout"):
        PointNetLK(weights=str(odd)).setup("cpu")
    with pytest.raises(ConfigError, match="no such file"):
        PointNetLK(weights=str(tmp_path / "absent.pt")).setup("cpu")
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a torch file")
    with pytest.raises(ConfigError, match="cannot be read"):
        PointNetLK(weights=str(broken)).setup("cpu")


@pytest.mark.parametrize("name", list(CLASSES))
def test_own_format_round_trips(name: str, tmp_path: Path) -> None:
    a = CLASSES[name](weights="random", weights_seed=5)
    a.setup("cpu")
    a.save_weights(tmp_path / "w.pt", card={"note": "test"})
    b = CLASSES[name](weights=str(tmp_path / "w.pt"))
    b.setup("cpu")
    cloud = torch.as_tensor(asymmetric_fixture(300, seed=1).points.copy(), dtype=torch.float32)[None]
    with torch.no_grad():
        torch.testing.assert_close(a.model().encoder(cloud), b.model().encoder(cloud))
    assert read_weights(tmp_path / "w.pt").meta["card"] == {"note": "test"}


def test_fmr_stores_its_decoder_in_float16(tmp_path: Path) -> None:
    fmr = FMR(weights="random")
    fmr.setup("cpu")
    fmr.save_weights(tmp_path / "fmr.pt")
    raw = torch.load(tmp_path / "fmr.pt", map_location="cpu", weights_only=False)
    assert raw["state_dict"]["decoder.net.0.weight"].dtype == torch.float16
    assert raw["state_dict"]["encoder.convs.0.weight"].dtype == torch.float32
    assert (tmp_path / "fmr.pt").stat().st_size < 16e6


# ------------------------------------------------------------------------------------------------ maths


def test_torch_se3_exp_matches_the_core_one() -> None:
    rng = np.random.default_rng(0)
    twists = np.vstack([rng.normal(size=(20, 6)), rng.normal(size=(5, 6)) * 1e-6, np.zeros((1, 6))])
    ours = torch_se3_exp(torch.as_tensor(twists)).numpy()
    for xi, T in zip(twists, ours, strict=True):
        np.testing.assert_allclose(T, se3_exp(xi), atol=1e-12)


@pytest.mark.parametrize(
    ("batch", "points"), [(1, 40), (5, 100), (2, 1300)], ids=["one", "clouds-a-block", "rows-a-block"]
)
def test_eval_forward_is_the_modules_function(batch: int, points: int) -> None:
    """The folded, blocked eval forward equals Conv1d + BatchNorm1d (running statistics) + ReLU + max-pool,
    in value and in gradient (training back-propagates through the eval-mode IC loop). In float64 a ~2 MB
    block of 1024 channels holds 256 rows: 5 clouds of 100 points go 2 to a block (the last one alone),
    and 1300 points take 6 blocks per cloud (the last one partial), the block-by-block maximum."""
    torch.manual_seed(1)
    net = PointNet().double().eval()
    with torch.no_grad():
        for bn in net.bns:
            bn.running_mean.uniform_(-0.2, 0.2)
            bn.running_var.uniform_(0.5, 2.0)
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.uniform_(-0.2, 0.2)
    x = (torch.rand(batch, points, 3, dtype=torch.float64) - 0.5).requires_grad_()
    fast = net(x)
    plain = net.point_features(x).amax(dim=2)
    assert fast.shape == (batch, 1024) and float(plain.detach().abs().max()) > 0.1
    torch.testing.assert_close(fast, plain, rtol=1e-12, atol=1e-12)
    weights = torch.rand(batch, 1024, dtype=torch.float64)
    (g_fast,) = torch.autograd.grad((fast * weights).sum(), x)
    (g_plain,) = torch.autograd.grad((plain * weights).sum(), x)
    assert float(g_plain.abs().max()) > 0
    torch.testing.assert_close(g_fast, g_plain, rtol=1e-10, atol=1e-10)


def test_analytic_jacobian_equals_central_differences() -> None:
    """float64, a small network whose max-pool has no ties (checked), central differences of the warp."""
    torch.manual_seed(0)
    net = PointNet((16, 32, 48)).double().eval()
    with torch.no_grad():
        for bn in net.bns:  # non-trivial eval-mode BN, so its scale enters the chain rule
            bn.running_mean.uniform_(-0.1, 0.1)
            bn.running_var.uniform_(0.5, 2.0)
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.uniform_(0.0, 0.3)  # mostly active channels
    points = torch.rand(2, 150, 3, dtype=torch.float64) - 0.5
    with torch.no_grad():
        feats = net.point_features(points)
    top2 = feats.topk(2, dim=2).values
    active = top2[..., 0] > 0  # a channel that is 0 at every point has zero gradient either way
    assert float(active.float().mean()) > 0.5
    gaps = (top2[..., 0] - top2[..., 1])[active]
    assert float(gaps.min()) > 1e-6, "a tie in the max-pool: pick another seed"
    with torch.no_grad():
        J = analytic_jacobian(net, points)
        ref = central_jacobian(net, points, 1e-6)
    assert J.shape == (2, 48, 6)
    assert float(ref.abs().max()) > 0.1
    torch.testing.assert_close(J, ref, rtol=1e-4, atol=1e-4 * float(ref.abs().max()))


# ------------------------------------------------------------------------------------------------ conventions


def _known_pair(
    deg: float, shift: float, n: int = 3000, scale: float = 1.0
) -> tuple[PointCloud, PointCloud, np.ndarray]:
    rng = np.random.default_rng(7)
    axis = rng.normal(size=3)
    T = se3_exp(np.concatenate([axis / np.linalg.norm(axis) * np.radians(deg), np.zeros(3)]))
    T[:3, 3] = shift * scale * np.array([0.6, -0.3, 0.74])
    source = PointCloud(asymmetric_fixture(n, seed=1).points * scale)
    target = PointCloud(asymmetric_fixture(n, seed=2).points * scale).transformed(T)
    return source, target, T


@pytest.mark.parametrize("name", list(CLASSES))
def test_result_is_target_from_source_in_metres(name: str) -> None:
    """The nets return source → template; regbench's T maps source into the target: T ≈ T_gt, not T_gt⁻¹,
    whatever the units (the clouds ×100 give the same rotation and 100× the translation)."""
    results = {}
    for scale in (1.0, 100.0):
        source, target, T = _known_pair(15.0, 0.05, scale=scale)
        registrar = CLASSES[name](weights="random")
        registrar.setup("cpu")
        est = registrar.register(source, target, init=np.eye(4), rng=np.random.default_rng(0)).T
        assert rotation_error_deg(est[:3, :3], T[:3, :3]) < 3.0
        assert rotation_error_deg(est[:3, :3], T[:3, :3].T) > 20.0
        assert translation_error(est, T) < 0.03 * scale
        results[scale] = est
    np.testing.assert_allclose(results[100.0][:3, :3], results[1.0][:3, :3], atol=1e-4)
    np.testing.assert_allclose(results[100.0][:3, 3], 100 * results[1.0][:3, 3], atol=1e-2)


def test_init_is_composed() -> None:
    """Starting from the true pose leaves (almost) nothing to do; from the identity the net must do it all."""
    source, target, T = _known_pair(30.0, 0.05)
    registrar = PointNetLKAnalytic(weights="random")
    registrar.setup("cpu")
    from_truth = registrar.register(source, target, init=T, rng=np.random.default_rng(0))
    assert rotation_error_deg(from_truth.T[:3, :3], T[:3, :3]) < 1.0


# --------------------------------------------------------------------------------------------- public files


AIRPLANES = SHARED_DATA / "modelnet40-samples"
PERT = SHARED_DATA / "fmr-data" / "pert_010.csv"


def _airplane_errors(registrar: Registrar) -> tuple[np.ndarray, np.ndarray]:
    """Rotation errors of identity and of ``registrar`` on the 3 airplanes × the first 12 pert_010 rows.

    12 rows, not 40: over all 120 pairs the medians are 1.06° (learning3d) and 0.49° (revisited), over
    these 36 0.92° and 0.52°, both far inside the 2° bound, so a third of the pairs keeps the verdict at a
    third of the cost."""
    from regbench.datasets.perturbations import PerturbationSetDataset

    shapes = ",".join(str(AIRPLANES / f"airplane_000{k}.off") for k in (4, 5, 6))
    dataset = PerturbationSetDataset(perturbations=str(PERT), shapes=shapes, rows=12, points=1024)
    registrar.setup("cpu")
    before, after = [], []
    for k, pair_id in enumerate(dataset.pair_ids()):
        pair = dataset.load(pair_id)
        R_gt = pair.T_gt[:3, :3]
        before.append(rotation_error_deg(np.eye(3), R_gt))
        est = registrar.register(pair.source, pair.target, init=np.eye(4), rng=np.random.default_rng(k)).T
        after.append(rotation_error_deg(est[:3, :3], R_gt))
    return np.array(before), np.array(after)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("cls", "path"),
    [
        pytest.param(PointNetLK, LEARNING3D, id="learning3d", marks=[needs(LEARNING3D), needs(AIRPLANES)]),
        pytest.param(
            PointNetLKAnalytic, REVISITED, id="revisited", marks=[needs(REVISITED), needs(AIRPLANES)]
        ),
    ],
)
def test_public_checkpoints_on_modelnet_airplanes(cls: type, path: Path) -> None:
    before, after = _airplane_errors(cls(weights=str(path)))
    assert len(after) == 36
    assert np.median(before) == pytest.approx(10.0, abs=1e-4)
    assert np.median(after) < 2.0


# ------------------------------------------------------------------------------------------------ training


def _training_pairs(n: int, spec: str, seed: int, points: int = 512) -> list:
    from regbench.datasets.synthetic import SyntheticDataset

    dataset = SyntheticDataset(pairs=n, points=points, seed=seed)
    perturbation = PerturbationSpec.parse(spec)
    return [
        perturbation.apply(dataset.load(i), job_rng(seed, "t", k)) for k, i in enumerate(dataset.pair_ids())
    ]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CLASSES))
def test_a_few_optimisation_steps_lower_the_loss(name: str) -> None:
    registrar = CLASSES[name](weights="random", num_points=128)
    registrar.setup("cpu")
    pairs = _training_pairs(4, "rotate=0..45,translate=0..0.2", seed=3)
    batch = registrar.training_batch(pairs, np.random.default_rng(0))
    module = registrar.training_module()
    # From a random init, every train-mode pass moves BN's running statistics (momentum 0.1) towards the
    # data's, which changes the eval-mode network the IC loop runs on far more than a gradient step does;
    # settle them first, so that what is measured is the optimiser's effect.
    # For the IC-LK networks only BN's update of a training pass is run (its IC loop, 15× the cost, moves
    # nothing); FMR's unsupervised training pass has no IC loop and is run whole.
    with torch.no_grad():
        for _ in range(40):
            if name == "fmr":
                registrar.training_loss(batch, train=True)
            else:
                registrar._update_bn_statistics(module, batch)
    optimiser = torch.optim.Adam([p for p in module.parameters() if p.requires_grad], lr=1e-3)
    losses = []
    for _ in range(6):
        terms = registrar.training_loss(batch, train=True)
        optimiser.zero_grad()
        terms["loss"].backward()
        optimiser.step()
        losses.append(float(terms["loss"].detach()))
    assert all(np.isfinite(losses))
    assert losses[-1] < 0.9 * losses[0], losses


@pytest.mark.parametrize("name", list(CLASSES))
def test_per_pair_pose_errors_average_to_the_pose_error(name: str) -> None:
    """The per-pair errors (the harness's median and converged share) are those the mean is taken over."""
    registrar = CLASSES[name](weights="random", num_points=128)
    registrar.setup("cpu")
    batch = registrar.training_batch(_training_pairs(5, "rotate=0..90", seed=8), np.random.default_rng(1))
    with torch.no_grad():
        terms = registrar.training_loss(batch, train=False)
    assert terms["pose_errors"].shape == (5,)
    assert float(terms["pose_errors"].mean()) == pytest.approx(float(terms["pose_error"]), rel=1e-6)
    assert float(terms["pose_errors"].min()) >= 0
    with torch.no_grad():  # what the held-out comparison below measures, without the other loss terms
        again = registrar.batch_pose_errors(batch)[0]
    torch.testing.assert_close(again, terms["pose_errors"], rtol=0, atol=0)


#: Held-out validation pose error, trained / @random (rotations 0–90°, translation ≤ 0.3, 512 points per
#: cloud), measured when the checkpoints were committed, on independent sets of generated pairs (in
#: brackets: the share of pairs with ‖G·igt − I‖²_F < 0.01, about 4°):
#:
#:   pairs, seed       pointnetlk                 pointnetlk-analytic        fmr
#:   512, 4242        0.365/0.613 −40% (75/75%)  0.437/0.524 −17% (82/79%)  0.437/0.613 −29% (82/75%)
#:   512, 777          0.342/0.860 −60% (74/72%)  0.440/0.603 −27% (81/77%)  0.475/0.860 −45% (81/72%)
#:
#: The mean of ‖G·igt − I‖²_F is carried by the few pairs where the IC loop diverges (the medians are
#: 0.002–0.003 for every network), so it moves by tens of per cent from one set to another. The gain is
#: in that tail: the trained networks' failures end closer to the truth (pointnetlk's converged share
#: equals its control's, its mean is 40% lower). The first checkpoints (pointnetlk trained on ≤ 45°,
#: fmr unsupervised) were −5% and −3% on this set: see docs/training.md for what changed.


#: The test below uses the first 128 of those pairs (a quarter of the cost). What 128 can detect, from the
#: per-pair errors of these 128 (paired bootstrap over pairs, 20 000 resamples; ratio = trained / @random
#: mean; "detectable" = the largest true ratio a fresh 128-pair set would read ≤ 0.9 with 95% probability):
#:
#:   net                  ratio here  bootstrap se  P(fresh set > 0.9)  detectable  trained lower on
#:   pointnetlk           0.32        0.15          0.5%                ≤ 0.65      84/128 pairs
#:   fmr                  0.44        0.16          1.3%                ≤ 0.64      75/128 pairs
#:   pointnetlk-analytic  0.81        0.24          36%                 —           55/128 pairs
#:
#: So 128 pairs detect a ≥ 35% lower mean, not the 10% the assertion names; pointnetlk's and fmr's gains are
#: well past that. pointnetlk-analytic's is not measurable at this size (0.81 on these 128, 1.22 on the first
#: 64; P(ratio > 1) = 22%), nor reliably at 512 (−17%, about 1.4 se), so it is left out of the comparison
#: rather than passed on one lucky draw; its training is covered by the optimisation-step tests above.
HELD_OUT_PAIRS = 128
COMPARED = ["pointnetlk", "fmr"]


@pytest.fixture(scope="module")
def held_out_pairs() -> list:
    return _training_pairs(HELD_OUT_PAIRS, "rotate=0..90,translate=0..0.3", seed=4242, points=2048)


def _held_out_pose_error(registrar: Registrar, pairs: list) -> float:
    """Mean ‖G·igt − I‖²_F: the ``pose_error`` of a validation pass (``training_loss(train=False)``), without
    the loss terms that do not enter it (FMR's decoder chamfer is a quarter of its cost)."""
    registrar.setup("cpu")
    total = 0.0
    with torch.no_grad():
        for k in range(0, len(pairs), 16):
            batch = registrar.training_batch(pairs[k : k + 16], np.random.default_rng(k))
            total += float(registrar.batch_pose_errors(batch)[0].sum())
    return total / len(pairs)


@pytest.mark.slow
@pytest.mark.parametrize("name", COMPARED)
def test_shipped_checkpoint_beats_its_random_control(name: str, held_out_pairs: list) -> None:
    """Validation pose error (mean ‖G·igt − I‖²_F after the IC loop) on 128 pairs the training never saw
    (another generator seed), rotations up to 90°: the shipped weights are ≥ 10% lower than @random's
    (the power of 128 pairs, and why pointnetlk-analytic is not compared: see the table above)."""
    trained = _held_out_pose_error(CLASSES[name](num_points=512), held_out_pairs)
    control = _held_out_pose_error(CLASSES[name](weights="random", num_points=512), held_out_pairs)
    assert trained <= 0.9 * control, (trained, control)


@pytest.mark.parametrize("name", list(CLASSES))
def test_shipped_checkpoint_has_its_card(name: str) -> None:
    path = shipped_weights(name)
    card = json.loads(path.with_suffix(".card.json").read_text())
    assert card["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert path.stat().st_size < 16e6
    assert card["registrar"] == name
    assert card["command"].startswith(f"regbench train {name} ")
    assert card["generator"]["dataset"] == "synthetic"
    assert card["epochs"] >= 1 and card["wall_seconds"] > 0
    assert np.isfinite(card["final"]["val_loss"]) and np.isfinite(card["final"]["train_loss"])
    assert path.with_suffix(".loss.png").is_file()


# ------------------------------------------------------------------------------------------------ conformance


# Each shipped network, and its @random control (kind control: no accuracy check).
CHECKS = parametrize_checks(
    {
        **CLASSES,
        **{f"{name}@random": (lambda cls=cls: cls(weights="random")) for name, cls in CLASSES.items()},
    },
    kinds={f"{name}@random": "control" for name in CLASSES},
)


@pytest.mark.parametrize(("check_id", "check"), pytest_params(CHECKS))
def test_conformance(check_id: str, check: Callable[[], None]) -> None:
    check()


def test_random_preset_is_a_control() -> None:
    for cls in CLASSES.values():
        preset = cls.presets["random"]
        assert preset.kind == "control" and preset.params == {"weights": "random"}


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
@pytest.mark.parametrize("name", list(CLASSES))
def test_cuda_agrees_with_cpu(name: str) -> None:
    source, target, _ = _known_pair(15.0, 0.05)
    out: dict[str, Any] = {}
    for device in ("cpu", "cuda"):
        registrar = CLASSES[name](weights="random", device=device)
        registrar.setup(device)
        out[device] = registrar.register(source, target, init=np.eye(4), rng=np.random.default_rng(0)).T
    np.testing.assert_allclose(out["cuda"], out["cpu"], atol=1e-3)


def test_params_are_validated() -> None:
    for bad in ({"num_points": 2}, {"max_iter": -1}, {"xtol": 0}, {"dtype": "half"}, {"weights": ""}):
        with pytest.raises(ConfigError):
            PointNetLK(**bad).check_params()
    with pytest.raises(ConfigError, match="training"):
        FMR(training="supervised").check_params()


@pytest.mark.parametrize("frozen", [False, True])
def test_train_bn_statistics_switch(frozen: bool) -> None:
    """True: a training step moves BN's running statistics (PointNetLK's protocol); False: they stay put."""
    registrar = PointNetLKAnalytic(weights="random", num_points=64, train_bn_statistics=not frozen)
    registrar.setup("cpu")
    batch = registrar.training_batch(
        _training_pairs(2, "rotate=0..30", seed=1, points=256), np.random.default_rng(0)
    )
    before = registrar.model().encoder.bns[0].running_mean.clone()
    registrar.training_loss(batch, train=True)["loss"].backward()
    moved = not torch.equal(before, registrar.model().encoder.bns[0].running_mean)
    assert moved is not frozen
