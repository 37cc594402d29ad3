"""The registrar base shared by ``pointnetlk``, ``pointnetlk-analytic`` and ``fmr`` (docs/algorithms.md §3–4).

At registration, both clouds go into the target's unit cube with one shared normaliser (x' = (x − c)/s,
c the target's bounding-box centre, s its largest extent: PointNetLK's ``OnUnitCube``), are resampled to
``num_points`` each, independently, with the run's rng (without replacement when a cloud has more points,
with replacement when fewer), and pre-centred. The IC loop returns G mapping source → template, which is
regbench's target ← source, so no inversion is needed for the estimate; the training ground truth is
PointNetLK's ``igt`` = (T_gt in normalised units)⁻¹, template → source. The estimate is de-centred,
de-normalised to metres and composed with ``init``.

Weights: ``"default"`` loads the checkpoint regbench ships under ``methods/weights/NAME.pt``; ``"random"``
builds the architecture with seeded random weights (``weights_seed``: the ``@random`` control); anything
else is the path of a regbench or public weight file (see :mod:`.checkpoints`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from regbench.dataset import file_sha256
from regbench.errors import ConfigError
from regbench.geometry import Normalizer, invert, make_transform, nearest_rotation
from regbench.methods._lk.checkpoints import Weights, load_into, read_weights, write_weights
from regbench.methods._lk.iclk import ICResult, analytic_jacobian, inverse_compositional, numerical_jacobian
from regbench.methods._lk.pointnet import PointNet
from regbench.methods._torch import TorchDevice, device_type
from regbench.registrar import Preset, Registrar, RegistrarInfo, TrainingDefaults, require_registrable
from regbench.types import Pair, PointCloud, Result

DTYPES = {"float32": torch.float32, "float64": torch.float64}
JACOBIANS = ("numerical", "analytic")
RANDOM_PRESET = Preset(
    {"weights": "random"},
    doc="the same architecture with seeded random weights: a control that shows what training adds",
    kind="control",
)


def shipped_weights(name: str) -> Path:
    """Path of the checkpoint regbench ships for registrar ``name`` (it may not exist yet)."""
    return Path(str(resources.files("regbench.methods") / "weights" / f"{name}.pt"))


class LKModel(nn.Module):
    """The learnable state: the PointNet encoder and the six finite-difference steps ``delta``.

    Subclasses (FMR) add a decoder. ``delta`` is a parameter; it trains only when ``learn_delta``.
    """

    def __init__(self, widths: Sequence[int], *, delta: float, learn_delta: bool) -> None:
        super().__init__()
        self.encoder = PointNet(widths)
        self.delta = nn.Parameter(torch.full((6,), float(delta)), requires_grad=learn_delta)


def pose_errors(G: torch.Tensor, igt: torch.Tensor) -> torch.Tensor:
    """‖G·igt − I‖²_F per pair (B,), for estimates G and ground truths igt (B, 4, 4), source → template."""
    eye = torch.eye(4, dtype=G.dtype, device=G.device)
    return ((G @ igt - eye) ** 2).sum(dim=(1, 2))


def resample(points: np.ndarray, n: int | None, rng: np.random.Generator) -> np.ndarray:
    """``n`` rows of (M, 3) ``points``: a random subset when M ≥ n, else all plus random repeats."""
    if n is None or len(points) == n:
        return points
    if len(points) > n:
        return points[rng.choice(len(points), n, replace=False)]
    extra = rng.choice(len(points), n - len(points), replace=True)
    return np.concatenate((points, points[extra]))


PARAMS_DOC = """Args:
    weights: "default" (the checkpoint regbench ships), "random" (seeded random init: the @random
        control) or the path of a regbench or public weight file.
    weights_seed: seed of the random init.
    num_points: points each cloud is resampled to, independently, with the run's rng (None: every
        point). 2048 rather than the papers' 1024: max-pooled features of two independent 1024-point
        subsets of one surface differ enough to bias the estimate by ~1° (measured on the conformance
        fixture); repeats of a smaller cloud do not change a max-pool.
    max_iter: IC updates at most (None: 20 for PointNetLK, 10 for FMR, as the papers test).
    xtol: stop when every ‖Δξ‖ is below it.
    delta: finite-difference step of the numerical Jacobian (a file's learned steps override it).
    device: "cpu", "cuda[:N]", or None for the device given to setup().
    dtype: "float32" or "float64".
    train_bn_statistics: training only. True (PointNetLK's protocol): a train-mode pass updates the
        BatchNorm running statistics before each step. False: they stay at their initial (0, 1), so BN
        is a learned affine map and training starts from the random control's operating point
        (calibrating the statistics alone makes a random revisited net 2-3x worse at registration).

Diagnostics: iterations, residual (‖r‖ at the last evaluation), weights_format, weights_sha256 (first
12 hex digits, or "random")."""


class ICLKRegistrar(TorchDevice, Registrar):
    """Base class: a PointNet encoder and the IC loop, with resampling, normalisation and training hooks.

    Params and diagnostics: see :data:`PARAMS_DOC`.
    """

    info: ClassVar[RegistrarInfo] = RegistrarInfo(
        kind="learned", needs_init=True, deterministic=True, devices=("cpu", "cuda")
    )
    presets: ClassVar[dict[str, Preset]] = {"random": RANDOM_PRESET}
    trainable: ClassVar[bool] = True
    #: Architecture, set by subclasses.
    widths: ClassVar[tuple[int, ...]] = ()
    jacobian: ClassVar[str] = "numerical"
    learn_delta: ClassVar[bool] = False
    default_max_iter: ClassVar[int] = 20
    training_defaults: ClassVar[TrainingDefaults] = TrainingDefaults(
        batch_size=16,
        lr=1e-3,
        weight_decay=0.0,
        epochs=20,
        max_iter=10,
        # PointNetLK's protocol: twists up to 0.8 (≈ 46°); validation reaches 90°, past the training range.
        perturbation="rotate=0..45,translate=0..0.3",
        val_perturbation="rotate=0..90,translate=0..0.3",
    )

    def __init__(
        self,
        *,
        weights: str = "default",
        weights_seed: int = 0,
        num_points: int | None = 2048,
        max_iter: int | None = None,
        xtol: float = 1e-7,
        delta: float = 1e-2,
        device: str | None = None,
        dtype: str = "float32",
        train_bn_statistics: bool = True,
    ) -> None:
        self.weights = weights
        self.weights_seed = weights_seed
        self.num_points = num_points
        self.max_iter = max_iter
        self.xtol = xtol
        self.delta = delta
        self.device = device
        self.dtype = dtype
        self.train_bn_statistics = train_bn_statistics
        self._model: LKModel | None = None
        self._weights_format = ""
        self._weights_sha = ""

    # ------------------------------------------------------------------ params and setup

    def check_params(self) -> None:
        """ConfigError for any out-of-range or mistyped parameter."""
        if not isinstance(self.weights, str) or not self.weights:
            raise ConfigError(
                f"parameter weights: expected 'default', 'random' or a path, got {self.weights!r}"
            )
        if (
            isinstance(self.weights_seed, bool)
            or not isinstance(self.weights_seed, int)
            or self.weights_seed < 0
        ):
            raise ConfigError(f"parameter weights_seed: expected an integer ≥ 0, got {self.weights_seed!r}")
        if self.num_points is not None and (
            isinstance(self.num_points, bool) or not isinstance(self.num_points, int) or self.num_points < 3
        ):
            raise ConfigError(
                f"parameter num_points: expected an integer ≥ 3 or None, got {self.num_points!r}"
            )
        if self.max_iter is not None and (
            isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 0
        ):
            raise ConfigError(f"parameter max_iter: expected an integer ≥ 0, got {self.max_iter!r}")
        for name in ("xtol", "delta"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
                or value <= 0
            ):
                raise ConfigError(f"parameter {name}: expected a positive number, got {value!r}")
        if not isinstance(self.train_bn_statistics, bool):
            raise ConfigError(
                f"parameter train_bn_statistics: expected True or False, got {self.train_bn_statistics!r}"
            )
        if self.dtype not in DTYPES:
            raise ConfigError(f"parameter dtype: expected one of {tuple(DTYPES)}, got {self.dtype!r}")
        if self.device is not None:
            device_type(self.device)

    def architecture(self) -> dict[str, Any]:
        """What a weight file must match (recorded in regbench's files)."""
        return {"widths": list(self.widths), "jacobian": self.jacobian}

    def new_model(self) -> LKModel:
        """The untrained module (subclasses add parts)."""
        return LKModel(self.widths, delta=self.delta, learn_delta=self.learn_delta)

    def _optional_keys(self) -> tuple[str, ...]:
        """Module keys a public (encoder-only) file may leave out."""
        return ("delta",)

    def setup(self, device: str = "cpu") -> None:
        """Build the model, load the weights (or the seeded random init), move it to the device, eval mode."""
        target = self._use_setup_device(device)
        torch.manual_seed(self.weights_seed)
        model = self.new_model()
        if self.weights == "random":
            self._weights_format, self._weights_sha = "random", "random"
        else:
            path = shipped_weights(self.name) if self.weights == "default" else Path(self.weights)
            if self.weights == "default" and not path.is_file():
                raise ConfigError(
                    f"{self.name}: no shipped checkpoint at {path}",
                    hint=f"train one with `regbench train {self.name}`, or use {self.name}@random",
                )
            weights = read_weights(path)
            self._check_architecture(weights, path)
            load_into(model, weights, path, optional=self._optional_keys())
            self._weights_format, self._weights_sha = weights.source_format, file_sha256(path)[:12]
        self._model = model.to(device=target, dtype=DTYPES[self.dtype]).eval()

    def _check_architecture(self, weights: Weights, path: Path) -> None:
        arch = weights.meta.get("architecture") or {}
        if arch and arch.get("widths") != list(self.widths):
            raise ConfigError(
                f"weights {path}: made for widths {arch.get('widths')}, {self.name} uses {list(self.widths)}"
            )

    def model(self) -> LKModel:
        if self._model is None:
            self.setup(self._setup_device)
        assert self._model is not None
        return self._model

    # ------------------------------------------------------------------ registration

    def _tensor(self, points: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(points, dtype=DTYPES[self.dtype], device=self._device())

    def _jacobian(self, model: LKModel, p0: torch.Tensor, f0: torch.Tensor) -> torch.Tensor:
        if self.jacobian == "analytic":
            return analytic_jacobian(model.encoder, p0)
        return numerical_jacobian(model.encoder, p0, model.delta, f0=f0)

    def solve(
        self, model: LKModel, p0: torch.Tensor, p1: torch.Tensor, max_iter: int
    ) -> tuple[torch.Tensor, ICResult]:
        """G_full (B, 4, 4) source → template for (B, N, 3) clouds, with the pre-centring undone."""
        mu0, mu1 = p0.mean(dim=1, keepdim=True), p1.mean(dim=1, keepdim=True)
        q0, q1 = p0 - mu0, p1 - mu1
        f0 = model.encoder(q0)  # the template's features: the Jacobian's base point and the loop's goal
        J = self._jacobian(model, q0, f0)
        out = inverse_compositional(model.encoder, q0, q1, J, max_iter=max_iter, xtol=self.xtol, f0=f0)
        G = out.G
        # G_full = Trans(μ0) · G · Trans(−μ1): t_full = t + μ0 − R μ1.
        t = G[:, :3, 3] + mu0[:, 0] - (G[:, :3, :3] @ mu1[:, 0, :, None])[..., 0]
        G_full = torch.cat((torch.cat((G[:, :3, :3], t[..., None]), -1), G[:, 3:]), -2)
        return G_full, out

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Estimate target ← source (4×4 float64, metres) from ``init``; ``rng`` draws the resampling."""
        require_registrable(source, "source")
        require_registrable(target, "target")
        model = self.model()
        norm = Normalizer.unit_cube(target.points)
        moved = source.points @ init[:3, :3].T + init[:3, 3]
        p0 = resample(norm.points(target.points), self.num_points, rng)
        p1 = resample(norm.points(moved), self.num_points, rng)
        max_iter = self.default_max_iter if self.max_iter is None else self.max_iter
        with torch.no_grad():
            G, out = self.solve(model, self._tensor(p0)[None], self._tensor(p1)[None], max_iter)
        G_norm = G[0].detach().cpu().double().numpy()
        G_norm = make_transform(nearest_rotation(G_norm[:3, :3]), G_norm[:3, 3])
        T = norm.denormalize_transform(G_norm) @ init
        return Result(
            T=T,
            converged=bool(out.iterations < max_iter or max_iter == 0),
            iterations=out.iterations,
            diagnostics={
                "residual": float(torch.linalg.vector_norm(out.r).cpu()),
                "weights_format": self._weights_format,
                "weights_sha256": self._weights_sha,
            },
        )

    # ------------------------------------------------------------------ training hooks (regbench train)

    def training_module(self) -> nn.Module:
        """The module ``regbench train`` optimises (after :meth:`setup`)."""
        return self.model()

    def training_batch(self, pairs: Sequence[Pair], rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """Tensors of one batch: template ``p0`` = target, ``p1`` = source, both in the target's unit cube
        and resampled to ``num_points`` (B, N, 3); ``igt`` (B, 4, 4) = template → source, normalised."""
        p0s, p1s, igts = [], [], []
        for pair in pairs:
            norm = Normalizer.unit_cube(pair.target.points)
            p0s.append(resample(norm.points(pair.target.points), self.num_points, rng))
            p1s.append(resample(norm.points(pair.source.points), self.num_points, rng))
            igts.append(invert(norm.transform(pair.T_gt)))
        return {
            "p0": self._tensor(np.stack(p0s)),
            "p1": self._tensor(np.stack(p1s)),
            "igt": self._tensor(np.stack(igts)),
        }

    def _update_bn_statistics(self, model: LKModel, batch: dict[str, torch.Tensor]) -> None:
        """One train-mode forward of both clouds (BN running statistics), as PointNetLK's training does."""
        model.train()
        with torch.no_grad():
            model.encoder(batch["p0"] - batch["p0"].mean(1, keepdim=True))
            model.encoder(batch["p1"] - batch["p1"].mean(1, keepdim=True))
        model.eval()

    def batch_pose_errors(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ICResult]:
        """Per-pair ‖G·igt − I‖²_F (B,) of the IC loop on a :meth:`training_batch`, and the loop's result.

        The loop runs in eval mode (BN on its running statistics) for the training ``max_iter``: the pose
        term of :meth:`training_loss`, without any other loss term (what a validation of registrations
        needs)."""
        model = self.model()
        model.eval()
        G, out = self.solve(model, batch["p0"], batch["p1"], self.training_defaults.max_iter)
        return pose_errors(G, batch["igt"]), out

    def training_loss(self, batch: dict[str, torch.Tensor], *, train: bool) -> dict[str, torch.Tensor]:
        """``loss`` (the optimised scalar) and ``pose_error`` = mean ‖G·igt − I‖²_F, plus its parts."""
        if train and self.train_bn_statistics:
            self._update_bn_statistics(self.model(), batch)
        per_pair, out = self.batch_pose_errors(batch)  # the IC loop always runs on running statistics
        pose = per_pair.mean()
        if self.jacobian == "analytic":  # revisited: the change of the residual over the last step
            feature = ((out.r - out.r_prev) ** 2).sum(dim=1).mean()
        else:
            feature = (out.r**2).sum(dim=1).mean()
        return {
            "loss": pose + feature,
            "pose_error": pose,
            "feature": feature,
            "pose_errors": per_pair.detach(),
        }

    def save_weights(self, path: Path | str, *, card: dict[str, Any] | None = None) -> None:
        """Write the current model in regbench's weight format."""
        write_weights(path, self.model(), registrar=self.name, architecture=self.architecture(), card=card)
