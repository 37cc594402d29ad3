"""The conformance suite itself: a correct registrar passes, and each kind of broken one is caught by name.

The registrars here are pure numpy/scipy, so this file needs neither Open3D nor regbench.methods.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from scipy.spatial import cKDTree

import regbench.testing as rt
from regbench.geometry import (
    axis_angle_rotation,
    kabsch,
    make_transform,
    rotation_error_deg,
    transform_points,
)
from regbench.registrar import Registrar, RegistrarInfo, require_registrable
from regbench.testing import (
    ConformanceError,
    asymmetric_fixture,
    check_registrar,
    parametrize_checks,
    pytest_params,
    registrar_checks,
    trial_draws,
)
from regbench.types import PointCloud, Result


class NumpyICP(Registrar):
    """A correct toy: point-to-point ICP with a KD-tree and Kabsch (docs/algorithms.md §1.1)."""

    name: ClassVar[str] = "numpy-icp"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="local")

    def __init__(self, *, max_iteration: int = 100, tol: float = 1e-10) -> None:
        self.max_iteration = max_iteration
        self.tol = tol

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        require_registrable(source, "source")
        require_registrable(target, "target")
        tree = cKDTree(target.points)
        T = np.array(init, dtype=np.float64)
        iterations, done = 0, False
        while iterations < self.max_iteration and not done:
            _, idx = tree.query(transform_points(T, source.points))
            T_new, _ = kabsch(source.points, target.points[idx])
            done = bool(np.abs(T_new - T).max() < self.tol)
            T, iterations = T_new, iterations + 1
        return Result(T=T, converged=done, iterations=iterations)


class QuickICP(NumpyICP):
    """NumpyICP stopped after 10 iterations: the base of the toys whose breakage is a contract one (output,
    mutation, errors), which no accuracy check needs to see; a fifth of the cost of the full toy."""

    def __init__(self, *, max_iteration: int = 10, tol: float = 1e-10) -> None:
        super().__init__(max_iteration=max_iteration, tol=tol)


class Transposed(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        return Result(T=r.T.T.copy())


class Reflection(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        return Result(T=r.T @ np.diag([1.0, 1.0, -1.0, 1.0]))


class MutatesSource(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        source.points.setflags(write=True)  # PointCloud owns its arrays, so this is allowed…
        source.points[0] += 1e-3  # …and a small edit no accuracy check would notice
        return r


class MutatesInit(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        init[:] = r.T  # "returns after modifying init in place"
        return r


class MutatesParams(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        self.max_iteration += 1
        return super().register(source, target, init=init, rng=rng)


class Nondeterministic(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        T = r.T.copy()
        T[:3, 3] += np.random.normal(scale=1e-5, size=3)  # the unseeded global RNG, not ``rng``
        return Result(T=T)


class NaNOutput(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        T = r.T.copy()
        T[1, 2] = np.nan
        return Result(T=T)


class Float32Output(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        return Result(T=r.T.astype(np.float32))


class AcceptsEmpty(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        if len(source) == 0 or len(target) == 0:
            return Result(T=np.array(init, dtype=np.float64))
        return super().register(source, target, init=init, rng=rng)


class WrongErrorType(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        if len(source) < 3 or len(target) < 3:
            raise RuntimeError("too few points")
        return super().register(source, target, init=init, rng=rng)


class UnnamedRole(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        try:
            require_registrable(source, "source")
            require_registrable(target, "target")
        except ValueError:
            raise ValueError("bad cloud") from None
        return super().register(source, target, init=init, rng=rng)


class ReturnsInit(NumpyICP):
    """A 'local' registrar that does nothing: only the accuracy check can tell."""

    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        require_registrable(source, "source")
        require_registrable(target, "target")
        return Result(T=np.array(init, dtype=np.float64))


class RenamedParam(NumpyICP):
    def __init__(self, *, max_iteration: int = 100, tol: float = 1e-10) -> None:
        super().__init__(max_iteration=max_iteration, tol=tol)
        self.tol = tol * 2  # not stored verbatim


class ReturnsMatrix(QuickICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        return super().register(source, target, init=init, rng=rng).T


class ToyBaseline(ReturnsInit):
    name: ClassVar[str] = "toy-baseline"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="baseline")


BROKEN: dict[str, tuple[Callable[[], Registrar], str]] = {
    "transposed T": (Transposed, "output_contract"),
    "reflection": (Reflection, "output_contract"),
    "mutates source": (MutatesSource, "no_mutation"),
    "mutates init": (MutatesInit, "no_mutation"),
    "mutates its params": (MutatesParams, "no_mutation"),
    "nondeterministic": (Nondeterministic, "determinism"),
    "NaN output": (NaNOutput, "output_contract"),
    "float32 output": (Float32Output, "output_contract"),
    "accepts an empty cloud": (AcceptsEmpty, "rejects_empty"),
    "RuntimeError on bad input": (WrongErrorType, "rejects_two_points"),
    "error names no role": (UnnamedRole, "rejects_collinear"),
    "local returns init": (ReturnsInit, "known_transform"),
    "params not verbatim": (RenamedParam, "params"),
    "returns a bare matrix": (ReturnsMatrix, "output_contract"),
}


@pytest.mark.slow
def test_correct_toy_registrar_passes() -> None:
    check_registrar(NumpyICP)


def test_baseline_toy_passes_and_skips_accuracy() -> None:
    check_registrar(ToyBaseline)
    assert "known_transform" not in [name for name, _ in registrar_checks(ToyBaseline)]


@pytest.mark.parametrize(("make", "failing"), BROKEN.values(), ids=BROKEN.keys())
def test_broken_registrar_is_caught(make: Callable[[], Registrar], failing: str) -> None:
    # One trial: these breakages are contract ones, seen on any draw; the K-trial rule is tested below.
    with pytest.raises(ConformanceError) as info:
        check_registrar(make, trials=1)
    message = str(info.value)
    assert f"- {failing}:" in message, message
    # Breakages that only one check can see must not fail unrelated checks.
    if failing in {"determinism", "rejects_empty", "known_transform", "params"}:
        assert message.count("\n  - ") == 1, message


def test_a_single_check_raises_by_name() -> None:
    checks = dict(registrar_checks(Reflection))
    with pytest.raises(ConformanceError, match=r"^output_contract: .*reflection"):
        checks["output_contract"]()
    # diag(1, 1, −1) reads as 0° from I by the trace/antisymmetric formula; the accuracy check refuses it.
    with pytest.raises(ConformanceError, match=r"^identity_pair: .*reflection"):
        checks["identity_pair"]()
    checks["rejects_empty"]()


def test_kind_override_applies_the_accuracy_check() -> None:
    with pytest.raises(ConformanceError, match="known_transform"):
        check_registrar(ToyBaseline, kind="local")
    with pytest.raises(ValueError, match="kind"):
        registrar_checks(NumpyICP, kind="magic")


def test_failure_message_lists_every_failed_check() -> None:
    with pytest.raises(ConformanceError) as info:
        check_registrar(NaNOutput, trials=1)
    message = str(info.value)
    assert message.startswith("numpy-icp failed")
    for name in ("identity_pair", "known_transform", "output_contract", "determinism"):
        assert f"- {name}:" in message


def test_broken_factory_is_reported() -> None:
    def make() -> Registrar:
        raise RuntimeError("no weights")

    with pytest.raises(ConformanceError, match="factory raised RuntimeError"):
        check_registrar(make)


def test_check_lists_depend_on_kind_and_normals() -> None:
    class NeedsNormals(NumpyICP):
        info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="local", needs_normals=True)

    local = [name for name, _ in registrar_checks(NumpyICP)]
    assert local == [
        "params",
        "identity_pair",
        "known_transform",
        "output_contract",
        "no_mutation",
        "determinism",
        "rejects_empty",
        "rejects_two_points",
        "rejects_collinear",
        "rejects_bad_normals",
    ]
    assert "estimates_normals" in [name for name, _ in registrar_checks(NeedsNormals)]


def test_parametrize_checks_ids() -> None:
    cases = parametrize_checks({"a": NumpyICP, "b": lambda: NumpyICP(max_iteration=50)})
    ids = [case_id for case_id, _ in cases]
    assert len(ids) == len(set(ids)) == 20
    assert ids[0] == "a:params" and "b:known_transform" in ids
    assert all(callable(check) and check.__name__ == case_id.split(":")[1] for case_id, check in cases)


def test_known_transform_tolerances_by_kind() -> None:
    assert rt.KNOWN_TRANSFORM["local"] == rt.KnownTransformSpec(10.0, 0.05, 0.5, 0.005, points=10_000)
    assert rt.KNOWN_TRANSFORM["global"] == rt.KnownTransformSpec(90.0, 0.05, 2.0, 0.02, points=5_000)
    assert rt.KNOWN_TRANSFORM["learned"] == rt.KnownTransformSpec(20.0, 0.05, 2.0, 0.02, points=4_000)
    assert "baseline" not in rt.KNOWN_TRANSFORM and "control" not in rt.KNOWN_TRANSFORM


# --- K trials ---------------------------------------------------------------------------------------


class TrialOracle(Registrar):
    """Exact on the suite's own trials, except on the trials listed in ``miss``, where it is 5° off.

    It regenerates each trial's samplings from the public :func:`trial_draws` and
    :func:`asymmetric_fixture`, recognises the trial by its source cloud and solves the target's motion by
    Kabsch with exact correspondences. Which trials fail is fixed by index, not by a lucky draw. On any
    other pair (the contract checks' fixed pair) it returns ``init``.
    """

    name: ClassVar[str] = "oracle"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="local")

    def __init__(self, *, miss: tuple[int, ...] = (), seed: int = 0, trials: int = 5) -> None:
        self.miss = miss
        self.seed = seed
        self.trials = trials

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        require_registrable(source, "source")
        require_registrable(target, "target")
        for draw in trial_draws(self.seed, self.trials):
            if not np.array_equal(asymmetric_fixture(len(source), seed=draw.source).points, source.points):
                continue
            truth = np.eye(4)
            if not np.array_equal(source.points, target.points):  # known_transform, not identity_pair
                truth, _ = kabsch(asymmetric_fixture(len(target), seed=draw.target).points, target.points)
            if draw.index in self.miss:
                truth = truth @ make_transform(
                    axis_angle_rotation(np.array([0.0, 0.0, 1.0]), np.radians(5.0)), [0, 0, 0]
                )
            return Result(T=truth)
        return Result(T=np.array(init, dtype=np.float64))


#: (trials that miss by 5°, K, whether the accuracy checks pass): K − 1 and the median must be within.
TRIAL_CASES = [
    ((), 5, True),
    ((3,), 5, True),  # 4 of 5, median within
    ((0, 2), 5, False),  # 3 of 5
    ((0, 1, 2, 3, 4), 5, False),
    ((1,), 3, True),  # 2 of 3, median within
    ((1,), 2, False),  # 1 of 2 is K − 1, but the median (2.5°) is outside 0.5°
    ((), 1, True),
    ((0,), 1, False),
]


@pytest.mark.parametrize(("miss", "trials", "passes"), TRIAL_CASES, ids=[str(c) for c in TRIAL_CASES])
@pytest.mark.parametrize("check_name", ["known_transform", "identity_pair"])
def test_accuracy_checks_need_k_minus_1_trials_and_the_median(
    check_name: str, miss: tuple[int, ...], trials: int, passes: bool
) -> None:
    seed = 7  # not the default: the suite seed reaches every trial
    checks = dict(
        registrar_checks(lambda: TrialOracle(miss=miss, seed=seed, trials=trials), seed=seed, trials=trials)
    )
    if passes:
        checks[check_name]()
        return
    with pytest.raises(ConformanceError) as info:
        checks[check_name]()
    message = str(info.value)
    assert message.startswith(f"{check_name}: ")
    assert f"{trials - len(miss)} of {trials} trials" in message and "suite seed 7" in message
    for k in range(trials):  # every trial is listed, with its rotation (°) and translation (%) errors
        line = next(line for line in message.splitlines() if line.strip().startswith(f"trial {k}:"))
        assert re.search(r"\d\.\d{3}° \d+\.\d{3}% (ok|FAIL)$", line), line
        assert line.endswith("FAIL") == (k in miss), line
        assert (line.split()[2] == "5.000°") == (k in miss), line  # the planted 5° error, to the digit


def test_trial_draws_are_independent_and_reproducible() -> None:
    draws = trial_draws(3, 5)
    seeds = [
        tuple(int(x) for x in s.generate_state(2))
        for d in draws
        for s in (d.source, d.target, d.motion, d.registrar)
    ]
    assert len(set(seeds)) == 20  # no two trials (or roles) share a stream
    again = [tuple(int(x) for x in d.motion.generate_state(2)) for d in trial_draws(3, 5)]
    assert again == seeds[2::4]
    other = [tuple(int(x) for x in d.motion.generate_state(2)) for d in trial_draws(4, 5)]
    assert not set(other) & set(again)
    with pytest.raises(ValueError, match="trials"):
        trial_draws(0, 0)
    # Each trial has its own motion (axis and translation direction), of the spec's size.
    spec = rt.KNOWN_TRANSFORM["global"]
    motions = [rt._motion(spec, 1.0, d.motion) for d in draws]
    assert all(abs(rotation_error_deg(T[:3, :3], np.eye(3)) - 90.0) < 1e-9 for T in motions)
    axes = {tuple(np.round(T[:3, 3], 6)) for T in motions}
    assert len(axes) == 5


def test_baselines_and_controls_get_one_identity_trial() -> None:
    """Their accuracy is not checked, so their identity pair is one sanity trial (trial 0 of the seed)."""
    for miss, passes in (((1, 2, 3, 4), True), ((0,), False)):
        checks = dict(registrar_checks(lambda miss=miss: TrialOracle(miss=miss), kind="control"))
        assert "known_transform" not in checks
        if passes:
            checks["identity_pair"]()
        else:
            with pytest.raises(ConformanceError, match=r"0 of 1 trials"):
                checks["identity_pair"]()


class DeclaresMiss(TrialOracle):
    """Declares its own expected failure, as a plug-in would."""

    def expected_failed_checks(self) -> dict[str, str]:
        return {"known_transform": "misses trials 0 and 2", "identity_pair": "misses trials 0 and 2"}


def test_declared_expected_failure_is_run_and_must_still_fail() -> None:
    check_registrar(lambda: DeclaresMiss(miss=(0, 2)))  # fails known_transform as declared: not an error
    with pytest.raises(
        ConformanceError, match=r"known_transform: declared an expected failure .* but passed"
    ):
        check_registrar(DeclaresMiss)
    # The test's own declaration works the same way and names the check…
    both = {"known_transform": "planted", "identity_pair": "planted"}
    check_registrar(lambda: TrialOracle(miss=(0, 2)), expected_failures=both)
    with pytest.raises(
        ConformanceError,
        match=r"^oracle failed 1 of 10 conformance checks:\n  - identity_pair: .*: 3 of 5 trials",
    ):
        check_registrar(lambda: TrialOracle(miss=(0, 2)), expected_failures={"known_transform": "planted"})
    # …and a declaration of a check that does not exist is a typo, not a silent pass.
    with pytest.raises(ValueError, match="no check named known_transfrom"):
        registrar_checks(TrialOracle, expected_failures={"known_transfrom": "typo"})


def test_expected_failures_show_in_ids_and_marks() -> None:
    cases = parametrize_checks(
        {"miss": lambda: TrialOracle(miss=(0, 2)), "declares": lambda: DeclaresMiss(miss=(0, 2))},
        expected_failures={"miss": {"identity_pair": "planted"}},
    )
    ids = [case_id for case_id, _ in cases]
    assert "miss:identity_pair[xfail: planted]" in ids and "miss:known_transform" in ids
    assert "declares:known_transform[xfail: misses trials 0 and 2]" in ids
    marked = {p.id: p.marks for p in pytest_params(cases)}
    (mark,) = marked["miss:identity_pair[xfail: planted]"]
    assert mark.name == "xfail" and mark.kwargs == {
        "reason": "planted",
        "raises": ConformanceError,
        "strict": True,
    }
    assert not marked["miss:known_transform"]
    with pytest.raises(ValueError, match="no factory labelled nope"):
        parametrize_checks({"a": TrialOracle}, expected_failures={"nope": {"params": "x"}})


# Run as pytest itself runs a plug-in's suite: the planted miss shows as an xfail with its reason in the id.
XFAIL_CASES = parametrize_checks(
    {"oracle-miss": lambda: TrialOracle(miss=(1, 4))},
    expected_failures={
        "oracle-miss": {
            check: "misses trials 1 and 4 on purpose" for check in ("identity_pair", "known_transform")
        }
    },
)


@pytest.mark.parametrize(("check_id", "check"), pytest_params(XFAIL_CASES))
def test_pytest_params_run_the_suite(check_id: str, check: Callable[[], None]) -> None:
    check()


# --- the fixture ------------------------------------------------------------------------------------


def test_fixture_shape_scale_and_normals() -> None:
    cloud = asymmetric_fixture()
    assert cloud.points.shape == cloud.normals.shape == (2000, 3)
    assert cloud.bbox_extent() == pytest.approx(1.0, abs=0.01)
    np.testing.assert_allclose((cloud.points.max(axis=0) + cloud.points.min(axis=0)) / 2, 0.0, atol=0.02)
    np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-12)
    assert len(asymmetric_fixture(137, seed=5)) == 137


def test_fixture_is_reproducible_and_independent_across_seeds() -> None:
    a, b = asymmetric_fixture(seed=3), asymmetric_fixture(seed=3)
    np.testing.assert_array_equal(a.points, b.points)
    c = asymmetric_fixture(seed=4)
    assert not np.array_equal(a.points, c.points)
    # Same surface: every point of one sampling is close to the other sampling.
    d, _ = cKDTree(c.points).query(a.points)
    assert np.median(d) < 0.03 and d.max() < 0.1


def test_fixture_normals_point_outward() -> None:
    cloud = asymmetric_fixture(5000, seed=1)
    solid = cloud.points + rt._CENTRE  # back in the primitives' own (uncentred) frame
    # A small step along the normal leaves the solid (except within the step of a concave crease)…
    assert rt._inside_any(solid + 0.004 * cloud.normals, skip=-1).mean() < 0.005
    # …and a step against it enters the solid.
    assert rt._inside_any(solid - 0.004 * cloud.normals, skip=-1).all()


def test_fixture_has_no_rotational_symmetry() -> None:
    """Rotating by any of the candidate self-maps of its principal axes moves the surface visibly."""
    cloud = asymmetric_fixture(4000, seed=1)
    centred = cloud.points - cloud.points.mean(axis=0)
    _, _, Vt = np.linalg.svd(centred, full_matrices=False)
    tree = cKDTree(cloud.points)
    for axis in Vt:
        for angle in (np.pi / 2, np.pi):
            R = axis_angle_rotation(axis, angle)
            moved = centred @ R.T + cloud.points.mean(axis=0)
            d, _ = tree.query(moved)
            assert np.median(d) > 0.05, (axis, angle)


def test_testing_module_imports_only_the_core() -> None:
    """numpy, scipy and the core at module level; pytest only inside pytest_params (called by tests)."""
    tree = ast.parse(Path(rt.__file__).read_text())

    def imported(nodes: list[ast.AST]) -> set[str]:
        names = {alias.name for node in nodes if isinstance(node, ast.Import) for alias in node.names}
        return names | {node.module or "" for node in nodes if isinstance(node, ast.ImportFrom)}

    top = imported(list(tree.body))
    nested = imported(list(ast.walk(tree))) - top
    allowed_roots = {
        "__future__",
        "copy",
        "hashlib",
        "collections",
        "dataclasses",
        "typing",
        "numpy",
        "scipy",
    }
    core = {"regbench.types", "regbench.geometry", "regbench.registrar", "regbench.errors"}
    bad = {m for m in top if m.split(".")[0] not in allowed_roots and m not in core}
    assert not bad, f"regbench.testing imports outside numpy/scipy/core: {bad}"
    assert nested == {"pytest"}
    (func,) = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and imported(list(ast.walk(n)))]
    assert func.name == "pytest_params"
