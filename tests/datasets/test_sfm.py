"""Tests of the SfM model readers (regbench.datasets.io.sfm_models) and the ``sfm`` dataset (user epochs)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from regbench.datasets.io.sfm_models import (
    detect_format,
    read_cloud_model,
    read_colmap,
    read_model,
    read_opensfm,
)
from regbench.datasets.sfm import SfMDataset
from regbench.errors import DatasetError, PairLoadError
from regbench.geometry import axis_angle_rotation, invert, make_transform, transform_points

from ..conftest import SHARED_DATA, shared

COLMAP = "sfm-maupertuis-drone-colmap/colmap/reconstruction"
OPENSFM = "sfm-berlin-opensfm/opensfm/reconstruction.json"
#: A known motion of the whole site between two epochs (a few metres and ~11°, as SfM offsets go).
T_MOVE = make_transform(axis_angle_rotation(np.array([0.3, -0.2, 1.0]), 0.2), np.array([2.5, -1.0, 0.7]))


def world_to_camera(T_world_cam: np.ndarray) -> np.ndarray:
    return invert(T_world_cam)


# ------------------------------------------------------------------------------------------------------
# Fixtures written here: a tiny COLMAP model, a moved copy of a COLMAP model, PLY clouds
# ------------------------------------------------------------------------------------------------------


def write_colmap(folder: Path, points: np.ndarray, poses: list[np.ndarray], *, header: bool = True) -> Path:
    """A COLMAP text model: one PINHOLE camera, one image per world-to-camera pose (4,4), every point seen
    by every image (POINT2D_IDX = the point's index); coordinates printed exactly (repr)."""
    folder.mkdir(parents=True, exist_ok=True)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    cams = ["# Number of cameras: 1"] if header else []
    cams.append("1 PINHOLE 640 480 500 500 320 240")
    images = (
        [f"# Number of images: {len(poses)}, mean observations per image: {len(points)}"] if header else []
    )
    for k, T in enumerate(poses, 1):
        qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()
        images.append(
            f"{k} " + " ".join(repr(float(v)) for v in (qw, qx, qy, qz, *T[:3, 3])) + f" 1 img{k}.jpg"
        )
        cam = transform_points(T, points) @ K.T
        uv = cam[:, :2] / cam[:, 2:]
        images.append(" ".join(f"{float(u)!r} {float(v)!r} {i}" for i, (u, v) in enumerate(uv)))
    pts = [f"# Number of points: {len(points)}"] if header else []
    for i, p in enumerate(points):
        track = " ".join(f"{k} {i}" for k in range(1, len(poses) + 1))
        xyz = " ".join(repr(float(v)) for v in p)
        pts.append(f"{i} {xyz} {i % 256} 128 {255 - i % 256} 0.5 {track}")
    for name, lines in (("cameras.txt", cams), ("images.txt", images), ("points3D.txt", pts)):
        (folder / name).write_text("\n".join(lines) + "\n")
    return folder


def tiny_poses() -> list[np.ndarray]:
    """Three world-to-camera poses looking at the origin from ~5 m."""
    poses = []
    for k in range(3):
        R = axis_angle_rotation(np.array([0.1, 1.0, 0.0]), 0.3 * (k - 1))
        poses.append(make_transform(R, np.array([0.2 * k, -0.1, 5.0])))
    return poses


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    points = np.random.default_rng(3).uniform(-1, 1, (40, 3))
    return write_colmap(tmp_path / "tiny", points, tiny_poses())


def move_colmap(src: Path, dst: Path, T: np.ndarray) -> Path:
    """Copy a COLMAP text model with its world moved by T (points x' = T x, poses re-expressed)."""
    dst.mkdir(parents=True)
    shutil.copy(src / "cameras.txt", dst / "cameras.txt")
    out, lines, k = [], (src / "images.txt").read_text().splitlines(), 0
    while k < len(lines):
        line = lines[k]
        k += 1
        if line.startswith("#"):
            out.append(line)
            continue
        tok = line.split()
        q = np.array(tok[1:5], dtype=float)
        T_cw = make_transform(Rotation.from_quat([*q[1:], q[0]]).as_matrix(), np.array(tok[5:8], dtype=float))
        T_new = T_cw @ invert(T)  # x_cam = T_cw x = T_cw T⁻¹ x'
        qx, qy, qz, qw = Rotation.from_matrix(T_new[:3, :3]).as_quat()
        out.append(" ".join([tok[0], *(repr(float(v)) for v in (qw, qx, qy, qz, *T_new[:3, 3])), *tok[8:]]))
        out.append(lines[k])
        k += 1
    (dst / "images.txt").write_text("\n".join(out) + "\n")
    pts = []
    for line in (src / "points3D.txt").read_text().splitlines():
        if line.startswith("#"):
            pts.append(line)
            continue
        tok = line.split()
        x = transform_points(T, np.array([tok[1:4]], dtype=float))[0]
        pts.append(" ".join([tok[0], *(repr(float(v)) for v in x), *tok[4:]]))
    (dst / "points3D.txt").write_text("\n".join(pts) + "\n")
    return dst


def write_ply(path: Path, points: np.ndarray) -> Path:
    header = f"ply\nformat ascii 1.0\nelement vertex {len(points)}\nproperty double x\nproperty double y\n"
    body = "\n".join(" ".join(repr(float(v)) for v in p) for p in points)
    path.write_text(header + "property double z\nend_header\n" + body + "\n")
    return path


def matrix_text(T: np.ndarray) -> str:
    return "\n".join(" ".join(repr(float(v)) for v in row) for row in T) + "\n"


# ------------------------------------------------------------------------------------------------------
# Readers on the shared models
# ------------------------------------------------------------------------------------------------------


def test_colmap_shared_model_counts_and_intrinsics() -> None:
    model = read_colmap(shared(COLMAP))
    assert len(model.points) == 1039 and len(model.cameras) == 4 and model.format == "colmap"
    cam = model.cameras[0]
    assert cam["model"] == "SIMPLE_PINHOLE" and (cam["width"], cam["height"]) == (1919, 1079)
    assert np.allclose(cam["K"], [[1847.53, 0, 959.5], [0, 1847.53, 539.5], [0, 0, 1]])
    assert [c["name"] for c in model.cameras] == ["00.jpg", "01.jpg", "02.jpg", "03.jpg"]
    colors = model.points.colors
    assert colors is not None and colors.min() >= 0 and colors.max() <= 1
    assert np.allclose(colors[0] * 255, [57, 57, 49])  # first data line of points3D.txt


def test_colmap_world_to_camera_is_converted_to_camera_to_world() -> None:
    """C = −Rᵀt; observed points re-project onto their POINTS2D with positive depth."""
    folder = shared(COLMAP)
    model = read_colmap(folder)
    ids = {}
    for line in (folder / "points3D.txt").read_text().splitlines():
        if not line.startswith("#"):
            ids[int(line.split()[0])] = len(ids)
    data = [ln for ln in (folder / "images.txt").read_text().splitlines() if not ln.startswith("#")]
    by_name = {c["name"]: c for c in model.cameras}
    for head, obs in zip(data[::2], data[1::2], strict=True):
        tok = head.split()
        q, t = np.array(tok[1:5], dtype=float), np.array(tok[5:8], dtype=float)
        R = Rotation.from_quat([*q[1:], q[0]]).as_matrix()
        cam = by_name[tok[9]]
        assert np.allclose(cam["position"], -R.T @ t, atol=1e-9)
        assert np.allclose(cam["T_world_cam"][:3, :3], R.T, atol=1e-6)
        x_cam = transform_points(world_to_camera(cam["T_world_cam"]), model.points.points)
        assert np.mean(x_cam[:, 2] > 0) > 0.99
        o = np.array(obs.split(), dtype=float).reshape(-1, 3)
        o = o[o[:, 2] >= 0]
        p = x_cam[[ids[int(i)] for i in o[:, 2]]] @ cam["K"].T
        error = np.linalg.norm(p[:, :2] / p[:, 2:] - o[:, :2], axis=1)
        assert np.median(error) < 1.0, tok[9]  # pixels; the model's mean ERROR is below 1 px


def test_opensfm_shared_model_and_pose_convention() -> None:
    path = shared(OPENSFM)
    model = read_opensfm(path)
    assert len(model.points) == 1702 and len(model.cameras) == 3 and model.format == "opensfm"
    assert model.info["reference_lla"]["latitude"] == pytest.approx(52.518963, abs=1e-5)
    shots = json.loads(path.read_text())[0]["shots"]
    for cam in model.cameras:
        shot = shots[cam["name"]]
        R = Rotation.from_rotvec(shot["rotation"]).as_matrix()
        assert np.allclose(cam["position"], -R.T @ np.array(shot["translation"]), atol=1e-9)
        # The camera centre lies near the shot's GNSS position; the raw translation does not.
        gps = np.array(shot["gps_position"])
        assert np.linalg.norm(cam["position"] - gps) < 5.0
        assert np.linalg.norm(np.array(shot["translation"]) - gps) > 5.0
        x_cam = transform_points(world_to_camera(cam["T_world_cam"]), model.points.points)
        assert np.mean(x_cam[:, 2] > 0) > 0.95
        assert cam["K"][0, 0] == pytest.approx(0.9642521761171555 * 3264)


def test_read_model_detects_formats(tmp_path: Path, tiny: Path) -> None:
    assert detect_format(tiny) == "colmap"
    cloud = write_ply(tmp_path / "c.ply", np.eye(3))
    assert detect_format(cloud) == "ply"
    assert read_model(cloud).format == "ply" and read_model(tiny).format == "colmap"
    if (SHARED_DATA / OPENSFM).exists():
        assert detect_format((SHARED_DATA / OPENSFM).parent) == "opensfm"
        assert len(read_model((SHARED_DATA / OPENSFM).parent).points) == 1702
    with pytest.raises(DatasetError, match="cannot tell the model format"):
        detect_format(write_ply(tmp_path / "model.abc", np.eye(3)))


def test_tiny_colmap_round_trip(tiny: Path) -> None:
    model = read_colmap(tiny)
    points = np.random.default_rng(3).uniform(-1, 1, (40, 3))
    assert np.array_equal(model.points.points, points)
    for cam, T_cw in zip(model.cameras, tiny_poses(), strict=True):
        assert np.allclose(cam["T_world_cam"], invert(T_cw), atol=1e-12)


def test_unit_scale_scales_points_and_camera_centres(tiny: Path) -> None:
    m, mm = read_colmap(tiny), read_colmap(tiny, unit_scale=0.001)
    assert np.allclose(mm.points.points, m.points.points * 0.001)
    assert np.allclose(mm.cameras[1]["position"], m.cameras[1]["position"] * 0.001)
    assert np.allclose(mm.cameras[1]["T_world_cam"][:3, :3], m.cameras[1]["T_world_cam"][:3, :3])


# ------------------------------------------------------------------------------------------------------
# Corrupt and truncated models
# ------------------------------------------------------------------------------------------------------


def raises_naming(path: Path, match: str, read=read_model) -> DatasetError:
    with pytest.raises(DatasetError) as info:
        read(path.parent if path.name.endswith(".txt") else path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message, message
    assert match in message, message
    return info.value


@pytest.mark.parametrize("fraction", [0.2, 0.5, 0.8, 0.97])
@pytest.mark.parametrize("header", [True, False])
def test_truncated_images_txt(tmp_path: Path, fraction: float, header: bool) -> None:
    points = np.random.default_rng(3).uniform(-1, 1, (40, 3))
    folder = write_colmap(tmp_path / "m", points, tiny_poses(), header=header)
    images = folder / "images.txt"
    text = images.read_text()
    images.write_text(text[: int(len(text) * fraction)])
    with pytest.raises(DatasetError) as info:
        read_colmap(folder)
    message = str(info.value)
    assert "images.txt" in message and "\n" not in message, message
    assert any(w in message for w in ("truncated", "missing", "triples", "expected")), message


def test_images_txt_cut_after_an_image_line(tiny: Path) -> None:
    images = tiny / "images.txt"
    lines = images.read_text().splitlines()
    images.write_text("\n".join(lines[:-1]) + "\n")
    raises_naming(images, "has no POINTS2D line")


def test_points3d_line_with_a_missing_field(tiny: Path) -> None:
    path = tiny / "points3D.txt"
    lines = path.read_text().splitlines()
    tok = lines[10].split()
    lines[10] = " ".join(tok[:7] + tok[8:])  # drop ERROR
    path.write_text("\n".join(lines) + "\n")
    error = raises_naming(path, "a field is missing")
    assert "line 11" in str(error)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t[:4] + ["x"] + t[5:], "is not an integer"),  # R
        (lambda t: t[:1] + ["nan"] + t[2:], "not a finite number"),
        (lambda t: t[:4] + ["300"] + t[5:], "outside 0–255"),
        (lambda t: t[:8] + ["9"] + t[9:], "is not in images.txt"),
    ],
)
def test_points3d_corrupt_values(tiny: Path, edit, match: str) -> None:
    path = tiny / "points3D.txt"
    lines = path.read_text().splitlines()
    lines[5] = " ".join(edit(lines[5].split()))
    path.write_text("\n".join(lines) + "\n")
    assert "line 6" in str(raises_naming(path, match))


