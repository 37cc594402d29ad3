"""Registrar specs as users write them, resolved into buildable registrars.

* ``NAME`` — a registered registrar with its defaults.
* ``NAME@PRESET`` — a named bundle of params the registrar declares (``frr@tof-seed``).
* ``A+B`` — a chain: B refines from A's estimate (``fgr+icp``).
* a TOML variant — ``[registrars.my-icp]`` with ``use = "icp"`` (any of the forms above) and params.

The spec string is the label every table groups by. ``--param LABEL.KEY=VALUE`` sets one param of one
label; for a chain, KEY may be ``STEP.KEY`` or a bare key that exactly one step accepts.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from regbench.errors import ConfigError, RegbenchError, UnknownNameError
from regbench.harness.spec.chain import build_chain
from regbench.harness.spec.registry import registrar_class
from regbench.registrar import Registrar
from regbench.suggest import did_you_mean


@dataclass
class StepSpec:
    """One registrar of a label: its registered name, preset and fully merged params."""

    label: str
    name: str
    preset: str | None
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def cls(self) -> type[Registrar]:
        return registrar_class(self.name)

    @property
    def kind(self) -> str:
        preset = self.cls.presets.get(self.preset) if self.preset else None
        return (preset.kind if preset and preset.kind else None) or self.cls.info.kind

    def build(self, length_scale: float = 1.0) -> Registrar:
        """Instantiate and validate; ``length_scale`` multiplies the registrar's length params."""
        params = dict(self.params)
        if length_scale != 1.0:
            for name in self.cls.length_params:
                if params.get(name) is not None:
                    params[name] = params[name] * length_scale
        try:
            registrar = self.cls(**params)
        except TypeError as exc:
            raise ConfigError(f"{self.label}: {exc}") from exc
        except RegbenchError:
            raise
        except Exception as exc:  # a plug-in's constructor failing is the plug-in's, said in one line
            raise ConfigError(f"{self.label}: {self.name}(...) failed: {type(exc).__name__}: {exc}") from exc
        try:
            registrar.check_params()
        except ConfigError as exc:
            raise ConfigError(f"{self.label}: {exc.message}", hint=exc.hint) from exc
        return registrar


@dataclass
class RegistrarSpec:
    """A resolved label: one step, or several for a chain."""

    label: str
    steps: list[StepSpec]

    @property
    def kind(self) -> str:
        return self.steps[0].kind

    @property
    def name(self) -> str:
        """The registered name(s): ``icp``, or ``fgr+icp`` for a chain."""
        return "+".join(s.name for s in self.steps)

    def build(self, length_scale: float = 1.0) -> Registrar:
        """Instantiate and validate (ConfigError on bad params); ``length_scale`` multiplies every
        step's length params (metres → normalised units under ``--normalize``)."""
        if len(self.steps) == 1:
            return self.steps[0].build(length_scale)
        return build_chain([(s.label, s.name, s.build(length_scale)) for s in self.steps])

    @property
    def has_lengths(self) -> bool:
        """Whether any step has a length param set (so normalisation needs a rescaled instance)."""
        return any(s.params.get(n) is not None for s in self.steps for n in s.cls.length_params)

    def params(self) -> dict[str, Any]:
        """The params to record: a flat dict for one step, ``{"<position>:<label>": params}`` for a chain."""
        if len(self.steps) == 1:
            return dict(self.steps[0].params)
        return {f"{k}:{s.label}": dict(s.params) for k, s in enumerate(self.steps)}

    def set_param(self, key: str, value: Any) -> None:
        """Set one param (``KEY``, or ``STEP.KEY`` in a chain) after checking the registrar accepts it."""
        step_name, _, bare = key.rpartition(".")
        if step_name:
            matches = [
                s
                for k, s in enumerate(self.steps)
                if step_name in (s.label, s.name, str(k), f"{k}:{s.label}")
            ]
            if not matches:
                raise ConfigError(
                    f"--param {self.label}.{key}: {step_name!r} is not a step of {self.label!r}",
                    hint=f"steps: {', '.join(f'{k}:{s.label}' for k, s in enumerate(self.steps))}",
                )
            if len(matches) > 1:
                raise ConfigError(
                    f"--param {self.label}.{key}: {self.label!r} has several {step_name!r} steps",
                    hint=f"name the step by position, e.g. {self.label}.1.{bare}",
                )
        else:
            bare = key
            matches = [s for s in self.steps if bare in s.cls.param_defaults()]
            if len(matches) > 1:
                raise ConfigError(
                    f"--param {self.label}.{key}: several steps accept {key!r}",
                    hint=f"write it as {self.label}.STEP.{key} with STEP one of "
                    f"{', '.join(f'{k}:{s.label}' for k, s in enumerate(self.steps) if s in matches)} "
                    "(a label or a position)",
                )
            if not matches:
                matches = self.steps[:1]
        step = matches[0]
        known = step.cls.param_defaults()
        if bare not in known:
            raise UnknownNameError(
                f"--param {self.label}.{key}: {step.name!r} has no parameter {bare!r}",
                hint=did_you_mean(bare, list(known)) if known else f"{step.name!r} takes no parameters",
            )
        step.params[bare] = value


