"""A Time-of-Flight camera simulation: a satellite model hung in front of the camera in a dark room.

Camera frame (OpenCV): x right, y down, z forward along the optical axis, metres. Pixel (u, v) has its
centre at column u, row v; its ray is ((u − cx)/fx, (v − cy)/fy, 1). Depth images hold z-depth (the
distance along the optical axis), 0 = no measurement.

**Scene** (:func:`make_scene`). The satellite (:mod:`regbench.datasets.gen.satellite`) hangs on a thin
wire with its model origin on the optical axis at ``distance`` (default 1 m), in the fixed orientation
:data:`HANG_ROTATION`: model z up, the dish face toward the camera, turned 35° about the vertical and
tipped 20° toward the camera, so three bus faces, both panels and the dish are in view. Behind it: a
floor 0.8–1.0 m below the camera, a wall at 2.5–3.0 m and 3–5 boxes and cylinders standing on the floor
(all seeded).

**Noise** (:func:`render_frame`). ToF measures the range r along each ray. Each valid pixel's range gets
independent Gaussian noise of standard deviation σ_f(r) = a_f + b_f·r², evaluated at the true range: the
b_f·r² term follows the return amplitude's 1/r² falloff, a_f is the range-independent floor, and both grow
with the frame rate because a faster mode integrates for less time. The four levels of the ToF seed
(:data:`FRAME_RATES`):

====  =========  =============  ==========  ==========  ==========  =========
fps   a_f (mm)   b_f (mm/m²)    σ @ 0.5 m   σ @ 1 m     σ @ 2.5 m   p_flying
====  =========  =============  ==========  ==========  ==========  =========
5     1.5        3.5            2.4 mm      5.0 mm      23.4 mm     0.30
10    2.0        5.0            3.3 mm      7.0 mm      33.3 mm     0.35
15    2.5        7.5            4.4 mm      10.0 mm     49.4 mm     0.40
25    3.5        11.5           6.4 mm      15.0 mm     75.4 mm     0.50
====  =========  =============  ==========  ==========  ==========  =========

**Flying pixels.** A pixel is at a depth edge when one of its 8 neighbours sees another surface (another
part or object) whose noise-free range differs by more than :data:`FLYING_JUMP_M`. Each edge pixel
flies with the level's probability p_flying: its range becomes r + w·(r_n − r), w ~ U(0, 1), between its
own surface and the neighbour across the largest jump (the two returns mix in one pixel), before noise.

**Labels** per pixel and point: :data:`LABEL_OBJECT` (1) for the satellite, :data:`LABEL_CLUTTER` (0) for
wall, floor, wire and clutter objects, :data:`LABEL_FLYING` (−1) for flying pixels (which belong to no
surface; anything other than 1 is an outlier for relative-outlier metrics). Pixels without a return
(ray misses, range beyond :data:`MAX_RANGE_M`) are dropped from the cloud.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from regbench.datasets.gen.primitives import Box, Cylinder, Primitive
from regbench.datasets.gen.satellite import PART_NAMES, Mesh, RayCaster, Satellite, triangulate
from regbench.geometry import axis_angle_rotation, make_transform, transform_points
from regbench.types import PointCloud

__all__ = [
    "FLYING_JUMP_M",
    "FRAME_RATES",
    "HANG_ROTATION",
    "LABEL_CLUTTER",
    "LABEL_FLYING",
    "LABEL_OBJECT",
    "MAX_RANGE_M",
    "Intrinsics",
    "NoiseLevel",
    "ToFFrame",
    "ToFScene",
    "backproject",
    "make_scene",
    "render_frame",
]

LABEL_OBJECT, LABEL_CLUTTER, LABEL_FLYING = 1, 0, -1
#: Noise-free range difference (m) across which neighbouring pixels of two surfaces mix into flying pixels.
FLYING_JUMP_M = 0.03
#: Returns farther than this (m) are dropped, as the camera's unambiguous range.
MAX_RANGE_M = 4.0
#: Part ids of the room in the scene mesh; the satellite's parts keep ids 0…10 (PART_NAMES).
PART_WALL, PART_FLOOR, PART_WIRE, PART_CLUTTER = 100, 101, 102, 103


@dataclass(frozen=True)
class NoiseLevel:
    """One frame-rate mode: σ(r) = a + b·r² (m, r in m) and the flying probability of an edge pixel."""

    fps: int
    a: float
    b: float
    p_flying: float

    def sigma(self, r: np.ndarray | float) -> np.ndarray:
        """Range-noise standard deviation (m) at true range ``r`` (m); same shape as ``r``."""
        return self.a + self.b * np.asarray(r, dtype=np.float64) ** 2


#: The seed's four frame-rate modes (5, 10, 15, 25 fps); see the module docstring's table.
FRAME_RATES: dict[int, NoiseLevel] = {
    5: NoiseLevel(5, 0.0015, 0.0035, 0.30),
    10: NoiseLevel(10, 0.0020, 0.0050, 0.35),
    15: NoiseLevel(15, 0.0025, 0.0075, 0.40),
    25: NoiseLevel(25, 0.0035, 0.0115, 0.50),
}


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics: focal lengths and principal point in pixels, image size in pixels."""

    fx: float = 280.0
    fy: float = 280.0
    cx: float = 159.5
    cy: float = 119.5
    width: int = 320
    height: int = 240

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or (name in ("fx", "fy") and value <= 0):
                raise ValueError(f"intrinsics: {name} must be finite{' and > 0' if name[0] == 'f' else ''}")
            object.__setattr__(self, name, value)
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"intrinsics: {name} must be a positive integer, got {value}")
            object.__setattr__(self, name, int(value))

    @property
    def K(self) -> np.ndarray:  # noqa: N802 (the conventional name of the camera matrix)
        """The (3,3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) of an image."""
        return self.height, self.width

    def rays(self) -> np.ndarray:
        """Rays (H,W,3) through the pixel centres with z = 1 (row v, column u)."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)


def backproject(depth: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points of the measured pixels of a z-depth image.

    Args:
        depth: (H,W) z-depth in metres; 0 or non-finite = no measurement.
        intrinsics: the camera; (H,W) must equal its ``shape``.

    Returns:
        ``(points, index)``: (M,3) float64 points in metres and (M,) flat pixel indices (row-major).
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.shape != intrinsics.shape:
        h, w = depth.shape[:2] if depth.ndim >= 2 else (depth.size, 1)
        raise ValueError(f"depth image is {w}×{h} px, intrinsics say {intrinsics.width}×{intrinsics.height}")
    flat = depth.ravel()
    index = np.flatnonzero(np.isfinite(flat) & (flat > 0))
    return intrinsics.rays().reshape(-1, 3)[index] * flat[index, None], index


# --------------------------------------------------------------------------------------------------------
# The scene
# --------------------------------------------------------------------------------------------------------


def _rot(axis: tuple[float, float, float], deg: float) -> np.ndarray:
    return axis_angle_rotation(np.array(axis, dtype=np.float64), np.radians(deg))


#: camera ← model rotation of the hanging satellite: model x → camera x, model y → camera z (the −y dish
#: face looks at the camera), model z → camera −y (up); then 35° about the vertical, 20° tipped forward.
HANG_ROTATION: np.ndarray = (
    _rot((1, 0, 0), 20.0) @ _rot((0, 1, 0), 35.0) @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
)


@dataclass(frozen=True, eq=False)
class ToFScene:
    """A satellite posed in a room, in camera coordinates.

    Attributes:
        satellite: the CAD model (model frame).
        T_cam_model: 4×4 camera ← model pose of the satellite.
        room: the wall, floor, wire and clutter as (part id, primitive) in camera coordinates.
        wall_distance: z of the wall in metres.
    """

    satellite: Satellite
    T_cam_model: np.ndarray
    room: tuple[tuple[int, Primitive], ...]
    wall_distance: float
    _cache: dict[str, RayCaster] = field(default_factory=dict, repr=False)

    @property
    def distance(self) -> float:
        """Distance (m) of the model origin from the camera centre."""
        return float(np.linalg.norm(self.T_cam_model[:3, 3]))

    @cached_property
    def mesh(self) -> Mesh:
        """Everything in camera coordinates; satellite triangles keep their part ids (0…10)."""
        room = [triangulate(prim, part) for part, prim in self.room]
        return Mesh.concat([self.satellite.mesh().transformed(self.T_cam_model), *room])

    def __getstate__(self) -> dict:
        # Open3D's scene does not pickle (a process pool may ship the dataset): rebuild it on demand.
        state = dict(self.__dict__)
        state.pop("mesh", None)
        return {**state, "_cache": {}}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)

    @property
    def caster(self) -> RayCaster:
        """The ray caster of :attr:`mesh`, built on first use."""
        if "caster" not in self._cache:
            self._cache["caster"] = RayCaster(self.mesh)
        return self._cache["caster"]


def make_scene(satellite: Satellite, rng: np.random.Generator, *, distance: float = 1.0) -> ToFScene:
    """The satellite hung at ``distance`` (m) on the optical axis in a seeded room (module docstring)."""
    if not np.isfinite(distance) or not 0.3 <= distance <= 2.0:
        raise ValueError(f"distance must lie in [0.3, 2.0] m, got {distance}")
    T = make_transform(HANG_ROTATION, np.array([0.0, 0.0, distance]))
    wall = float(rng.uniform(2.5, 3.0))
    floor_y = float(rng.uniform(0.8, 1.0))
    room: list[tuple[int, Primitive]] = [
        (PART_WALL, Box((8.0, 8.0, 0.02), pose=make_transform(None, np.array([0.0, 0.0, wall + 0.02])))),
        (
            PART_FLOOR,
            Box((8.0, 0.02, wall / 2), pose=make_transform(None, np.array([0.0, floor_y + 0.02, wall / 2]))),
        ),
    ]
    # The wire rises from the bus top straight up (camera −y) past the top of the image.
    top = transform_points(T, satellite.top()[None])[0]
    length = top[1] + 4.0
    up = _rot((1, 0, 0), 90.0)  # local z → camera −y
    room.append((PART_WIRE, Cylinder(0.0025, length, pose=make_transform(up, top - [0, length / 2, 0]))))
    for k in range(int(rng.integers(3, 6))):
        room.append((PART_CLUTTER + k, _clutter_object(rng, wall, floor_y)))
    return ToFScene(satellite, T, tuple(room), wall)


def _clutter_object(rng: np.random.Generator, wall: float, floor_y: float) -> Primitive:
    """A box (random yaw) or an upright cylinder standing on the floor between 1.7 m and the wall."""
    x, z = rng.uniform(-1.3, 1.3), rng.uniform(1.7, wall - 0.25)
    height = rng.uniform(0.25, 1.1)
    centre = np.array([x, floor_y - height / 2, z])
    if rng.random() < 0.6:
        half = (rng.uniform(0.08, 0.25), height / 2, rng.uniform(0.08, 0.2))
        return Box(half, pose=make_transform(_rot((0, 1, 0), rng.uniform(0.0, 90.0)), centre))
    return Cylinder(rng.uniform(0.05, 0.18), height, pose=make_transform(_rot((1, 0, 0), 90.0), centre))


# --------------------------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ToFFrame:
    """One simulated ToF frame; every image is (H,W).

    Attributes:
        depth: measured z-depth in metres (0 = no return).
        labels: int64 pixel labels (1 object, 0 clutter, −1 flying; 0 where there is no return).
        part: int64 part id of the noise-free hit (satellite 0…10, room ≥ 100, −1 = miss).
        clean_range: noise-free range along the ray in metres (``inf`` = no return).
        flying: bool, the flying pixels.
        edges: bool, pixels at a depth edge (the candidates for flying).
        sigma: the noise σ (m) each pixel was drawn with (0 where there is no return).
        intrinsics, level: the camera and the frame-rate mode.
    """

    depth: np.ndarray
    labels: np.ndarray
    part: np.ndarray
    clean_range: np.ndarray
    flying: np.ndarray
    edges: np.ndarray
    sigma: np.ndarray
    intrinsics: Intrinsics
    level: NoiseLevel

    @property
    def valid(self) -> np.ndarray:
        """(H,W) bool: pixels with a measurement."""
        return self.depth > 0

    def cloud(self) -> tuple[PointCloud, np.ndarray]:
        """The measured points in the camera frame with their labels, and their flat pixel indices (M,)."""
        points, index = backproject(self.depth, self.intrinsics)
        return PointCloud(points, labels=self.labels.ravel()[index]), index


def _neighbour_shifts() -> list[tuple[int, int]]:
    return [(dv, du) for dv in (-1, 0, 1) for du in (-1, 0, 1) if (dv, du) != (0, 0)]


def _shifted(image: np.ndarray, dv: int, du: int) -> np.ndarray:
    """``image`` moved so that out[v, u] = image[v + dv, u + du], edges replicated."""
    padded = np.pad(image, 1, mode="edge")
    h, w = image.shape
    return padded[1 + dv : 1 + dv + h, 1 + du : 1 + du + w]


def depth_edges(clean_range: np.ndarray, part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge pixels and the range across each one's largest jump.

    Returns:
        ``(edges, other)``: (H,W) bool, and (H,W) float64 range (m) of the neighbour of another surface
        with the largest range difference beyond :data:`FLYING_JUMP_M` (the pixel's own range elsewhere).
    """
    valid = np.isfinite(clean_range)
    r = np.where(valid, clean_range, 0.0)
    best, other = np.zeros(r.shape), r.copy()
    for dv, du in _neighbour_shifts():
        rn, pn, vn = _shifted(r, dv, du), _shifted(part, dv, du), _shifted(valid, dv, du)
        jump = np.abs(rn - r)
        take = valid & vn & (pn != part) & (jump > FLYING_JUMP_M) & (jump > best)
        best[take], other[take] = jump[take], rn[take]
    return best > 0, other


