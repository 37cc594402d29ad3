"""``A+B`` chains: each step refines from the previous step's estimate (e.g. ``fgr+icp``).

A chain is a registrar like any other, in scikit-learn Pipeline style. :func:`chain_class` makes one
:class:`Chain` subclass per sequence of steps, so the class itself carries ``name`` (``"fgr+icp"``) and an
``info`` derived from the steps' classes. Its params are the steps' params, flattened to
``<step>__<param>`` keys (``fgr__voxel_size``, ``icp__max_iteration``); ``<step>`` is the step's
registered name, and a name that repeats gets ``_2``, ``_3``… in order (``icp+icp``: ``icp__…`` and
``icp_2__…``). So ``type(chain)(**chain.get_params())`` rebuilds the same chain, as the conformance suite's
``params`` check does.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from functools import cache
from typing import Any, ClassVar

import numpy as np

from regbench.registrar import Registrar, RegistrarInfo
from regbench.rgbd import RGBDFrame
from regbench.types import PointCloud, Result

#: Separates a step's key from its param's name in a chain's params (scikit-learn's convention).
SEP = "__"


def step_keys(names: Sequence[str]) -> tuple[str, ...]:
    """Param prefixes of the steps: the registered name, ``_2``, ``_3``… added where a name repeats."""
    keys: list[str] = []
    for name in names:
        key, k = name, 1
        while key in keys:
            k += 1
            key = f"{name}_{k}"
        keys.append(key)
    return tuple(keys)


def _derived_info(classes: Sequence[type[Registrar]]) -> RegistrarInfo:
    """Kind and ``needs_init`` follow the first step (a global first step makes the chain global); the
    chain needs normals, colours or RGB-D if any step does, is deterministic only when every step is, and
    runs only where every step can."""
    infos = [cls.info for cls in classes]
    devices = set(infos[0].devices)
    for info in infos[1:]:
        devices &= set(info.devices)
    return RegistrarInfo(
        kind=infos[0].kind,
        needs_init=infos[0].needs_init,
        needs_normals=any(i.needs_normals for i in infos),
        uses_colors=any(i.uses_colors for i in infos),
        needs_rgbd=any(i.needs_rgbd for i in infos),
        deterministic=all(i.deterministic for i in infos),
        devices=tuple(sorted(devices)) or ("cpu",),
    )


class Chain(Registrar):
    """Runs registrars in order; step k starts from step k−1's estimate, step 0 from the pair's init.

    Abstract: build one with :func:`chain_class` (or :func:`build_chain`). Keyword params are
    ``<step>__<param>``; any not given takes the step class's default.
    """

    name: ClassVar[str] = "chain"
    #: ``(label, key, class)`` per step. The label is the spec token (``frr@tof-seed``), used in the
    #: stage-time and diagnostics keys ``"<position>:<label>"``; the key prefixes the step's params.
    step_specs: ClassVar[tuple[tuple[str, str, type[Registrar]], ...]] = ()

    def __init__(self, **params: Any) -> None:
        if not self.step_specs:
            raise TypeError("Chain is abstract: build a chain with chain_class(...) or build_chain(...)")
        per_step: dict[str, dict[str, Any]] = {key: {} for _, key, _ in self.step_specs}
        for full, value in params.items():
            key, bare = self._split(full)
            per_step[key][bare] = value
        self.steps: list[tuple[str, Registrar]] = []
        for label, key, cls in self.step_specs:
            try:
                self.steps.append((label, cls(**per_step[key])))
            except TypeError as exc:
                raise TypeError(f"{self.name} step {key!r}: {exc}") from exc

    @classmethod
    def _split(cls, full: str) -> tuple[str, str]:
        """``"icp_2__max_iteration"`` → ``("icp_2", "max_iteration")``; a TypeError names a bad key."""
        keys = [key for _, key, _ in cls.step_specs]
        matches = [key for key in keys if full.startswith(key + SEP)]
        if not matches:
            raise TypeError(
                f"{cls.name}: parameter {full!r} is not <step>{SEP}<param>, <step> one of {', '.join(keys)}"
            )
        key = max(matches, key=len)  # "icp-plane__x" is icp-plane's even when a step is called "icp"
        bare = full[len(key) + len(SEP) :]
        step_cls = next(c for _, k, c in cls.step_specs if k == key)
        if bare not in step_cls.param_defaults():
            raise TypeError(f"{cls.name}: step {key!r} ({step_cls.name}) has no parameter {bare!r}")
        return key, bare

    @classmethod
    def param_defaults(cls) -> dict[str, Any]:
        """Every step's defaults, keyed ``<step>__<param>``."""
        return {
            f"{key}{SEP}{name}": value
            for _, key, step_cls in cls.step_specs
            for name, value in step_cls.param_defaults().items()
        }

    def get_params(self) -> dict[str, Any]:
        """Every step's current params, keyed ``<step>__<param>`` (read from the steps themselves)."""
        return {
            f"{key}{SEP}{name}": value
            for (_, key, _), (_, step) in zip(self.step_specs, self.steps, strict=True)
            for name, value in step.get_params().items()
        }

    def set_params(self, **params: Any) -> Chain:
        """Change some ``<step>__<param>`` params; each changed step is rebuilt from its merged params
        (so a registrar's own ``__init__`` stays the one place params are stored), and needs ``setup()``
        again. Unknown keys raise TypeError before anything changes. Returns ``self``."""
        per_step: dict[str, dict[str, Any]] = {}
        for full, value in params.items():
            key, bare = self._split(full)
            per_step.setdefault(key, {})[bare] = value
        for k, ((label, key, cls), (_, step)) in enumerate(zip(self.step_specs, self.steps, strict=True)):
            if key in per_step:
                self.steps[k] = (label, cls(**{**step.get_params(), **per_step[key]}))
        return self

    def step(self, key: str) -> Registrar:
        """The step registrar whose params are prefixed ``key`` (``"icp_2"``)."""
        for (_, k, _), (_, registrar) in zip(self.step_specs, self.steps, strict=True):
            if k == key:
                return registrar
        raise KeyError(f"{self.name} has no step {key!r}")

    def check_params(self) -> None:
        for _, step in self.steps:
            step.check_params()

    def setup(self, device: str = "cpu") -> None:
        for _, step in self.steps:
            step.setup(device)

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        return self._run_steps(source, target, None, init=init, rng=rng)

    def register_rgbd(
        self,
        source: PointCloud,
        target: PointCloud,
        source_frame: RGBDFrame,
        target_frame: RGBDFrame,
        *,
        init: np.ndarray,
        rng: np.random.Generator,
    ) -> Result:
        return self._run_steps(source, target, (source_frame, target_frame), init=init, rng=rng)

    def _run_steps(
        self,
        source: PointCloud,
        target: PointCloud,
        frames: tuple[RGBDFrame, RGBDFrame] | None,
        *,
        init: np.ndarray,
        rng: np.random.Generator,
    ) -> Result:
        """Each step from the previous step's estimate; steps that need RGB-D frames get them."""
        T = np.array(init, dtype=np.float64)
        diagnostics: dict[str, Any] = {}
        stage_times: dict[str, float] = {}
        iterations = 0
        converged = True
        for k, (label, step) in enumerate(self.steps):
            t0 = time.perf_counter()
            if frames is not None and step.info.needs_rgbd:
                result = step.register_rgbd(source, target, *frames, init=T, rng=rng)
            else:
                result = step.register(source, target, init=T, rng=rng)
            stage_times[f"{k}:{label}"] = time.perf_counter() - t0
            T = np.array(result.T, dtype=np.float64)
            converged = converged and result.converged
            iterations += result.iterations or 0
            diagnostics.update({f"{k}:{label}.{key}": value for key, value in result.diagnostics.items()})
        return Result(
            T=T,
            converged=converged,
            iterations=iterations or None,
            diagnostics=diagnostics,
            stage_times=stage_times,
        )


