"""Device handling shared by the torch registrars (cpd, pointnetlk, pointnetlk-analytic, fmr)."""

from __future__ import annotations

from typing import Any

import torch

from regbench.errors import ConfigError


def device_type(device: Any) -> str:
    """The type (cpu | cuda) of a device string; ConfigError for anything else."""
    try:
        kind = torch.device(device).type
    except (RuntimeError, TypeError) as exc:
        raise ConfigError(f"parameter device: expected 'cpu' or 'cuda[:N]', got {device!r}") from exc
    if kind not in ("cpu", "cuda"):
        raise ConfigError(f"parameter device: expected 'cpu' or 'cuda[:N]', got {device!r}")
    return kind


def require_available(device: torch.device) -> None:
    """ConfigError when ``device`` is CUDA and this machine has none."""
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {str(device)!r}: CUDA is not available", hint="use device='cpu'")
