"""FMR — feature-metric registration (Huang, Mei & Zhang, CVPR 2020), our torch code (docs/algorithms.md §4).

The encoder is PointNetLK's PointNet (3→64→64→64→128→1024, max-pool); a decoder (FC 1024→1024→512→256,
BN + ReLU each, then FC 256→3·2048 and tanh) reconstructs 2048 points from the global feature. Training is
unsupervised by default: the chamfer distance between each cloud and its reconstruction (squared distances,
both directions), for template and source; ``semi-supervised`` adds PointNetLK's pose term ‖G·igt − I‖²_F.
Registration is the same inverse-compositional loop on the features as PointNetLK, with the
finite-difference steps δ learnable. The decoder is stored as float16 in regbench's checkpoint.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch
from torch import nn

from regbench.errors import ConfigError
from regbench.methods._lk.checkpoints import write_weights
from regbench.methods._lk.pointnet import WIDTHS_ORIGINAL
from regbench.methods._lk.registrar import PARAMS_DOC, ICLKRegistrar, LKModel

__all__ = ["FMR", "FMRModel", "chamfer"]

DECODER_POINTS = 2048
DECODER_WIDTHS = (1024, 512, 256)
TRAINING_LOSSES = ("unsupervised", "semi-supervised")


class Decoder(nn.Module):
    """FC 1024→1024→512→256 (BN + ReLU) → FC 256→3·N_dec → tanh: (B, 1024) → (B, N_dec, 3)."""

    def __init__(self, in_features: int = 1024, points: int = DECODER_POINTS) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = in_features
        for out in DECODER_WIDTHS:
            layers += [nn.Linear(width, out), nn.BatchNorm1d(out), nn.ReLU()]
            width = out
        layers += [nn.Linear(width, 3 * points), nn.Tanh()]
        self.net = nn.Sequential(*layers)
        self.points = points

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features).view(-1, self.points, 3)


class FMRModel(LKModel):
    """Encoder, learnable δ and the decoder."""

    def __init__(self) -> None:
        super().__init__(WIDTHS_ORIGINAL, delta=1e-2, learn_delta=True)
        self.decoder = Decoder()


def chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Per-cloud chamfer distance of (B, N, 3) and (B, M, 3): mean min squared distance both ways, (B,)."""
    d = torch.cdist(a, b) ** 2
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)


class FMR(ICLKRegistrar):
    __doc__ = (
        "Feature-metric registration: PointNet encoder + decoder, IC loop on the features.\n\n"
        + PARAMS_DOC
        + "\n\ntraining: 'unsupervised' (chamfer only, the paper's default) or 'semi-supervised' (chamfer +"
        " pose term); used by regbench train only."
    )

    name: ClassVar[str] = "fmr"
    widths: ClassVar[tuple[int, ...]] = WIDTHS_ORIGINAL
    jacobian: ClassVar[str] = "numerical"
    learn_delta: ClassVar[bool] = True
    default_max_iter: ClassVar[int] = 10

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
        training: str = "unsupervised",
    ) -> None:
        super().__init__(
            weights=weights,
            weights_seed=weights_seed,
            num_points=num_points,
            max_iter=max_iter,
            xtol=xtol,
            delta=delta,
            device=device,
            dtype=dtype,
            train_bn_statistics=train_bn_statistics,
        )
        self.training = training

    def check_params(self) -> None:
        super().check_params()
        if self.training not in TRAINING_LOSSES:
            raise ConfigError(f"parameter training: expected one of {TRAINING_LOSSES}, got {self.training!r}")

    def architecture(self) -> dict[str, Any]:
        return {**super().architecture(), "decoder": [*DECODER_WIDTHS, 3 * DECODER_POINTS]}

    def new_model(self) -> FMRModel:
        model = FMRModel()
        with torch.no_grad():
            model.delta.fill_(float(self.delta))
        return model

    def _optional_keys(self) -> tuple[str, ...]:
        # A PointNetLK encoder file has no decoder; registration does not use the decoder.
        return ("delta", "decoder.")

    def training_loss(self, batch: dict[str, torch.Tensor], *, train: bool) -> dict[str, torch.Tensor]:
        """Chamfer reconstruction of both clouds (+ the pose term when semi-supervised); ``pose_error``
        always comes from the IC loop, so validation compares registrations, not reconstructions."""
        model = self.model()
        model.train(train)
        if not self.train_bn_statistics:
            model.encoder.eval()  # the encoder's BN keeps its initial statistics (see PARAMS_DOC)
        recon = torch.zeros((), dtype=batch["p0"].dtype, device=batch["p0"].device)
        for key in ("p0", "p1"):
            cloud = batch[key] - batch[key].mean(dim=1, keepdim=True)
            recon = recon + chamfer(cloud, model.decoder(model.encoder(cloud))).mean()
        model.eval()
        semi = self.training == "semi-supervised"
        # The IC loop adds nothing to the unsupervised loss: skip it (docs/algorithms.md §4).
        if train and not semi:
            nan = torch.full((), float("nan"), dtype=recon.dtype, device=recon.device)
            return {"loss": recon, "pose_error": nan, "chamfer": recon.detach()}
        per_pair, _ = self.batch_pose_errors(batch)
        pose_error = per_pair.mean()
        loss = recon + pose_error if semi else recon
        return {
            "loss": loss,
            "pose_error": pose_error.detach(),
            "chamfer": recon.detach(),
            "pose_errors": per_pair.detach(),
        }

    def save_weights(self, path: Any, *, card: dict[str, Any] | None = None) -> None:
        write_weights(
            path,
            self.model(),
            registrar=self.name,
            architecture=self.architecture(),
            card=card,
            half=("decoder.",),
        )
