"""Readers of SfM reconstructions: COLMAP text models, OpenSfM ``reconstruction.json``, a cloud + 4×4.

Both COLMAP (``images.txt``: ``QW QX QY QZ TX TY TZ``) and OpenSfM (a shot's axis-angle ``rotation`` and
``translation``) store **world-to-camera** poses, x_cam = R·x_world + t. The readers return
**camera-to-world** ``T_world_cam`` = [Rᵀ | −Rᵀt] (the camera centre C = −Rᵀt is its translation), with
camera axes x right, y down, z forward, as both tools use. Lengths are multiplied by ``unit_scale``
(metres per model unit) on load; pixel intrinsics are left as they are.

Every defect of a file — missing, unreadable, truncated, a field that is missing or not a number, a
dangling reference — raises :class:`~regbench.errors.DatasetError` whose message names the file and the
line (text) or JSON path and says what is wrong, e.g. ``".../images.txt: line 9: truncated: image 4
(03.jpg) has no POINTS2D line after it"``. A model that cannot be read is never cleaned up silently.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from regbench.datasets.io.clouds import CLOUD_SUFFIXES, read_cloud
from regbench.datasets.io.matrices import read_matrix, rigid_transform
from regbench.errors import DatasetError, PairLoadError
from regbench.geometry import invert, make_transform, so3_exp
from regbench.types import PointCloud

__all__ = ["FORMATS", "SfMModel", "detect_format", "read_cloud_model", "read_colmap", "read_model",
           "read_opensfm", "read_transform"]  # fmt: skip

FORMATS: tuple[str, ...] = ("colmap", "opensfm", "ply")
#: COLMAP camera models and their parameter counts; the first parameter of the SIMPLE_/RADIAL ones is f.
_COLMAP_PARAMS = {
    "SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8, "OPENCV_FISHEYE": 8,
    "FULL_OPENCV": 12, "FOV": 5, "SIMPLE_RADIAL_FISHEYE": 4, "RADIAL_FISHEYE": 5, "THIN_PRISM_FISHEYE": 12,
    "RAD_TAN_THIN_PRISM_FISHEYE": 16,
}  # fmt: skip
_COUNT = re.compile(r"#\s*Number of (cameras|images|points)\s*:\s*(\d+)", re.IGNORECASE)
#: A quaternion whose norm misses 1 by more than this is corrupt, not rounded.
_QUAT_TOL = 1e-2


@dataclass(frozen=True, eq=False)
class SfMModel:
    """One reconstruction.

    Attributes:
        points: (N,3) float64 points in metres (model frame), colours in [0,1] when the model has them.
        cameras: one dict per image / shot: ``name``, ``T_world_cam`` (4,4) camera-to-world in metres,
            ``position`` (3,) the camera centre, ``camera_id``, ``model``, ``width``, ``height``,
            ``params`` (the file's intrinsic parameters) and ``K`` (3,3) pixels, or None where unknown.
        source_path: the folder or file the model was read from.
        format: one of :data:`FORMATS`.
        files: every file read (for content hashes).
        transform: T_common←model (4,4, metres) read with a cloud, else None.
        info: extra facts (OpenSfM ``reference_lla``, the number of reconstructions, …).
    """

    points: PointCloud
    cameras: list[dict[str, Any]]
    source_path: Path
    format: str
    files: tuple[Path, ...]
    transform: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)


def _fail(path: Path, message: str, line: int | None = None) -> DatasetError:
    return DatasetError(f"{path}: {message}" if line is None else f"{path}: line {line}: {message}")


def _read_text(path: Path) -> str:
    if not path.is_file():
        raise _fail(path, "no such file")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise _fail(path, "is not a UTF-8 text file (a binary model? convert it to text)") from None
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or exc})") from exc


def _camera(name: str, R_cw: np.ndarray, t_cw: np.ndarray, scale: float, **intrinsics: Any) -> dict[str, Any]:
    """A camera dict from a world-to-camera rotation (3,3) and translation (3,) in model units."""
    T = invert(make_transform(R_cw, np.asarray(t_cw) * scale))  # camera-to-world, metres
    camera = {"name": name, "T_world_cam": T, "position": T[:3, 3].copy(), **intrinsics}
    for value in camera.values():
        if isinstance(value, np.ndarray):
            value.setflags(write=False)  # shared by every pair of the epoch
    return camera


def _pinhole(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------------------------
# COLMAP text model
# --------------------------------------------------------------------------------------------------------


class _Lines:
    """A COLMAP text file: its lines and the count its header declares (``# Number of images: 4``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.lines = _read_text(path).splitlines()
        found = (_COUNT.match(line.strip()) for line in self.lines[:10] if line.startswith("#"))
        self.declared = next((int(m.group(2)) for m in found if m), None)

    def data(self) -> list[tuple[int, list[str]]]:
        """(1-based line number, tokens) of every non-empty, non-comment line."""
        return [(k, s.split()) for k, line in enumerate(self.lines, 1) if (s := line.strip()) and s[0] != "#"]

    def check_count(self, found: int, what: str) -> None:
        if self.declared is not None and found != self.declared:
            state = "truncated: " if found < self.declared else ""
            raise _fail(
                self.path, f"{state}the header declares {self.declared} {what}, the file holds {found}"
            )

    def num(self, line: int, token: str, what: str, kind: type = float) -> Any:
        try:
            value = kind(token)
        except ValueError:
            raise _fail(
                self.path, f"{what} {token!r} is not {'an integer' if kind is int else 'a number'}", line
            ) from None
        if kind is float and not math.isfinite(value):
            raise _fail(self.path, f"{what} is {token}, not a finite number", line)
        return value


def _quat_to_rotation(q: np.ndarray, lines: _Lines, line: int) -> np.ndarray:
    """(3,3) rotation of a Hamilton quaternion (w, x, y, z); rounding-level norm errors are normalised."""
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > _QUAT_TOL:
        raise _fail(lines.path, f"quaternion QW QX QY QZ has norm {norm:.6g}, expected 1", line)
    w, x, y, z = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def _colmap_cameras(path: Path) -> dict[int, dict[str, Any]]:
    lines, cams = _Lines(path), {}
    for no, tok in lines.data():
        if len(tok) < 4:
            raise _fail(path, f"has {len(tok)} fields, expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]", no)
        cam_id, model = lines.num(no, tok[0], "CAMERA_ID", int), tok[1]
        if model not in _COLMAP_PARAMS:
            raise _fail(path, f"unknown camera model {model!r}; known: {', '.join(_COLMAP_PARAMS)}", no)
        width, height = (lines.num(no, t, k, int) for t, k in zip(tok[2:4], ("WIDTH", "HEIGHT"), strict=True))
        params = [lines.num(no, t, "a camera parameter") for t in tok[4:]]
        if len(params) != _COLMAP_PARAMS[model] or width <= 0 or height <= 0:
            raise _fail(
                path,
                f"{model} takes WIDTH, HEIGHT > 0 and {_COLMAP_PARAMS[model]} params; the line "
                f"has {width}×{height} and {len(params)} params (truncated or corrupt)",
                no,
            )
        if cam_id in cams:
            raise _fail(path, f"CAMERA_ID {cam_id} appears twice", no)
        p = params
        K = _pinhole(p[0], p[0], p[1], p[2]) if model.startswith(("SIMPLE_", "RADIAL")) else _pinhole(*p[:4])
        cams[cam_id] = {
            "camera_id": cam_id,
            "model": model,
            "width": width,
            "height": height,
            "params": params,
            "K": K,
        }
    lines.check_count(len(cams), "cameras")
    return cams


def _colmap_images(path: Path, cams: dict[int, dict[str, Any]], scale: float) -> tuple[dict, set[int]]:
    """Images by IMAGE_ID (camera dicts) and every POINT3D_ID their POINTS2D lines refer to."""
    lines, images, refs = _Lines(path), {}, set()
    raw, k = lines.lines, 0
    while k < len(raw):
        s, k = raw[k].strip(), k + 1
        if not s or s[0] == "#":
            continue
        tok = s.split()
        if len(tok) < 10:
            raise _fail(
                path, f"has {len(tok)} fields, expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME", k
            )
        image_id, cam_id = lines.num(k, tok[0], "IMAGE_ID", int), lines.num(k, tok[8], "CAMERA_ID", int)
        q = np.array([lines.num(k, t, "a quaternion value") for t in tok[1:5]])
        t = np.array([lines.num(k, v, "a translation value") for v in tok[5:8]])
        name = " ".join(tok[9:])
        if cam_id not in cams:
            raise _fail(path, f"image {image_id} refers to CAMERA_ID {cam_id}, which cameras.txt lacks", k)
        if image_id in images:
            raise _fail(path, f"IMAGE_ID {image_id} appears twice", k)
        if k >= len(raw):  # COLMAP writes two lines per image; the second may be empty but is there
            raise _fail(path, f"truncated: image {image_id} ({name}) has no POINTS2D line after it", k)
        p2d, k = raw[k].split(), k + 1
        try:
            values = np.array(p2d, dtype=np.float64).reshape(-1, 3)
        except ValueError:
            raise _fail(
                path,
                f"POINTS2D of image {image_id} must be (X Y POINT3D_ID) triples of numbers; it "
                f"has {len(p2d)} values (truncated or corrupt)",
                k,
            ) from None
        ids = values[:, 2]
        if not (np.all(np.isfinite(values)) and np.all(ids == np.round(ids))):
            raise _fail(path, f"POINTS2D of image {image_id} holds non-finite or non-integer ids", k)
        refs.update(int(i) for i in np.unique(ids[ids >= 0]))
        images[image_id] = _camera(
            name,
            _quat_to_rotation(q, lines, k - 1),
            t,
            scale,
            **cams[cam_id],
            image_id=image_id,
            n_points2d=len(values),
        )
    lines.check_count(len(images), "images")
    return images, refs


def _colmap_points(path: Path, n2d: dict[int, int], scale: float) -> tuple[PointCloud, set[int]]:
    """The points (with colours) and their POINT3D_IDs; ``n2d`` = POINTS2D count by IMAGE_ID."""
    lines = _Lines(path)
    rows = lines.data()
    xyz, rgb, seen = np.empty((len(rows), 3)), np.empty((len(rows), 3)), set()
    for n, (no, tok) in enumerate(rows):
        if len(tok) < 8 or len(tok) % 2:
            raise _fail(
                path,
                f"has {len(tok)} fields, expected POINT3D_ID X Y Z R G B ERROR and then "
                "(IMAGE_ID POINT2D_IDX) pairs: a field is missing or extra",
                no,
            )
        pid = lines.num(no, tok[0], "POINT3D_ID", int)
        xyz[n] = [lines.num(no, v, "a coordinate") for v in tok[1:4]]
        rgb[n] = [lines.num(no, v, "a colour (R G B are integers 0–255)", int) for v in tok[4:7]]
        lines.num(no, tok[7], "ERROR")
        track = [lines.num(no, v, "a track entry", int) for v in tok[8:]]
        if pid in seen:
            raise _fail(path, f"POINT3D_ID {pid} appears twice", no)
        if rgb[n].min() < 0 or rgb[n].max() > 255:
            raise _fail(path, f"colour {tok[4:7]} is outside 0–255", no)
        for image, index in zip(track[::2], track[1::2], strict=True):
            if not 0 <= index < n2d.get(image, -1):  # catches a POINTS2D line cut short, too
                have = f"has {n2d[image]} POINTS2D" if image in n2d else "is not in images.txt"
                raise _fail(
                    path,
                    f"point {pid}'s track names POINT2D_IDX {index} of image {image}, which "
                    f"{have} (images.txt truncated or inconsistent)",
                    no,
                )
        seen.add(pid)
    lines.check_count(len(rows), "points")
    if not rows:
        raise _fail(path, "holds no points")
    return PointCloud(xyz * scale, colors=rgb / 255.0), seen


def read_colmap(folder: Path | str, *, unit_scale: float = 1.0) -> SfMModel:
    """Read a COLMAP text model folder (``cameras.txt``, ``images.txt``, ``points3D.txt``).

    Returns:
        An :class:`SfMModel` with one camera per image (``name`` = the image NAME, plus ``image_id`` and
        ``n_points2d``) and the points with their colours.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise _fail(
            folder, "not a folder (expected a COLMAP text model: cameras.txt, images.txt, points3D.txt)"
        )
    if (folder / "points3D.bin").is_file() and not (folder / "points3D.txt").is_file():
        raise _fail(
            folder,
            "holds a binary COLMAP model; convert it with `colmap model_converter "
            "--input_path F --output_path F --output_type TXT`",
        )
    files = tuple(folder / n for n in ("cameras.txt", "images.txt", "points3D.txt"))
    cams = _colmap_cameras(files[0])
    images, refs = _colmap_images(files[1], cams, unit_scale)
    points, ids = _colmap_points(files[2], {i: c["n_points2d"] for i, c in images.items()}, unit_scale)
    missing = refs - ids
    if missing:
        raise _fail(
            files[2],
            f"truncated or incomplete: {len(missing)} points that images.txt refers to are "
            f"missing (e.g. POINT3D_ID {min(missing)})",
        )
    cameras = [images[i] for i in sorted(images)]
    return SfMModel(points, cameras, folder, "colmap", files, info={"n_cameras": len(cams)})


# --------------------------------------------------------------------------------------------------------
# OpenSfM reconstruction.json
# --------------------------------------------------------------------------------------------------------


def _vector(path: Path, where: str, value: Any, n: int = 3) -> np.ndarray:
    try:
        v = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        v = np.empty(0)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise _fail(path, f"{where}: expected {n} finite numbers, got {json.dumps(value)[:60]}")
    return v


def _table(path: Path, rec: dict[str, Any], where: str, key: str) -> dict[str, Any]:
    value = rec.get(key)
    if not isinstance(value, dict):
        raise _fail(
            path, f"{where}: has no {key!r} object" if value is None else f"{where}.{key}: not an object"
        )
    return value


def _opensfm_intrinsics(cam: dict[str, Any]) -> dict[str, Any]:
    """Intrinsics dict; K in pixels from OpenSfM's focal lengths normalised by max(width, height)."""
    w, h = cam.get("width"), cam.get("height")
    K = None
    f = cam.get("focal", cam.get("focal_x"))
    if isinstance(w, int | float) and isinstance(h, int | float) and isinstance(f, int | float):
        size = max(w, h)
        fy, cx, cy = (cam.get(k, d) for k, d in (("focal_y", f), ("c_x", 0.0), ("c_y", 0.0)))
        if all(isinstance(v, int | float) for v in (fy, cx, cy)):
            K = _pinhole(f * size, fy * size, w / 2 - 0.5 + cx * size, h / 2 - 0.5 + cy * size)
    params = {k: v for k, v in cam.items() if isinstance(v, int | float | str)}
    return {"model": str(cam.get("projection_type", "")), "width": w, "height": h, "params": params, "K": K}


def read_opensfm(path: Path | str, *, reconstruction: int = 0, unit_scale: float = 1.0) -> SfMModel:
    """Read reconstruction ``reconstruction`` (0-based) of an OpenSfM ``reconstruction.json``.

    Shots become cameras (``name`` = the shot id, ``camera_id`` = its camera key); points keep their
    ``color`` (0–255 → [0,1]). JSON paths in messages look like ``[0].shots["01.jpg"].rotation``.
    """
    path = Path(path)
    try:
        data = json.loads(_read_text(path))
    except json.JSONDecodeError as exc:
        raise _fail(path, f"invalid JSON: {exc.msg}", exc.lineno) from None
    if not isinstance(data, list) or not data:
        raise _fail(path, "expected a non-empty JSON list of reconstructions")
    if not 0 <= reconstruction < len(data):
        raise _fail(path, f"has {len(data)} reconstruction(s); there is no reconstruction {reconstruction}")
    rec, where = data[reconstruction], f"[{reconstruction}]"
    if not isinstance(rec, dict):
        raise _fail(path, f"{where}: a reconstruction must be an object")
    cams, shots, pts = (_table(path, rec, where, k) for k in ("cameras", "shots", "points"))
    cameras = []
    for name, shot in shots.items():
        at = f"{where}.shots[{json.dumps(name)}]"
        if not isinstance(shot, dict):
            raise _fail(path, f"{at}: not an object")
        for key in ("rotation", "translation", "camera"):
            if key not in shot:
                raise _fail(path, f"{at}: has no {key!r}")
        if not isinstance(shot["camera"], str) or not isinstance(cams.get(shot["camera"]), dict):
            raise _fail(path, f"{at}.camera: {json.dumps(shot['camera'])} is not in {where}.cameras")
        R = so3_exp(_vector(path, f"{at}.rotation", shot["rotation"]))  # axis-angle, world-to-camera
        t = _vector(path, f"{at}.translation", shot["translation"])
        cameras.append(
            _camera(
                str(name),
                R,
                t,
                unit_scale,
                camera_id=shot["camera"],
                **_opensfm_intrinsics(cams[shot["camera"]]),
            )
        )
    if not pts:
        raise _fail(path, f"{where}.points: holds no points")
    xyz, rgb = np.empty((len(pts), 3)), np.empty((len(pts), 3))
    for n, (pid, point) in enumerate(pts.items()):
        at = f"{where}.points[{json.dumps(pid)}]"
        if not isinstance(point, dict) or "coordinates" not in point or "color" not in point:
            raise _fail(path, f"{at}: needs 'coordinates' and 'color'")
        xyz[n] = _vector(path, f"{at}.coordinates", point["coordinates"])
        rgb[n] = _vector(path, f"{at}.color", point["color"])
        if rgb[n].min() < 0 or rgb[n].max() > 255:
            raise _fail(path, f"{at}.color: {point['color']} is outside 0–255")
    info = {"n_reconstructions": len(data), "reconstruction": reconstruction}
    if "reference_lla" in rec:
        info["reference_lla"] = rec["reference_lla"]
    return SfMModel(
        PointCloud(xyz * unit_scale, colors=rgb / 255.0), cameras, path, "opensfm", (path,), info=info
    )


# --------------------------------------------------------------------------------------------------------
# A cloud plus a 4×4 transform
# --------------------------------------------------------------------------------------------------------


def read_transform(
    value: Any, *, base: Path, where: str, unit_scale: float = 1.0
) -> tuple[np.ndarray, Path | None]:
    """A rigid 4×4 from a file path, a string of 16 numbers, a flat 16-list or a 4×4 nested list.

    Relative paths are resolved against ``base``; the translation (in model units) is multiplied by
    ``unit_scale``. Rounding-level rotation defects are re-orthonormalised; anything else raises.

    Returns:
        ``(T, file)``, ``file`` being the path the matrix was read from (None when inline).
    """
    file: Path | None = None
    if isinstance(value, str):
        try:
            value = [float(v) for v in value.replace(",", " ").split()]
        except ValueError:
            file = Path(value).expanduser()
            file = file if file.is_absolute() else base / file
    try:
        M = read_matrix(file) if file is not None else np.array(value, dtype=np.float64)
        if M.shape == (16,):
            M = M.reshape(4, 4)
        if M.shape != (4, 4):
            raise PairLoadError(f"has shape {M.shape}, expected 16 numbers or a 4×4 list")
        M = np.array(M, dtype=np.float64)
        M[:3, 3] *= unit_scale
        return rigid_transform(M, "transform"), file
    except (PairLoadError, TypeError, ValueError) as exc:
        message = exc.message if isinstance(exc, PairLoadError) else f"not a numeric matrix ({exc})"
        raise DatasetError(
            f"{where}: {message}" if file is None or str(file) in message else f"{where} ({file}): {message}"
        ) from None


def read_cloud_model(path: Path | str, *, transform: Any = None, unit_scale: float = 1.0) -> SfMModel:
    """Read a point cloud (PLY, or any format of :func:`~regbench.datasets.io.clouds.read_cloud`) with an
    optional transform T_common←cloud (see :func:`read_transform`); the model has no cameras."""
    path = Path(path)
    try:
        cloud = read_cloud(path, unit_scale=unit_scale)
    except PairLoadError as exc:
        raise DatasetError(exc.message) from None
    T, file = (None, None)
    if transform is not None:
        T, file = read_transform(
            transform, base=path.parent, where=f"{path}: transform", unit_scale=unit_scale
        )
    files = (path,) if file is None else (path, file)
    return SfMModel(cloud, [], path, "ply", files, transform=T)


def detect_format(path: Path | str) -> str:
    """``colmap`` for a folder with ``points3D.txt`` (or ``.bin``), ``opensfm`` for a ``.json`` file or a
    folder with ``reconstruction.json``, ``ply`` for a point-cloud file; DatasetError otherwise."""
    path = Path(path)
    if path.is_dir():
        if (path / "points3D.txt").is_file() or (path / "points3D.bin").is_file():
            return "colmap"
        if (path / "reconstruction.json").is_file():
            return "opensfm"
        raise _fail(path, "holds neither a COLMAP model (points3D.txt) nor reconstruction.json")
    if not path.exists():
        raise _fail(path, "no such file or folder")
    if path.suffix.lower() == ".json":
        return "opensfm"
    if path.suffix.lower() in CLOUD_SUFFIXES:
        return "ply"
    raise _fail(path, f"cannot tell the model format from {path.name!r}; set format = {' | '.join(FORMATS)}")


def read_model(
    path: Path | str,
    fmt: str | None = None,
    *,
    unit_scale: float = 1.0,
    reconstruction: int = 0,
    transform: Any = None,
) -> SfMModel:
    """Read a model of format ``fmt`` (detected by :func:`detect_format` when None)."""
    path = Path(path)
    fmt = fmt or detect_format(path)
    if fmt == "colmap":
        return read_colmap(path, unit_scale=unit_scale)
    if fmt == "opensfm":
        file = path / "reconstruction.json" if path.is_dir() else path
        return read_opensfm(file, reconstruction=reconstruction, unit_scale=unit_scale)
    if fmt == "ply":
        return read_cloud_model(path, transform=transform, unit_scale=unit_scale)
    raise DatasetError(f"{path}: unknown model format {fmt!r}; known: {', '.join(FORMATS)}")