def test_truncated_points3d_is_caught_by_the_header_count(tiny: Path) -> None:
    path = tiny / "points3D.txt"
    path.write_text("\n".join(path.read_text().splitlines()[:30]) + "\n")
    raises_naming(path, "truncated: the header declares 40 points, the file holds 29")


def test_points3d_missing_points_that_images_refer_to(tmp_path: Path) -> None:
    points = np.random.default_rng(3).uniform(-1, 1, (40, 3))
    folder = write_colmap(tmp_path / "m", points, tiny_poses(), header=False)
    path = folder / "points3D.txt"
    path.write_text("\n".join(path.read_text().splitlines()[:30]) + "\n")
    raises_naming(path, "POINT3D_ID 30")


def test_cameras_txt_defects(tiny: Path) -> None:
    path = tiny / "cameras.txt"
    path.write_text("# Number of cameras: 1\n1 PINHOLE 640 480 500 500 320\n")
    raises_naming(path, "PINHOLE takes")
    path.write_text("1 WEIRD 640 480 500 500 320 240\n")
    raises_naming(path, "unknown camera model 'WEIRD'")


def test_images_txt_bad_quaternion_and_camera(tiny: Path) -> None:
    path = tiny / "images.txt"
    lines = path.read_text().splitlines()
    good = lines[1]
    lines[1] = "1 2 0 0 0 " + " ".join(good.split()[5:])
    path.write_text("\n".join(lines) + "\n")
    raises_naming(path, "norm 2")
    lines[1] = " ".join(good.split()[:8]) + " 7 img1.jpg"
    path.write_text("\n".join(lines) + "\n")
    raises_naming(path, "CAMERA_ID 7")


