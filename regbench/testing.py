"""A public conformance suite for registrars, in the spirit of scikit-learn's ``check_estimator``.

Every registrar, built in or from a plug-in package, should pass it in its own test suite::

    from regbench.testing import check_registrar, parametrize_checks, pytest_params

    def test_my_registrar_conforms():
        check_registrar(MyRegistrar)           # raises ConformanceError listing every failed check

    CHECKS = parametrize_checks(
        {"mine": MyRegistrar, "mine-fast": lambda: MyRegistrar(fast=True)},
        expected_failures={"mine-fast": {"known_transform": "fast mode is coarse: refine it with icp"}},
    )

    @pytest.mark.parametrize(("check_id", "check"), pytest_params(CHECKS))
    def test_conformance(check_id, check):
        check()                                # one pytest item per check: readable failures

Use one or the other (they run the same checks). A factory (``make``) is any zero-argument callable that
returns a fresh registrar: the class itself when its defaults are what you want to test, or a lambda with
params. Each check builds its own registrar (and calls ``check_params()`` and ``setup(device)`` on it) and
its own clouds, so one failure cannot leak into another check.

Accuracy is a statistic, not one draw. The accuracy checks (``identity_pair``, ``known_transform``,
``estimates_normals``) run K independent trials (``trials``, :data:`DEFAULT_TRIALS` = 5) spawned from
the suite seed (``seed``, :data:`DEFAULT_SEED`) with ``SeedSequence.spawn``: each trial its own motion,
samplings and registrar ``rng`` (:func:`trial_draws`). A check passes when at least K − 1 trials and the
median trial are within tolerance; its failure lists every trial's rotation (°) and translation (% of the
scale) errors. Baselines and controls, whose accuracy is not checked, get one identity-pair trial.

Colour. A registrar that declares ``info.uses_colors`` gets every fixture painted with
:func:`fixture_colors` (a smooth solid RGB pattern, consistent across samplings); every other registrar
gets the uncoloured clouds. The rejection checks' bad clouds stay uncoloured: the error must still name
the role of the bad cloud.

Expected failures. A registrar may declare checks it is known to fail, with a reason
(:meth:`~regbench.registrar.Registrar.expected_failed_checks`, like scikit-learn's
``expected_failed_checks``), and a test may add its own (``expected_failures=``). They still run; the
ids read ``label:check[xfail: reason]``, :func:`pytest_params` marks them ``xfail(strict=True)``, and
:func:`check_registrar` ignores their failure but reports their pass (the declaration is out of date).

The checks (see :func:`registrar_checks`):

* ``params`` — ``name``/``info`` are declared, ``check_params()`` accepts the instance, and
  ``get_params()`` survives a round trip through the constructor (params stored verbatim).
* ``identity_pair`` — source and target are the same cloud and init is the identity: T ≈ I (0.5°, 0.5%).
* ``known_transform`` — source and target are independent samplings of :func:`asymmetric_fixture`, the
  target moved by a known T; init = I. The magnitude and tolerance depend on the registrar kind (table
  :data:`KNOWN_TRANSFORM`); baselines and controls skip it.
* ``estimates_normals`` — only for ``needs_normals`` registrars that take ``known_transform``: the same
  pair without normals must be solved as well (the registrar estimates them itself).
* ``output_contract`` — :class:`~regbench.types.Result` with a finite float64 4×4 rigid T (orthonormal R,
  det +1, bottom row 0 0 0 1), a bool ``converged``, an int-or-None ``iterations``, flat scalar
  diagnostics.
* ``no_mutation`` — source/target arrays and init are byte-identical after ``register``, and so are the
  registrar's own params.
* ``determinism`` — two calls with ``np.random.default_rng(0)`` give the same T to 1e-9. There is no
  opt-out: randomness must come from ``rng``.
* ``rejects_empty``, ``rejects_two_points``, ``rejects_collinear`` — ``register`` raises a ``ValueError``
  (:class:`~regbench.errors.InvalidInputError` is one) whose message names the offending role, "source"
  or "target". :func:`regbench.registrar.require_registrable` does exactly this.
* ``rejects_bad_normals`` — normals of the wrong shape are rejected when the
  :class:`~regbench.types.PointCloud` is built, with an InvalidInputError naming "normals". This checks
  the type, not the registrar: the type guards the registrar boundary, so a registrar can never receive
  such a cloud. It is in the suite so that a plug-in's tests fail loudly if that guarantee ever goes.

This module imports only numpy, scipy and the regbench core (never ``regbench.methods`` or
``regbench.datasets``); pytest is not needed to use it (:func:`pytest_params` imports it when called).
"""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from regbench.errors import InvalidInputError
from regbench.geometry import (
    axis_angle_rotation,
    make_transform,
    random_unit_vector,
    rigid_defect,
    rotation_error_deg,
    translation_error,
)
from regbench.registrar import KINDS, Registrar, RegistrarInfo
from regbench.types import PointCloud, Result

__all__ = [
    "DEFAULT_SEED",
    "DEFAULT_TRIALS",
    "KNOWN_TRANSFORM",
    "ConformanceCheck",
    "ConformanceError",
    "KnownTransformSpec",
    "TrialDraw",
    "asymmetric_fixture",
    "check_registrar",
    "fixture_colors",
    "parametrize_checks",
    "pytest_params",
    "registrar_checks",
    "trial_draws",
]

Factory = Callable[[], Registrar]


class ConformanceError(AssertionError):
    """A registrar broke the plug-in contract; the message names the failed check(s) and why."""


