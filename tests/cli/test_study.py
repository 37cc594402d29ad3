"""``regbench study``: the ToF study's quick profile end to end, and study-file errors."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from regbench.errors import ConfigError
from regbench.study import load_study

from .conftest import RunCli, run_dirs

STUDIES = Path(__file__).resolve().parents[2] / "studies"


@pytest.mark.slow
def test_tof_study_quick_profile_runs_end_to_end(cli: RunCli, tmp_path: Path) -> None:
    res = cli("study", str(STUDIES / "tof.toml"), "--quick", timeout=600)
    assert res.returncode == 0, res.stderr
    (study_dir,) = run_dirs(tmp_path / "results")
    info = json.loads((study_dir / "run.json").read_text())
    assert info["profile"] == "quick" and set(info["runs"]) == {"registration", "denoising"}
    for run in info["runs"].values():
        assert (study_dir / run / "records.sqlite").is_file()  # ordinary run folders inside the study
    tables = study_dir / "tables"
    for name in ("table4_hit_rate", "table4_rmse", "table4_gt_errors", "table5_time", "table2_mdelta_ro"):
        for ext in ("csv", "md", "tex"):
            assert (tables / f"{name}.{ext}").is_file(), (name, ext)
    hr = pd.read_csv(tables / "table4_hit_rate.csv", index_col=0)
    assert set(hr.index) == {"fgr", "frr", "frr-icp"}
    assert ((hr >= 0) & (hr <= 1)).all().all()
    # Table II: statistical outlier removal lowers the relative outliers at every frame rate; voxel
    # downsampling thins the dense, near object more than the far wall, and is penalised.
    mdro = pd.read_csv(tables / "table2_mdelta_ro.csv", index_col=0)
    assert list(mdro.columns) == ["delta_ro / 5", "delta_ro / 10", "delta_ro / 15", "delta_ro / 25"]
    assert (mdro.loc["sor:nb_neighbors=20:std_ratio=2"] > 0).all()
    assert (mdro.loc["voxel:size=0.03"] < 0).all()
    assert "Table II analogue" in res.stdout


def test_study_file_errors_are_clear(tmp_path: Path) -> None:
    bad = tmp_path / "s.toml"
    bad.write_text(
        '[[runs]]\nname = "a"\nmethods = ["icp"]\n[[tables]]\nname = "t"\nrun = "b"\nrows = ["registrar"]\n'
    )
    with pytest.raises(ConfigError, match="unknown run 'b'"):
        load_study(bad)
    bad.write_text('[[runs]]\nname = "a"\nmethodz = ["icp"]\n')
    with pytest.raises(ConfigError, match="unknown keys methodz"):
        load_study(bad)
    bad.write_text('name = "x"\n')
    with pytest.raises(ConfigError, match="no \\[\\[runs\\]\\]"):
        load_study(bad)


def test_quick_profile_merges_over_the_full_one() -> None:
    full, quick = load_study(STUDIES / "tof.toml"), load_study(STUDIES / "tof.toml", quick=True)
    assert full.runs["registration"].dataset_options["frames_per_setting"] == 5
    assert quick.runs["registration"].dataset_options["frames_per_setting"] == 1
    assert quick.runs["registration"].dataset_options["fps"] == "5"  # kept from the full profile
    assert quick.runs["registration"].methods == ["fgr", "frr", "frr-icp"]
