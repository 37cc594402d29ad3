"""GRPA knows when it fails: og-upcr's acceptance rule, the pre-GRPA pose on rejection, the confidence fields.

The rule (docs/algorithms.md §6.5) was chosen on ``rgbd-rooms`` seed 40; these tests use seed 5, never
fitted on. Frames are generated at 64×64, the size GRPA renders at by default, so GRPA runs as in a default
og-upcr record (25 Adam steps at 64 px) without the 128 → 64 resize.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import torch

from regbench.datasets.rgbd_rooms import RGBDRoomsDataset
from regbench.errors import ConfigError, InvalidInputError
from regbench.geometry import se3_exp
from regbench.methods._gs.refine import RefineResult, refine_pose
from regbench.methods.ogupcr import OGUPCR
from regbench.types import Pair, PointCloud, Result

SEED = 5  # not the fitting seed (40), nor a seed of the other og-upcr tests (0, 7, 11, 12)
RULE = OGUPCR()  # the default acceptance bounds
FAST = {"image_size": 64, "voxel_size": 0.05, "grpa_iterations": 3, "grpa_size": 32}


@pytest.fixture(autouse=True, scope="module")
def _one_thread() -> Iterator[None]:
    """One torch thread: on a busy 2-core machine two threads make every small render wait (§6.5)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@cache
def _pairs(n: int = 4) -> tuple[Pair, ...]:
    dataset = RGBDRoomsDataset(bin="both", pairs=n, resolution=64, photometric=True, seed=SEED)
    return tuple(dataset.load(pair_id) for pair_id in dataset.pair_ids())


def _camera_gt(pair: Pair) -> np.ndarray:
    assert pair.source_rgbd is not None and pair.target_rgbd is not None and pair.T_gt is not None
    return np.linalg.inv(pair.target_rgbd.T_cloud_cam) @ pair.T_gt @ pair.source_rgbd.T_cloud_cam


def _off(G: np.ndarray, degrees: float, metres: float, rng: np.random.Generator) -> np.ndarray:
    """G moved by a rotation of ``degrees`` about a random axis and a translation of ``metres``."""
    axis, direction = rng.normal(size=3), rng.normal(size=3)
    twist = np.concatenate(
        (np.radians(degrees) * axis / np.linalg.norm(axis), metres * direction / np.linalg.norm(direction))
    )
    return se3_exp(twist) @ G


def _refine(pair: Pair, T0: np.ndarray) -> RefineResult:
    """GRPA as og-upcr runs it by default (25 steps, its learning rates, its acceptance bounds)."""
    src, tgt = pair.source_rgbd, pair.target_rgbd
    assert src is not None and tgt is not None
    f = lambda a: torch.tensor(np.array(a), dtype=torch.float32)  # noqa: E731
    return refine_pose(
        f(src.color), f(src.depth), f(tgt.color), f(tgt.depth), f(src.K), torch.tensor(T0), K_q=f(tgt.K),
        iterations=RULE.grpa_iterations, lr_rot=RULE.grpa_lr_rot, lr_trans=RULE.grpa_lr_trans,
        lr_photo=RULE.grpa_lr_photo, max_loss=RULE.grpa_max_loss, min_inliers=RULE.grpa_min_inliers,
        min_coverage=RULE.grpa_min_coverage,
    )  # fmt: skip


@pytest.mark.slow
def test_the_rule_accepts_near_correct_starts_and_rejects_badly_wrong_ones_on_rooms_pairs() -> None:
    """Four seeded pairs (two high-, two low-overlap), each refined from 2°/2 cm off the truth and from
    25°/25 cm off: every wrong start rejected, the near ones accepted on at least 3 of 4, with margins on
    the loss and the depth agreement that made the decisions."""
    rng = np.random.default_rng(2025)
    near: list[RefineResult] = []
    for pair in _pairs():
        G = _camera_gt(pair)
        near.append(_refine(pair, _off(G, 2.0, 0.02, rng)))
        wrong = _refine(pair, T0 := _off(G, 25.0, 0.25, rng))
        assert not wrong.accepted and wrong.verdict != "accepted", (pair.pair_id, wrong.verdict)
        np.testing.assert_array_equal(wrong.T.numpy(), T0)  # rejected: the start pose, untouched
        # Rejected by the rendering, not by luck: the wrong pose's loss or its depth agreement is far off.
        assert (
            wrong.losses[-1] > 1.3 * RULE.grpa_max_loss or wrong.inliers_final < 0.7 * RULE.grpa_min_inliers
        )
    accepted = [r for r in near if r.accepted]
    assert len(accepted) >= 3, [(r.verdict, r.losses[-1], r.inliers_final) for r in near]
    assert np.median([r.losses[-1] for r in near]) < 0.8 * RULE.grpa_max_loss
    assert np.median([r.inliers_final for r in near]) > 1.3 * RULE.grpa_min_inliers


def _register(pair: Pair, **params: object) -> Result:
    reg = OGUPCR(**{**FAST, **params})  # type: ignore[arg-type]
    reg.check_params()
    reg.setup("cpu")
    assert pair.source_rgbd is not None and pair.target_rgbd is not None
    return reg.register_rgbd(
        pair.source,
        pair.target,
        pair.source_rgbd,
        pair.target_rgbd,
        init=np.eye(4),
        rng=np.random.default_rng(0),
    )


