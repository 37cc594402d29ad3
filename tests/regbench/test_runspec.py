"""Config-file paths: a registrar's ``weights`` resolves against the file, as a dataset ``root`` does."""

from __future__ import annotations

from pathlib import Path

import pytest

from regbench.errors import ConfigError
from regbench.harness.spec.runspec import config_fields


def test_relative_weights_and_roots_in_a_config_file_name_files_beside_it(tmp_path: Path) -> None:
    data = {
        "methods": ["a", "b"],
        "params": ["a.weights=nets/a.pt", "b.weights=random", "max_iteration=5", "c.weights=/abs/c.pt"],
        "registrars": {"a": {"use": "pointnetlk", "weights": "nets/x.pt"}, "b": {"use": "fmr"}},
        "dataset": {"name": "synthetic", "root": "data"},
    }
    out = config_fields(data, base=tmp_path, where="test")
    assert out["params"] == [
        f"a.weights={tmp_path / 'nets/a.pt'}",
        "b.weights=random",  # keywords name no file
        "max_iteration=5",
        "c.weights=/abs/c.pt",  # absolute paths stay
    ]
    assert out["variants"]["a"]["weights"] == str(tmp_path / "nets/x.pt")
    assert out["variants"]["b"] == {"use": "fmr"}
    assert out["dataset_root"] == str(tmp_path / "data")


def test_environment_references_in_config_paths_expand_with_their_defaults(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``${NAME}`` and ``${NAME:-default}`` in roots and weights: set (absolute stays absolute, relative
    resolves against the file), unset or empty (the default, relative to the file), unset without a
    default (one line naming the variable and the key)."""
    data = {
        "params": ["a.weights=${REGBENCH_T_W:-nets}/a.pt"],
        "registrars": {"v": {"use": "fmr", "weights": "${REGBENCH_T_W:-nets}/v.pt"}},
        "dataset": {"name": "rgbd", "root": "${REGBENCH_T_DATA:-../shared/data}/seq"},
    }
    monkeypatch.delenv("REGBENCH_T_DATA", raising=False)
    monkeypatch.setenv("REGBENCH_T_W", "")  # empty counts as unset, as ${X:-d} does in the shell
    out = config_fields(data, base=tmp_path, where="test")
    assert out["dataset_root"] == str(tmp_path / "../shared/data/seq")
    assert out["params"] == [f"a.weights={tmp_path / 'nets/a.pt'}"]
    assert out["variants"]["v"]["weights"] == str(tmp_path / "nets/v.pt")

    monkeypatch.setenv("REGBENCH_T_DATA", "/data/elsewhere")
    monkeypatch.setenv("REGBENCH_T_W", "rel")
    out = config_fields(data, base=tmp_path, where="test")
    assert out["dataset_root"] == "/data/elsewhere/seq"
    assert out["variants"]["v"]["weights"] == str(tmp_path / "rel/v.pt")

    monkeypatch.delenv("REGBENCH_T_DATA")
    with pytest.raises(ConfigError) as exc:
        config_fields(
            {"dataset": {"name": "rgbd", "root": "${REGBENCH_T_DATA}/seq"}}, base=tmp_path, where="f"
        )
    assert "REGBENCH_T_DATA" in exc.value.message and "[dataset] root" in exc.value.message
    assert "\n" not in exc.value.message and ":-" in (exc.value.hint or "")


def test_the_studies_read_the_shared_data_through_regbench_shared_data(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every shared-data path of studies/ honours $REGBENCH_SHARED_DATA (the tests' convention); unset,
    it is ../shared/data beside the repository (the file's ../../shared/data)."""
    from regbench.harness.campaigns.study import load_study

    studies = Path(__file__).resolve().parents[2] / "studies"
    moved = tmp_path / "moved"
    for env in (str(moved), None):
        if env is None:
            monkeypatch.delenv("REGBENCH_SHARED_DATA", raising=False)
        else:
            monkeypatch.setenv("REGBENCH_SHARED_DATA", env)
        paths = []
        for path in sorted(studies.glob("*.toml")):
            for spec in load_study(path).runs.values():
                paths += [spec.dataset_root] if spec.dataset_root else []
                paths += [v["weights"] for v in (spec.variants or {}).values() if "weights" in v]
        shared = [p for p in paths if "shared" in p or str(moved) in p]
        assert shared  # the studies do read shared data (ogupcr.toml's real frames, learned.toml's weights)
        for p in shared:
            expected = moved if env else studies.parent.parent / "shared" / "data"
            assert Path(p).resolve().is_relative_to(expected.resolve()), p
