"""The registrar plug-in API (version :data:`PLUGIN_API`).

A registrar is a small class in the scikit-learn style: ``__init__`` takes keyword-only
hyper-parameters and stores each one verbatim under its own name, so that :meth:`Registrar.get_params`
can read them back and every run records them. Heavy state (weights, devices) belongs in
:meth:`Registrar.setup`, which the harness times apart from registration.

A third-party package declares its registrars in the ``regbench.registrars`` entry-point group, exactly as
regbench declares its own built-ins::

    [project.entry-points."regbench.registrars"]
    my-method = "my_package.module:MyRegistrar"
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from regbench.errors import ConfigError, InvalidInputError
from regbench.rgbd import RGBDFrame
from regbench.types import Pair, PointCloud, Result

#: Version of this API; a plug-in may declare ``plugin_api`` to say which one it was written for.
PLUGIN_API = 1

Kind = Literal["local", "global", "learned", "baseline", "control"]
KINDS: tuple[str, ...] = ("local", "global", "learned", "baseline", "control")


@dataclass(frozen=True)
class ValueSpec:
    """A per-record number a registrar reports in ``Result.values`` (e.g. a confidence).

    Stored as a metric row of the record (``name``, its value, ``unit``), summarised like a metric
    (``NAME_mean`` / ``NAME_median`` / ``NAME_p90``) with ``direction`` saying which way is better. A
    0/1 value's mean is a share (e.g. how often a check accepted).
    """

    name: str
    unit: str
    direction: Literal["lower", "higher"]
    doc: str = ""


@dataclass(frozen=True)
class RegistrarInfo:
    """What the harness needs to know about a registrar before it runs it.

    Attributes:
        kind: ``local`` (needs a nearby init), ``global`` (any init), ``learned``, ``baseline``
            (a floor, e.g. identity) or ``control`` (e.g. random weights). Baselines and controls skip the
            conformance suite's accuracy check.
        needs_init: uses ``init`` as its starting point.
        needs_normals: uses normals (and computes them itself when a cloud has none).
        uses_colors, needs_rgbd: reads colours / RGB-D frames.
        deterministic: same inputs, rng and thread count give the same output.
        devices: the devices it can run on (``"cpu"``, ``"cuda"``).
        values: the numbers its ``Result.values`` may carry (:class:`ValueSpec`); empty: none.
    """

    kind: Kind
    needs_init: bool = True
    needs_normals: bool = False
    uses_colors: bool = False
    needs_rgbd: bool = False
    deterministic: bool = True
    devices: tuple[str, ...] = ("cpu",)
    values: tuple[ValueSpec, ...] = ()


@dataclass(frozen=True)
class Preset:
    """A named bundle of parameters (``NAME@PRESET``), optionally changing the declared kind."""

    params: Mapping[str, Any] = field(default_factory=dict)
    doc: str = ""
    kind: Kind | None = None


@dataclass(frozen=True)
class TrainingDefaults:
    """How ``regbench train`` trains a learned registrar unless told otherwise.

    Attributes:
        batch_size: pairs per optimiser step.
        lr, weight_decay: Adam's learning rate and weight decay.
        epochs: passes over the training pairs.
        max_iter: the registrar's inner iterations while training (e.g. IC-LK updates).
        perturbation: the perturbation spec drawn afresh for every training pair and epoch
            (:class:`~regbench.perturb.PerturbationSpec` syntax).
        val_perturbation: the validation pairs' spec (drawn once per pair); ``None``: as training.
        dataset, dataset_options: the training data unless ``--dataset`` / ``--option`` say otherwise.
        train_pairs, val_pairs: the two splits' sizes unless given.
        select: what picks the kept epoch unless given: ``pose_error`` or ``loss``.
        ground_truth: whether training may read a pair's ``T_gt``. ``False`` (unsupervised): the pose
            error is validation monitoring only, and ``select = "pose_error"`` is refused.
        params: params ``train`` sets on the registrar before the user's (e.g. the learned backbone).
        quick: what ``train --quick`` changes (``TrainSpec`` fields: sizes, epochs, ``dataset_options``
            and ``params`` merged under the user's); empty: the registrar has no quick profile.
    """

    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 0.0
    epochs: int = 20
    max_iter: int = 10
    perturbation: str = "rotate=0..45,translate=0..0.3"
    val_perturbation: str | None = None
    dataset: str = "synthetic"
    dataset_options: Mapping[str, Any] = field(default_factory=dict)
    train_pairs: int = 512
    val_pairs: int = 256  # the mean pose error is heavy-tailed: 64 pairs disagree by tens of per cent
    select: str = "pose_error"
    ground_truth: bool = True
    params: Mapping[str, Any] = field(default_factory=dict)
    quick: Mapping[str, Any] = field(default_factory=dict)


class Registrar:
    """Base class of every registrar. Subclasses set ``name``, ``info`` and implement :meth:`register`."""

    name: ClassVar[str] = ""
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="local")
    presets: ClassVar[Mapping[str, Preset]] = {}
    plugin_api: ClassVar[int] = PLUGIN_API
    #: Params that are lengths in metres. Under ``--normalize`` the harness divides them by the pair's
    #: normalisation scale, so a param never changes meaning with a flag; multiples of a voxel, fractions
    #: and counts are not listed.
    length_params: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def param_defaults(cls) -> dict[str, Any]:
        """The keyword-only hyper-parameters of ``__init__`` and their defaults."""
        sig = inspect.signature(cls.__init__)
        return {
            p.name: (None if p.default is inspect.Parameter.empty else p.default)
            for p in sig.parameters.values()
            if p.kind is inspect.Parameter.KEYWORD_ONLY
        }

    def get_params(self) -> dict[str, Any]:
        """The hyper-parameters this instance was built with, read back from its attributes."""
        return {name: getattr(self, name) for name in self.param_defaults()}

    @classmethod
    def unavailable(cls) -> str | None:
        """Why this registrar cannot run here (e.g. its optional library is not installed), else ``None``.

        ``regbench list`` shows the reason, and a run that names the registrar stops with it as a one-line
        error before any job starts. Override in wrappers of optional peer libraries; default: available.
        """
        return None

    def check_params(self) -> None:
        """Raise :class:`~regbench.errors.ConfigError` for out-of-range params (override to add checks)."""

    def expected_failed_checks(self) -> Mapping[str, str]:
        """Conformance checks (:mod:`regbench.testing`) this instance is known to fail: check name → reason.

        The suite still runs them and reports them as expected failures (the reason shows in the test ids);
        one that passes is an error, so a declaration cannot outlive its reason. Like scikit-learn's
        ``expected_failed_checks``; an instance method, so it may depend on the params. Default: none.
        """
        return {}

    def setup(self, device: str = "cpu") -> None:
        """Load heavy state (weights) and move to ``device``. Called once per run, timed apart."""

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """Estimate the 4×4 transform target ← source, starting from ``init``.

        Must not modify ``source``, ``target`` or ``init``. Randomness must come from ``rng`` only.
        """
        raise NotImplementedError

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
        """Like :meth:`register`, with the RGB-D frames the clouds came from (for ``needs_rgbd`` registrars).

        The harness calls this instead of :meth:`register` when ``info.needs_rgbd`` is set and the pair
        has frames (a ``needs_rgbd`` registrar on a pair without frames is a ``skipped`` record). Each
        frame's ``T_cloud_cam`` maps its camera into the coordinates of ``source`` / ``target``, so the
        estimate keeps the one convention: target ← source in cloud coordinates. The default ignores
        the frames.
        """
        return self.register(source, target, init=init, rng=rng)

    # Training hooks. ``regbench train`` (the harness) draws pairs from a dataset and calls these, so a
    # registrar never needs to know where its training data come from. Only ``trainable`` registrars
    # implement them; the types are ``Any`` because the core does not import torch.

    #: Whether ``regbench train`` can train this registrar.
    trainable: ClassVar[bool] = False
    training_defaults: ClassVar[TrainingDefaults] = TrainingDefaults()

    def training_module(self) -> Any:
        """The torch module whose parameters are optimised (called after :meth:`setup`)."""
        raise NotImplementedError(f"{self.name} is not trainable")

    def training_batch(self, pairs: Sequence[Pair], rng: np.random.Generator) -> Any:
        """Turn ground-truth pairs (target ← source ``T_gt``) into the registrar's batch of tensors."""
        raise NotImplementedError(f"{self.name} is not trainable")

    def training_loss(self, batch: Any, *, train: bool) -> dict[str, Any]:
        """Scalar tensors of one batch: ``loss`` (optimised) and ``pose_error`` (validation pose error),
        plus any named parts; optionally ``pose_errors``, the per-pair pose errors (shape (B,)), from which
        the harness reports the median and the share of converged pairs beside the mean."""
        raise NotImplementedError(f"{self.name} is not trainable")

    def save_weights(self, path: Any, *, card: dict[str, Any] | None = None) -> None:
        """Write the current weights, in a file ``weights=PATH`` loads back."""
        raise NotImplementedError(f"{self.name} is not trainable")


def require_registrable(cloud: PointCloud, role: str, *, min_points: int = 3) -> None:
    """Reject clouds no rigid registration can use, with an error that names ``role`` (source/target).

    Rejects fewer than ``min_points`` points and collinear clouds (rotation about the line is undefined).
    """
    n = len(cloud)
    if n == 0:
        raise InvalidInputError(f"{role}: the cloud is empty")
    if n < min_points:
        raise InvalidInputError(f"{role}: the cloud has {n} points, at least {min_points} are needed")
    centred = cloud.points - cloud.points.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] <= 1e-9 * max(sv[0], 1e-300):
        raise InvalidInputError(
            f"{role}: the points are collinear, so the rotation about their line is undefined"
        )


def require_positive(value: Any, name: str, *, allow_none: bool = False, integer: bool = False) -> None:
    """Raise ConfigError unless ``value`` is a positive number (or ``None`` where allowed)."""
    if value is None and allow_none:
        return
    kind = int if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kind) or not value > 0:
        what = "a positive integer" if integer else "a positive number"
        raise ConfigError(f"parameter {name}: expected {what}, got {value!r}")


def require_finite(value: Any, name: str, *, hint: str | None = None) -> None:
    """Raise ConfigError when ``value`` is not finite (``None`` passes: the caller checks the type first,
    e.g. with :func:`require_positive`, which accepts inf)."""
    if value is not None and not math.isfinite(value):
        raise ConfigError(f"parameter {name}: expected a finite number, got {value!r}", hint=hint)


def require_non_negative(value: Any, name: str) -> None:
    """Raise ConfigError unless ``value`` is a finite number ≥ 0 (not a bool)."""
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not (value >= 0 and math.isfinite(value))
    ):
        raise ConfigError(f"parameter {name}: expected a finite number ≥ 0, got {value!r}")