def test_a_rejected_refinement_returns_the_pre_grpa_pose_and_says_so() -> None:
    """Bounds no pose can meet reject every refinement: the record holds the GL pose bit for bit, is not
    converged, and names GL's pose and the failed check; no bounds at all accept a loss that went down."""
    pair = _pairs()[0]
    ocid = _register(pair, grpa=False)
    rejected = _register(pair, grpa_max_loss=1e-9)
    d = rejected.diagnostics
    assert d["grpa_accepted"] is False and d["pose_from"] == "gl" and not rejected.converged
    assert d["grpa_verdict"] in {"loss", "no-decrease"}
    np.testing.assert_array_equal(rejected.T, ocid.T)
    free = _register(pair, grpa_max_loss=None, grpa_min_inliers=None, grpa_min_coverage=None)
    f = free.diagnostics
    assert f["grpa_loss_final"] == d["grpa_loss_final"]  # the same refinement, judged differently
    assert f["grpa_accepted"] == (f["grpa_loss_final"] < f["grpa_loss_initial"]) == free.converged
    assert f["pose_from"] == ("grpa" if f["grpa_accepted"] else "gl")
    procrustes = _register(pair, gl=False, grpa_max_loss=1e-9).diagnostics
    assert procrustes["pose_from"] == "procrustes"


def test_records_carry_the_rendering_confidence(tmp_path: Path) -> None:
    """`regbench run --dataset rgbd-rooms --methods og-upcr --pairs 2`: each record holds the final
    rendering loss, the depth agreement, the coverage and the verdict, and converged is the verdict;
    the loss and the verdict (0/1) are also values of the record, summarised as ``grpa_loss_median`` and
    ``grpa_accepted_mean`` (the accepted share), and a run without GRPA has none."""
    from regbench.harness import api
    from regbench.harness.run.executors import Execution
    from regbench.harness.stats.summaries import load_run

    result = api.run(
        methods=["og-upcr", "og-upcr@ocid"],  # @ocid: GRPA off, so no GRPA values
        dataset="rgbd-rooms",
        dataset_options={"resolution": 64},
        pairs=2,
        params=[f"{label}.{k}={v}" for label in ("og-upcr", "og-upcr@ocid") for k, v in FAST.items()],
        threads=1,
        out_root=tmp_path / "results",
        execution=Execution(in_process=True),
    )
    run = load_run(result.run_dir)
    records = run.records.set_index("job_key")
    assert list(records["status"]) == ["ok"] * 4
    values = run.metrics[run.metrics["metric"].isin(["grpa_loss", "grpa_accepted"])]
    assert set(records.loc[values["job_key"], "registrar_label"]) == {"og-upcr"}  # none without GRPA
    value = values.set_index(["job_key", "metric"])["value"]
    for key, row in records[records["registrar_label"] == "og-upcr"].iterrows():
        d = row["diagnostics"]
        assert {"grpa_loss_final", "grpa_inliers", "grpa_coverage", "grpa_verdict", "pose_from"} <= set(d)
        assert isinstance(d["grpa_loss_final"], float) and 0.0 <= d["grpa_inliers"] <= 1.0
        assert bool(row["converged"]) == d["grpa_accepted"] == (d["grpa_verdict"] == "accepted")
        # The confidence is a value of the record the tables report, equal to the diagnostics.
        assert value[key, "grpa_loss"] == d["grpa_loss_final"]
        assert value[key, "grpa_accepted"] == float(d["grpa_accepted"])
    summary = result.summary.set_index("registrar")
    own = records[records["registrar_label"] == "og-upcr"]["diagnostics"]
    losses = [d["grpa_loss_final"] for d in own]
    assert summary.loc["og-upcr", "grpa_loss_median"] == pytest.approx(np.median(losses))
    assert summary.loc["og-upcr", "grpa_accepted_mean"] == np.mean([d["grpa_accepted"] for d in own])
    assert np.isnan(summary.loc["og-upcr@ocid", "grpa_loss_median"])


def test_the_icp_color_preset_refines_the_pose_on_the_full_clouds() -> None:
    """og-upcr@icp-color runs coloured ICP after GRPA: an ``icp`` stage, its diagnostics, and on seeded
    high-overlap pairs where og-upcr lands near the truth a pose at least as close (mean RTE lower)."""
    from regbench.harness.spec.specs import resolve

    reg = resolve("og-upcr@icp-color").build()
    assert isinstance(reg, OGUPCR) and reg.final_icp == "color" and OGUPCR().final_icp is None
    errors = {"plain": [], "icp": []}
    for pair in [p for p in _pairs() if p.pair_id.endswith("high")]:
        plain, icp = _register(pair), _register(pair, final_icp="color")
        assert "icp" in icp.stage_times and "icp" not in plain.stage_times
        assert icp.diagnostics["icp_levels_run"] == 3 and icp.diagnostics["icp_fitness"] > 0.3
        assert pair.T_gt is not None
        for name, res in (("plain", plain), ("icp", icp)):
            errors[name].append(float(np.linalg.norm(res.T[:3, 3] - pair.T_gt[:3, 3])))
    assert all(e < 0.10 for e in errors["plain"]), errors  # the premise: og-upcr lands near the truth
    assert all(e < 0.10 for e in errors["icp"]) and np.mean(errors["icp"]) < np.mean(errors["plain"]), errors


def test_the_final_icp_needs_coloured_clouds() -> None:
    pair = _pairs()[0]
    bare = PointCloud(np.asarray(pair.source.points))
    reg = OGUPCR(**{**FAST, "final_icp": "color"})  # type: ignore[arg-type]
    assert pair.source_rgbd is not None and pair.target_rgbd is not None
    with pytest.raises(InvalidInputError, match="source: og-upcr's final_icp = color needs a coloured cloud"):
        reg.register_rgbd(
            bare,
            pair.target,
            pair.source_rgbd,
            pair.target_rgbd,
            init=np.eye(4),
            rng=np.random.default_rng(0),
        )
    with pytest.raises(ConfigError, match="final_icp"):
        OGUPCR(final_icp="gicp").check_params()
