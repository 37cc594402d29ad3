"""``regbench show``: a run's pair drawn before / after registration, and a cloud file previewed."""

from __future__ import annotations

import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from regbench.cli.show_cmd import HELP
from regbench.harness import api
from regbench.harness.report.views import CELL_PX, HEADER_PX, LEFT_PX, VIEWS, figure_pixels

from .conftest import RunCli

PAIR = "0000-primitives"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny default-suite-like run: identity and icp on one synthetic pair (default cell)."""
    root = tmp_path_factory.mktemp("show-run")
    result = api.run(methods=["identity", "icp"], pairs=1, points=800, threads=1, out_root=root, argv=[])
    return result.run_dir


def png(path: Path) -> np.ndarray:
    """The PNG as an (H, W) float array of darkness (0 white … 1 black)."""
    return 1.0 - np.asarray(Image.open(path).convert("L"), dtype=float) / 255.0


def panels(image: np.ndarray, row: int) -> np.ndarray:
    """The inside of one row's three panels (frames, titles and scale bars cut away), side by side."""
    top = HEADER_PX + row * CELL_PX
    cells = [
        image[top + 40 : top + CELL_PX - 40, LEFT_PX + c * CELL_PX + 40 : LEFT_PX + (c + 1) * CELL_PX - 40]
        for c in range(len(VIEWS))
    ]
    return np.hstack(cells)