@dataclass(frozen=True)
class KnownTransformSpec:
    """Magnitude of the ``known_transform`` perturbation, the accuracy required to pass it, the cloud size.

    Attributes:
        rotation_deg: rotation about a random axis through the fixture centre, degrees.
        translation: translation length as a fraction of the fixture scale.
        rotation_tol_deg: allowed rotation error, degrees.
        translation_tol: allowed translation error as a fraction of the fixture scale.
        points: points per cloud (source and target are independent samplings of this size).
    """

    rotation_deg: float
    translation: float
    rotation_tol_deg: float
    translation_tol: float
    points: int


#: Per registrar kind. Baselines and controls have no entry: they skip ``known_transform``.
#:
#: Cloud sizes. Point-to-point ICP between two independent samplings is biased by the sampling itself: on
#: this fixture at 2000 points a correct ICP lands 0.1–0.6° off (p90 0.55°), outside the 0.5° local
#: tolerance; at 10 000 points (≈1.4 cm spacing) Open3D's point-to-point ICP with default criteria stayed
#: within 0.46° / 0.2% over 72 random 10° motions (p90 0.29°), so local keeps 10 000. Global registrars
#: voxel-downsample (1–3 cm on this 1 m fixture) and learned ones resample to their ``num_points``
#: (2048), so more points than that only cost time: both get GLOBAL_POINTS / LEARNED_POINTS.
KNOWN_TRANSFORM: dict[str, KnownTransformSpec] = {
    "local": KnownTransformSpec(10.0, 0.05, 0.5, 0.005, points=10_000),
    "global": KnownTransformSpec(90.0, 0.05, 2.0, 0.02, points=5_000),
    "learned": KnownTransformSpec(20.0, 0.05, 2.0, 0.02, points=4_000),
}

#: Tolerances of ``identity_pair`` (degrees; fraction of the scale) and ``determinism`` (matrix entries).
IDENTITY_TOL_DEG = 0.5
IDENTITY_TOL = 0.005
DETERMINISM_TOL = 1e-9

#: The accuracy checks' default trial count and suite seed. A trial is one independent draw (motion,
#: both samplings, the registrar's rng); a check passes when at least K − 1 of its K trials and the
#: median trial are within tolerance, so one unlucky draw cannot fail a correct registrar and one lucky
#: draw cannot pass a broken one.
DEFAULT_TRIALS = 5
DEFAULT_SEED = 0

_N_POINTS = 2000
#: Seeds of the one fixed pair the contract checks (output, mutation, determinism, rejections) use: they
#: test exact properties, not accuracy, so one pair is enough.
_SEED_A, _SEED_B, _SEED_MOTION = 1, 2, 20240601
#: Points per cloud of that pair: exact properties hold at any size, and half of _N_POINTS halves what
#: the contract checks cost (a dense CPD E-step a quarter) for every registrar in every suite.
_CONTRACT_POINTS = 1000


# --------------------------------------------------------------------------------------------------
# The fixture: an L-bracket with an off-axis cylinder and a sphere. No rotation maps it onto itself, so a
# correct registrar has exactly one answer. Dimensions in metres; the bounding box is 1.0 × 0.5 × 0.65
# and is centred on the origin (analytically, so independent samplings share one frame).

_BOXES = (  # (lo, hi) corners
    ((0.0, 0.0, 0.0), (1.0, 0.5, 0.05)),  # base plate
    ((0.0, 0.0, 0.02), (0.05, 0.5, 0.65)),  # upright plate, its foot buried in the base
)
_CYLINDER = ((0.75, 0.32), 0.08, (0.03, 0.35))  # (axis x, y), radius, (z_lo, z_hi): stands on the base
_SPHERE = ((0.35, 0.13, 0.12), 0.1)  # centre, radius: half sunk into the base
_CENTRE = np.array([0.5, 0.25, 0.325])


def _box_area(lo: np.ndarray, hi: np.ndarray) -> float:
    d = hi - lo
    return 2.0 * float(d[0] * d[1] + d[1] * d[2] + d[0] * d[2])


def _sample_box(
    lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    d = hi - lo
    face_area = np.array([d[1] * d[2], d[1] * d[2], d[0] * d[2], d[0] * d[2], d[0] * d[1], d[0] * d[1]])
    face = rng.choice(6, size=n, p=face_area / face_area.sum())
    pts = lo + rng.random((n, 3)) * d
    axis, upper = face // 2, face % 2 == 1
    rows = np.arange(n)
    pts[rows, axis] = np.where(upper, hi[axis], lo[axis])
    normals = np.zeros((n, 3))
    normals[rows, axis] = np.where(upper, 1.0, -1.0)
    return pts, normals


def _sample_cylinder(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    (cx, cy), r, (z0, z1) = _CYLINDER
    side, cap = 2 * np.pi * r * (z1 - z0), np.pi * r * r
    part = rng.choice(3, size=n, p=np.array([side, cap, cap]) / (side + 2 * cap))
    phi = rng.random(n) * 2 * np.pi
    rho = np.where(part == 0, r, r * np.sqrt(rng.random(n)))  # sqrt: uniform over the disc
    z = np.where(part == 0, z0 + rng.random(n) * (z1 - z0), np.where(part == 1, z0, z1))
    pts = np.column_stack([cx + rho * np.cos(phi), cy + rho * np.sin(phi), z])
    normals = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])
    normals[part == 1] = (0.0, 0.0, -1.0)
    normals[part == 2] = (0.0, 0.0, 1.0)
    return pts, normals