def test_missing_colmap_file_and_binary_model(tmp_path: Path, tiny: Path) -> None:
    (tiny / "cameras.txt").unlink()
    raises_naming(tiny / "cameras.txt", "no such file")
    binary = tmp_path / "bin"
    binary.mkdir()
    (binary / "points3D.bin").write_bytes(b"\0")
    with pytest.raises(DatasetError, match="model_converter"):
        read_colmap(binary)


def opensfm_doc() -> list[dict]:
    cams = {"c": {"projection_type": "perspective", "width": 640, "height": 480, "focal": 0.9}}
    shots = {
        f"{k}.jpg": {"rotation": [0.0, 0.1 * k, 0.0], "translation": [0.0, 0.0, 5.0], "camera": "c"}
        for k in range(3)
    }
    points = {str(i): {"coordinates": [0.1 * i, 0.0, 0.0], "color": [10.0, 20.0, 30.0]} for i in range(5)}
    return [{"cameras": cams, "shots": shots, "points": points}]


def test_opensfm_invalid_json(tmp_path: Path) -> None:
    path = tmp_path / "reconstruction.json"
    text = json.dumps(opensfm_doc(), indent=1)
    path.write_text(text[: len(text) // 2])
    error = raises_naming(path, "invalid JSON")
    assert "line " in str(error)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d[0]["shots"]["1.jpg"].pop("rotation"), "[0].shots[\"1.jpg\"]: has no 'rotation'"),
        (lambda d: d[0]["shots"]["2.jpg"].update(translation=[1, 2]), '[0].shots["2.jpg"].translation'),
        (lambda d: d[0]["shots"]["0.jpg"].update(camera="zz"), "is not in [0].cameras"),
        (lambda d: d[0]["points"]["3"].pop("color"), "[0].points[\"3\"]: needs 'coordinates' and 'color'"),
        (lambda d: d[0]["points"]["1"].update(color=[0, 0, 999]), "outside 0–255"),
        (lambda d: d[0].pop("shots"), "[0]: has no 'shots' object"),
        (lambda d: d.clear(), "non-empty JSON list"),
    ],
)
def test_opensfm_corrupt_fields(tmp_path: Path, edit, match: str) -> None:
    doc = opensfm_doc()
    edit(doc)
    path = tmp_path / "reconstruction.json"
    path.write_text(json.dumps(doc))
    raises_naming(path, match)


