"""The PointNet feature extractor φ of PointNetLK and FMR (docs/algorithms.md §3.1, §4).

A shared per-point MLP, each layer a 1×1 convolution, batch normalisation and ReLU, then a max-pool over
the points: φ: (B, N, 3) → (B, K) with K the last width. No T-Nets. The widths are an argument, so the one
class covers learning3d's / FMR's 3→64→64→64→128→1024 and PointNetLK-revisited's 3→64→128→1024.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn

#: learning3d's PointNetLK, the original PointNetLK and FMR's encoder.
WIDTHS_ORIGINAL: tuple[int, ...] = (64, 64, 64, 128, 1024)
#: PointNetLK-revisited's encoder.
WIDTHS_REVISITED: tuple[int, ...] = (64, 128, 1024)


class PointNet(nn.Module):
    """Per-point MLP (Conv1d k=1 + BatchNorm1d + ReLU per layer) and a max-pool.

    Args:
        widths: output channels of each layer; the last is the feature size K.
        in_channels: 3 (xyz).

    State-dict keys: ``convs.{i}.weight`` (C_i, C_{i−1}, 1), ``convs.{i}.bias``, ``bns.{i}.*``.
    """

    def __init__(self, widths: Sequence[int] = WIDTHS_ORIGINAL, in_channels: int = 3) -> None:
        super().__init__()
        self.widths = tuple(int(w) for w in widths)
        channels = (in_channels, *self.widths)
        self.convs = nn.ModuleList(nn.Conv1d(a, b, 1) for a, b in itertools.pairwise(channels))
        self.bns = nn.ModuleList(nn.BatchNorm1d(b, momentum=0.1) for b in self.widths)

    @property
    def feature_size(self) -> int:
        return self.widths[-1]

    def point_features(self, points: torch.Tensor) -> torch.Tensor:
        """Per-point features before the pool: (B, N, 3) → (B, K, N), all ≥ 0.

        In eval mode each layer's BN is folded into its convolution (one batched matmul with the bias
        added, then an in-place ReLU): the same function to float rounding and, on the CPU, about half
        the time of Conv1d + BatchNorm1d + ReLU as three passes. Training mode needs the batch statistics,
        so it keeps the modules."""
        h = points.transpose(1, 2)
        if self.training:
            for conv, bn in zip(self.convs, self.bns, strict=True):
                h = torch.relu(bn(conv(h)))
            return h
        for conv, (s, c) in zip(self.convs, self.bn_scales(), strict=True):
            weight = conv.weight[:, :, 0] * s[:, None]
            bias = conv.bias * s + c
            h = torch.relu_(torch.baddbmm(bias[None, :, None], weight.expand(h.shape[0], -1, -1), h))
        return h

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """Global features (B, K) of (B, N, 3) points."""
        # amax, not max(...).values: no argmax is needed, and on the CPU it is 5-10x faster. Its gradient
        # splits over tied maxima, which only happen at ReLU zeros, where the gradient is 0 anyway.
        return self.point_features(points).amax(dim=2)

    def bn_scales(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Each layer's eval-mode BN as an affine map y = s·z + c (per channel); uses running statistics."""
        out = []
        for bn in self.bns:
            s = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            out.append((s, bn.bias - s * bn.running_mean))
        return out
