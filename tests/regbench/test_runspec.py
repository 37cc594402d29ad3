"""Config-file paths: a registrar's ``weights`` resolves against the file, as a dataset ``root`` does."""

from __future__ import annotations

from pathlib import Path

from regbench.harness.runspec import config_fields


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
