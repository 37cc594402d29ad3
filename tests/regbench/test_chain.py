"""``A+B`` chains obey the registrar contract they compose: class-level info, flat ``step__param`` params
that round-trip, ``set_params``; and the records the harness keeps for a chain are unchanged."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from regbench.harness.spec.chain import Chain, chain_class, step_keys
from regbench.harness.spec.specs import resolve
from regbench.registrar import RegistrarInfo
from regbench.testing import asymmetric_fixture


def test_info_and_name_live_on_the_class() -> None:
    r = resolve("fgr+icp").build()
    cls = type(r)
    assert issubclass(cls, Chain) and cls.name == "fgr+icp"
    assert cls.info == RegistrarInfo(kind="global", needs_init=False)  # the first step's kind and init
    plane = type(resolve("identity+icp-plane").build()).info
    assert (plane.kind, plane.needs_init, plane.needs_normals) == ("baseline", True, True)
    mixed = type(resolve("pointnetlk+icp").build()).info
    assert mixed.devices == ("cpu",)  # only where every step runs
    assert type(resolve("fgr+icp").build()) is cls  # one class per chain of steps
    assert type(resolve("frr+icp").build()) is not cls


def test_params_are_flat_and_round_trip() -> None:
    r = resolve("fgr+icp").build()
    params = r.get_params()
    assert params["fgr__voxel_size"] == 0.05 and params["icp__max_iteration"] == 30
    assert set(params) == set(type(r).param_defaults())
    rebuilt = type(r)(**copy.deepcopy(params))
    assert rebuilt.get_params() == params
    assert type(r)().get_params() == type(r).param_defaults()


def test_set_params_changes_one_step_and_rejects_unknown_keys() -> None:
    r = resolve("fgr+icp").build()
    assert r.set_params(icp__max_iteration=5, fgr__voxel_size=0.02) is r
    assert r.step("icp").max_iteration == 5 and r.step("fgr").voxel_size == 0.02
    assert r.get_params()["icp__max_iteration"] == 5
    before = r.get_params()
    for bad, match in (
        ({"icp__nope": 1}, "step 'icp' .* no parameter 'nope'"),
        ({"max_iteration": 1}, "not <step>__<param>"),
        ({"icp-plane__max_iteration": 1}, "one of fgr, icp"),
    ):
        with pytest.raises(TypeError, match=match):
            r.set_params(icp__max_iteration=7, **bad)
        assert r.get_params() == before  # nothing changed: keys are checked first
    with pytest.raises(TypeError, match=r"step 'fgr' .* no parameter 'nope'"):
        type(r)(fgr__nope=1)


def test_repeated_and_prefixed_step_names() -> None:
    assert step_keys(["icp", "icp", "icp-plane", "icp"]) == ("icp", "icp_2", "icp-plane", "icp_3")
    twice = resolve("icp+icp").build()
    twice.set_params(icp_2__max_iteration=3)
    assert (twice.step("icp").max_iteration, twice.step("icp_2").max_iteration) == (30, 3)
    # "icp-plane__…" starts with "icp" but belongs to the icp-plane step: the longest key wins.
    both = resolve("icp+icp-plane").build()
    both.set_params(**{"icp-plane__normal_radius": 0.2})
    assert both.step("icp-plane").normal_radius == 0.2
    with pytest.raises(ValueError, match="two steps"):
        chain_class([("icp", "icp", type(both.step("icp")))])
    with pytest.raises(TypeError, match="abstract"):
        Chain()


def test_harness_records_and_stage_keys_are_unchanged() -> None:
    """run.json and the store record ``spec.params()`` (``"<position>:<label>"`` dicts), not get_params;
    stage times and diagnostics stay keyed by position and label, and lengths still scale per step."""
    spec = resolve("icp+icp-plane")
    spec.set_param("icp.max_correspondence_distance", 0.2)
    assert set(spec.params()) == {"0:icp", "1:icp-plane"}
    r = spec.build(length_scale=0.5)
    assert r.get_params()["icp__max_correspondence_distance"] == pytest.approx(0.1)
    assert "icp__max_correspondence_distance" in type(r).length_params
    cloud = asymmetric_fixture(500, seed=1)
    result = r.register(cloud, cloud, init=np.eye(4), rng=np.random.default_rng(0))
    assert set(result.stage_times) == {"0:icp", "1:icp-plane"}
    assert all(key.startswith(("0:icp.", "1:icp-plane.")) for key in result.diagnostics)
