"""FPFH-based global registrars: ``fgr``, ``frr``, ``frr-icp`` (Open3D's C++ pipeline, recorded settings)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from regbench.errors import ConfigError
from regbench.harness.spec.specs import apply_param_overrides, resolve
from regbench.methods.fgr import FastGlobalRegistration
from regbench.methods.frr import FPFHRansac, FPFHRansacICP
from regbench.metrics import rre_deg, rte_m
from regbench.registrar import Registrar
from regbench.success import parse_success
from regbench.testing import parametrize_checks, pytest_params
from regbench.types import PointCloud

from ..conftest import shared

DEMO = "3dmatch-geotransformer-demo"
KITCHEN = "3dmatch-redkitchen-predator"
_reg = o3d.pipelines.registration


def _chain(spec: str, **params: object) -> Registrar:
    """A chain as ``--method SPEC`` builds it, with ``step__param`` params set on it."""
    return resolve(spec).build().set_params(**params)


# The conformance fixture is ~1 m across, so the FPFH methods get voxels of a few cm (the defaults' 5 cm
# suits room-sized 3DMatch fragments, and suits FGR here too) and their default budgets. Measured with the
# K-trial check (random 90° motions, 5 trials per suite seed; errors rotation°):
#
#   fgr   @3 cm    9/25 within 2° (seeds 0–4): 0.85–9.3°, and a ~160–180° flip in 4 of 25 (FGR's robust
#                  kernel settles on the flipped bracket); at most 3 of 5 per seed: never passes K − 1
#   fgr   @5 cm    9/50 within 2°, flips in 5 of 50 (seeds 0–9); @1.5–2 cm flips in 9 of 25, @7 cm 11 of 50
#   frr   @3 cm    6/25 within 2°: 0.6–8.9° (RANSAC's hypothesis is only voxel-accurate); ≤ 2 of 5 per seed
#   fgr+icp @5 cm  46/50 (seeds 0–9): ≤ 0.33° unless FGR flipped (ICP cannot undo 160°): 9 of 10 suite
#                  seeds pass (seed 0, the suite's: 4 of 5), seed 8 fails with 2 flips. So this check fails
#                  for about one suite seed in ten: the flip rate (≈ 8%) is FGR's own, not the tolerance.
#                  At 3 cm it was 21/25 and failed seed 3.
#   frr+icp-plane  25/25, ≤ 0.08°
#   frr-icp        24/25, ≤ 0.03° but one 7.5° (seed 1)
#
# FGR's and RANSAC's own accuracy is not the point: they are coarse steps, checked through their
# refinement chains. fgr's known_transform stays in the suite as a declared expected failure, run strict, so
# the declaration cannot outlive its reason; frr's is left out instead (its RANSAC is what frr-icp and
# frr+icp-plane run, K times each, and the strict run of a known miss would cost ~10 s of CPU). The old frr
# factory, 2e5 RANSAC iterations at confidence 1.0, passed one fixed motion at several seconds a call.
FACTORIES: dict[str, Callable[[], Registrar]] = {
    "fgr": lambda: FastGlobalRegistration(voxel_size=0.05),
    "frr": lambda: FPFHRansac(voxel_size=0.03),
    "frr-icp": lambda: FPFHRansacICP(voxel_size=0.03),
    "fgr+icp": lambda: _chain("fgr+icp", fgr__voxel_size=0.05),
    "frr+icp-plane": lambda: _chain("frr+icp-plane", frr__voxel_size=0.03),
}
COARSE = "coarse global step: voxel-level accuracy, checked through fgr+icp"
CHECKS = [
    case
    for case in parametrize_checks(FACTORIES, expected_failures={"fgr": {"known_transform": COARSE}})
    if case[0] != "frr:known_transform"  # checked through frr-icp and frr+icp-plane (above)
]


@pytest.mark.parametrize(("check_id", "check"), pytest_params(CHECKS))
def test_conformance(check_id: str, check: Callable[[], None]) -> None:
    check()


def demo_pair() -> tuple[PointCloud, PointCloud, np.ndarray]:
    root = shared(DEMO)
    return (
        PointCloud(np.load(root / "src.npy")),
        PointCloud(np.load(root / "ref.npy")),
        np.load(root / "gt.npy"),
    )


def open3d_tutorial_frr_icp(source: np.ndarray, target: np.ndarray, v: float, seed: int) -> np.ndarray:
    """Open3D's current global-registration tutorial, written out directly (the reference)."""

    def prepare(points: np.ndarray) -> tuple[o3d.geometry.PointCloud, _reg.Feature]:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.copy()))
        down = pcd.voxel_down_sample(v)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
        return down, _reg.compute_fpfh_feature(
            down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100)
        )

    (src_down, src_f), (tgt_down, tgt_f) = prepare(source), prepare(target)
    previous = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)  # the registrar's RANSAC thread count (parallel RANSAC is not repeatable)
    o3d.utility.random.seed(seed)
    coarse = _reg.registration_ransac_based_on_feature_matching(
        src_down,
        tgt_down,
        src_f,
        tgt_f,
        True,
        1.5 * v,
        _reg.TransformationEstimationPointToPoint(False),
        3,
        [
            _reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            _reg.CorrespondenceCheckerBasedOnDistance(1.5 * v),
        ],
        _reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    o3d.utility.set_max_threads(previous)
    full_src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source.copy()))
    full_tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target.copy()))
    full_tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * v, max_nn=30))
    fine = _reg.registration_icp(
        full_src, full_tgt, 0.4 * v, coarse.transformation, _reg.TransformationEstimationPointToPlane()
    )
    return np.asarray(fine.transformation)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(3))  # three RANSAC draws: bit-equal to Open3D, each a success
