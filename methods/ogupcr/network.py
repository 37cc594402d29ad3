"""The learned OG-UPCR descriptor network: per-pixel unit descriptors from RGB-D (docs/algorithms.md §6.10).

Three variants of one small 2-D encoder–decoder (a U-Net of three scales, GroupNorm, nearest up-sampling):

* ``urr-rgb`` — UR&R's input: colour only, one image branch.
* ``urr`` — colour, depth, camera-frame normals and the validity mask stacked as 8 input channels (early
  fusion) into the same single branch.
* ``fusion-lite`` — PointMBF's two-branch layout on the pixel grid: an image branch on colour and a
  half-width geometry branch on depth + normals + validity (standing in for the KPConv point branch),
  exchanging features both ways after every encoder and decoder stage (3 down, 2 up; each exchange a
  concatenation and a 1×1 convolution added residually), then a fusion head.

Inputs are batched tensors on any device: ``rgb`` (B, H, W, 3) in [0, 1], ``depth`` (B, H, W) metres (0 =
invalid) and ``K`` (B, 3, 3). The output is (B, D, H, W) L2-normalised descriptors. Nothing here moves a
tensor between devices, and every operation is deterministic on the CPU and CUDA (nearest up-sampling, no
scatter), so ``torch.use_deterministic_algorithms(True)`` holds.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional

VARIANTS = ("urr-rgb", "urr", "fusion-lite")
#: Geometry channels: depth / depth_scale, the three normal components, the validity mask.
GEOMETRY_CHANNELS = 5


def camera_points(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Back-project every pixel: (B, H, W) depth (m) and (B, 3, 3) K → (B, H, W, 3) camera points.

    X = d · K⁻¹ [u, v, 1]ᵀ with u the column and v the row (zero skew); zero depth lands at the origin.
    """
    B, H, W = depth.shape
    v = torch.arange(H, dtype=depth.dtype, device=depth.device).view(1, H, 1)
    u = torch.arange(W, dtype=depth.dtype, device=depth.device).view(1, 1, W)
    fx, fy = K[:, 0, 0].view(B, 1, 1), K[:, 1, 1].view(B, 1, 1)
    cx, cy = K[:, 0, 2].view(B, 1, 1), K[:, 1, 2].view(B, 1, 1)
    return torch.stack(((u - cx) / fx * depth, (v - cy) / fy * depth, depth.expand(B, H, W)), -1)


def normals_from_depth(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Camera-facing unit normals from central differences of the back-projected points.

    Args:
        depth: (B, H, W) metres, 0 = invalid; K: (B, 3, 3).

    Returns:
        (B, H, W, 3) normals with n · X ≤ 0 (towards the camera); zero where the pixel or one of its four
        neighbours has no depth, and on the image border.
    """
    X = camera_points(depth, K)
    valid = depth > 0
    du = torch.zeros_like(X)
    dv = torch.zeros_like(X)
    du[:, :, 1:-1] = X[:, :, 2:] - X[:, :, :-2]
    dv[:, 1:-1] = X[:, 2:] - X[:, :-2]
    ok = torch.zeros_like(valid)
    ok[:, 1:-1, 1:-1] = (
        valid[:, 1:-1, 1:-1]
        & valid[:, 1:-1, 2:]
        & valid[:, 1:-1, :-2]
        & valid[:, 2:, 1:-1]
        & valid[:, :-2, 1:-1]
    )
    n = torch.linalg.cross(du, dv, dim=-1)
    n = n / torch.linalg.vector_norm(n, dim=-1, keepdim=True).clamp(min=1e-12)
    # Orient towards the camera: the only viewpoint a view's normals can be referred to.
    flip = (n * X).sum(-1, keepdim=True) > 0
    n = torch.where(flip, -n, n)
    return torch.where(ok[..., None], n, torch.zeros_like(n))


def network_inputs(
    rgb: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, depth_scale: float = 3.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """The two input stacks, channels first: colour (B, 3, H, W) and geometry (B, 5, H, W).

    Colour is standardised per image and channel (mean 0, std 1 over all pixels, std floored at 1e-3), so a
    view's global gain and bias exp(α)·I + β do not reach the network. Geometry is [d / depth_scale,
    n_x, n_y, n_z, valid], zero where the depth is missing.
    """
    color = rgb.permute(0, 3, 1, 2)
    mean = color.mean(dim=(2, 3), keepdim=True)
    std = color.std(dim=(2, 3), keepdim=True).clamp(min=1e-3)
    color = (color - mean) / std
    valid = (depth > 0).to(rgb.dtype)
    normals = normals_from_depth(depth, K).to(rgb.dtype)
    geometry = torch.cat(
        ((depth.to(rgb.dtype) / depth_scale)[:, None], normals.permute(0, 3, 1, 2), valid[:, None]), 1
    )
    return color, geometry


def _norm(channels: int) -> nn.GroupNorm:
    # GroupNorm, not UR&R's BatchNorm: batches of a few view pairs, and eval behaves exactly as training.
    return nn.GroupNorm(min(8, channels), channels)


class ConvNormReLU(nn.Sequential):
    """3×3 convolution (optionally strided), GroupNorm, ReLU."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__(
            nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False), _norm(c_out), nn.ReLU()
        )


class ResBlock(nn.Module):
    """ResNet basic block at constant width: x + GN(conv(ReLU(GN(conv(x))))), then ReLU."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.norm1 = _norm(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.norm2 = _norm(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = functional.relu(self.norm1(self.conv1(x)))
        return functional.relu(x + self.norm2(self.conv2(y)))


def _up(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Nearest up-sampling to ``like``'s size (deterministic backward on CUDA, unlike bilinear)."""
    return functional.interpolate(x, size=like.shape[-2:], mode="nearest")