def render_frame(
    scene: ToFScene, level: NoiseLevel, rng: np.random.Generator, intrinsics: Intrinsics | None = None
) -> ToFFrame:
    """Ray-cast the scene and apply flying pixels and range noise (module docstring).

    Draws, in this order: the flying coin per pixel, the mixing weight per pixel, the noise per pixel,
    so a frame is a pure function of the scene, level, intrinsics and ``rng``'s state.
    """
    intrinsics = intrinsics or Intrinsics()
    rays = intrinsics.rays()
    norms = np.linalg.norm(rays, axis=-1)
    t, part = scene.caster.cast(np.zeros(3), (rays / norms[..., None]).reshape(-1, 3))
    shape = intrinsics.shape
    clean = np.where(t <= MAX_RANGE_M, t, np.inf).reshape(shape)
    part = np.where(np.isfinite(clean.ravel()), part, -1).reshape(shape)
    edges, other = depth_edges(clean, part)
    flying = edges & (rng.random(shape) < level.p_flying)
    w = rng.random(shape)
    true_range = clean.copy()
    true_range[flying] += w[flying] * (other[flying] - clean[flying])  # flying ⊂ finite ranges
    valid = np.isfinite(true_range)
    sigma = np.where(valid, level.sigma(np.where(valid, true_range, 0.0)), 0.0)
    measured = np.where(valid, true_range + sigma * rng.standard_normal(shape), 0.0)
    valid &= (measured > 0) & (measured <= MAX_RANGE_M)
    depth = np.where(valid, measured / norms, 0.0)  # range → z-depth: the ray's z component is 1/‖ray‖
    is_object = (part >= 0) & (part < len(PART_NAMES))
    labels = np.where(flying, LABEL_FLYING, np.where(is_object, LABEL_OBJECT, LABEL_CLUTTER))
    labels = np.where(valid, labels, LABEL_CLUTTER).astype(np.int64)
    return ToFFrame(
        depth, labels, part, clean, flying & valid, edges, np.where(valid, sigma, 0.0), intrinsics, level
    )


@dataclass(frozen=True, eq=False)
class ToFView:
    """One camera-frame cloud with its CAD target, before a starting-pose preset is applied.

    Attributes:
        cloud: the measured points (N,3) in the camera frame, metres (labels when known).
        target: the CAD model's cloud in the model frame, metres.
        T_model_cam: (4,4) ground truth model ← camera, or None when the frame has no pose.
        pose: the starting-pose preset the pair asks for (``"camera"``, ``"pose1"``…).
        meta: what the record keeps about the frame; extras: arrays the pair carries (``K``…).
        source: the file the frame came from (None for a simulated one), for messages.
    """

    cloud: PointCloud
    target: PointCloud
    T_model_cam: np.ndarray | None
    pose: str
    meta: dict
    extras: dict
    source: Path | None = None