def _sample_sphere(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    centre, r = np.array(_SPHERE[0]), _SPHERE[1]
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return centre + r * normals, normals


def _inside_any(pts: np.ndarray, skip: int) -> np.ndarray:
    """Whether each point lies strictly inside a primitive other than number ``skip`` (the one it is on)."""
    eps = 1e-9
    inside = np.zeros(len(pts), dtype=bool)
    for k, (lo, hi) in enumerate(_BOXES):
        if k != skip:
            inside |= np.all((pts > np.array(lo) + eps) & (pts < np.array(hi) - eps), axis=1)
    if skip != len(_BOXES):
        (cx, cy), r, (z0, z1) = _CYLINDER
        radial = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy)
        inside |= (radial < r - eps) & (pts[:, 2] > z0 + eps) & (pts[:, 2] < z1 - eps)
    if skip != len(_BOXES) + 1:
        inside |= np.linalg.norm(pts - np.array(_SPHERE[0]), axis=1) < _SPHERE[1] - eps
    return inside


#: Periods (m) and phases of the fixture's colour pattern: one sinusoid per channel, each along its own
#: axis, so colour varies across every face (including the flat plates where geometry slides freely) and
#: no period divides the fixture's extents.
_COLOR_PERIODS = np.array([0.3, 0.25, 0.2])
_COLOR_PHASES = np.array([0.0, 1.0, 2.0])


def fixture_colors(points: np.ndarray) -> np.ndarray:
    """The colour pattern of :func:`asymmetric_fixture` at (N,3) fixture-frame points (metres).

    RGB channel c is 0.5 + 0.4·sin(2π x_c / period_c + phase_c), periods 0.3 / 0.25 / 0.2 m: a smooth
    "painted" solid texture, so independent samplings of the surface carry consistent colours and colour
    gradients are informative everywhere. Returns (N,3) float64 in [0.1, 0.9].
    """
    return 0.5 + 0.4 * np.sin(2.0 * np.pi * np.asarray(points) / _COLOR_PERIODS + _COLOR_PHASES)


def asymmetric_fixture(
    n: int = _N_POINTS, *, seed: int | np.random.SeedSequence = 0, colored: bool = False
) -> PointCloud:
    """The suite's own test object: ``n`` points sampled uniformly on the surface of an asymmetric solid.

    An L-bracket (base plate 1.0 × 0.5 × 0.05 m, upright 0.05 × 0.5 × 0.63 m), an off-axis cylinder
    (r = 8 cm) standing on the base and a sphere (r = 10 cm) half sunk into it. Only the outer surface of
    the union is sampled (points inside another part are dropped), with outward unit normals. The
    bounding box, 1.0 × 0.5 × 0.65 m (largest extent 1 m), is centred on the origin in every sampling, so
    two seeds give two independent samplings of the same surface in the same frame. ``seed`` is an int or
    a :class:`numpy.random.SeedSequence` (the accuracy checks pass one spawned per trial). ``colored``
    adds the :func:`fixture_colors` pattern (the same random draws, so the points do not change).

    Returns:
        A :class:`PointCloud` with (n,3) points in metres, (n,3) normals and, with ``colored``, (n,3) colours.
    """
    if n < 1:
        raise InvalidInputError(f"n: expected a positive point count, got {n}")
    rng = np.random.default_rng(seed)
    areas = [_box_area(np.array(lo), np.array(hi)) for lo, hi in _BOXES]
    (_, _), r, (z0, z1) = _CYLINDER
    areas += [2 * np.pi * r * (z1 - z0) + 2 * np.pi * r * r, 4 * np.pi * _SPHERE[1] ** 2]
    weights = np.array(areas) / sum(areas)
    pts_parts, nrm_parts = [], []
    # Oversample, drop the buried points, keep the first n: the kept points are uniform on the outer skin.
    m = 2 * n + 64
    while sum(len(p) for p in pts_parts) < n:
        counts = rng.multinomial(m, weights)
        for k, count in enumerate(counts):
            if k < len(_BOXES):
                pts, nrm = _sample_box(np.array(_BOXES[k][0]), np.array(_BOXES[k][1]), count, rng)
            elif k == len(_BOXES):
                pts, nrm = _sample_cylinder(count, rng)
            else:
                pts, nrm = _sample_sphere(count, rng)
            keep = ~_inside_any(pts, k)
            pts_parts.append(pts[keep])
            nrm_parts.append(nrm[keep])
    pts, nrm = np.vstack(pts_parts), np.vstack(nrm_parts)
    order = rng.permutation(len(pts))[:n]  # mixes the parts, so the first n are not all from one
    pts = pts[order] - _CENTRE
    return PointCloud(pts, normals=nrm[order], colors=fixture_colors(pts) if colored else None)


# --------------------------------------------------------------------------------------------------
# Helpers


def _fail(check: str, reason: str) -> ConformanceError:
    return ConformanceError(f"{check}: {reason}")


def _build(make: Factory, check: str, device: str) -> Registrar:
    try:
        registrar = make()
    except Exception as exc:
        raise _fail(check, f"the factory raised {type(exc).__name__}: {exc}") from exc
    if not isinstance(registrar, Registrar):
        raise _fail(check, f"the factory returned {type(registrar).__name__}, expected a Registrar subclass")
    try:
        registrar.check_params()
        registrar.setup(device)
    except Exception as exc:
        raise _fail(check, f"check_params()/setup({device!r}) raised {type(exc).__name__}: {exc}") from exc
    return registrar


