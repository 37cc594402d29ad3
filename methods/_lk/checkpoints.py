"""Weight files: regbench's own format and the public PointNetLK checkpoints, with explicit key maps.

regbench writes ``{"format": "regbench.weights", "format_version": 1, "registrar": NAME,
"architecture": {...}, "state_dict": {...}, "card": {...}}`` with ``torch.save``. Public files are raw
state_dicts (legacy torch pickles), read with ``torch.load(map_location="cpu")`` and mapped key by key:

* learning3d ``PointNetLK`` (``best_model.t7``): ``dt`` (1, 6) → the finite-difference steps;
  ``feature_model.conv{i}.*`` → ``convs.{i−1}.*``; ``feature_model.bn{i}.*`` → ``bns.{i−1}.*``.
* learning3d ``PointNet`` alone (``best_ptnet_model.t7``): the same without the ``feature_model.`` prefix.
* PointNetLK-revisited (``model_trained_on_ModelNet40_model_best.pth``): ``ptnet.mlp{i}.0.*`` (the conv)
  → ``convs.{i−1}.*``, ``ptnet.mlp{i}.1.*`` (the BN) → ``bns.{i−1}.*``.

A file whose keys or shapes do not fit the model raises one :class:`~regbench.errors.ConfigError` that
names every missing, unexpected and mis-shaped key.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from regbench.errors import ConfigError

FORMAT = "regbench.weights"
FORMAT_VERSION = 1
_BN_FIELDS = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")


@dataclass(frozen=True)
class Weights:
    """A state_dict in regbench's key names, plus what the file said about itself.

    Attributes:
        state: key → tensor, in the module's own names (``encoder.convs.0.weight``…, ``delta``).
        source_format: ``regbench``, ``learning3d``, ``learning3d-pointnet`` or ``revisited``.
        meta: the regbench file's ``architecture`` and ``card`` (empty for public files).
    """

    state: dict[str, torch.Tensor]
    source_format: str
    meta: dict[str, Any]


def _rename(state: Mapping[str, Any], pattern: str, template: str, prefix: str) -> dict[str, Any]:
    """Rename keys matching ``pattern`` (groups: layer, field) to ``prefix + template``; drop others."""
    out: dict[str, Any] = {}
    rx = re.compile(pattern)
    for key, value in state.items():
        m = rx.fullmatch(key)
        if m:
            out[prefix + template.format(int(m.group(1)) - 1, m.group(2))] = value
    return out


def map_public_state(
    state: Mapping[str, Any], *, encoder_prefix: str = "encoder."
) -> tuple[dict[str, Any], str]:
    """Map a public state_dict to regbench's names; returns (state, source format). Unknown → ConfigError."""
    keys = set(state)
    if any(k.startswith("feature_model.") for k in keys):
        out = _rename(state, r"feature_model\.conv(\d+)\.(weight|bias)", "convs.{}.{}", encoder_prefix)
        out |= _rename(state, r"feature_model\.bn(\d+)\.(\w+)", "bns.{}.{}", encoder_prefix)
        if "dt" in state:
            out["delta"] = state["dt"].reshape(6)
        extra = keys - {"dt"} - {k for k in keys if re.fullmatch(r"feature_model\.(conv|bn)\d+\.\w+", k)}
        return _with_extra(out, extra), "learning3d"
    if any(k.startswith("ptnet.mlp") for k in keys):
        out = _rename(state, r"ptnet\.mlp(\d+)\.0\.(weight|bias)", "convs.{}.{}", encoder_prefix)
        out |= _rename(state, r"ptnet\.mlp(\d+)\.1\.(\w+)", "bns.{}.{}", encoder_prefix)
        extra = {k for k in keys if not re.fullmatch(r"ptnet\.mlp\d+\.[01]\.\w+", k)}
        return _with_extra(out, extra), "revisited"
    if "conv1.weight" in keys:
        out = _rename(state, r"conv(\d+)\.(weight|bias)", "convs.{}.{}", encoder_prefix)
        out |= _rename(state, r"bn(\d+)\.(\w+)", "bns.{}.{}", encoder_prefix)
        extra = {k for k in keys if not re.fullmatch(r"(conv|bn)\d+\.\w+", k)}
        return _with_extra(out, extra), "learning3d-pointnet"
    sample = ", ".join(sorted(keys)[:6])
    raise ConfigError(
        f"unrecognised weight file layout (first keys: {sample})",
        hint="expected a regbench weight file, learning3d's PointNetLK/PointNet or PointNetLK-revisited",
    )