def _parse_step(
    token: str, label: str, variants: Mapping[str, Mapping[str, Any]], depth: int
) -> list[StepSpec]:
    token = token.strip()
    if not token:
        raise ConfigError(f"registrar spec {label!r} has an empty step", hint="write chains as A+B")
    if token in variants and depth < 8:
        return _resolve_variant(token, variants, depth + 1)
    name, _, preset = token.partition("@")
    cls = registrar_class(name)
    reason = cls.unavailable()
    if reason:
        raise ConfigError(f"registrar {name!r} is unavailable: {reason}")
    params = cls.param_defaults()
    if preset:
        if preset not in cls.presets:
            raise UnknownNameError(
                f"registrar {name!r} has no preset {preset!r}",
                hint=did_you_mean(preset, list(cls.presets))
                if cls.presets
                else f"{name!r} declares no presets",
            )
        params.update(cls.presets[preset].params)
    return [StepSpec(label=token, name=name, preset=preset or None, params=params)]


def _resolve_variant(label: str, variants: Mapping[str, Mapping[str, Any]], depth: int) -> list[StepSpec]:
    table = dict(variants[label])
    use = table.pop("use", None)
    if not isinstance(use, str):
        raise ConfigError(f'[registrars.{label}] needs use = "NAME" (a registrar, NAME@PRESET or A+B)')
    steps = [s for token in use.split("+") for s in _parse_step(token, label, variants, depth)]
    spec = RegistrarSpec(label, steps)
    for key, value in table.items():
        spec.set_param(key, value)
    if len(steps) == 1:
        steps[0].label = label
    return spec.steps


def resolve(label: str, variants: Mapping[str, Mapping[str, Any]] | None = None) -> RegistrarSpec:
    """Resolve a user's spec string (or TOML variant name) into a :class:`RegistrarSpec`."""
    variants = variants or {}
    label = label.strip()
    if label in variants:
        return RegistrarSpec(label, _resolve_variant(label, variants, 0))
    steps = [s for token in label.split("+") for s in _parse_step(token, label, variants, 0)]
    return RegistrarSpec(label, steps)


def parse_value(text: str) -> Any:
    """A ``--param`` value: a TOML literal (number, bool, string, array) or else the bare string."""
    text = text.strip()
    if text.lower() in ("none", "null"):
        return None
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_param_overrides(specs: Mapping[str, RegistrarSpec], overrides: Sequence[str]) -> None:
    """Apply ``LABEL.KEY=VALUE`` strings; the longest label that prefixes the left side wins."""
    for item in overrides:
        lhs, eq, raw = item.partition("=")
        if not eq:
            raise ConfigError(f"--param {item!r} is not of the form LABEL.KEY=VALUE")
        lhs = lhs.strip()
        candidates = [lab for lab in specs if lhs.startswith(lab + ".")]
        if not candidates:
            head = lhs.rsplit(".", 1)[0]
            raise UnknownNameError(
                f"--param {item!r}: {head!r} is not one of this run's registrar labels",
                hint=did_you_mean(head, list(specs)),
            )
        label = max(candidates, key=len)
        specs[label].set_param(lhs[len(label) + 1 :], parse_value(raw))