def _register(
    registrar: Registrar,
    check: str,
    source: PointCloud,
    target: PointCloud,
    init: np.ndarray | None = None,
    *,
    rng: np.random.Generator | None = None,
    where: str = "",
) -> Result:
    """Call ``register`` (rng: a fresh rng(0) unless given); an exception or a non-Result fails ``check``.

    ``where`` (e.g. ``"trial 2: "``) prefixes the reason, so a failure names the trial it happened in.
    """
    init = np.eye(4) if init is None else init
    rng = np.random.default_rng(0) if rng is None else rng
    try:
        result = registrar.register(source, target, init=init, rng=rng)
    except Exception as exc:
        raise _fail(check, f"{where}register raised {type(exc).__name__}: {exc}") from exc
    if not isinstance(result, Result):
        raise _fail(
            check, f"{where}register returned {type(result).__name__}, expected regbench.types.Result"
        )
    return result


def _as_transform(result: Result, check: str, *, rigid: bool = False, where: str = "") -> np.ndarray:
    """``result.T`` if it is a finite 4×4 array (and, with ``rigid``, a rigid transform); else a failure."""
    T = result.T
    if not isinstance(T, np.ndarray) or T.shape != (4, 4) or not np.all(np.isfinite(T)):
        shape = getattr(T, "shape", None)
        raise _fail(
            check, f"{where}Result.T is not a finite 4×4 array (got {type(T).__name__} of shape {shape})"
        )
    # An accuracy check measures rotation error, which is meaningless for a non-rotation (a reflection
    # diag(1, 1, −1) even reads as 0° off the identity), so it rejects those first.
    defect = rigid_defect(T) if rigid else None
    if defect is not None:
        raise _fail(check, f"{where}Result.T {defect}, so its accuracy cannot be measured")
    return T


