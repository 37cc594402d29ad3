"""``regbench run`` on the perturbations dataset: a tiny FMR-style CSV on a cube mesh, end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from regbench.harness.stats.summaries import load_run, wide_table

from .conftest import RunCli, run_dirs

ROWS = np.array(
    [[0.0, 0.0, 0.0, 0.1, 0.0, 0.0], [0.2, -0.1, 0.3, 0.05, 0.1, 0.0], [0.0, 0.0, 1.0, 0.0, 0.0, 0.2]]
)
CUBE = (
    "OFF\n8 6 0\n"
    + "".join(f"{x} {y} {z}\n" for x in (0, 2) for y in (0, 2) for z in (0, 2))
    + "".join(f"4 {q}\n" for q in ("0 1 3 2", "4 6 7 5", "0 4 5 1", "2 3 7 6", "0 2 6 4", "1 5 7 3"))
)


def test_listed(cli: RunCli) -> None:
    res = cli("list")
    assert res.returncode == 0, res.stderr
    line = next(line for line in res.stdout.splitlines() if "│ perturbations" in line)
    assert "synthetic" in line


def test_identity_rre_is_the_rows_angle(cli: RunCli, tmp_path: Path) -> None:
    """Dataset options go in the config's [dataset] table; `--dataset NAME:PATH` gives the CSV as root."""
    (tmp_path / "pert.csv").write_text("".join(",".join(map(repr, row.tolist())) + "\n" for row in ROWS))
    (tmp_path / "cube.off").write_text(CUBE)
    (tmp_path / "run.toml").write_text(
        f'[dataset]\nname = "perturbations"\nshapes = "{tmp_path / "cube.off"}"\nsampling = "surface"\n'
    )
    res = cli(
        "run", "--config", "run.toml", "--dataset", "perturbations:pert.csv", "--methods", "identity",
        "--points", "200", "--quiet",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    (run_dir,) = run_dirs(tmp_path / "results")
    info = json.loads((run_dir / "run.json").read_text())
    assert info["dataset"]["name"] == "perturbations" and info["dataset"]["n_pairs"] == 3
    assert info["dataset"]["options"]["sampling"] == "surface"
    data = load_run(run_dir)
    wide = wide_table(data.records, data.metrics).set_index("pair_id")
    assert list(wide.index) == ["cube/0000", "cube/0001", "cube/0002"]
    assert (wide["status"] == "ok").all()
    for row, pid in enumerate(wide.index):
        angle = math.degrees(float(np.linalg.norm(ROWS[row, :3])))
        assert abs(wide.loc[pid, "rre_deg"] - angle) < 1e-6
        assert abs(wide.loc[pid, "rte_m"] - float(np.linalg.norm(ROWS[row, 3:]))) < 1e-9
