"""Bad input gets a clear warning naming the file or field, and loses nothing already recorded."""

from __future__ import annotations

import numpy as np

from regbench.geometry import axis_angle_rotation, make_transform, transform_points
from regbench.harness.stats.summaries import load_run

from .conftest import RunCli, run_dirs


def write_ascii_ply(path, points) -> None:
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty float x\nproperty float y\n"
    header += "property float z\nend_header\n"
    path.write_text(header + "".join(f"{x} {y} {z}\n" for x, y, z in points))


def flat(T) -> str:
    return " ".join(f"{v:.17g}" for v in np.asarray(T).ravel())


def make_pair_list(tmp_path) -> dict[str, str]:
    """Two good pairs and five bad ones; returns pair row → the name the warning must mention."""
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-1, 1, size=(1500, 3)) * [1.0, 0.6, 0.3]
    T = make_transform(axis_angle_rotation([0, 0, 1], np.radians(5)), [0.02, 0.0, 0.01])
    np.save(tmp_path / "src.npy", cloud)
    np.save(tmp_path / "tgt.npy", transform_points(T, cloud))
    write_ascii_ply(tmp_path / "good.ply", cloud)
    ply = (tmp_path / "good.ply").read_text()
    (tmp_path / "corrupt.ply").write_text(ply[: len(ply) // 2])
    nan_cloud = cloud.copy()
    nan_cloud[10] = np.nan
    np.savetxt(tmp_path / "nans.xyz", nan_cloud)
    write_ascii_ply(tmp_path / "empty.ply", np.zeros((0, 3)))
    scaled = T.copy()
    scaled[:3, :3] *= 1.1
    rows = [
        ("src.npy", "tgt.npy", flat(T)),
        ("good.ply", "tgt.npy", flat(T)),
        ("missing.ply", "tgt.npy", flat(T)),
        ("corrupt.ply", "tgt.npy", flat(T)),
        ("nans.xyz", "tgt.npy", flat(T)),
        ("empty.ply", "tgt.npy", flat(T)),
        ("src.npy", "tgt.npy", flat(scaled)),
    ]
    (tmp_path / "pairs.csv").write_text("source,target,gt\n" + "".join(f"{s},{t},{g}\n" for s, t, g in rows))
    return {
        "missing": "missing.ply",
        "corrupt": "corrupt.ply",
        "nans": "nans.xyz",
        "empty": "empty.ply",
        "gt": "gt",
    }


def test_bad_pairs_are_skipped_with_one_warning_each(cli: RunCli, tmp_path) -> None:
    expected = make_pair_list(tmp_path)
    res = cli("run", "--methods", "identity,icp", "--dataset", "files:pairs.csv", "--tau", "0.01")
    assert res.returncode == 0, res.stderr
    warnings = [line for line in res.stderr.splitlines() if line.startswith("warning: pair")]
    assert len(warnings) == 5, res.stderr
    for name in expected.values():
        assert sum(name in w for w in warnings) >= 1, (name, warnings)
    assert any("reflection" in w or "orthonormal" in w or "rigid" in w for w in warnings if "row 7" in w)
    (run_dir,) = run_dirs(tmp_path / "results")
    records = load_run(run_dir).records
    assert len(records) == 14
    status = records.groupby("status").size().to_dict()
    assert status == {"ok": 4, "skipped": 10}
    ok = records[records["status"] == "ok"]
    assert set(ok["pair_id"]) == {"001-src-tgt", "002-good-tgt"}
    icp = ok[ok["registrar_label"] == "icp"]
    assert (icp["error_message"].isna()).all()
    skipped = records[records["status"] == "skipped"]
    assert skipped["error_message"].str.len().min() > 10  # the reason is kept with the record
    assert "2 pair(s) skipped" not in res.stderr and "5 pair(s) skipped" in res.stderr


def test_strict_turns_skips_into_exit_1(cli: RunCli, tmp_path) -> None:
    make_pair_list(tmp_path)
    res = cli("run", "--methods", "identity", "--dataset", "files:pairs.csv", "--strict")
    assert res.returncode == 1
    assert "--strict" in res.stderr.splitlines()[-1]


def test_dataset_that_cannot_be_opened_fails_before_any_job(cli: RunCli, tmp_path) -> None:
    res = cli("run", "--methods", "icp", "--dataset", "files:nope.csv")
    assert res.returncode == 1
    assert "nope.csv" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "results").exists()


def tof_folder(root, *, with_cad: bool = True) -> None:
    """A hand-made ToF folder: a plate 1 m ahead as CAD, two 16-bit depth frames (one of the wrong size)."""
    import open3d as o3d

    (root / "frames").mkdir(parents=True)
    (root / "intrinsics.txt").write_text("100 100 31.5 23.5 64 48 0.001\n")
    if with_cad:
        xs, ys = np.meshgrid(np.linspace(-0.3, 0.3, 40), np.linspace(-0.2, 0.2, 30))
        write_ascii_ply(root / "cad.ply", np.c_[xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    pose = " ".join(map(str, make_transform(t=[0, 0, -1.0]).ravel()))  # T_cad←camera: the plate is 1 m ahead
    (root / "poses.txt").write_text(f"000 {pose}\n001 {pose}\n")
    for name, rows in (("000.png", 48), ("001.png", 40)):  # 001 does not match the 64×48 intrinsics
        depth = o3d.geometry.Image(np.full((rows, 64), 1000, np.uint16))
        o3d.io.write_image(str(root / "frames" / name), depth)


def test_tof_folder_missing_cad_stops_before_any_job(cli: RunCli, tmp_path) -> None:
    tof_folder(tmp_path / "scan", with_cad=False)
    res = cli("run", "--methods", "identity", "--dataset", "tof:scan")
    assert res.returncode == 1
    assert len(res.stderr.strip().splitlines()) == 1 and "cad" in res.stderr
    assert not (tmp_path / "results").exists()


def test_tof_depth_image_of_the_wrong_size_is_a_skipped_record(cli: RunCli, tmp_path) -> None:
    tof_folder(tmp_path / "scan")
    res = cli("run", "--methods", "identity", "--dataset", "tof:scan")
    assert res.returncode == 0, res.stderr
    warnings = [line for line in res.stderr.splitlines() if line.startswith("warning: pair")]
    assert len(warnings) == 1 and "001.png" in warnings[0]
    records = load_run(run_dirs(tmp_path / "results")[0]).records
    assert sorted(records["status"]) == ["ok", "skipped"]
