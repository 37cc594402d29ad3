"""RGB-D dispatch end to end: a ``needs_rgbd`` registrar gets both frames of an ``rgbd`` pair, the others get
clouds, and on a dataset without frames its records are ``skipped`` with the reason."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from regbench.harness.run.execute import execute
from regbench.harness.run.plan import prepare, setup_registrars
from regbench.harness.run.store import RecordStore
from regbench.harness.spec.registry import dataset_entries
from regbench.harness.spec.runspec import RunSpec
from regbench.registrar import Registrar, RegistrarInfo
from regbench.types import Result

from .test_rgbd import poses, write_redwood


class FrameProbe(Registrar):
    """Records what the harness hands it and returns the init (an RGB-D registrar in its simplest form)."""

    name = "frame-probe"
    info = RegistrarInfo(kind="baseline", needs_rgbd=True)

    def __init__(self) -> None:
        self.calls: list[dict] = []

    def register(self, source, target, *, init, rng):
        self.calls.append({"via": "register"})
        return Result(T=np.asarray(init, dtype=np.float64))

    def register_rgbd(self, source, target, source_frame, target_frame, *, init, rng):
        self.calls.append(
            {
                "via": "register_rgbd",
                "shapes": (source_frame.shape, target_frame.shape),
                "color": source_frame.color.shape,
                "K": np.array(source_frame.K),
                "cloud_is_frame": np.array_equal(source.points, source_frame.to_cloud().points)
                and np.array_equal(target.points, target_frame.to_cloud().points),
            }
        )
        return Result(T=np.asarray(init, dtype=np.float64))


def _rre_deg(record: dict) -> float:
    """Rotation error of a record's estimate against its GT, degrees."""
    R = np.asarray(record["T_est"])[:3, :3].T @ np.asarray(record["T_gt"])[:3, :3]
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def _run(tmp_path: Path, spec: RunSpec) -> tuple[list[dict], FrameProbe]:
    prepared = prepare(spec)
    probe = FrameProbe()
    prepared.built["probe"] = probe  # the variant's slot; the harness dispatches on the instance's info
    with RecordStore(tmp_path / "records.sqlite") as store:
        execute(prepared, store, setup_times=setup_registrars(prepared))
        return store.records_frame().to_dict("records"), probe


def test_rgbd_registrars_get_frames_at_the_chosen_resolution_and_others_get_clouds(tmp_path: Path) -> None:
    if "rgbd" not in dataset_entries():
        pytest.skip("the 'rgbd' entry point is not registered in this install: pip install -e . again")
    root = write_redwood(tmp_path / "scene", poses(3))
    spec = RunSpec(
        methods=["identity", "icp", "probe"],
        variants={"probe": {"use": "identity"}},
        dataset="rgbd",
        dataset_root=str(root),
        dataset_options={"gap": 1, "resolution": 16},
        perturb=[""],
        taus=[0.05],
    )
    records, probe = _run(tmp_path, spec)
    assert len(records) == 6 and {r["status"] for r in records} == {"ok"}, records
    assert [c["via"] for c in probe.calls] == ["register_rgbd", "register_rgbd"]
    for call in probe.calls:
        assert call["shapes"] == ((16, 16), (16, 16)) and call["color"] == (16, 16, 3)
        assert call["K"][0, 0] == 48.0 * 16 / 60  # K rescaled with the frame
        assert call["cloud_is_frame"]  # the clouds are the frames' back-projections
    # Clouds for everyone (≤ 16×16 valid pixels); ICP closes the 12° / 0.15 m step the identity keeps.
    by_label = {
        label: [r for r in records if r["registrar_label"] == label] for label in ("identity", "icp", "probe")
    }
    assert all(0 < r["n_source"] <= 256 for r in records)
    assert all(_rre_deg(i) > 10 for i in by_label["identity"])
    assert all(_rre_deg(c) < _rre_deg(i) for c, i in zip(by_label["icp"], by_label["identity"], strict=True))


def test_an_rgbd_registrar_on_a_dataset_without_frames_is_skipped_with_the_reason(tmp_path: Path) -> None:
    spec = RunSpec(
        methods=["identity", "probe"],
        variants={"probe": {"use": "identity"}},
        dataset="synthetic",
        pairs=2,
        points=200,
        perturb=[""],
    )
    records, probe = _run(tmp_path, spec)
    assert probe.calls == []
    probe_records = [r for r in records if r["registrar_label"] == "probe"]
    assert len(probe_records) == 2 and {r["status"] for r in probe_records} == {"skipped"}
    assert all("needs the pair's RGB-D frames" in r["error_message"] for r in probe_records)
    assert {r["status"] for r in records if r["registrar_label"] == "identity"} == {"ok"}
