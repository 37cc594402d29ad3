"""The conformance suite itself: a correct registrar passes, and each kind of broken one is caught by name.

The registrars here are pure numpy/scipy, so this file needs neither Open3D nor regbench.methods.
"""

from __future__ import annotations

import ast
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from scipy.spatial import cKDTree

import regbench.testing as rt
from regbench.geometry import axis_angle_rotation, kabsch, transform_points
from regbench.registrar import Registrar, RegistrarInfo, require_registrable
from regbench.testing import (
    ConformanceError,
    asymmetric_fixture,
    check_registrar,
    parametrize_checks,
    registrar_checks,
)
from regbench.types import PointCloud, Result


class NumpyICP(Registrar):
    """A correct toy: point-to-point ICP with a KD-tree and Kabsch (ALGORITHMS.md §1.1)."""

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


class Transposed(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        return Result(T=r.T.T.copy())


class Reflection(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        return Result(T=r.T @ np.diag([1.0, 1.0, -1.0, 1.0]))


class MutatesSource(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        source.points.setflags(write=True)  # PointCloud owns its arrays, so this is allowed…
        source.points[0] += 1e-3  # …and a small edit no accuracy check would notice
        return r


class MutatesInit(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        init[:] = r.T  # "returns after modifying init in place"
        return r


class MutatesParams(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        self.max_iteration += 1
        return super().register(source, target, init=init, rng=rng)


class Nondeterministic(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        T = r.T.copy()
        T[:3, 3] += np.random.normal(scale=1e-5, size=3)  # the unseeded global RNG, not ``rng``
        return Result(T=T)


class NaNOutput(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        T = r.T.copy()
        T[1, 2] = np.nan
        return Result(T=T)


class Float32Output(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        r = super().register(source, target, init=init, rng=rng)
        return Result(T=r.T.astype(np.float32))


class AcceptsEmpty(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        if len(source) == 0 or len(target) == 0:
            return Result(T=np.array(init, dtype=np.float64))
        return super().register(source, target, init=init, rng=rng)


class WrongErrorType(NumpyICP):
    def register(self, source, target, *, init, rng):  # type: ignore[no-untyped-def]
        if len(source) < 3 or len(target) < 3:
            raise RuntimeError("too few points")
        return super().register(source, target, init=init, rng=rng)


class UnnamedRole(NumpyICP):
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


class ReturnsMatrix(NumpyICP):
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


def test_correct_toy_registrar_passes() -> None:
    check_registrar(NumpyICP)


def test_baseline_toy_passes_and_skips_accuracy() -> None:
    check_registrar(ToyBaseline)
    assert "known_transform" not in [name for name, _ in registrar_checks(ToyBaseline)]


@pytest.mark.parametrize(("make", "failing"), BROKEN.values(), ids=BROKEN.keys())
def test_broken_registrar_is_caught(make: Callable[[], Registrar], failing: str) -> None:
    with pytest.raises(ConformanceError) as info:
        check_registrar(make)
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
        check_registrar(NaNOutput)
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
    assert rt.KNOWN_TRANSFORM["local"] == rt.KnownTransformSpec(10.0, 0.05, 0.5, 0.005)
    assert rt.KNOWN_TRANSFORM["global"] == rt.KnownTransformSpec(90.0, 0.05, 2.0, 0.02)
    assert rt.KNOWN_TRANSFORM["learned"] == rt.KnownTransformSpec(20.0, 0.05, 2.0, 0.02)
    assert "baseline" not in rt.KNOWN_TRANSFORM and "control" not in rt.KNOWN_TRANSFORM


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
    tree = ast.parse(Path(rt.__file__).read_text())
    modules = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}
    modules |= {node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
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
    bad = {m for m in modules if m.split(".")[0] not in allowed_roots and m not in core}
    assert not bad, f"regbench.testing imports outside numpy/scipy/core: {bad}"