def test_opensfm_reconstruction_index(tmp_path: Path) -> None:
    path = tmp_path / "reconstruction.json"
    path.write_text(json.dumps(opensfm_doc() * 2))
    assert read_opensfm(path, reconstruction=1).info["n_reconstructions"] == 2
    with pytest.raises(DatasetError, match="no reconstruction 2"):
        read_opensfm(path, reconstruction=2)


def test_cloud_model_with_transform(tmp_path: Path) -> None:
    cloud = write_ply(tmp_path / "c.ply", np.eye(3))
    (tmp_path / "T.txt").write_text(matrix_text(T_MOVE))
    model = read_cloud_model(cloud, transform="T.txt")
    assert np.allclose(model.transform, T_MOVE) and model.files == (cloud, tmp_path / "T.txt")
    (tmp_path / "bad.txt").write_text("1 0 0\n")
    with pytest.raises(DatasetError, match=r"bad\.txt.*16"):
        read_cloud_model(cloud, transform="bad.txt")
    (tmp_path / "trunc.ply").write_text(cloud.read_text()[:-12])
    with pytest.raises(DatasetError, match=r"trunc\.ply"):
        read_cloud_model(tmp_path / "trunc.ply")


# ------------------------------------------------------------------------------------------------------
# The sfm dataset: a user's epochs
# ------------------------------------------------------------------------------------------------------


