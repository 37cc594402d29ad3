"""The og-upcr registrar on real RGB-D frames: presets, params, switches, GRPA's guard, cloud coordinates.

Frames are 64×64 (v = 5 cm), GRPA 3 steps at 32 px, to keep the suite fast; the 128×128 defaults are timed
by bench/ogupcr.py.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from regbench.errors import ConfigError, InvalidInputError
from regbench.geometry import rotation_error_deg, se3_exp
from regbench.harness.spec.specs import resolve
from regbench.methods.ogupcr import OGUPCR
from regbench.rgbd import RGBDFrame, relative_pose
from regbench.types import Result

from .ogupcr_frames import sun3d

# GRPA renders at 32 px here: what these tests check of it (the guard, the loss going down when it moves the
# pose) does not depend on the render size; its accuracy is tested in test_gs_raster.py.
FAST = {"image_size": 64, "voxel_size": 0.05, "grpa_iterations": 3, "grpa_size": 32}
LOW_OVERLAP = [(0, 116), (116, 422)]


def _run(src: RGBDFrame, tgt: RGBDFrame, seed: int, **params: object) -> Result:
    reg = OGUPCR(**{**FAST, **params})  # type: ignore[arg-type]
    reg.check_params()
    reg.setup(str(params.get("device", "cpu")))
    return reg.register_rgbd(
        src.to_cloud(), tgt.to_cloud(), src, tgt, init=np.eye(4), rng=np.random.default_rng(seed)
    )


def _errors(T: np.ndarray, G: np.ndarray) -> tuple[float, float]:
    return rotation_error_deg(T[:3, :3], G[:3, :3]), float(np.linalg.norm(T[:3, 3] - G[:3, 3]))


def test_presets_resolve_to_the_six_table_3_switch_sets() -> None:
    want = {
        "baseline": (False, False, False),
        "grpa": (False, False, True),
        "ocid": (True, True, False),
        "gl": (False, True, False),
        "ro": (True, False, False),
        "full": (True, True, True),
    }
    for preset, switches in want.items():
        reg = resolve(f"og-upcr@{preset}").build()
        assert isinstance(reg, OGUPCR)
        assert (reg.ro, reg.gl, reg.grpa) == switches, preset
    assert (OGUPCR().ro, OGUPCR().gl, OGUPCR().grpa) == want["full"]
    code = resolve("og-upcr@code").build()
    assert (code.overlap_tau, code.overlap_side) == (0.0375, "target")
    assert (OGUPCR().overlap_tau, OGUPCR().overlap_side) == (0.05, "source")
    assert OGUPCR.info.needs_rgbd and OGUPCR.info.uses_colors and not OGUPCR.info.needs_init


@pytest.mark.parametrize(
    ("param", "value"),
    [
        ("ro", "yes"),
        ("image_size", 0),
        ("grpa_size", 12.5),
        ("voxel_size", -0.01),
        ("overlap_tau", float("inf")),
        ("lowe", "manhattan"),
        ("overlap_side", "both"),
        ("ro_mode", "serial"),
        ("seed_confidence", "degree"),
        ("color_space", "rgb"),
        ("color_normalize", "global"),
        ("ro_ratio", 1.5),
        ("overlap_thr", 2.0),
        ("ro_reward", 0.5),
        ("k2", 40),
        ("num_corres", 2.5),
        ("grpa_iterations", -1),
        ("grpa_max_loss", -0.5),
        ("grpa_min_inliers", 1.5),
        ("grpa_min_coverage", True),
        ("device", "tpu"),
    ],
)
def test_bad_params_are_one_line_config_errors(param: str, value: object) -> None:
    with pytest.raises(ConfigError) as err:
        OGUPCR(**{param: value}).check_params()  # type: ignore[arg-type]
    assert param in str(err.value) and "\n" not in str(err.value)


def test_clouds_alone_are_a_clear_error() -> None:
    src = sun3d(0, 64)
    with pytest.raises(InvalidInputError, match="needs the pair's RGB-D frames"):
        OGUPCR().register(src.to_cloud(), src.to_cloud(), init=np.eye(4), rng=np.random.default_rng(0))


def test_register_rgbd_expresses_the_estimate_in_cloud_coordinates() -> None:
    src, tgt = sun3d(0, 64), sun3d(2, 64)
    M = se3_exp(np.array([0.3, -0.2, 0.5, 1.0, -0.5, 0.2]))
    N = se3_exp(np.array([-0.1, 0.4, 0.2, -0.3, 0.7, 0.1]))
    base = _run(src, tgt, 0, grpa=False).T
    moved = _run(src.moved(M), tgt.moved(N), 0, grpa=False).T
    np.testing.assert_allclose(moved, N @ base @ np.linalg.inv(M), atol=1e-9)


@pytest.mark.slow
def test_full_method_succeeds_on_the_high_overlap_pair_and_grpa_keeps_its_guard() -> None:
    src, tgt = sun3d(0, 64), sun3d(2, 64)
    G = relative_pose(src, tgt)
    ok = 0
    for seed in range(5):
        full = _run(src, tgt, seed)
        rre, rte = _errors(full.T, G)
        ok += rre < 5.0 and rte < 0.10
        d = full.diagnostics
        assert d["grpa_loss_final"] <= d["grpa_loss_initial"] or not d["grpa_accepted"]
        if not d["grpa_accepted"]:  # the guard returns the GL pose untouched
            np.testing.assert_array_equal(full.T, _run(src, tgt, seed, grpa=False).T)
        assert set(full.stage_times) == {"descriptors", "matching", "ro", "gl", "grpa"}
    assert ok >= 4, f"{ok}/5 seeds within 5° and 10 cm"


@pytest.mark.slow
@pytest.mark.parametrize(("a", "b"), LOW_OVERLAP)
def test_each_switch_changes_the_estimate_on_low_overlap_pairs(a: int, b: int) -> None:
    src, tgt = sun3d(a, 64), sun3d(b, 64)
    ocid = _run(src, tgt, 0, grpa=False)
    no_ro = _run(src, tgt, 0, ro=False, grpa=False)
    no_gl = _run(src, tgt, 0, gl=False, grpa=False)
    assert not np.allclose(ocid.T, no_ro.T, atol=1e-6)
    assert not np.allclose(ocid.T, no_gl.T, atol=1e-6)
    assert "ro_overlap" in ocid.diagnostics and "ro_overlap" not in no_ro.diagnostics
    full = _run(src, tgt, 0)
    d = full.diagnostics
    # GRPA either lowered L_gs and moved the pose, or its guard kept the OCID pose exactly.
    if d["grpa_accepted"]:
        assert d["grpa_loss_final"] < d["grpa_loss_initial"]
        assert not np.allclose(full.T, ocid.T, atol=1e-6)
    else:
        np.testing.assert_array_equal(full.T, ocid.T)


def test_cpu_and_cuda_agree() -> None:
    if not torch.cuda.is_available():
        pytest.skip("CUDA is not available on this machine")
    src, tgt = sun3d(0, 64), sun3d(2, 64)
    G = relative_pose(src, tgt)
    for seed in range(3):
        cpu = _run(src, tgt, seed, device="cpu")
        gpu = _run(src, tgt, seed, device="cuda")
        rre, rte = _errors(gpu.T, cpu.T)
        # Float32 matching may break a tie differently; the poses must still agree closely.
        assert rre < 1.0 and rte < 0.03, (seed, rre, rte)
        assert _errors(gpu.T, G)[0] < 5.0


@pytest.mark.parametrize(
    "options",
    [
        # Options that do not interact share a case, to keep the file fast.
        {"lowe": "euclidean", "color_space": "hsv", "color_normalize": "image"},
        {"ro_mode": "sequential", "seed_confidence": "eigenvector", "color_normalize": "raw"},
        {"overlap_thr": None, "overlap_side": "symmetric"},
        {"overlap_tau": 0.0375, "overlap_side": "target"},  # @code
        {"color_weight": 0.0},
    ],
    ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()),
)
def test_the_options_still_register_the_high_overlap_pair(options: dict[str, object]) -> None:
    """Every non-default code path runs end to end and still registers the easy pair (2 of 3 seeds)."""
    src, tgt = sun3d(0, 64), sun3d(2, 64)
    G = relative_pose(src, tgt)
    errors = [_errors(_run(src, tgt, seed, grpa=False, **options).T, G) for seed in range(3)]
    assert sum(rre < 5.0 and rte < 0.10 for rre, rte in errors) >= 2, errors


def test_frames_of_another_size_are_resized_to_image_size() -> None:
    src, tgt = sun3d(0, 128), sun3d(2, 128)
    given = _run(src, tgt, 0, grpa=False).T  # FAST: image_size 64
    resized = _run(src.resized(64), tgt.resized(64), 0, grpa=False).T
    np.testing.assert_array_equal(given, resized)
