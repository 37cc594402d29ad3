"""og-upcr's learned backbone: descriptors from :class:`.network.DescriptorNet`, its checkpoints and the
``regbench train og-upcr`` hooks (docs/algorithms.md §6.6, §6.10; docs/training.md).

:class:`LearnedBackbone` is a mixin of the ``og-upcr`` registrar. With ``descriptors = "learned"`` the
network's per-pixel 32-d unit descriptors of each (resized) frame replace the hand-crafted FPFH ‖ colour
ones at exactly the place the pipeline reads them (``OGUPCR._descriptors``: one (H·W, D) row per pixel,
zero where the depth is missing); matching, RO, GL and GRPA are unchanged. ``weights`` is ``"default"``
(the checkpoint regbench ships, ``methods/weights/og-upcr.pt``), ``"random"`` (the
seeded random init ``weights_seed``: the ``@learned-random`` control) or the path of a checkpoint that
``regbench train og-upcr`` wrote.

Training reads no pose label: :meth:`LearnedBackbone.training_loss` is, by ``train_objective``, the
distillation of :mod:`.distill` (InfoNCE on pixel pairs that the training-free og-upcr's accepted pose puts
on one surface; the default), the seed's :func:`.unsupervised.unsupervised_loss`, or their sum. A pair's
``T_gt`` is read only with ``train = False``, for the monitoring-only pose error of the validation split
(``training_defaults.ground_truth = False`` makes the harness refuse to pick the kept epoch by it).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from regbench.dataset import file_sha256
from regbench.errors import ConfigError
from regbench.methods._lk.checkpoints import FORMAT, FORMAT_VERSION, Weights, load_into, write_weights
from regbench.methods.ogupcr.distill import OBJECTIVES, DistillSettings, contrastive_loss, pose_matches
from regbench.methods.ogupcr.network import VARIANTS, DescriptorNet
from regbench.methods.ogupcr.unsupervised import (
    RENDERERS,
    LossSettings,
    PairBatch,
    pair_features,
    unsupervised_loss,
)
from regbench.registrar import Preset, TrainingDefaults
from regbench.rgbd import RGBDFrame
from regbench.types import Pair

DESCRIPTORS = ("handcrafted", "learned")
#: The Table 3 presets that get a twin on the learned backbone (``@learned-NAME``).
TABLE3 = ("baseline", "grpa", "ocid", "gl", "ro", "full")
#: The network og-upcr builds (docs/algorithms.md §6.10): 32-d descriptors, widths 32/64/96, depth / 3 m.
FEAT_DIM, WIDTHS, DEPTH_SCALE = 32, (32, 64, 96), 3.0
#: Pixels with depth a training frame needs (the registrar refuses fewer than 10 at registration too).
_MIN_VALID = 10

#: What the learned backbone is, against PointMBF (``info og-upcr`` and the README say the same).
VERSUS_POINTMBF = """\
Learned backbone (descriptors = "learned", the @learned presets): regbench's own DescriptorNet, trained by
`regbench train og-upcr` without pose labels. The default objective (train_objective = "distill") is a
distillation from the training-free og-upcr: its GRPA-accepted pose of each training pair maps P's pixels
into Q, and an InfoNCE loss pulls the descriptors of those pixel pairs together. train_objective = "render"
is the seed's UR&R/PointMBF loss alone (Lowe-weighted top-k matches, a weighted Procrustes differentiable in
the weights, each view rendered from the other, masked L1 colour after GRPA's photometric (alpha, beta) fit,
masked L1 depth, 0.1 x the correspondence loss); "render+distill" sums them. What differs from PointMBF: (1)
the geometry branch is a 2-D CNN on the pixel grid (depth, normals, validity), not a 3-level KPConv network
on the points; its neighbourhoods are pixel windows, not metric balls, and there is no voxel grid and no
kernel points; (2) the image branch is a 3-scale U-Net (widths 32/64/96, GroupNorm), not a ResNet-18 U-Net
with BatchNorm; (3) network = "urr" (the default) stacks colour and geometry into one branch; "fusion-lite"
keeps two branches that exchange features after each of 3 down and 2 up stages (concatenation + 1x1 conv,
residual), on the shared grid, so without PointMBF's k-NN pixel/point pooling; "urr-rgb" is UR&R's
colour-only input; (4) colour is standardised per image before the network; (5) RO and GL are not in the
training loop (the Procrustes on all matches or UR&R's randomized subsets is), and the renderer is GRPA's
Gaussian rasteriser when grpa is on, else UR&R's point renderer; (6) trained on CPU for far fewer steps (the
card says how many), on rgbd-rooms or your own rgbd: sequences, not ScanNet; no pretrained weights of
PointMBF or UR&R are used; (7) the shipped checkpoint's objective is the distillation above, not the seed's
rendering loss, which did not beat the random network on a CPU budget (docs/training.md)."""


def shipped_weights() -> Path:
    """Where regbench ships og-upcr's checkpoint (``methods/weights/og-upcr.pt``; there may be none)."""
    return Path(str(resources.files("regbench.methods") / "weights" / "og-upcr.pt"))