def test_two_epochs_from_the_shared_colmap_model(tmp_path: Path) -> None:
    """Epoch b = the shared model moved by T_MOVE (a rewritten COLMAP folder), epoch c = moved by another T
    as PLY + transform file; the user's epochs.toml gives T_common←epoch, and the GT-posed source lands on
    the target to 1e-9."""
    src = shared(COLMAP)
    move_colmap(src, tmp_path / "b" / "sparse", T_MOVE)
    T_c = make_transform(axis_angle_rotation(np.array([1.0, 0.0, 0.2]), -0.05), np.array([-3.0, 0.5, 1.5]))
    points = read_colmap(src).points.points
    write_ply(tmp_path / "c.ply", transform_points(T_c, points))
    (tmp_path / "c_to_common.txt").write_text(matrix_text(invert(T_c)))
    inline = ", ".join(repr(float(v)) for v in invert(T_MOVE).ravel())
    (tmp_path / "epochs.toml").write_text(
        f'site = "maupertuis"\ntau = 0.2\n\n[[epochs]]\nname = "a"\nmodel = "{src}"\n'
        f"transform = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n\n"
        f'[[epochs]]\nname = "b"\nmodel = "b/sparse"\ntransform = "{inline}"\n\n'
        f'[[epochs]]\nname = "c"\nmodel = "c.ply"\ntransform = "c_to_common.txt"\n'
    )
    ds = SfMDataset(tmp_path)
    assert ds.pair_ids() == ["b-to-a", "c-to-a", "a-to-b", "c-to-b", "a-to-c", "b-to-c"]
    assert ds.default_tau() == 0.2 and ds.default_success == "surfside" and ds.modality == "sfm"
    for pid in ds.pair_ids():
        pair = ds.load(pid)
        assert pair.T_gt is not None
        assert np.abs(transform_points(pair.T_gt, pair.source.points) - pair.target.points).max() < 1e-9, pid
    pair = ds.load("b-to-a")
    assert np.allclose(pair.T_gt, invert(T_MOVE), atol=1e-12)
    assert pair.meta["source_format"] == "colmap" and pair.meta["n_source_cameras"] == 4
    for s, t in zip(pair.extras["source_cameras"], pair.extras["target_cameras"], strict=True):
        assert s["name"] == t["name"]
        assert np.allclose(pair.T_gt @ s["T_world_cam"], t["T_world_cam"], atol=1e-9)
    assert ds.load("c-to-b").extras["source_cameras"] == []
    assert ds.input_hash() == SfMDataset(tmp_path / "epochs.toml").input_hash()
    (tmp_path / "c_to_common.txt").write_text(matrix_text(np.eye(4)))
    assert ds.input_hash() != SfMDataset(tmp_path).input_hash()


