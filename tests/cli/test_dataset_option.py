"""``--dataset-option KEY=VALUE`` (run, sweep, train): a ``[dataset]`` key of a run config on the command
line, read and checked the same way, with the same one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from .conftest import RunCli, run_dirs

TINY = ("--methods", "identity", "--pairs", "2", "--points", "200", "--quiet")


def _spec(root: Path) -> dict:
    return json.loads((run_dirs(root)[-1] / "run.json").read_text())["spec"]


def test_run_dataset_options_match_the_config_table(cli: RunCli, tmp_path: Path) -> None:
    res = cli(
        "run",
        *TINY,
        "--dataset-option",
        "families=furniture",
        "--dataset-option",
        "size=2.5",
        "--out",
        "flags",
    )
    assert res.returncode == 0, res.stderr
    (tmp_path / "c.toml").write_text('[dataset]\nfamilies = "furniture"\nsize = 2.5\n')
    res = cli("run", *TINY, "--config", "c.toml", "--out", "toml")
    assert res.returncode == 0, res.stderr
    flags, toml = _spec(tmp_path / "flags"), _spec(tmp_path / "toml")
    assert flags["dataset_options"] == {"families": "furniture", "size": 2.5} == toml["dataset_options"]
    assert flags == toml
    records = [
        (run_dirs(tmp_path / r)[-1] / "records.csv").read_text().splitlines()[1:] for r in ("flags", "toml")
    ]
    assert len(records[0]) == 2
    # the records carry the data the options chose, the same as the config's: same pairs, same errors
    key = [line.split(",")[:4] for line in records[0]]
    assert key == [line.split(",")[:4] for line in records[1]]


def test_flag_wins_over_the_config_and_common_keys_reach_their_fields(cli: RunCli, tmp_path: Path) -> None:
    (tmp_path / "c.toml").write_text('[dataset]\nfamilies = "rubble"\nsize = 2.5\n')
    res = cli(
        "run",
        "--methods",
        "identity",
        "--points",
        "200",
        "--quiet",
        "--config",
        "c.toml",
        "--dataset-option",
        "families=furniture",
        "--dataset-option",
        "pairs=3",
    )
    assert res.returncode == 0, res.stderr
    spec = _spec(tmp_path / "results")
    assert spec["dataset_options"] == {"families": "furniture", "size": 2.5}
    assert spec["pairs"] == 3  # a [dataset] key of its own field, as in the TOML table


@pytest.mark.parametrize(
    ("option", "toml"),
    [
        ("gapp=4", "gapp = 4"),  # a key the dataset does not take
        ("pairs=many", 'pairs = "many"'),  # a common key of the wrong type
        ("root=5", "root = 5"),  # a root that is no path
    ],
)
@pytest.mark.parametrize("command", ["run", "sweep"])
def test_bad_option_fails_like_the_toml_key_in_one_line(
    cli: RunCli, tmp_path: Path, command: str, option: str, toml: str
) -> None:
    flag = cli(command, *TINY, "--dataset-option", option)
    (tmp_path / "c.toml").write_text(f"[dataset]\n{toml}\n")
    conf = cli(command, *TINY, "--config", "c.toml")
    assert flag.returncode == conf.returncode == 1
    flag_lines, conf_lines = flag.stderr.strip().splitlines(), conf.stderr.strip().splitlines()
    assert len(flag_lines) == 1 and flag_lines[0].startswith("error:"), flag.stderr
    where = "--dataset-option"
    assert flag_lines[0].replace(where, "WHERE") == conf_lines[0].replace("config file c.toml", "WHERE")
    assert not (tmp_path / "results").exists() or not run_dirs(tmp_path / "results")


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_option_without_a_value_names_the_flag(cli: RunCli, command: str) -> None:
    res = cli(command, *TINY, "--dataset-option", "gap")
    assert res.returncode == 1
    assert res.stderr.strip() == "error: --dataset-option 'gap': expected KEY=VALUE, e.g. gap=4"


def test_sweep_dataset_options_reach_its_spec(cli: RunCli, tmp_path: Path) -> None:
    res = cli(
        "sweep",
        "--methods",
        "identity",
        "--vary",
        "rotation",
        "--pairs",
        "1",
        "--points",
        "100",
        "--max-jobs",
        "2",
        "--in-process",
        "--quiet",
        "--dataset-option",
        "families=furniture",
    )
    assert res.returncode == 0, res.stderr
    assert _spec(tmp_path / "results")["dataset_options"] == {"families": "furniture"}
    resumed = cli("sweep", "--resume", str(run_dirs(tmp_path / "results")[-1]), "--dataset-option", "size=2")
    assert resumed.returncode == 1 and "--dataset-option" in resumed.stderr


def test_train_takes_dataset_option(cli: RunCli) -> None:
    res = cli("train", "pointnetlk", "--out", "x.pt", "--dataset-option", "pointz=3", "--train-pairs", "2")
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1
    assert "pointz" in res.stderr