def blocks(a: np.ndarray, k: int = 8) -> np.ndarray:
    """Mean darkness over k×k blocks: a one-pixel jitter of the dots does not count as a change."""
    h, w = (a.shape[0] // k) * k, (a.shape[1] // k) * k
    return a[:h, :w].reshape(h // k, k, w // k, k).mean(axis=(1, 3))


def test_show_draws_the_registered_pair_unlike_the_unregistered(
    cli: RunCli, run_dir: Path, tmp_path: Path
) -> None:
    res = cli("show", str(run_dir), "--pair", PAIR, "--registrar", "icp", "--out", "figs")
    assert res.returncode == 0, res.stderr
    (path,) = [Path(line) for line in res.stdout.split()]
    assert path == Path("figs") / f"{PAIR}_icp.png"
    image = png(tmp_path / path)
    assert Image.open(tmp_path / path).size == figure_pixels(3) == (1700, 1600)
    assert "1700×1600 px for a run's pair" in HELP
    initial, registered, truth = (blocks(panels(image, r)) for r in range(3))
    assert initial.sum() > 0 and registered.sum() > 0  # the clouds are drawn
    moved = np.abs(initial - truth).sum()
    left = np.abs(registered - truth).sum()
    # ICP lands close to the ground truth (this pair's RRE is well under a degree); the initial pose is
    # visibly off it. The registered picture is far closer to the GT picture than the initial one is.
    assert np.abs(registered - initial).sum() > 0.3 * moved
    assert left < 0.5 * moved


def test_show_a_failed_record_draws_its_unregistered_views_coloured_by_error(
    cli: RunCli, run_dir: Path, tmp_path: Path
) -> None:
    """A record without T_est (made so here in a copy of the store): said in one warning line; the
    initial and GT rows are drawn, the registered row holds only a note. Error colouring adds a bar."""
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    with sqlite3.connect(copy / "records.sqlite") as db:
        db.execute(
            "UPDATE records SET status='failed', T_est=NULL, error_type='RuntimeError', "
            "error_message='did not converge' WHERE registrar_label='icp'"
        )
        db.execute("DELETE FROM metrics WHERE job_key LIKE 'icp|%'")
    res = cli("show", str(copy), "--pair", PAIR, "--registrar", "icp", "--color-by", "error")
    assert res.returncode == 0, res.stderr
    (path,) = [Path(line) for line in res.stdout.split()]
    assert path == copy / "show" / f"{PAIR}_icp.png"
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("warning:") and "failed" in line and "did not converge" in line
    rgb = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert rgb.shape == (1600, 1700, 3)
    # Coloured pixels are the source's (the target is grey, the note's text black): none in the
    # registered row, many where the source is drawn.
    initial, registered, truth = (colourful(panels(rgb, r)) for r in range(3))
    assert registered == 0 and initial > 500 and truth > 500
    bar = rgb[HEADER_PX:, LEFT_PX + len(VIEWS) * CELL_PX :].reshape(-1, 3)
    assert len(np.unique(bar, axis=0)) > 100  # the colour bar's gradient (a legend has a few colours)


def colourful(rgb: np.ndarray) -> int:
    """How many pixels of an (H, W, 3) image are clearly not grey."""
    return int(np.count_nonzero(rgb.max(axis=-1) - rgb.min(axis=-1) > 40))


@pytest.mark.parametrize(
    "args,words",
    [
        (["--pair", "0000-primitive"], ["'0000-primitive'", "not in run", f"did you mean '{PAIR}'"]),
        (["--pair", PAIR, "--registrar", "icpp"], ["'icpp'", PAIR, "did you mean 'icp'"]),
        ([], ["--pair", PAIR]),
    ],
)
def test_show_names_an_unknown_pair_or_registrar_in_one_line(
    cli: RunCli, run_dir: Path, args: list[str], words: list[str]
) -> None:
    res = cli("show", str(run_dir), *args)
    assert res.returncode == 1
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("error:")
    for word in words:
        assert word in line, line
    assert not (run_dir / "show").exists()  # nothing drawn


def test_show_refuses_a_pair_that_no_longer_rebuilds_as_recorded(
    cli: RunCli, run_dir: Path, tmp_path: Path
) -> None:
    """Another seed in run.json generates another pair: the recorded transforms no longer match it, and
    `show` says so rather than drawing a different pair under the record's name."""
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    info = json.loads((copy / "run.json").read_text())
    info["spec"]["seed"] = 1
    (copy / "run.json").write_text(json.dumps(info))
    res = cli("show", str(copy), "--pair", PAIR, "--registrar", "icp")
    assert res.returncode == 1
    (line,) = res.stderr.strip().splitlines()
    assert "differs from the recorded one" in line and "T_gt" in line
    assert not (copy / "show").exists()


def test_show_refuses_a_folder_that_is_not_a_run(cli: RunCli, tmp_path: Path) -> None:
    (tmp_path / "notes").mkdir()
    res = cli("show", "notes", "--pair", PAIR)
    assert res.returncode == 1
    (line,) = res.stderr.strip().splitlines()
    assert "notes is not a run folder" in line


def write_ply(path: Path, points: np.ndarray) -> Path:
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\n"
    header += "property float z\nend_header\n"
    path.write_text(header + "\n".join(" ".join(f"{v:.6f}" for v in p) for p in points) + "\n")
    return path


def test_show_previews_a_file_before_and_after_preprocessing(cli: RunCli, tmp_path: Path) -> None:
    """A 0.1 m grid on a 1 m plate plus 6 isolated far points: `radius` keeps exactly the plate."""
    g = np.arange(11) * 0.1
    plate = np.array([(x, y, 0.0) for x in g for y in g])
    strays = np.array([(3.0, 3.0, 1.0), (-2, 3, 0.5), (3, -2, 2), (-2, -2, -1), (4, 0, 0), (0, 4, 3)])
    write_ply(tmp_path / "plate.ply", np.vstack([plate, strays]))

    res = cli("show", "plate.ply")
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["plate.ply.png"]
    assert Image.open(tmp_path / "plate.ply.png").size == figure_pixels(1) == (1700, 600)

    res = cli("show", "plate.ply", "--preprocess", "radius:nb_points=2:radius=0.15", "--out", "pre")
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["pre/plate.ply.png"]
    assert "121 of 127 points kept" in res.stderr
    image = png(tmp_path / "pre" / "plate.ply.png")
    assert image.shape[::-1] == figure_pixels(2) == (1700, 1100)
    before, after = panels(image, 0), panels(image, 1)
    # Both rows share their limits (set by the strays), so the plate is drawn alike and only the
    # strays' dots are gone: the after row is strictly lighter, yet not empty.
    assert 0 < after.sum() < before.sum()
    assert "1700×600 px for a file preview" in HELP and "1700×1100 px with --preprocess" in HELP