def _first_line(exc: BaseException) -> str:
    """One line of a (often many-line) torch error: its first non-empty line."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[0]}" if lines else type(exc).__name__


def read_checkpoint(path: Path, architecture: Mapping[str, Any]) -> Weights:
    """Read an og-upcr checkpoint onto the CPU; a one-line ConfigError naming ``path`` when it is missing,
    unreadable (corrupt, truncated), not a regbench weight file, another registrar's, or made for another
    network than ``architecture`` (:meth:`LearnedBackbone.architecture`)."""
    if not path.is_file():
        raise ConfigError(f"weights {path}: no such file")
    try:  # weights_only: a checkpoint is tensors and plain values; nothing else is unpickled
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ConfigError(f"weights {path}: corrupt or not a torch file ({_first_line(exc)})") from None
    if not isinstance(raw, Mapping) or raw.get("format") != FORMAT:
        raise ConfigError(
            f"weights {path}: not a regbench weight file (og-upcr writes them with `regbench train`)"
        )
    if raw.get("format_version") != FORMAT_VERSION:
        raise ConfigError(f"weights {path}: format_version {raw.get('format_version')!r} is not supported")
    if raw.get("registrar") != "og-upcr":
        raise ConfigError(
            f"weights {path}: a checkpoint of {raw.get('registrar')!r}, not of og-upcr's descriptor network"
        )
    found = dict(raw.get("architecture") or {})
    if found != dict(architecture):
        raise ConfigError(
            f"weights {path}: made for the network {found}, but this og-upcr builds {dict(architecture)}",
            hint=f"set network={found.get('variant')!r} to use it" if "variant" in found else None,
        )
    state = raw.get("state_dict")
    if not isinstance(state, Mapping):
        raise ConfigError(f"weights {path}: corrupt: no state_dict")
    meta = {"registrar": raw.get("registrar"), "architecture": found, "card": raw.get("card", {})}
    return Weights(dict(state), "regbench", meta)


def new_network(variant: str, seed: int) -> DescriptorNet:
    """The untrained network of ``variant``, initialised from ``seed`` (the global torch generator is left
    as it was: the init is a function of the seed alone)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return DescriptorNet(variant, feat_dim=FEAT_DIM, widths=WIDTHS, depth_scale=DEPTH_SCALE)


def learned_presets(presets: Mapping[str, Preset]) -> dict[str, Preset]:
    """``@learned`` (all stages), ``@learned-random`` (its control) and ``@learned-NAME`` for each Table 3
    preset NAME of ``presets``: the same switches on the learned backbone."""
    on = {"descriptors": "learned", "weights": "default"}
    out = {
        "learned": Preset(
            {**presets["full"].params, **on},
            doc="RO + GL + GRPA on the learned backbone (the shipped checkpoint; weights=PATH for yours)",
        ),
        "learned-random": Preset(
            {**presets["full"].params, **on, "weights": "random"},
            doc="the same network with seeded random weights: the control that shows what training adds",
            kind="control",
        ),
    }
    for name in TABLE3:
        out[f"learned-{name}"] = Preset(
            {**presets[name].params, **on}, doc=f"{presets[name].doc}, on the learned backbone"
        )
    return out


