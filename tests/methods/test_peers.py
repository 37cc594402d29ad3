"""Peer-library registrars: ``gicp`` / ``vgicp`` (small_gicp), ``o3d-gicp`` (Open3D), ``kiss-icp``.

small_gicp and kiss-icp are optional: their conformance is skipped, with the reason, where they are not
installed, and the "unavailable" path is tested here either way.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from regbench.errors import ConfigError
from regbench.geometry import axis_angle_rotation, make_transform, rotation_error_deg
from regbench.harness.spec.specs import resolve
from regbench.methods import gicp as gicp_module
from regbench.methods import kiss as kiss_module
from regbench.methods._optional import optional_import, run_threads
from regbench.methods.gicp import SmallGICP, SmallVGICP
from regbench.methods.kiss import KissICP
from regbench.methods.o3d_gicp import OpenThreeDGICP
from regbench.registrar import Registrar
from regbench.testing import asymmetric_fixture, parametrize_checks, pytest_params, trial_draws
from regbench.types import PointCloud

from ..cli.conftest import regbench_argv

HAS_SMALL_GICP = importlib.util.find_spec("small_gicp") is not None
HAS_KISS = importlib.util.find_spec("kiss_icp") is not None
needs_small_gicp = pytest.mark.skipif(not HAS_SMALL_GICP, reason="small_gicp is not installed")
needs_kiss = pytest.mark.skipif(not HAS_KISS, reason="kiss-icp is not installed")


FACTORIES: dict[str, Callable[[], Registrar]] = {"o3d-gicp": OpenThreeDGICP}
if HAS_SMALL_GICP:
    FACTORIES["gicp"] = SmallGICP
    FACTORIES["vgicp"] = SmallVGICP  # declares known_transform an expected failure (run strict)
    # GICP as the refinement of a chain, as `--method frr+gicp` builds it; frr's voxel as in
    # tests/methods/test_global.py's frr+icp-plane (the fixture is ~1 m across). Measured: known_transform
    # passes for suite seeds 0-4 (see docs/algorithms.md); its RANSAC makes it the one slow check.
    FACTORIES["frr+gicp"] = lambda: resolve("frr+gicp").build().set_params(frr__voxel_size=0.03)
if HAS_KISS:
    FACTORIES["kiss-icp"] = KissICP
CHECKS = parametrize_checks(FACTORIES)
#: Checks over ~3 s on a loaded 2-core machine (frr+gicp's known_transform: 8 s, its K RANSAC trials).
SLOW = {"frr+gicp:known_transform"}
# A peer that is not installed shows as one skipped item with the reason, never as silence.
MISSING_PEERS = [
    pytest.param(label, None, marks=pytest.mark.skip(reason=f"{dist} is not installed"), id=f"{label}:*")
    for label, dist, present in (
        ("gicp", "small_gicp", HAS_SMALL_GICP),
        ("vgicp", "small_gicp", HAS_SMALL_GICP),
        ("frr+gicp", "small_gicp", HAS_SMALL_GICP),
        ("kiss-icp", "kiss-icp", HAS_KISS),
    )
    if not present
]


def _marked(params: list) -> list:
    """pytest_params with the SLOW checks also marked slow."""
    return [
        pytest.param(*p.values, id=p.id, marks=[*p.marks, pytest.mark.slow]) if p.id in SLOW else p
        for p in params
    ]


@pytest.mark.parametrize(("check_id", "check"), [*_marked(pytest_params(CHECKS)), *MISSING_PEERS])
def test_conformance(check_id: str, check: Callable[[], None]) -> None:
    check()


# --- params, threads -------------------------------------------------------------------------------


def test_params_recorded_verbatim() -> None:
    assert SmallGICP(max_correspondence_distance=0.05, num_threads=2).get_params() == {
        "max_correspondence_distance": 0.05,
        "max_iterations": 20,
        "rotation_epsilon_deg": 0.1,
        "translation_epsilon": 1e-3,
        "num_neighbors": 20,
        "voxel_size": None,
        "num_threads": 2,
    }
    assert SmallVGICP().get_params()["voxel_resolution"] == 0.1
    assert "voxel_resolution" in SmallVGICP.length_params
    assert OpenThreeDGICP(epsilon=1e-2).get_params()["epsilon"] == 1e-2
    assert KissICP.param_defaults() == KissICP().get_params()
    for cls in (SmallGICP, SmallVGICP, OpenThreeDGICP, KissICP):
        assert cls.info.kind == "local" and cls.info.needs_init


@pytest.mark.parametrize(
    ("cls", "params"),
    [
        (SmallGICP, {"max_correspondence_distance": 0.0}),
        (SmallGICP, {"max_correspondence_distance": float("inf")}),
        (SmallGICP, {"num_neighbors": 4}),
        (SmallGICP, {"num_threads": 0}),
        (SmallGICP, {"voxel_size": -0.01}),
        (SmallVGICP, {"voxel_resolution": 0.0}),
        (OpenThreeDGICP, {"epsilon": 0.0}),
        (OpenThreeDGICP, {"num_neighbors": 2}),
        (KissICP, {"threshold": -1.0}),
        (KissICP, {"max_points_per_voxel": 1.5}),
    ],
)
def test_bad_params_are_config_errors(cls: type[Registrar], params: dict[str, object]) -> None:
    with pytest.raises(ConfigError, match=next(iter(params))):
        cls(**params).check_params()


def test_run_threads_follow_the_runs_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert run_threads(None) == 3 and run_threads(1) == 1


def _pair(seed: int = 0, deg: float = 10.0) -> tuple[PointCloud, PointCloud, np.ndarray]:
    """Independent 4000-point samplings of the fixture, the target moved by ``deg`` about a random axis."""
    draw = trial_draws(seed, 1)[0]
    source = asymmetric_fixture(4000, seed=draw.source).without_normals()
    axis = np.random.default_rng(draw.motion).normal(size=3)
    T = make_transform(axis_angle_rotation(axis / np.linalg.norm(axis), np.radians(deg)), [0.03, -0.02, 0.01])
    target = asymmetric_fixture(4000, seed=draw.target).without_normals().transformed(T)
    return source, target, T


@needs_small_gicp
def test_threads_used_are_the_runs_and_recorded(monkeypatch: pytest.MonkeyPatch) -> None:
    source, target, _ = _pair()
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    rng = np.random.default_rng(0)
    default = SmallGICP().register(source, target, init=np.eye(4), rng=rng)
    one = SmallGICP(num_threads=1).register(source, target, init=np.eye(4), rng=rng)
    assert default.diagnostics["num_threads_used"] == 2 and one.diagnostics["num_threads_used"] == 1
    np.testing.assert_allclose(default.T, one.T, atol=1e-9)  # threads change speed, not the answer


@needs_small_gicp
def test_two_gicp_implementations_agree() -> None:
    """small_gicp's and Open3D's GICP solve the same problem: same pair, estimates within 0.05°."""
    source, target, T = _pair(seed=1)
    rng = np.random.default_rng(0)
    a = SmallGICP().register(source, target, init=np.eye(4), rng=rng).T
    b = OpenThreeDGICP().register(source, target, init=np.eye(4), rng=rng).T
    assert rotation_error_deg(a[:3, :3], T[:3, :3]) < 0.5
    assert rotation_error_deg(a[:3, :3], b[:3, :3]) < 0.05
    assert np.linalg.norm(a[:3, 3] - b[:3, 3]) < 1e-3


@needs_small_gicp
def test_vgicp_is_coarse_but_refines_over_trials() -> None:
    """Its declared miss is coarseness, not failure: over 5 seeded 10° trials the median error is below
    1° and every trial ends closer than it started (measured: 0.19–3.7°)."""
    errors = []
    for seed in range(5):
        source, target, T = _pair(seed=seed)
        est = SmallVGICP().register(source, target, init=np.eye(4), rng=np.random.default_rng(0)).T
        errors.append(rotation_error_deg(est[:3, :3], T[:3, :3]))
    assert np.median(errors) < 1.0 and max(errors) < 10.0, errors


@needs_small_gicp
def test_voxel_size_downsamples_both_clouds() -> None:
    source, target, T = _pair()
    res = SmallGICP(voxel_size=0.03).register(source, target, init=np.eye(4), rng=np.random.default_rng(0))
    assert res.diagnostics["n_source_used"] < len(source) and res.diagnostics["n_target_used"] < len(target)
    assert rotation_error_deg(res.T[:3, :3], T[:3, :3]) < 1.0


# --- unavailable peers -----------------------------------------------------------------------------


def test_optional_import_names_the_missing_distribution() -> None:
    module, reason = optional_import("regbench_no_such_peer_module", "no-such-peer")
    assert module is None and reason is not None
    assert "no-such-peer" in reason and "regbench[peers]" in reason


def test_unavailable_registrar_shows_in_list_and_stops_a_run(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """With the libraries' import failures recorded (as optional_import records them), ``regbench list``
    shows the reason in place of the presets and resolving a spec that names one is a ConfigError."""
    from regbench.cli.inspect_cmds import list_command
    from regbench.harness.api import catalogue

    reason = "needs small_gicp, which is not installed (test); pip install small_gicp"
    monkeypatch.setattr(gicp_module, "MISSING", reason)
    monkeypatch.setattr(kiss_module, "MISSING", "needs kiss-icp (test)")
    rows = {row.name: row for row in catalogue().registrars}
    assert (rows["gicp"].status, rows["gicp"].reason) == ("unavailable", reason)
    assert rows["vgicp"].status == rows["kiss-icp"].status == "unavailable"
    assert (rows["o3d-gicp"].status, rows["o3d-gicp"].kind, rows["o3d-gicp"].presets) == ("ok", "local", ())
    list_command()  # the CLI prints each unavailable row's status in place of its kind
    assert capsys.readouterr().out.count("unavailable") >= 3
    with pytest.raises(ConfigError, match="registrar 'gicp' is unavailable: needs small_gicp"):
        resolve("frr+gicp")
    with pytest.raises(ConfigError, match="unavailable"):
        SmallGICP().setup()


@pytest.mark.slow
def test_missing_small_gicp_is_a_one_line_error(tmp_path: Path) -> None:
    """The real thing: a `small_gicp` that fails to import (first on PYTHONPATH) in a fresh process."""
    (tmp_path / "small_gicp.py").write_text('raise ImportError("small_gicp: test stand-in")\n')
    env = {**{k: v for k, v in os.environ.items() if k != "PYTHONPATH"}, "PYTHONPATH": str(tmp_path)}
    proc = subprocess.run(
        [*regbench_argv("run", "--methods", "icp,frr+gicp"), "--out", str(tmp_path / "results")],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == 1 and len(errors) == 1, proc.stderr
    assert "'gicp' is unavailable: needs small_gicp" in errors[0] and "Traceback" not in proc.stderr
    assert not (tmp_path / "results").exists()  # stopped before any run folder