def _motion(spec: KnownTransformSpec, scale: float, seed: int | np.random.SeedSequence) -> np.ndarray:
    """A known T of the spec's size: a rotation about a random axis through the fixture centre (the
    origin) and a translation in a random direction, both drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    R = axis_angle_rotation(random_unit_vector(rng), np.radians(spec.rotation_deg))
    return make_transform(R, spec.translation * scale * random_unit_vector(rng))


def _known_pair(
    spec: KnownTransformSpec,
    *,
    n: int = _N_POINTS,
    normals: bool = True,
    colored: bool = False,
    seeds: tuple[int | np.random.SeedSequence, ...] = (_SEED_A, _SEED_B, _SEED_MOTION),
) -> tuple[PointCloud, PointCloud, np.ndarray, float]:
    """Source, the known T applied to an independent sampling, T, and the scale (m).

    ``seeds`` are (source sampling, target sampling, motion); the default is the contract checks' fixed pair.
    ``colored`` paints both samplings (:func:`fixture_colors`; the target's colours move with its points).
    """
    seed_source, seed_target, seed_motion = seeds
    source = asymmetric_fixture(n, seed=seed_source, colored=colored)
    scale = source.bbox_extent()
    T_true = _motion(spec, scale, seed_motion)
    target = asymmetric_fixture(n, seed=seed_target, colored=colored).transformed(T_true)
    if not normals:
        source, target = source.without_normals(), target.without_normals()
    return source, target, T_true, scale


# --------------------------------------------------------------------------------------------------
# Trials: an accuracy check is a statistic over K independent draws, not one draw.


@dataclass(frozen=True)
class TrialDraw:
    """The independent seeds of one trial of an accuracy check, spawned from the suite seed.

    Attributes:
        index: the trial's position, 0 … K−1.
        source, target: seeds of the two independent samplings of the fixture.
        motion: seed of the known motion's axis and translation direction.
        registrar: seed of the ``rng`` passed to ``register``.
    """

    index: int
    source: np.random.SeedSequence
    target: np.random.SeedSequence
    motion: np.random.SeedSequence
    registrar: np.random.SeedSequence


def trial_draws(seed: int = DEFAULT_SEED, trials: int = DEFAULT_TRIALS) -> list[TrialDraw]:
    """K trials from ``SeedSequence(seed).spawn(K)``; each child spawns its own four streams, so no two
    trials (and no two roles within a trial) share random numbers, and the same seed gives the same draws."""
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ValueError(f"trials: expected a positive integer, got {trials!r}")
    out = []
    for k, child in enumerate(np.random.SeedSequence(seed).spawn(trials)):
        source, target, motion, registrar = child.spawn(4)
        out.append(TrialDraw(k, source, target, motion, registrar))
    return out


@dataclass(frozen=True)
class _TrialError:
    rre_deg: float  # rotation error, degrees
    rte: float  # translation error as a fraction of the scale
    ok: bool


def _trial_error(T: np.ndarray, T_true: np.ndarray, scale: float, tol_deg: float, tol: float) -> _TrialError:
    rre = rotation_error_deg(T[:3, :3], T_true[:3, :3])
    rte = translation_error(T, T_true) / scale
    return _TrialError(rre, rte, bool(rre <= tol_deg and rte <= tol))


def _judge(check: str, what: str, errors: list[_TrialError], tol_deg: float, tol: float, seed: int) -> None:
    """Pass when at least K − 1 trials and the median trial are within tolerance; else list every trial."""
    k = len(errors)
    n_ok = sum(e.ok for e in errors)
    median_rre = float(np.median([e.rre_deg for e in errors]))
    median_rte = float(np.median([e.rte for e in errors]))
    if n_ok >= k - 1 and median_rre <= tol_deg and median_rte <= tol:
        return
    trials = "\n".join(
        f"    trial {i}: {e.rre_deg:.3f}° {e.rte:.3%} {'ok' if e.ok else 'FAIL'}"
        for i, e in enumerate(errors)
    )
    raise _fail(
        check,
        f"{what}: {n_ok} of {k} trials within {tol_deg}° and {tol:.2%} of the scale (median "
        f"{median_rre:.3f}° / {median_rte:.3%}); needed at least {k - 1} and the median within "
        f"(suite seed {seed}), rotation and translation error per trial:\n{trials}",
    )


def _digest(*arrays: np.ndarray | None) -> list[str | None]:
    return [
        None if a is None else hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest() for a in arrays
    ]


def _cloud_digest(cloud: PointCloud) -> list[str | None]:
    return _digest(cloud.points, cloud.normals, cloud.colors, cloud.labels)


def _same_params(a: dict[str, Any], b: dict[str, Any]) -> bool:
    if a.keys() != b.keys():
        return False
    for key in a:
        x, y = a[key], b[key]
        if x is y:  # also keeps a NaN param equal to itself
            continue
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x), np.asarray(y)):
                return False
        elif type(x) is not type(y) or x != y:
            return False
    return True


def _colored(registrar: Registrar) -> bool:
    """Whether the checks hand this registrar coloured fixtures (it declares ``uses_colors``); every other
    registrar gets the uncoloured clouds it always got."""
    info = type(registrar).info
    return isinstance(info, RegistrarInfo) and info.uses_colors


def _contract_pair(registrar: Registrar) -> tuple[PointCloud, PointCloud]:
    """(source, target) of the contract checks: the fixed seeded pair at :data:`_CONTRACT_POINTS`."""
    source, target, _, _ = _known_pair(
        KNOWN_TRANSFORM["local"], n=_CONTRACT_POINTS, colored=_colored(registrar)
    )
    return source, target


def _expect_rejection(registrar: Registrar, check: str, bad: PointCloud, what: str) -> None:
    """``bad`` in each role (the other a good cloud) must raise a ValueError that names the role."""
    good = asymmetric_fixture(_CONTRACT_POINTS, seed=_SEED_A, colored=_colored(registrar))
    for role, (source, target) in {"source": (bad, good), "target": (good, bad)}.items():
        try:
            registrar.register(source, target, init=np.eye(4), rng=np.random.default_rng(0))
        except ValueError as exc:
            if role not in str(exc):
                raise _fail(
                    check, f"with {what} as the {role}, the error does not name {role!r}: {exc}"
                ) from exc
            continue
        except Exception as exc:
            raise _fail(
                check,
                f"with {what} as the {role}, expected a ValueError (e.g. InvalidInputError) naming {role!r}, "
                f"got {type(exc).__name__}: {exc}",
            ) from exc
        raise _fail(
            check, f"with {what} as the {role}, register returned a result instead of raising ValueError"
        )


# --------------------------------------------------------------------------------------------------
# The checks. Each takes the factory (and device) and raises ConformanceError on failure.


def check_params(make: Factory, device: str = "cpu") -> None:
    """Declared name and info; check_params() accepts the instance; get_params() round-trips."""
    name = "params"
    registrar = _build(make, name, device)
    cls = type(registrar)
    if not isinstance(cls.name, str) or not cls.name:
        raise _fail(name, f"{cls.__name__}.name must be a non-empty string, got {cls.name!r}")
    if not isinstance(cls.info, RegistrarInfo) or cls.info.kind not in KINDS:
        raise _fail(
            name, f"{cls.__name__}.info must be a RegistrarInfo with kind in {KINDS}, got {cls.info!r}"
        )
    try:
        params = registrar.get_params()
    except AttributeError as exc:
        raise _fail(
            name, f"get_params() failed, so a parameter is not stored under its own name: {exc}"
        ) from exc
    try:
        rebuilt = cls(**copy.deepcopy(params)).get_params()
    except Exception as exc:
        raise _fail(name, f"{cls.__name__}(**get_params()) raised {type(exc).__name__}: {exc}") from exc
    if not _same_params(params, rebuilt):
        raise _fail(
            name,
            f"{cls.__name__}(**{params!r}).get_params() gave {rebuilt!r}: params must be stored verbatim",
        )


def check_identity_pair(
    make: Factory, device: str = "cpu", *, seed: int = DEFAULT_SEED, trials: int = DEFAULT_TRIALS
) -> None:
    """Source and target are the same cloud, init = I: T = I within 0.5° and 0.5% of the scale.

    K trials (a sampling and a registrar rng each, from ``seed``); passes when K − 1 and the median do.
    """
    name = "identity_pair"
    registrar = _build(make, name, device)
    errors = []
    for draw in trial_draws(seed, trials):
        cloud = asymmetric_fixture(_N_POINTS, seed=draw.source, colored=_colored(registrar))
        rng = np.random.default_rng(draw.registrar)
        where = f"trial {draw.index}: "
        result = _register(registrar, name, cloud, cloud, rng=rng, where=where)
        T = _as_transform(result, name, rigid=True, where=where)
        errors.append(_trial_error(T, np.eye(4), cloud.bbox_extent(), IDENTITY_TOL_DEG, IDENTITY_TOL))
    _judge(
        name, "same cloud as source and target, identity init", errors, IDENTITY_TOL_DEG, IDENTITY_TOL, seed
    )


def check_known_transform(
    make: Factory,
    device: str = "cpu",
    *,
    kind: str = "local",
    normals: bool = True,
    seed: int = DEFAULT_SEED,
    trials: int = DEFAULT_TRIALS,
) -> None:
    """Recover a known motion (size and tolerance: :data:`KNOWN_TRANSFORM` ``[kind]``) between independent
    samplings, from init = I; ``normals=False`` drops the normals (the ``estimates_normals`` check).

    K trials, each its own motion, samplings and registrar rng (:func:`trial_draws`); passes when at least
    K − 1 trials and the median trial are within tolerance. The failure lists every trial's errors.
    """
    spec = KNOWN_TRANSFORM[kind]
    name = "known_transform" if normals else "estimates_normals"
    registrar = _build(make, name, device)
    errors = []
    for draw in trial_draws(seed, trials):
        seeds = (draw.source, draw.target, draw.motion)
        source, target, T_true, scale = _known_pair(
            spec, n=spec.points, normals=normals, colored=_colored(registrar), seeds=seeds
        )
        where = f"trial {draw.index}: "
        rng = np.random.default_rng(draw.registrar)
        T = _as_transform(
            _register(registrar, name, source, target, rng=rng, where=where), name, rigid=True, where=where
        )
        errors.append(_trial_error(T, T_true, scale, spec.rotation_tol_deg, spec.translation_tol))
    clouds = "independent samplings" if normals else "independent samplings without normals"
    what = (
        f"{kind} registrar, {clouds} of {spec.points} points, {spec.rotation_deg:g}° + "
        f"{spec.translation:.0%} of the scale from identity init"
    )
    _judge(name, what, errors, spec.rotation_tol_deg, spec.translation_tol, seed)


def check_output_contract(make: Factory, device: str = "cpu") -> None:
    """Result with a finite float64 rigid 4×4 T, bool converged, int-or-None iterations, flat diagnostics."""
    name = "output_contract"
    registrar = _build(make, name, device)
    source, target = _contract_pair(registrar)
    result = _register(registrar, name, source, target)
    T = result.T
    if not isinstance(T, np.ndarray):
        raise _fail(name, f"Result.T is a {type(T).__name__}, expected a numpy array")
    if T.dtype != np.float64:
        raise _fail(name, f"Result.T has dtype {T.dtype}, expected float64")
    defect = rigid_defect(T)
    if defect is not None:
        raise _fail(
            name, f"Result.T {defect}; expected a rigid transform (got {np.array2string(T, precision=4)})"
        )
    if not isinstance(result.converged, bool | np.bool_):
        raise _fail(name, f"Result.converged is a {type(result.converged).__name__}, expected bool")
    if result.iterations is not None and (
        isinstance(result.iterations, bool) or not isinstance(result.iterations, int | np.integer)
    ):
        raise _fail(name, f"Result.iterations is {result.iterations!r}, expected an int or None")
    if not isinstance(result.diagnostics, dict):
        raise _fail(name, f"Result.diagnostics is a {type(result.diagnostics).__name__}, expected a dict")
    for key, value in result.diagnostics.items():
        if not isinstance(key, str) or not (value is None or isinstance(value, str | int | float | bool)):
            raise _fail(name, f"Result.diagnostics[{key!r}] = {value!r}: expected str keys and scalar values")


def check_no_mutation(make: Factory, device: str = "cpu") -> None:
    """Source, target (points, normals, colours, labels), init and the registrar's params are unchanged."""
    name = "no_mutation"
    registrar = _build(make, name, device)
    source, target = _contract_pair(registrar)
    init = make_transform(axis_angle_rotation(np.array([0.0, 0.0, 1.0]), np.radians(2.0)), [0.01, 0.0, 0.0])
    init.setflags(write=True)  # a registrar that writes into init must be caught, not stopped by numpy
    before = {"source": _cloud_digest(source), "target": _cloud_digest(target), "init": _digest(init)}
    params_before = copy.deepcopy(registrar.get_params())
    _register(registrar, name, source, target, init)
    after = {"source": _cloud_digest(source), "target": _cloud_digest(target), "init": _digest(init)}
    changed = [role for role in before if before[role] != after[role]]
    if changed:
        raise _fail(name, f"register modified its input(s) in place: {', '.join(changed)} changed")
    params_after = registrar.get_params()
    if not _same_params(params_before, params_after):
        raise _fail(
            name, f"register changed the registrar's params from {params_before!r} to {params_after!r}"
        )


def check_determinism(make: Factory, device: str = "cpu") -> None:
    """Two calls with ``np.random.default_rng(0)`` each give the same T to 1e-9."""
    name = "determinism"
    registrar = _build(make, name, device)
    source, target = _contract_pair(registrar)
    T1 = _as_transform(_register(registrar, name, source, target), name)
    T2 = _as_transform(_register(registrar, name, source, target), name)
    diff = float(np.max(np.abs(T1 - T2)))
    if not diff <= DETERMINISM_TOL:
        raise _fail(
            name,
            f"two calls with rng = np.random.default_rng(0) gave transforms that differ by {diff:.3g} "
            f"(max entry), expected ≤ {DETERMINISM_TOL:g}; draw all randomness from rng",
        )


def check_rejects_empty(make: Factory, device: str = "cpu") -> None:
    """An empty cloud as source or target raises a ValueError naming the role."""
    name = "rejects_empty"
    _expect_rejection(_build(make, name, device), name, PointCloud(np.empty((0, 3))), "an empty cloud")


def check_rejects_two_points(make: Factory, device: str = "cpu") -> None:
    """A two-point cloud as source or target raises a ValueError naming the role."""
    name = "rejects_two_points"
    bad = PointCloud(np.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.3]]))
    _expect_rejection(_build(make, name, device), name, bad, "a two-point cloud")


