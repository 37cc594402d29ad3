"""Device handling shared by the torch registrars (cpd, pointnetlk, pointnetlk-analytic, fmr, og-upcr)."""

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


class TorchDevice:
    """The device rule of the torch registrars: the ``device`` parameter when set, else the device the
    harness gave :meth:`Registrar.setup`. Mixed into cpd, the PointNetLK family, fmr and og-upcr (three
    copies of these lines before)."""

    device: str | None
    _setup_device: str = "cpu"

    def _use_setup_device(self, device: str) -> torch.device:
        """Remember ``device`` (from ``setup``) and return the device runs will use; ConfigError early when
        it is malformed or not available."""
        device_type(device)
        self._setup_device = device
        target = self._device()
        require_available(target)
        return target

    def _device(self) -> torch.device:
        return torch.device(self.device if self.device is not None else self._setup_device)