def test_epochs_without_transforms_have_no_gt(tmp_path: Path, tiny: Path) -> None:
    write_ply(tmp_path / "c.ply", np.random.default_rng(0).normal(size=(10, 3)))
    (tmp_path / "epochs.toml").write_text(
        f'unit = "mm"\nscale = 128.0\n[[epochs]]\nname = "d1"\nmodel = "{tiny}"\n'
        '[[epochs]]\nname = "d2"\nmodel = "c.ply"\nformat = "ply"\n'
        'transform = "1 0 0 5 0 1 0 0 0 0 1 0 0 0 0 1"\n'
        '[[epochs]]\nname = "d3"\nmodel = "osfm"\nunit = 2.0\n'
    )
    (tmp_path / "osfm").mkdir()
    (tmp_path / "osfm" / "reconstruction.json").write_text(json.dumps(opensfm_doc()))
    assert SfMDataset(tmp_path, pairs=1).pair_ids() == ["d2-to-d1"]
    ds = SfMDataset(tmp_path)
    assert len(ds.pair_ids()) == 6 and ds.default_tau() is None
    pair = ds.load("d2-to-d1")
    assert pair.T_gt is None and pair.scale == 128.0
    assert np.allclose(pair.target.points, read_colmap(tiny).points.points * 0.001)
    pair = ds.load("d3-to-d2")
    assert pair.meta["source_format"] == "opensfm" and len(pair.extras["source_cameras"]) == 3
    assert np.allclose(pair.source.points[:, 0], 0.2 * np.arange(5))  # unit = 2 m per model unit
    with pytest.raises(PairLoadError, match="no pair"):
        ds.load("d1-to-d1")