def check_rejects_collinear(make: Factory, device: str = "cpu") -> None:
    """A cloud of 50 points on one line, as source or target, raises a ValueError naming the role."""
    name = "rejects_collinear"
    bad = PointCloud(np.linspace(0.0, 1.0, 50)[:, None] * np.array([[0.3, -0.5, 0.8]]))
    _expect_rejection(_build(make, name, device), name, bad, "a collinear cloud")


def check_rejects_bad_normals(make: Factory, device: str = "cpu") -> None:
    """Normals of the wrong shape are rejected when the PointCloud is built (the type guards registrars).

    A registrar can therefore never receive them; this check keeps that guarantee under test.
    """
    name = "rejects_bad_normals"
    pts = asymmetric_fixture(_CONTRACT_POINTS, seed=_SEED_A).points
    cases = {
        "(N,2) normals": np.ones((len(pts), 2)),
        "normals with a row missing": np.ones((len(pts) - 1, 3)),
    }
    for what, normals in cases.items():
        try:
            PointCloud(pts, normals=normals)
        except InvalidInputError as exc:
            if "normals" not in str(exc):
                raise _fail(
                    name, f"PointCloud with {what}: the error does not name 'normals': {exc}"
                ) from exc
            continue
        except Exception as exc:
            raise _fail(
                name, f"PointCloud with {what} raised {type(exc).__name__}, expected InvalidInputError"
            ) from exc
        raise _fail(name, f"PointCloud accepted {what}; expected InvalidInputError naming 'normals'")


