"""The identity baseline: conformance, and that it returns a copy of init."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from regbench.errors import InvalidInputError
from regbench.geometry import axis_angle_rotation, make_transform
from regbench.methods.identity import Identity
from regbench.testing import asymmetric_fixture, parametrize_checks, pytest_params, registrar_checks

CHECKS = parametrize_checks({"identity": Identity})


# check_registrar runs these same checks; running it here too would run the suite twice.
@pytest.mark.parametrize(("check_id", "check"), pytest_params(CHECKS))
def test_conformance(check_id: str, check: Callable[[], None]) -> None:
    check()


def test_baseline_skips_known_transform() -> None:
    names = [name for name, _ in registrar_checks(Identity)]
    assert "known_transform" not in names
    assert Identity.info.kind == "baseline" and Identity.info.needs_init


def test_returns_a_copy_of_init() -> None:
    cloud = asymmetric_fixture(200)
    init = make_transform(axis_angle_rotation(np.array([1.0, 2.0, 3.0]), 0.3), [0.1, -0.2, 0.3])
    result = Identity().register(cloud, cloud, init=init, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(result.T, init)
    assert result.T.dtype == np.float64 and result.T is not init
    result.T[0, 3] = 99.0
    assert init[0, 3] == 0.1


def test_params_are_empty() -> None:
    assert Identity().get_params() == {} and Identity.name == "identity"


def test_rejects_a_non_rigid_init() -> None:
    cloud = asymmetric_fixture(200)
    with pytest.raises(InvalidInputError, match="init"):
        Identity().register(cloud, cloud, init=np.diag([2.0, 1.0, 1.0, 1.0]), rng=np.random.default_rng(0))