def test_frr_icp_tutorial_matches_open3d_on_the_3dmatch_demo(seed: int) -> None:
    source, target, gt = demo_pair()
    registrar = resolve("frr-icp@tutorial").build()
    registrar.seed = seed
    T = registrar.register(source, target, init=np.eye(4), rng=np.random.default_rng(0)).T
    expected = open3d_tutorial_frr_icp(source.points, target.points, 0.05, seed)
    np.testing.assert_allclose(T, expected, rtol=0, atol=1e-12)
    assert parse_success("3dmatch").evaluate({"rre_deg": rre_deg(T, gt), "rte_m": rte_m(T, gt)}) is True


def test_frr_icp_equals_the_chain_frr_plus_icp() -> None:
    """Bit-equal on real data; every 4th point and a 5k RANSAC budget keep it cheap (equality, not
    accuracy, is the point)."""
    source, target, _ = demo_pair()
    source, target = source.subset(np.arange(0, len(source), 4)), target.subset(np.arange(0, len(target), 4))
    rng = np.random.default_rng(0)
    for icp_label, method, extra in (
        ("icp", "point-to-point", []),
        ("icp-plane", "point-to-plane", ["normal_radius=0.1"]),
    ):
        chain = {f"frr+{icp_label}": resolve(f"frr+{icp_label}")}
        overrides = ["frr.seed=7", "frr.max_iteration=5000", f"{icp_label}.max_correspondence_distance=0.02"]
        apply_param_overrides(chain, [f"frr+{icp_label}.{o}" for o in [*overrides, *extra]])
        T_chain = chain[f"frr+{icp_label}"].build().register(source, target, init=np.eye(4), rng=rng).T
        single = FPFHRansacICP(seed=7, icp_method=method, max_iteration=5000)
        T_single = single.register(source, target, init=np.eye(4), rng=rng).T
        np.testing.assert_allclose(T_single, T_chain, rtol=0, atol=1e-12)


def test_tof_seed_preset_records_the_legacy_criteria_mapping() -> None:
    spec = resolve("frr-icp@tof-seed")
    params = spec.params()
    assert params["mutual_filter"] is False and params["ransac_n"] == 4
    assert (params["max_iteration"], params["confidence"]) == (4_000_000, 1.0)
    assert params["icp_method"] == "point-to-point"
    assert "4e6" in FPFHRansacICP.presets["tof-seed"].doc and "1.0" in FPFHRansacICP.presets["tof-seed"].doc
    assert resolve("frr@tutorial").params()["mutual_filter"] is True


def test_every_distance_is_a_multiple_of_the_voxel() -> None:
    frr = FPFHRansacICP(voxel_size=0.02)
    assert frr.recipe().normal_factor * frr.voxel_size == pytest.approx(0.04)
    assert frr.refinement().max_correspondence_distance == pytest.approx(0.008)
    assert FastGlobalRegistration(voxel_size=0.02).option().maximum_correspondence_distance == pytest.approx(
        0.01
    )


@pytest.mark.parametrize(
    "bad",
    [
        {"voxel_size": 0},
        {"ransac_n": 2},
        {"confidence": 1.5},
        {"edge_length": 0},
        {"icp_method": "p2p"},
        {"seed": 1.5},
        {"max_iteration": 0},
    ],
)
def test_bad_params_are_rejected(bad: dict) -> None:
    with pytest.raises(ConfigError, match=next(iter(bad))):
        FPFHRansacICP(**bad).check_params()


def test_voxel_too_coarse_for_the_cloud_is_a_clear_error() -> None:
    pts = np.random.default_rng(0).uniform(0, 0.01, size=(100, 3))
    with pytest.raises(ValueError, match="source: only 1 points remain"):
        FPFHRansac(voxel_size=1.0).register(
            PointCloud(pts), PointCloud(pts), init=np.eye(4), rng=np.random.default_rng(0)
        )


@pytest.mark.slow
def test_redkitchen_low_overlap_pair_is_an_ok_record_and_a_3dmatch_miss(tmp_path: Path) -> None:
    """21 ↔ 34 (≈25% overlap): the tutorial recipe fails here, and the summary must say so honestly."""
    from regbench.harness import api

    root = shared(KITCHEN)
    # T_21←34 from docs/data-sources.md §7 (the 3DLoMatch block; 3DMatch's gt.log does not list this pair).
    gt = (
        "-0.455262791 -0.674319721 0.581230622 -1.796732970 0.526546951 0.322440636 0.786464376 -0.772399229 "
    )
    gt += "-0.717836782 0.664233294 0.208264182 1.131367600 0 0 0 1"
    (tmp_path / "pairs.csv").write_text(
        "pair_id,source,target,gt\n"
        f"kitchen-21-34,{root / 'cloud_bin_34.npy'},{root / 'cloud_bin_21.npy'},{gt}\n"
    )
    result = api.run(
        methods=["frr-icp@tutorial"],
        dataset="files",
        dataset_root=str(tmp_path / "pairs.csv"),
        success="3dmatch",
        taus=[0.05],
        out_root=tmp_path / "results",
    )
    from regbench.harness.stats.summaries import load_run

    records = load_run(result.run_dir).records
    assert list(records["status"]) == ["ok"]
    row = result.summary.iloc[0]
    assert row["n_ok"] == 1 and row["success"] == 0.0
    assert row["rre_deg_median"] > 15.0