# --------------------------------------------------------------------------------------------------
# Public entry points


class ConformanceCheck:
    """One check bound to a factory: call it to run it (it raises :class:`ConformanceError` on failure).

    Attributes:
        name: the check's name (``known_transform``, …).
        expected_failure: the declared reason when the check is an expected failure, else ``None``.
            Calling the check still runs it; :func:`check_registrar` and :func:`pytest_params` turn a
            failure into an expected one, and a pass into an error (the declaration is out of date).
    """

    def __init__(self, name: str, run: Callable[[], None], doc: str | None, expected_failure: str | None):
        self.name = name
        self.expected_failure = expected_failure
        self._run = run
        self.__name__ = self.__qualname__ = name
        self.__doc__ = doc

    def __call__(self) -> None:
        self._run()

    def __repr__(self) -> str:
        xfail = f", expected_failure={self.expected_failure!r}" if self.expected_failure else ""
        return f"ConformanceCheck({self.name!r}{xfail})"


def _resolve_kind(make: Factory, kind: str | None) -> tuple[str, RegistrarInfo | None, dict[str, str]]:
    """The kind to check against, the class's info, and the registrar's own declared expected failures."""
    info: RegistrarInfo | None = None
    declared: dict[str, str] = {}
    try:
        registrar = make()
        info = type(registrar).info
        declared = dict(registrar.expected_failed_checks())
    except Exception:
        pass  # the ``params`` check reports the broken factory (or a broken declaration) by name
    if kind is None:
        kind = info.kind if isinstance(info, RegistrarInfo) else "local"
    if kind not in KINDS:
        raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
    return kind, info, declared


def registrar_checks(
    make: Factory,
    *,
    kind: str | None = None,
    device: str = "cpu",
    seed: int = DEFAULT_SEED,
    trials: int = DEFAULT_TRIALS,
    expected_failures: Mapping[str, str] | None = None,
) -> list[tuple[str, ConformanceCheck]]:
    """The conformance checks for one registrar factory, as ``(name, check)`` pairs.

    Args:
        make: zero-argument callable returning a fresh registrar (a class, or a lambda with params).
        kind: the kind whose ``known_transform`` magnitude and tolerance apply; defaults to
            ``type(make()).info.kind`` (pass it for a preset that changes the kind). ``baseline`` and
            ``control`` skip ``known_transform`` (and ``estimates_normals``).
        device: passed to ``setup()`` before each check.
        seed: the suite seed the accuracy checks' trials are spawned from (:func:`trial_draws`).
        trials: K, the accuracy checks' trial count.
        expected_failures: check name → reason, for checks this factory is known to fail; merged over
            (and overriding) the registrar's own :meth:`~regbench.registrar.Registrar.expected_failed_checks`.
            A name that is not one of this factory's checks is a ``ValueError`` (a typo must not hide).

    Each check raises :class:`ConformanceError`, whose message starts with the check's name.
    """
    kind, info, declared = _resolve_kind(make, kind)
    trial_draws(seed, trials)  # validates ``trials`` here rather than inside every check
    accuracy = {"seed": seed, "trials": trials}
    funcs: list[tuple[str, Callable[..., None], dict[str, Any]]] = [
        ("params", check_params, {}),
        # Baselines' and controls' accuracy is not checked, so their identity pair is one sanity trial.
        (
            "identity_pair",
            check_identity_pair,
            accuracy if kind in KNOWN_TRANSFORM else {"seed": seed, "trials": 1},
        ),
    ]
    if kind in KNOWN_TRANSFORM:
        funcs.append(("known_transform", check_known_transform, {**accuracy, "kind": kind}))
        if info is not None and info.needs_normals:
            funcs.append(
                ("estimates_normals", check_known_transform, {**accuracy, "kind": kind, "normals": False})
            )
    funcs += [
        ("output_contract", check_output_contract, {}),
        ("no_mutation", check_no_mutation, {}),
        ("determinism", check_determinism, {}),
        ("rejects_empty", check_rejects_empty, {}),
        ("rejects_two_points", check_rejects_two_points, {}),
        ("rejects_collinear", check_rejects_collinear, {}),
        ("rejects_bad_normals", check_rejects_bad_normals, {}),
    ]
    names = [check_name for check_name, _, _ in funcs]
    unknown = sorted(set(expected_failures or {}) - set(names))
    if unknown:
        raise ValueError(
            f"expected_failures: no check named {', '.join(unknown)}; the checks are {', '.join(names)}"
        )
    reasons = {**{k: v for k, v in declared.items() if k in names}, **dict(expected_failures or {})}

    def bind(func: Callable[..., None], check_name: str, kwargs: dict[str, Any]) -> ConformanceCheck:
        def run() -> None:
            func(make, device, **kwargs)

        return ConformanceCheck(check_name, run, func.__doc__, reasons.get(check_name))

    return [(check_name, bind(func, check_name, kwargs)) for check_name, func, kwargs in funcs]