@dataclass(frozen=True, eq=False)
class TrainingBatch:
    """What :meth:`LearnedBackbone.training_batch` hands to the loss.

    Attributes:
        views: the frames as tensors; ``views.T_gt`` ((B, 4, 4) camera Q ← camera P, NaN where a pair has
            none) is for the validation's monitoring only.
        seed: seeds the randomized Procrustes subsets of this batch.
        pair_ids: the pairs, in order.
        teacher: with ``train_objective`` including ``distill``, (B, 4, 4) float64 poses camera Q ← camera
            P of the training-free og-upcr on the same frames, NaN where GRPA's acceptance rule rejected
            its pose; ``None`` otherwise.
    """

    views: PairBatch
    seed: int
    pair_ids: tuple[str, ...]
    teacher: torch.Tensor | None = None


def _camera_gt(pair: Pair) -> np.ndarray:
    """The pair's T_gt between the two cameras (target camera ← source camera); NaN when it has none."""
    if pair.T_gt is None:
        return np.full((4, 4), np.nan)
    src, tgt = pair.source_rgbd, pair.target_rgbd
    assert src is not None and tgt is not None
    return np.linalg.inv(tgt.T_cloud_cam) @ pair.T_gt @ src.T_cloud_cam


def pose_errors(T: torch.Tensor, T_gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per pair (B,): ‖T·T_gt⁻¹ − I‖²_F (translations in metres), the rotation error (degrees) and the
    translation error ‖t − t_gt‖ (m) of (B, 4, 4) float64 estimates against ground truths."""
    T, T_gt = T.to(torch.float64), T_gt.to(torch.float64)
    delta = T @ torch.linalg.inv(T_gt)
    frob = ((delta - torch.eye(4, dtype=T.dtype, device=T.device)) ** 2).sum(dim=(1, 2))
    trace = delta[:, 0, 0] + delta[:, 1, 1] + delta[:, 2, 2]
    rre = torch.rad2deg(torch.arccos(((trace - 1) / 2).clamp(-1.0, 1.0)))
    rte = torch.linalg.vector_norm(T[:, :3, 3] - T_gt[:, :3, 3], dim=1)
    return frob, rre, rte


class LearnedBackbone:
    """Mixin of ``og-upcr``: the learned descriptor backbone and the training hooks (module docstring).

    Reads the registrar's params ``descriptors``, ``network``, ``weights``, ``weights_seed``,
    ``image_size``, ``grpa``, ``train_renderer``, ``train_corres`` and ``train_objective``, and
    ``_device()`` of :class:`regbench.methods._torch.TorchDevice`, which the registrar also derives from.
    """

    name: ClassVar[str]
    trainable: ClassVar[bool] = True
    training_defaults: ClassVar[TrainingDefaults] = TrainingDefaults(
        batch_size=8,  # UR&R's and PointMBF's batch and weight decay (docs/algorithms.md §6.6)
        lr=1e-3,  # 10× UR&R's 1e-4: ~400 CPU steps, not ScanNet's many thousands (docs/training.md)
        weight_decay=1e-6,
        epochs=25,
        max_iter=0,  # no inner iterations: one forward pass per view
        perturbation="",  # the views' own relative pose: a rigid perturbation would not change a pixel
        val_perturbation="",
        dataset="rgbd-rooms",
        dataset_options={"photometric": True, "rooms": 24},
        # One epoch of these took 99-125 s at one thread with the default objective (the first 506 s, with the
        # teacher's registrations) on the 2-core development machine (docs/training.md).
        train_pairs=128,
        val_pairs=32,
        select="loss",
        ground_truth=False,
        params={"descriptors": "learned"},
        quick={
            "train_pairs": 4,
            "val_pairs": 2,
            "epochs": 3,
            "batch_size": 2,
            "lr": 1e-3,
            "dataset_options": {"resolution": 64, "rooms": 2},
            "params": {"image_size": 64, "train_corres": 100},
        },
    )

    descriptors: str
    network: str
    weights: str
    weights_seed: int
    image_size: int | None
    grpa: bool
    train_renderer: str | None
    train_corres: int
    train_objective: str
    _net: DescriptorNet | None = None
    _net_sha: str = ""
    _teacher: Any = None
    _teacher_poses: dict[str, np.ndarray] | None = None

    # -- params and loading -----------------------------------------------------------------------------

    def check_backbone_params(self) -> None:
        """ConfigError for a bad backbone param, or ``@learned`` while no checkpoint is shipped."""
        if self.descriptors not in DESCRIPTORS:
            raise ConfigError(
                f"parameter descriptors: expected one of {', '.join(DESCRIPTORS)}, got {self.descriptors!r}"
            )
        if self.network not in VARIANTS:
            raise ConfigError(
                f"parameter network: expected one of {', '.join(VARIANTS)}, got {self.network!r}"
            )
        if not isinstance(self.weights, str) or not self.weights:
            raise ConfigError(
                f"parameter weights: expected 'default', 'random' or a path, got {self.weights!r}"
            )
        seed = self.weights_seed
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"parameter weights_seed: expected an integer ≥ 0, got {seed!r}")
        if self.train_renderer is not None and self.train_renderer not in RENDERERS:
            raise ConfigError(
                f"parameter train_renderer: expected one of {', '.join(RENDERERS)} or None, "
                f"got {self.train_renderer!r}"
            )
        if self.train_objective not in OBJECTIVES:
            raise ConfigError(
                f"parameter train_objective: expected one of {', '.join(OBJECTIVES)}, "
                f"got {self.train_objective!r}"
            )
        k = self.train_corres
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ConfigError(f"parameter train_corres: expected an integer ≥ 1, got {k!r}")
        if self.descriptors == "learned" and self.weights == "default" and not shipped_weights().is_file():
            raise ConfigError(
                f"og-upcr: no shipped checkpoint of the learned backbone at {shipped_weights()}",
                hint="train one with `regbench train og-upcr --out og-upcr.pt` and pass "
                "--param og-upcr@learned.weights=og-upcr.pt (LABEL.weights for another preset), or use "
                "og-upcr@learned-random (the untrained control)",
            )

    def architecture(self) -> dict[str, Any]:
        """The network a checkpoint must be made for (what ``regbench train`` records)."""
        return {
            "variant": self.network,
            "feat_dim": FEAT_DIM,
            "widths": list(WIDTHS),
            "depth_scale": DEPTH_SCALE,
        }

    def load_backbone(self) -> None:
        """Build the network from ``weights`` (the shipped file, the seeded init or a path), on the device,
        in eval mode (:class:`.network.DescriptorNet` uses GroupNorm: eval and train compute the same)."""
        net = new_network(self.network, int(self.weights_seed))
        if self.weights == "random":
            self._net_sha = "random"
        else:
            path = shipped_weights() if self.weights == "default" else Path(self.weights)
            weights = read_checkpoint(path, self.architecture())
            load_into(net, weights, path)
            self._net_sha = file_sha256(path)[:12]
        self._net = net.to(self._device()).eval()

    def backbone(self) -> DescriptorNet:
        """The network (built on first use when ``setup`` did not)."""
        if self._net is None:
            self.load_backbone()
        assert self._net is not None
        return self._net

    def backbone_diagnostics(self) -> dict[str, Any]:
        """What a learned record adds to its diagnostics (nothing for the hand-crafted descriptors)."""
        if self.descriptors != "learned":
            return {}
        return {"descriptors": f"learned:{self.network}", "weights_sha256": self._net_sha or "random"}

    def learned_descriptors(self, frame: RGBDFrame) -> np.ndarray:
        """(H·W, 32) float32 unit descriptors of every pixel of ``frame`` (row-major; zero rows where the
        depth is missing), as :func:`.descriptors.pixel_descriptors` gives the hand-crafted ones."""
        net = self.backbone()
        device = self._device()
        as_t = lambda a: torch.tensor(np.array(a[None]), dtype=torch.float32, device=device)  # noqa: E731
        with torch.no_grad():  # (np.array: the frame's arrays are read-only, torch wants writable ones)
            out = net(as_t(frame.color), as_t(frame.depth), as_t(frame.K))[0]
        desc = out.flatten(1).T.contiguous().cpu().numpy()
        desc[~frame.valid.reshape(-1)] = 0.0
        return desc

    # -- training hooks (regbench train) ----------------------------------------------------------------

    def training_module(self) -> torch.nn.Module:
        """The descriptor network (``regbench train`` optimises all of it)."""
        return self.backbone()

    def _training_frame(self, frame: RGBDFrame, pair: Pair, role: str) -> RGBDFrame:
        size = self.image_size
        if size is not None and frame.shape != (size, size):
            frame = frame.resized(int(size))
        n_valid = int(frame.valid.sum())
        if n_valid < _MIN_VALID:
            raise ConfigError(
                f"train og-upcr: pair {pair.pair_id}: the {role} frame has {n_valid} pixels with depth"
            )
        return frame

    def training_batch(self, pairs: Sequence[Pair], rng: np.random.Generator) -> TrainingBatch:
        """The frames of ``pairs`` at ``image_size`` (K rescaled) as tensors on the device; each pair's T_gt
        rides along for the validation's monitoring only (the loss never reads it)."""
        frames = []
        for pair in pairs:
            if pair.source_rgbd is None or pair.target_rgbd is None:
                raise ConfigError(f"train og-upcr: pair {pair.pair_id} has no RGB-D frames")
            frames.append(
                (
                    self._training_frame(pair.source_rgbd, pair, "source"),
                    self._training_frame(pair.target_rgbd, pair, "target"),
                )
            )
        shapes = {f.shape for both in frames for f in both}
        if len(shapes) != 1:
            raise ConfigError(f"train og-upcr: frames of several sizes {sorted(shapes)}; set image_size")
        device = self._device()

        def stack(values: list[np.ndarray], dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.as_tensor(np.stack(values), dtype=dtype, device=device)

        src, tgt = [f[0] for f in frames], [f[1] for f in frames]
        views = PairBatch(
            stack([f.color for f in src]),
            stack([f.depth for f in src]),
            stack([f.K for f in src]),
            stack([f.color for f in tgt]),
            stack([f.depth for f in tgt]),
            stack([f.K for f in tgt]),
            stack([_camera_gt(p) for p in pairs], torch.float64),
        )
        seed = int(rng.integers(2**63 - 1))
        teacher = None
        if "distill" in self.train_objective:
            poses = [self._teacher_pose(p, src, tgt) for p, (src, tgt) in zip(pairs, frames, strict=True)]
            teacher = stack(poses, torch.float64)
        return TrainingBatch(views, seed, tuple(p.pair_id for p in pairs), teacher)

    def _teacher_pose(self, pair: Pair, src: RGBDFrame, tgt: RGBDFrame) -> np.ndarray:
        """The training-free og-upcr's pose camera Q ← camera P of the pair's (resized) frames, computed
        once per pair id and kept; NaN when GRPA's acceptance rule rejected it. The teacher reads the frames
        only (never ``T_gt``) and draws from a fixed seed, so a resumed training sees the same poses."""
        if self._teacher_poses is None:
            self._teacher_poses = {}
        key = pair.pair_id
        if key not in self._teacher_poses:
            if self._teacher is None:
                # Deferred: the registrar module imports this mixin.
                from regbench.methods.ogupcr.registrar import OGUPCR

                self._teacher = OGUPCR(image_size=self.image_size, device="cpu")
            with torch.enable_grad():  # GRPA optimises the pose, also inside a no-grad validation
                T, diag, _ = self._teacher.register_frames(
                    src, tgt, rng=np.random.default_rng(0), device=torch.device("cpu")
                )
            accepted = bool(diag.get("grpa_accepted", False))
            self._teacher_poses[key] = T if accepted else np.full((4, 4), np.nan)
        return self._teacher_poses[key]

    def loss_settings(self) -> LossSettings:
        """The loss of §6.10 with UR&R's values; the renderer follows ``grpa`` unless ``train_renderer``
        names one (GRPA off means the point renderer for training: docs/algorithms.md §6.8)."""
        renderer = self.train_renderer or ("gaussians" if self.grpa else "points")
        return LossSettings(num_corres=int(self.train_corres), renderer=renderer)

    def training_loss(self, batch: TrainingBatch, *, train: bool) -> dict[str, torch.Tensor]:
        """``loss`` (the unsupervised loss) and its parts; with ``train = False`` also the monitoring-only
        ``pose_error`` (mean ‖T·T_gt⁻¹ − I‖²_F), ``pose_errors`` and ``gt_rre_deg`` / ``gt_rte_m``."""
        net = self.backbone()
        net.train(train)
        feats = pair_features(net, batch.views)
        terms: dict[str, torch.Tensor] = {}
        loss: torch.Tensor | None = None
        # The seed's terms: always at validation (its pose is the monitored one), in training when chosen.
        if "render" in self.train_objective or not train:
            render, parts = unsupervised_loss(
                batch.views, net, self.loss_settings(), np.random.default_rng(batch.seed), features=feats
            )
            terms.update(
                rgb=parts["rgb"], depth=parts["depth"], corr=parts["corr"], n_matches=parts["n_matches"]
            )
            if "render" in self.train_objective:
                loss = render
        if "distill" in self.train_objective:
            distill, used = self._distill_loss(feats, batch)
            loss = distill if loss is None else loss + distill
            terms.update(distill=distill.detach(), teacher_used=torch.tensor(used))
        assert loss is not None  # OBJECTIVES names render, distill or both
        terms["loss"] = loss
        if train:  # no ground truth while training: the step sees the loss alone
            terms["pose_error"] = torch.full((), float("nan"))
            return terms
        assert batch.views.T_gt is not None
        frob, rre, rte = pose_errors(parts["T"], batch.views.T_gt)
        terms.update(pose_error=frob.mean(), pose_errors=frob, gt_rre_deg=rre.mean(), gt_rte_m=rte.mean())
        return terms

    def _distill_loss(self, feats: torch.Tensor, batch: TrainingBatch) -> tuple[torch.Tensor, float]:
        """Mean InfoNCE (:func:`.distill.contrastive_loss`) over the pairs whose teacher pose was accepted
        and gives enough pixel pairs, and the share of such pairs; a zero that keeps the graph when none."""
        views, teacher = batch.views, batch.teacher
        assert teacher is not None
        B = len(views)
        flat = feats.flatten(2).transpose(1, 2)  # (2B, H·W, D)
        settings = DistillSettings()
        generator = torch.Generator().manual_seed(batch.seed)
        losses = []
        for b in range(B):
            if bool(torch.isnan(teacher[b]).any()):
                continue
            src, tgt = pose_matches(
                views.depth_p[b], views.K_p[b], views.depth_q[b], views.K_q[b], teacher[b], settings
            )
            loss = contrastive_loss(flat[b], flat[B + b], src, tgt, generator, settings)
            if loss is not None:
                losses.append(loss)
        if not losses:
            return feats.sum() * 0.0, 0.0
        return torch.stack(losses).mean(), len(losses) / B

    def save_weights(self, path: Path | str, *, card: dict[str, Any] | None = None) -> None:
        """Write the network in regbench's weight format (``weights=PATH`` loads it back)."""
        write_weights(path, self.backbone(), registrar="og-upcr", architecture=self.architecture(), card=card)