def test_corrupt_model_stops_the_dataset_before_any_job(tmp_path: Path, tiny: Path) -> None:
    points = tiny / "points3D.txt"
    points.write_text(points.read_text()[:-40])
    (tmp_path / "epochs.toml").write_text(
        f'[[epochs]]\nname = "a"\nmodel = "{tiny}"\n[[epochs]]\nname = "b"\nmodel = "{tiny}"\n'
    )
    with pytest.raises(DatasetError) as info:
        SfMDataset(tmp_path)
    assert str(points) in str(info.value) and "\n" not in str(info.value)


def two_epochs(top: str = "", extra: str = "", second: str = "b") -> str:
    """An epochs.toml text with epochs "a" (plus ``extra`` lines) and ``second`` on the TINY model."""
    return (
        f'{top}[[epochs]]\nname = "a"\nmodel = "TINY"\n{extra}[[epochs]]\nname = "{second}"\nmodel = "TINY"\n'
    )


@pytest.mark.parametrize(
    ("toml", "match"),
    [
        ('[[epochs]]\nname = "a"\nmodel = "m"\n', "at least two"),
        (two_epochs(second="a"), "more than once"),
        (two_epochs(extra='modle = "x"\n'), "unknown key 'modle'"),
        (two_epochs(extra='format = "las"\n'), "format 'las'"),
        (two_epochs(extra="reconstruction = -1\n"), "reconstruction must be"),
        (two_epochs(extra="transform = [1, 2]\n"), "transform"),
        (two_epochs(extra='transform = "missing.txt"\n'), "missing.txt"),
        (two_epochs(top='unit = "furlong"\n'), "unknown unit"),
        (two_epochs(top="tau = -1\n"), "tau must be"),
        (two_epochs(top="colour = 1\n"), "unknown key 'colour'"),
        (two_epochs().replace('model = "TINY"', 'model = "nope"', 1), "no such file"),
        ("epochs = [", "invalid TOML"),
    ],
)
def test_bad_epochs_toml(tmp_path: Path, tiny: Path, toml: str, match: str) -> None:
    (tmp_path / "epochs.toml").write_text(toml.replace("TINY", str(tiny)))
    with pytest.raises(DatasetError, match=match):
        SfMDataset(tmp_path)


def test_missing_root() -> None:
    with pytest.raises(DatasetError, match="needs root"):
        SfMDataset()
    with pytest.raises(DatasetError, match="not found"):
        SfMDataset("/nonexistent/site")


def test_user_epochs_through_the_runner(tmp_path: Path) -> None:
    """The two epochs run through the harness as a user's own data; a corrupt model then stops the run
    before any job, leaving no run folder."""
    from regbench.harness import api
    from regbench.harness.spec.registry import dataset_entries

    if "sfm" not in dataset_entries():
        pytest.skip("the 'sfm' entry point is not registered in this install (pyproject.toml)")
    src = shared(COLMAP)
    move_colmap(src, tmp_path / "site" / "b", T_MOVE)
    inline = " ".join(repr(float(v)) for v in invert(T_MOVE).ravel())
    (tmp_path / "site" / "epochs.toml").write_text(
        f'[[epochs]]\nname = "a"\nmodel = "{src}"\ntransform = "{" ".join(map(str, np.eye(4).ravel()))}"\n'
        f'[[epochs]]\nname = "b"\nmodel = "b"\ntransform = "{inline}"\n'
    )
    root = str(tmp_path / "site")
    result = api.run(methods=["identity"], dataset="sfm", dataset_root=root, out_root=tmp_path / "results")
    assert result.outcome.written == 2 and not result.outcome.skipped_pairs
    row = result.summary.iloc[0]
    assert row["rre_deg_mean"] == pytest.approx(np.degrees(0.2), abs=1e-6)  # identity: the whole T_MOVE
    points = tmp_path / "site" / "b" / "points3D.txt"
    points.write_text(points.read_text()[:-100])
    with pytest.raises(DatasetError, match=r"points3D\.txt"):
        api.run(methods=["identity"], dataset="sfm", dataset_root=root, out_root=tmp_path / "results2")
    assert not (tmp_path / "results2").exists()