def _with_extra(out: dict[str, Any], extra: set[str]) -> dict[str, Any]:
    """Keep keys the map does not know under their own names, so the shape check reports them."""
    for key in extra:
        out["<unmapped> " + key] = None
    return out


def read_weights(path: Path | str) -> Weights:
    """Read a weight file (regbench's or a public one) onto the CPU. ConfigError names the path on failure."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"weights {path}: no such file")
    try:
        # weights_only=False: the public files are legacy pickles of plain OrderedDicts of tensors.
        raw = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:
        raise ConfigError(
            f"weights {path}: cannot be read by torch.load ({type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(raw, Mapping):
        raise ConfigError(
            f"weights {path}: expected a state_dict or a regbench weight file, got {type(raw).__name__}"
        )
    if raw.get("format") == FORMAT:
        if raw.get("format_version") != FORMAT_VERSION:
            raise ConfigError(
                f"weights {path}: format_version {raw.get('format_version')!r} is not supported"
            )
        state = {k: v.float() if v.is_floating_point() else v for k, v in raw["state_dict"].items()}
        meta = {
            "registrar": raw.get("registrar"),
            "architecture": raw.get("architecture", {}),
            "card": raw.get("card", {}),
        }
        return Weights(state, "regbench", meta)
    try:
        state, fmt = map_public_state(raw)
    except ConfigError as exc:
        raise ConfigError(f"weights {path}: {exc.message}", hint=exc.hint) from None
    return Weights(state, fmt, {})


def load_into(
    module: torch.nn.Module, weights: Weights, path: Path | str, *, optional: tuple[str, ...] = ()
) -> None:
    """Copy ``weights`` into ``module``; one ConfigError names every missing / unexpected / mis-shaped key.

    ``optional`` keys of the module may be absent from the file (they keep their current values), e.g. FMR's
    decoder when a PointNetLK encoder is loaded.
    """
    own = module.state_dict()
    missing = [k for k in own if k not in weights.state and not k.startswith(optional)]
    unexpected = [k for k in weights.state if k not in own]
    misshaped = [
        f"{k} {tuple(v.shape)} (model expects {tuple(own[k].shape)})"
        for k, v in weights.state.items()
        if k in own and v is not None and tuple(v.shape) != tuple(own[k].shape)
    ]
    if missing or unexpected or misshaped:
        parts = []
        if missing:
            parts.append(f"missing keys: {', '.join(missing)}")
        if unexpected:
            parts.append(f"unexpected keys: {', '.join(unexpected)}")
        if misshaped:
            parts.append(f"mis-shaped: {'; '.join(misshaped)}")
        raise ConfigError(
            f"weights {path} ({weights.source_format}) do not fit {type(module).__name__}: "
            + " | ".join(parts)
        )
    merged = {**own, **{k: v for k, v in weights.state.items() if v is not None}}
    module.load_state_dict(merged)


def write_weights(
    path: Path | str,
    module: torch.nn.Module,
    *,
    registrar: str,
    architecture: Mapping[str, Any],
    card: Mapping[str, Any] | None = None,
    half: tuple[str, ...] = (),
) -> None:
    """Save ``module``'s state in regbench's format; keys starting with any of ``half`` are stored float16."""
    state = {
        k: (v.detach().cpu().half() if k.startswith(half) and v.is_floating_point() else v.detach().cpu())
        for k, v in module.state_dict().items()
    }
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "registrar": registrar,
        "architecture": dict(architecture),
        "state_dict": state,
        "card": dict(card or {}),
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)
