"""``regbench show`` on an SfM pair: the orthophoto figure (target, source unregistered and registered on
one ground grid, over the height differences)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from regbench.harness import api
from regbench.harness.report.orthoviews import _PAD_TOP, _PANEL, ortho_figure_pixels, pair_orthophotos
from regbench.harness.report.show import ShowCase, ShowOptions, draw_pair_orthophotos
from regbench.harness.report.views import CELL_PX, HEADER_PX, LEFT_PX
from regbench.harness.run.executors import Execution
from regbench.harness.run.replay import open_run_dataset, rebuild_pair
from regbench.harness.stats.summaries import load_run
from regbench.types import Pair, PointCloud

from .conftest import RunCli

PAIR = "e1-to-e0"


@pytest.fixture(scope="module")
def sfm_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """icp on one small sfm-epochs pair (a ~1 m, ~1° reconstruction offset between the epochs)."""
    root = tmp_path_factory.mktemp("sfm-run")
    result = api.run(
        dataset="sfm-epochs",
        methods=["icp"],
        pairs=1,
        points=2500,
        threads=1,
        out_root=root,
        argv=[],
        execution=Execution(in_process=True),
    )
    return result.run_dir


def panel(path: Path, row: int, col: int) -> np.ndarray:
    """The inside of one panel of the orthophoto figure, (P,P,3) RGB floats in [0, 1]."""
    rgb = np.asarray(Image.open(path).convert("RGB"), dtype=float) / 255.0
    x0 = LEFT_PX + col * CELL_PX + (CELL_PX - _PANEL) // 2 + 2
    y0 = HEADER_PX + row * CELL_PX + _PAD_TOP + 2
    return rgb[y0 : y0 + _PANEL - 4, x0 : x0 + _PANEL - 4]


@pytest.mark.slow
def test_show_writes_the_orthophoto_figure_of_an_sfm_pair(cli: RunCli, sfm_run: Path, tmp_path: Path) -> None:
    res = cli("show", str(sfm_run), "--pair", PAIR, "--out", "figs", "--max-points", "2000")
    assert res.returncode == 0, res.stderr
    paths = [Path(line) for line in res.stdout.split()]
    assert paths == [Path("figs") / f"{PAIR}_icp.png", Path("figs") / f"{PAIR}_icp_ortho.png"]
    path = tmp_path / paths[1]
    assert Image.open(path).size == ortho_figure_pixels() == (1700, 1100)
    target, initial, registered = (panel(path, 0, c) for c in range(3))
    assert target.std() > 0.05  # a picture, not an empty panel
    # The source's pictures differ where the reconstruction offset moved it, and registration changes it.
    assert np.abs(registered - initial).mean() > 0.01
    d_truth, d_initial, d_registered = (panel(path, 1, c) for c in range(3))

    # Δh is white at 0 on the diverging map: registered and ground-truth differences are paler than the
    # unregistered one (the offset tilts and lifts the whole site by ~1 m).
    def tint(p: np.ndarray) -> float:
        return float((1.0 - p.min(axis=-1)).mean())

    assert tint(d_registered) < 0.8 * tint(d_initial) and tint(d_truth) < 0.8 * tint(d_initial)


@pytest.mark.parametrize(
    "modality,ortho,drawn", [("sfm", False, False), ("synthetic", None, False), ("synthetic", True, True)]
)
def test_the_orthophoto_panel_set_draws_sfm_pairs_unless_told(
    tmp_path: Path, modality: str, ortho: bool | None, drawn: bool
) -> None:
    """Auto (None): SfM runs only (the CLI test above draws one); ``--ortho`` / ``--no-ortho`` force it
    on or off."""
    rng = np.random.default_rng(0)
    ground = np.column_stack([rng.uniform(0, 20, (600, 2)), rng.normal(0, 0.05, 600)])
    pair = Pair("p", PointCloud(ground), PointCloud(ground), T_gt=np.eye(4))
    case = ShowCase(pair, modality, "icp", "ok", "", 0, "", np.eye(4), {}, None)
    paths = draw_pair_orthophotos(case, ShowOptions(ortho=ortho), tmp_path, "p_icp")
    assert paths == ([tmp_path / "p_icp_ortho.png"] if drawn else [])
    assert all(Image.open(p).size == ortho_figure_pixels() for p in paths)


def test_registration_shrinks_the_height_differences(sfm_run: Path) -> None:
    """On the rebuilt pair: |Δh| registered is a fraction of |Δh| unregistered (median over the pixels
    both cover), and near the ground-truth one (what the epochs really differ by, plus noise)."""
    data = load_run(sfm_run)
    spec, dataset = open_run_dataset(data.info, str(sfm_run))
    pair = rebuild_pair(spec, dataset, PAIR, "", 0, "")
    (T_est,) = data.records["T_est"]
    ortho = pair_orthophotos(
        pair.source.points,
        pair.target.points,
        {"initial": pair.T_init, "registered": T_est, "truth": pair.T_gt},
    )
    assert ortho.pseudo  # sfm-epochs clouds carry no colours
    med = {
        k: float(np.nanmedian(np.abs(ortho.height_difference(k)))) for k in ("initial", "registered", "truth")
    }
    assert med["registered"] < 0.5 * med["initial"], med
    assert med["registered"] < 2.0 * med["truth"] + 0.05, med


def test_ortho_flags_on_a_cloud_file_are_one_error_line(cli: RunCli, tmp_path: Path) -> None:
    (tmp_path / "scan.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n")
    res = cli("show", "scan.xyz", "--ortho")
    assert res.returncode == 1
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("error:") and "--ortho" in line and "scan.xyz" in line


def test_map_ground_frame_finds_a_tilted_ground_and_keeps_the_map_north_up() -> None:
    """Ground tilted 10° about world y under a box: the frame's z is the ground's normal, ground points
    sit at height 0, the box above it, and x is world x on the plane (north-up)."""
    from regbench.harness.report.orthoviews import map_ground_frame

    rng = np.random.default_rng(4)
    a = np.deg2rad(10.0)
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    ground = np.column_stack([rng.uniform(-10, 10, (6000, 2)), np.zeros(6000)])
    box = rng.uniform([-2, -2, 0.5], [2, 2, 3.0], (1500, 3))
    pts = np.vstack([ground, box]) @ R.T + [3.0, -1.0, 5.0]
    T = map_ground_frame(pts)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(T[2, :3], R[:, 2], atol=1e-3)  # z: the tilted ground's upward normal
    h = pts @ T[2, :3] + T[2, 3]
    assert np.abs(h[:6000]).max() < 1e-3 and (h[6000:] > 0.4).all()
    x = T[0, :3]
    assert x[1] == pytest.approx(0.0, abs=1e-12) and x[0] > 0.98  # world x on the plane: north-up


def test_ortho_scores_rate_the_registered_source_above_the_unregistered_one(sfm_run: Path) -> None:
    """The study's orthophoto table on the icp run: one row per ok record, the registered (est) and
    ground-truth orthophotos closer to the target's than the unregistered one, on the rebuilt pair."""
    from regbench.harness.report.orthoscores import SCORE_COLUMNS, ortho_scores

    scores = ortho_scores(sfm_run)
    assert len(scores) == len(load_run(sfm_run).records) == 1
    row = scores.iloc[0]
    assert row["registrar"] == "icp" and row["pair_id"] == PAIR
    assert np.isfinite(row[list(SCORE_COLUMNS)].astype(float)).all()
    assert row["ortho_psnr_gt"] > row["ortho_psnr_init"] and row["ortho_psnr_est"] > row["ortho_psnr_init"]
    assert row["ortho_ssim_gt"] > row["ortho_ssim_init"]
    assert all(-1.0 <= row[f"ortho_ssim_{p}"] <= 1.0 for p in ("init", "est", "gt"))