@cache
def _chain_class(steps: tuple[tuple[str, str, type[Registrar]], ...]) -> type[Chain]:
    keys = step_keys([name for _, name, _ in steps])
    specs = tuple((label, key, cls) for (label, _, cls), key in zip(steps, keys, strict=True))
    classes = [cls for _, _, cls in steps]
    attrs = {
        "name": "+".join(name for _, name, _ in steps),
        "info": _derived_info(classes),
        "step_specs": specs,
        "length_params": tuple(f"{key}{SEP}{p}" for _, key, cls in specs for p in cls.length_params),
        "__doc__": f"The chain {' → '.join(label for label, _, _ in steps)} (see :class:`Chain`).",
        "__module__": __name__,
    }
    return type(f"Chain[{'+'.join(label for label, _, _ in steps)}]", (Chain,), attrs)


def chain_class(steps: Sequence[tuple[str, str, type[Registrar]]]) -> type[Chain]:
    """The :class:`Chain` subclass for ``(label, registered name, class)`` steps, at least two.

    The same steps give the same class (cached), so ``type(a) is type(b)`` for two builds of one spec.
    """
    steps = tuple((str(label), str(name), cls) for label, name, cls in steps)
    if len(steps) < 2:
        raise ValueError(f"a chain needs at least two steps, got {len(steps)}")
    return _chain_class(steps)


def build_chain(steps: Sequence[tuple[str, str, Registrar]]) -> Chain:
    """A chain of already built registrars ``(label, registered name, registrar)``, with their params."""
    cls = chain_class([(label, name, type(step)) for label, name, step in steps])
    keys = [key for _, key, _ in cls.step_specs]
    params: Mapping[str, Any] = {
        f"{key}{SEP}{p}": value
        for key, (_, _, step) in zip(keys, steps, strict=True)
        for p, value in step.get_params().items()
    }
    return cls(**params)