def _label(make: Factory) -> str:
    try:
        registrar = make()
        return type(registrar).name or type(registrar).__name__
    except Exception:
        return getattr(make, "__name__", repr(make))


def check_registrar(
    make: Factory,
    *,
    kind: str | None = None,
    device: str = "cpu",
    seed: int = DEFAULT_SEED,
    trials: int = DEFAULT_TRIALS,
    expected_failures: Mapping[str, str] | None = None,
) -> None:
    """Run every conformance check; raise one :class:`ConformanceError` listing each failure by name.

    Args: as :func:`registrar_checks`. A check that crashes with an unexpected exception counts as failed.
    An expected failure that fails is not counted; one that passes is (its declaration is out of date).
    """
    checks = registrar_checks(
        make, kind=kind, device=device, seed=seed, trials=trials, expected_failures=expected_failures
    )
    failures: list[str] = []
    for check_name, check in checks:
        try:
            check()
        except ConformanceError as exc:
            if check.expected_failure is None:
                failures.append(str(exc))
        except Exception as exc:  # a bug outside register (e.g. in get_params) fails even an expected failure
            failures.append(f"{check_name}: unexpected {type(exc).__name__}: {exc}")
        else:
            if check.expected_failure is not None:
                failures.append(
                    f"{check_name}: declared an expected failure ({check.expected_failure}) but passed; "
                    "remove the declaration"
                )
    if failures:
        lines = "\n".join(f"  - {failure}" for failure in failures)
        raise ConformanceError(
            f"{_label(make)} failed {len(failures)} of {len(checks)} conformance checks:\n{lines}"
        )


def parametrize_checks(
    factories: Mapping[str, Factory],
    *,
    seed: int = DEFAULT_SEED,
    trials: int = DEFAULT_TRIALS,
    expected_failures: Mapping[str, Mapping[str, str]] | None = None,
    kinds: Mapping[str, str] | None = None,
) -> list[tuple[str, ConformanceCheck]]:
    """``(id, check)`` pairs for every check of every factory, ids ``"<label>:<check name>"``, or
    ``"<label>:<check name>[xfail: <reason>]"`` for an expected failure.

    Args:
        factories: label → factory.
        seed, trials: as :func:`registrar_checks`.
        expected_failures: label → (check name → reason); see :func:`registrar_checks`.
        kinds: label → kind, for factories whose kind is not their class's (e.g. a ``@random`` control).

    Made for ``pytest.mark.parametrize`` (pytest itself is not imported here); :func:`pytest_params`
    adds the expected failures' xfail marks::

        CHECKS = parametrize_checks({"icp": PointToPointICP})

        @pytest.mark.parametrize(("check_id", "check"), pytest_params(CHECKS))
        def test_conformance(check_id, check):
            check()
    """
    for what, table in (("expected_failures", expected_failures), ("kinds", kinds)):
        unknown = sorted(set(table or {}) - set(factories))
        if unknown:
            raise ValueError(
                f"{what}: no factory labelled {', '.join(unknown)}; the labels are {', '.join(factories)}"
            )
    out: list[tuple[str, ConformanceCheck]] = []
    for label, make in factories.items():
        checks = registrar_checks(
            make,
            kind=(kinds or {}).get(label),
            seed=seed,
            trials=trials,
            expected_failures=(expected_failures or {}).get(label),
        )
        for check_name, check in checks:
            xfail = f"[xfail: {check.expected_failure}]" if check.expected_failure else ""
            out.append((f"{label}:{check_name}{xfail}", check))
    return out


def pytest_params(checks: Sequence[tuple[str, ConformanceCheck]]) -> list[Any]:
    """``pytest.param(id, check)`` for each pair, an expected failure marked
    ``xfail(reason, raises=ConformanceError, strict=True)``: it must fail with a ConformanceError, and a
    pass fails the test (the declaration is out of date). Imports pytest when called, never at import."""
    import pytest  # only a test run calls this; the module itself needs no pytest

    params = []
    for check_id, check in checks:
        reason = getattr(check, "expected_failure", None)
        marks = [pytest.mark.xfail(reason=reason, raises=ConformanceError, strict=True)] if reason else []
        params.append(pytest.param(check_id, check, id=check_id, marks=marks))
    return params
