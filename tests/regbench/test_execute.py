"""Job execution: a registrar's bad output is its ``failed`` record, a degenerate pair a ``skipped`` one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from regbench.geometry import axis_angle_rotation, make_transform, transform_points
from regbench.harness.run.execute import execute
from regbench.harness.run.plan import prepare, setup_registrars
from regbench.harness.run.store import RecordStore
from regbench.harness.spec.runspec import RunSpec
from regbench.registrar import Registrar
from regbench.types import Result


class Misbehaving(Registrar):
    """Returns what ``make`` builds from the init: a bare array, or a Result with a bad field."""

    name = "misbehaving"

    def __init__(self, make) -> None:
        self.make = make

    def register(self, source, target, *, init, rng):
        return self.make(np.asarray(init, dtype=np.float64))


def _pairs_csv(tmp_path: Path, sources: dict[str, np.ndarray]) -> Path:
    """A files-dataset pair list: each named source cloud against one good target."""
    rng = np.random.default_rng(0)
    target = rng.uniform(-1, 1, size=(400, 3)) * [1.0, 0.6, 0.3]
    T = make_transform(axis_angle_rotation([0, 0, 1], np.radians(5)), [0.02, 0.0, 0.01])
    np.save(tmp_path / "tgt.npy", transform_points(T, target))
    gt = " ".join(f"{v:.17g}" for v in T.ravel())
    rows = []
    for name, cloud in sources.items():
        np.save(tmp_path / f"{name}.npy", cloud)
        rows.append(f"{name}.npy,tgt.npy,{gt}\n")
    path = tmp_path / "pairs.csv"
    path.write_text("source,target,gt\n" + "".join(rows))
    return path


def _run(tmp_path: Path, pairs: Path, registrar: Registrar | None = None) -> list[dict]:
    spec = RunSpec(methods=["identity"], dataset="files", dataset_root=str(pairs), perturb=[""], taus=[0.05])
    prepared = prepare(spec)
    if registrar is not None:
        prepared.built["identity"] = registrar
    with RecordStore(tmp_path / "records.sqlite") as store:
        execute(prepared, store, setup_times=setup_registrars(prepared))
        return store.records_frame().to_dict("records")


BAD_OUTPUTS = {
    "a bare array": (lambda T: T, "ndarray, not a regbench Result"),
    "a 3x3 transform": (lambda T: Result(T=T[:3, :3]), "transform"),
    "text iterations": (lambda T: Result(T=T, iterations="seven"), "iterations"),
    "a list of diagnostics": (lambda T: Result(T=T, diagnostics=[1, 2]), "diagnostics"),
}


@pytest.mark.parametrize("case", list(BAD_OUTPUTS))
def test_a_registrar_output_that_is_not_a_valid_result_is_a_failed_record(tmp_path: Path, case: str) -> None:
    good = np.random.default_rng(1).uniform(-1, 1, size=(400, 3))
    make, message = BAD_OUTPUTS[case]
    (record,) = _run(tmp_path, _pairs_csv(tmp_path, {"good": good}), Misbehaving(make))
    assert record["status"] == "failed"
    assert record["error_type"] == "InvalidOutputError" and message in record["error_message"]


def test_numpy_fields_of_a_result_are_an_ok_record(tmp_path: Path) -> None:
    good = np.random.default_rng(1).uniform(-1, 1, size=(400, 3))
    make = lambda T: Result(T=T, converged=np.bool_(True), iterations=np.int64(7))  # noqa: E731
    (record,) = _run(tmp_path, _pairs_csv(tmp_path, {"good": good}), Misbehaving(make))
    assert record["status"] == "ok" and record["iterations"] == 7 and record["converged"] == 1


def test_degenerate_clouds_are_skipped_pairs_not_misses(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    sources = {
        "good": rng.uniform(-1, 1, size=(400, 3)),
        "one": np.array([[0.1, 0.2, 0.3]]),
        "same": np.tile([[0.5, -0.5, 0.25]], (50, 1)),
        "line": np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0]),
    }
    records = {r["pair_id"]: r for r in _run(tmp_path, _pairs_csv(tmp_path, sources))}
    assert len(records) == 4
    good = next(r for pid, r in records.items() if "good" in pid)
    assert good["status"] == "ok"
    expected = {"one": "1 points", "same": "all 50 points are equal", "line": "collinear"}
    for name, words in expected.items():
        (record,) = [r for pid, r in records.items() if name in pid]
        assert record["status"] == "skipped", record
        assert "source" in record["error_message"] and words in record["error_message"]