class UNetBranch(nn.Module):
    """Three-scale encoder–decoder; :meth:`stages` yields its 5 stage outputs so that two branches can
    exchange features between stages (encoder at 1, ½, ¼ resolution; decoder at ½, 1)."""

    def __init__(self, c_in: int, widths: tuple[int, int, int]) -> None:
        super().__init__()
        w0, w1, w2 = widths
        self.enc0 = nn.Sequential(ConvNormReLU(c_in, w0), ResBlock(w0))
        self.enc1 = nn.Sequential(ConvNormReLU(w0, w1, stride=2), ResBlock(w1))
        self.enc2 = nn.Sequential(ConvNormReLU(w1, w2, stride=2), ResBlock(w2))
        self.dec1 = ConvNormReLU(w2 + w1, w1)
        self.dec0 = ConvNormReLU(w1 + w0, w0)
        self.widths = widths

    def stage(self, index: int, x: torch.Tensor, skips: list[torch.Tensor]) -> torch.Tensor:
        """Stage ``index`` (0–4) applied to the previous stage's output ``x``; ``skips`` holds the encoder
        outputs so far (appended to by stages 0–2)."""
        if index < 3:
            out = (self.enc0, self.enc1, self.enc2)[index](x)
            skips.append(out)
            return out
        skip = skips[4 - index]  # stage 3 joins the ½-scale encoder output, stage 4 the full-scale one
        return (self.dec1, self.dec0)[index - 3](torch.cat((_up(x, skip), skip), 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips: list[torch.Tensor] = []
        for i in range(5):
            x = self.stage(i, x, skips)
        return x


class Exchange(nn.Module):
    """Bidirectional fusion of two same-size feature maps: each gains a 1×1 conv of their concatenation."""

    def __init__(self, c_a: int, c_b: int) -> None:
        super().__init__()
        self.to_a = nn.Conv2d(c_a + c_b, c_a, 1)
        self.to_b = nn.Conv2d(c_a + c_b, c_b, 1)

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        both = torch.cat((a, b), 1)
        return a + self.to_a(both), b + self.to_b(both)


class DescriptorNet(nn.Module):
    """Per-pixel unit descriptors from an RGB-D view (module docstring for the variants).

    Args:
        variant: ``urr-rgb``, ``urr`` or ``fusion-lite``.
        feat_dim: descriptor length D (32, as UR&R and PointMBF).
        widths: channels of the image branch at full, ½ and ¼ resolution; the geometry branch of
            ``fusion-lite`` has half of each.
        depth_scale: depth is fed as d / depth_scale (m / m).
    """

    def __init__(
        self,
        variant: str = "urr",
        feat_dim: int = 32,
        widths: tuple[int, int, int] = (32, 64, 96),
        depth_scale: float = 3.0,
    ) -> None:
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"network variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
        if feat_dim < 1 or len(widths) != 3 or min(widths) < 2 or depth_scale <= 0:
            raise ValueError(
                f"network: need feat_dim ≥ 1, three widths ≥ 2 and depth_scale > 0, got feat_dim={feat_dim}, "
                f"widths={widths}, depth_scale={depth_scale}"
            )
        self.variant = variant
        self.feat_dim = int(feat_dim)
        self.widths = tuple(int(w) for w in widths)
        self.depth_scale = float(depth_scale)
        c_in = 3 if variant == "urr-rgb" else 3 + GEOMETRY_CHANNELS
        self.image = UNetBranch(c_in if variant != "fusion-lite" else 3, self.widths)
        head_in = self.widths[0]
        if variant == "fusion-lite":
            geo_widths = tuple(max(2, w // 2) for w in self.widths)
            self.geometry = UNetBranch(GEOMETRY_CHANNELS, geo_widths)  # type: ignore[arg-type]
            stage_widths = (0, 1, 2, 1, 0)
            self.exchanges = nn.ModuleList(Exchange(self.widths[s], geo_widths[s]) for s in stage_widths)
            head_in += geo_widths[0]
            self.head = nn.Sequential(
                nn.Conv2d(head_in, head_in, 1), nn.ReLU(), nn.Conv2d(head_in, feat_dim, 1)
            )
        else:
            self.head = nn.Conv2d(head_in, feat_dim, 1)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 3) colour, (B, H, W) depth (m), (B, 3, 3) K → (B, feat_dim, H, W) unit descriptors."""
        color, geometry = network_inputs(rgb, depth, K, self.depth_scale)
        if self.variant == "fusion-lite":
            x, g = color, geometry
            skips_x: list[torch.Tensor] = []
            skips_g: list[torch.Tensor] = []
            for i, exchange in enumerate(self.exchanges):
                x = self.image.stage(i, x, skips_x)
                g = self.geometry.stage(i, g, skips_g)
                x, g = exchange(x, g)
                if i < 3:  # the decoder's skips carry the fused encoder features
                    skips_x[-1], skips_g[-1] = x, g
            features = self.head(torch.cat((x, g), 1))
        else:
            x = color if self.variant == "urr-rgb" else torch.cat((color, geometry), 1)
            features = self.head(self.image(x))
        return functional.normalize(features, dim=1, eps=1e-12)

    def config(self) -> dict[str, object]:
        """The constructor arguments (what a checkpoint must record to rebuild the network)."""
        return {
            "variant": self.variant,
            "feat_dim": self.feat_dim,
            "widths": list(self.widths),
            "depth_scale": self.depth_scale,
        }


def parameter_count(module: nn.Module) -> int:
    """Number of trainable scalars."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
