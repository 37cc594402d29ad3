"""Ray casting a procedural room (:mod:`regbench.datasets.gen.rooms`) into RGB-D views.

Camera frame (OpenCV, as :class:`regbench.rgbd.RGBDFrame`): x right, y down, z forward, metres; pixel
(row v, column u) has its centre at (u, v) and its ray K⁻¹ [u, v, 1]ᵀ (z component 1).

**Intrinsics** (:func:`scannet_intrinsics`): ScanNet's depth camera (f ≈ 577.6 px at 640×480, principal
point at the centre) resized to H×W without cropping, as UR&R resizes ScanNet to 128×128: fx = 577.6·W/640,
fy = 577.6·H/480, so 128×128 has fx ≈ 115.5, fy ≈ 154.0 (58° × 45° field of view, non-square pixels).

**Clean render** (:func:`render_clean`). Open3D's Embree ``RaycastingScene`` (CPU) finds the first
triangle along each pixel ray; the depth is then recomputed in float64 as the intersection of the ray with
that triangle's plane, so the ground truth holds to ~1e-12 m rather than float32's ~1e-7 relative. The
colour is the surface's solid texture at the hit point times Lambert shading from the room's point light,
0.35 + 0.65·|n·l| (view-independent, so one point has one clean colour in every view). Hits beyond
:data:`MAX_RANGE_M` keep their colour (the colour camera sees them) but get depth 0.

**Depth noise** (:func:`noisy_depth`): each valid pixel gets z + σ(z)·ε with the Kinect model
σ(z) = 0.0012 + 0.0019·(z − 0.4)² m (:func:`kinect_sigma`), ε ~ N(0, 1), then holes: a Poisson number
(mean 6 per 128×128 of area) of discs of radius 1–3.5 px (scaled with the width) are set to 0.

**Photometric inconsistency** (:class:`Photometric`, :func:`view_color`), per view:
I = clip(exp(α)·V·(I_clean + S) + β, 0, 1) with α ~ U(−0.4, 0.4), β ~ U(−0.1, 0.1) (the exp(α)·I + β model
GRPA fits), vignetting V = 1 − k·r², r² = ((u − cx)² + (v − cy)²)/(cx² + cy²) (1 in the corners),
k ~ U(0.15, 0.45), and view-dependent Blinn–Phong highlights S = s·s_surf·max(0, n·h)^shininess, h the unit
half vector between the directions to the light and to the camera, s ~ U(0.3, 0.8). With k = s = 0 the
colour is exactly clip(exp(α)·I_clean + β, 0, 1); with every parameter 0 it is I_clean.

**Sensor realism** (:class:`Realism`, off unless ``rgbd-rooms`` asks; each part 0 = off), applied per view:

* depth, in this order: *projector shadow* (:func:`projector_shadow`): a pixel whose point cannot be seen
  from a projector ``projector_baseline`` m along the camera's +x axis (a structured-light sensor's
  emitter) has no depth — the bands beside occluding edges real Kinect-class frames show; *flying pixels*
  (:func:`flying_pixels`): each pixel beside a depth step (a 4-neighbour > 10 % and > 5 cm away), with
  probability ``flying_pixels``, moves along its ray to z_near + U(0, 1)·(z_far − z_near), a mixed return
  between the two surfaces; then the noise of :func:`noisy_depth` with its ``floor``; then *range dropout*
  (:func:`range_dropout`): beyond ``range_dropout`` m a pixel loses its depth with probability rising
  linearly from 0 to 1 over the next :data:`DROPOUT_RAMP_M`; then an *invalid border* of
  round(``invalid_border``·W) px on every side (the crop of a depth image registered to a colour camera);
* colour: *desaturation* d removes part of the clean colour's chroma, I ← Y + (1 − d)·(I − Y) with Y the
  mean of R, G, B (before the photometric change); *exposure* e > 0 narrows the photometric draws to
  α ~ U(−e, e), β ~ U(−e/4, e/4) (the same deviates, scaled by e / 0.4); after the photometric change,
  *misregistration*: the colour image resampled (bilinearly, edges clamped) at (u + dx, v + dy), a shift
  of ``misregistration`` px in a direction drawn once per pair (the two views share the sensor's
  calibration); then *blur*: a Gaussian of σ = ``blur`` px and a *motion blur* along a line of length
  U(0, ``motion_blur``) px at a uniform angle, per view.

**Overlap** (:func:`overlap`): the fraction of the source's valid pixels whose 3-D point, mapped into the
target camera by T_gt, projects inside the target image (all four pixel centres around it in the image)
in front of the camera, and is not occluded there: its depth is at most the largest valid target depth
among those four pixels plus 1 cm + 1 %. Points landing where the target has no valid depth at all
(beyond range) do not count. The four-pixel bracket keeps slanted surfaces, whose depth changes quickly
from pixel to pixel, from being taken for occluders.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import open3d as o3d
from scipy import ndimage

from regbench.datasets.gen.rooms import Room

__all__ = [
    "DROPOUT_RAMP_M",
    "MAX_RANGE_M",
    "SCANNET_FOCAL",
    "CleanView",
    "Photometric",
    "Realism",
    "RoomCaster",
    "blur_image",
    "desaturate",
    "flying_pixels",
    "kinect_sigma",
    "look_at",
    "noisy_depth",
    "overlap",
    "projector_shadow",
    "range_dropout",
    "render_clean",
    "scannet_intrinsics",
    "shade",
    "shift_image",
    "view_color",
]

#: Focal length (px) of ScanNet's depth camera at 640×480.
SCANNET_FOCAL = 577.6
#: Depth beyond this (m) is not measured (a structured-light sensor's useful range).
MAX_RANGE_M = 4.5
_AMBIENT = 0.35
#: Range dropout rises from 0 to certain over this many metres beyond its start.
DROPOUT_RAMP_M = 1.5


def scannet_intrinsics(height: int, width: int) -> np.ndarray:
    """(3, 3) K of ScanNet's 640×480 depth camera resized to ``height × width`` (module docstring)."""
    sx, sy = width / 640.0, height / 480.0
    return np.array(
        [
            [SCANNET_FOCAL * sx, 0.0, (width - 1) / 2.0],
            [0.0, SCANNET_FOCAL * sy, (height - 1) / 2.0],
            [0.0, 0.0, 1.0],
        ]
    )


def kinect_sigma(z: np.ndarray | float) -> np.ndarray:
    """Depth-noise standard deviation (m) at depth ``z`` (m): 0.0012 + 0.0019·(z − 0.4)²."""
    return 0.0012 + 0.0019 * (np.asarray(z, dtype=np.float64) - 0.4) ** 2


def look_at(position: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """(4, 4) camera-to-world pose at ``position`` looking at ``target`` (world z up), rolled by ``roll``
    radians about the viewing axis. Camera x right, y down, z forward."""
    forward = np.asarray(target, dtype=np.float64) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:  # looking straight up or down: any horizontal right will do
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = np.cos(roll), np.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, down, forward])
    T[:3, 3] = position
    return T


class RoomCaster:
    """First-hit triangles of rays in a room (Embree via Open3D, two-sided triangles)."""

    def __init__(self, room: Room) -> None:
        self.room = room
        mesh = room.mesh
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor(mesh.vertices.astype(np.float32)),
            o3d.core.Tensor(mesh.triangles.astype(np.uint32)),
        )

    def first_triangle(self, origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(N,) index of the first triangle hit along each ray from ``origin`` (3,), −1 on a miss."""
        rays = np.concatenate([np.broadcast_to(origin, directions.shape), directions], axis=1)
        hit = self._scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
        missed = ~np.isfinite(hit["t_hit"].numpy())
        return np.where(missed, -1, hit["primitive_ids"].numpy().astype(np.int64))

    def hit_distance(self, origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(N,) distance (m) to the first hit along each unit ray from ``origin`` (3,), inf on a miss."""
        rays = np.concatenate([np.broadcast_to(origin, directions.shape), directions], axis=1)
        return (
            self._scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"]
            .numpy()
            .astype(np.float64)
        )


@dataclass(frozen=True, eq=False)
class CleanView:
    """A noise-free render; images are (H, W) or (H, W, 3).

    Attributes:
        depth: exact z-depth in metres (0 = miss or beyond :data:`MAX_RANGE_M`).
        color: shaded texture colour in [0, 1] (0 where the ray misses).
        surface: surface index into ``room.surfaces`` (−1 = miss); triangle: mesh triangle (−1 = miss).
        points: world hit points in metres (0 on a miss); normals: world unit normals facing the camera.
        T_world_cam: (4, 4) camera-to-world pose; K: (3, 3) intrinsics.
    """

    depth: np.ndarray
    color: np.ndarray
    surface: np.ndarray
    triangle: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    T_world_cam: np.ndarray
    K: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.depth.shape[0]), int(self.depth.shape[1]))


def _pixel_rays(K: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H·W, 3) camera rays K⁻¹ [u, v, 1]ᵀ of every pixel, row-major (z component 1)."""
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)


def render_clean(
    caster: RoomCaster, T_world_cam: np.ndarray, K: np.ndarray, shape: tuple[int, int], *, shaded: bool = True
) -> CleanView:
    """The noise-free view of ``caster.room`` from ``T_world_cam`` (module docstring).

    ``shaded=False`` leaves the colour black (0): pose sampling needs the geometry only, and the texture
    evaluation costs as much as the ray casting; :func:`shade` adds it later.
    """
    room = caster.room
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dirs = _pixel_rays(K, shape) @ R.T  # world directions whose camera z component is 1
    tri = caster.first_triangle(o, dirs)
    hit = tri >= 0
    n = room.triangle_normals[np.where(hit, tri, 0)]
    a = room.mesh.vertices[room.mesh.triangles[np.where(hit, tri, 0), 0]]
    denom = np.einsum("ij,ij->i", n, dirs)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(hit, np.einsum("ij,ij->i", n, a - o) / denom, 0.0)
    hit &= np.isfinite(z) & (z > 0)
    z = np.where(hit, z, 0.0)
    points = np.where(hit[:, None], o + z[:, None] * dirs, 0.0)
    normals = np.where((np.einsum("ij,ij->i", n, dirs) > 0)[:, None], -n, n)  # face the camera
    surface = np.where(hit, room.mesh.part[np.where(hit, tri, 0)], -1)
    depth = np.where(hit & (z <= MAX_RANGE_M), z, 0.0)
    h, w = shape
    view = CleanView(
        depth.reshape(h, w),
        np.zeros((h, w, 3)),
        surface.reshape(h, w),
        np.where(hit, tri, -1).reshape(h, w),
        points.reshape(h, w, 3),
        normals.reshape(h, w, 3),
        np.array(T_world_cam, dtype=np.float64),
        np.array(K, dtype=np.float64),
    )
    return shade(view, room) if shaded else view


def shade(view: CleanView, room: Room) -> CleanView:
    """``view`` with its clean colour: texture at the hit point × Lambert shading (module docstring)."""
    points, normals = view.points.reshape(-1, 3), view.normals.reshape(-1, 3)
    surface = view.surface.reshape(-1)
    to_light = room.light - points
    to_light /= np.maximum(np.linalg.norm(to_light, axis=1, keepdims=True), 1e-12)
    lambert = _AMBIENT + (1.0 - _AMBIENT) * np.abs(np.einsum("ij,ij->i", normals, to_light))
    color = np.zeros((len(surface), 3))
    for k in np.unique(surface[surface >= 0]):
        mask = surface == k
        color[mask] = room.surfaces[k].texture(points[mask]) * lambert[mask, None]
    return replace(view, color=np.clip(color, 0.0, 1.0).reshape(view.color.shape))


def noisy_depth(depth: np.ndarray, rng: np.random.Generator, floor: float = 0.0) -> np.ndarray:
    """Kinect-like noise plus hole blobs on a clean (H, W) depth image in metres (module docstring).

    ``floor`` (m, ≥ 0) adds a range-independent part in quadrature: σ = √(kinect_sigma(z)² + floor²);
    0 leaves σ exactly :func:`kinect_sigma`. Draws, in this order: the (H, W) normal deviates, the blob
    count, then centres and radii, so the result is a pure function of ``depth``, ``floor`` and ``rng``'s
    state.
    """
    h, w = depth.shape
    valid = depth > 0
    sigma = kinect_sigma(depth) if floor == 0 else np.sqrt(kinect_sigma(depth) ** 2 + floor**2)
    noisy = np.where(valid, depth + sigma * rng.standard_normal((h, w)), 0.0)
    n_blobs = int(rng.poisson(6.0 * h * w / 128.0**2))
    centres = rng.uniform([0.0, 0.0], [h, w], size=(n_blobs, 2))
    radii = rng.uniform(1.0, 3.5, n_blobs) * w / 128.0
    v, u = np.mgrid[0:h, 0:w]
    holes = np.zeros((h, w), dtype=bool)
    for (cv, cu), r in zip(centres, radii, strict=True):
        holes |= (v - cv) ** 2 + (u - cu) ** 2 <= r * r
    return np.where(valid & ~holes & (noisy > 0), noisy, 0.0)


@dataclass(frozen=True)
class Photometric:
    """One view's photometric change (module docstring): gain exp(alpha), bias beta, vignetting strength
    k and highlight strength s (all dimensionless; all 0 = the clean image)."""

    alpha: float = 0.0
    beta: float = 0.0
    vignetting: float = 0.0
    specular: float = 0.0

    @staticmethod
    def draw(rng: np.random.Generator) -> Photometric:
        """Random parameters; always draws four numbers in this order (α, β, k, s)."""
        alpha, beta, k, s = rng.uniform([-0.4, -0.1, 0.15, 0.3], [0.4, 0.1, 0.45, 0.8])
        return Photometric(float(alpha), float(beta), float(k), float(s))

    def as_dict(self) -> dict[str, float]:
        return {
            "alpha": self.alpha,
            "beta": self.beta,
            "vignetting": self.vignetting,
            "specular": self.specular,
        }


def view_color(view: CleanView, room: Room, p: Photometric) -> np.ndarray:
    """(H, W, 3) colour of ``view`` under the photometric change ``p``, in [0, 1]."""
    image = view.color
    if p.specular > 0:
        to_light = room.light - view.points
        to_light /= np.maximum(np.linalg.norm(to_light, axis=-1, keepdims=True), 1e-12)
        to_cam = view.T_world_cam[:3, 3] - view.points
        to_cam /= np.maximum(np.linalg.norm(to_cam, axis=-1, keepdims=True), 1e-12)
        half = to_light + to_cam
        half /= np.maximum(np.linalg.norm(half, axis=-1, keepdims=True), 1e-12)
        cos = np.clip(np.einsum("hwc,hwc->hw", view.normals, half), 0.0, 1.0)
        hit = view.surface >= 0
        strength = np.array([s.specular for s in room.surfaces])[np.where(hit, view.surface, 0)]
        shininess = np.array([s.shininess for s in room.surfaces])[np.where(hit, view.surface, 0)]
        image = image + np.where(hit, p.specular * strength * cos**shininess, 0.0)[..., None]
    if p.vignetting > 0:
        h, w = view.shape
        cx, cy = view.K[0, 2], view.K[1, 2]
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        r2 = ((u - cx) ** 2 + (v - cy) ** 2) / (cx**2 + cy**2)
        image = image * (1.0 - p.vignetting * r2)[..., None]
    return np.clip(np.exp(p.alpha) * image + p.beta, 0.0, 1.0)


def overlap(source: CleanView, target: CleanView, valid: np.ndarray | None = None) -> float:
    """Fraction of the source's valid pixels visible in the target (module docstring).

    ``valid`` (H, W) bool restricts the source pixels (default: clean depth > 0).
    """
    valid = source.depth > 0 if valid is None else valid
    if not np.any(valid):
        return 0.0
    T = np.linalg.inv(target.T_world_cam) @ source.T_world_cam
    rays = _pixel_rays(source.K, source.shape)[valid.reshape(-1)]
    cam = (rays * source.depth[valid].reshape(-1, 1)) @ T[:3, :3].T + T[:3, 3]
    z = cam[:, 2]
    h, w = target.shape
    K = target.K
    front = z > 1e-6
    u = np.where(front, K[0, 0] * cam[:, 0] / np.where(front, z, 1.0) + K[0, 2], -1.0)
    v = np.where(front, K[1, 1] * cam[:, 1] / np.where(front, z, 1.0) + K[1, 2], -1.0)
    inside = front & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    u0 = np.clip(np.floor(u).astype(np.int64), 0, w - 2) if w > 1 else np.zeros(len(u), dtype=np.int64)
    v0 = np.clip(np.floor(v).astype(np.int64), 0, h - 2) if h > 1 else np.zeros(len(v), dtype=np.int64)
    corners = np.stack(
        [target.depth[v0 + dv, u0 + du] for dv in (0, min(1, h - 1)) for du in (0, min(1, w - 1))], axis=1
    )
    deepest = corners.max(axis=1)
    visible = inside & (deepest > 0) & (z <= deepest * 1.01 + 0.01)
    return float(np.count_nonzero(visible) / len(z))


# ------------------------------------------------------------------------------------------------------
# Sensor realism (module docstring), each part off at 0
# ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Realism:
    """The sensor effects of one ``rgbd-rooms`` dataset (module docstring); every field 0 = that effect off.

    Attributes:
        projector_baseline: emitter offset along the camera's +x axis, metres (Kinect v1: 0.075).
        flying_pixels: probability that a pixel beside a depth step gets a mixed depth, in [0, 1].
        noise_floor: range-independent depth-noise std added in quadrature, metres.
        range_dropout: depth (m) beyond which returns start to drop out (0 = never).
        invalid_border: invalid band on every side as a fraction of the image width, in [0, 0.2].
        desaturation: the fraction of the clean colour's chroma removed, in [0, 1].
        exposure: the largest |α| of the photometric gain draw (β scaled alike); 0 = the generator's ±0.4.
        misregistration: colour-to-depth shift in pixels of the delivered image.
        blur: Gaussian blur std of the colour image in pixels.
        motion_blur: longest motion-blur streak in pixels (each view draws U(0, this)).
    """

    projector_baseline: float = 0.0
    flying_pixels: float = 0.0
    noise_floor: float = 0.0
    range_dropout: float = 0.0
    invalid_border: float = 0.0
    desaturation: float = 0.0
    exposure: float = 0.0
    misregistration: float = 0.0
    blur: float = 0.0
    motion_blur: float = 0.0

    @property
    def any(self) -> bool:
        """True when some effect is on."""
        return any(v != 0 for v in self.__dict__.values())


def projector_shadow(caster: RoomCaster, view: CleanView, baseline: float) -> np.ndarray:
    """(H, W) bool: pixels whose hit point the projector at camera (``baseline``, 0, 0) m cannot see.

    A ray from the projector to the point that hits another triangle more than 1 cm + 0.5 % short of the
    point is blocked (the tolerance keeps the point's own surface from shadowing itself).
    """
    valid = view.depth.reshape(-1) > 0
    points = view.points.reshape(-1, 3)[valid]
    origin = view.T_world_cam[:3, :3] @ np.array([baseline, 0.0, 0.0]) + view.T_world_cam[:3, 3]
    to_point = points - origin
    dist = np.linalg.norm(to_point, axis=1)
    dirs = to_point / np.maximum(dist, 1e-12)[:, None]
    t_hit = caster.hit_distance(origin, dirs)
    blocked = t_hit < dist - (0.01 + 0.005 * dist)
    out = np.zeros(valid.shape, dtype=bool)
    out[np.flatnonzero(valid)[blocked]] = True
    return out.reshape(view.shape)


def flying_pixels(depth: np.ndarray, probability: float, rng: np.random.Generator) -> np.ndarray:
    """``depth`` (H, W, m) with mixed returns at depth steps (module docstring).

    A step is a 4-neighbour pair, both valid, differing by more than 10 % of the nearer and 5 cm. Each
    pixel of a step takes the step with its deepest-differing neighbour; draws, in this order, (H, W)
    uniforms for the choice and (H, W) uniforms for the mix, so the result is a pure function of the
    inputs and ``rng``'s state.
    """
    h, w = depth.shape
    pick, mix = rng.random((h, w)), rng.random((h, w))
    other = np.zeros_like(depth)  # the neighbour across the largest step, 0 = none
    padded = np.pad(depth, 1)
    for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb = padded[1 + dv : 1 + dv + h, 1 + du : 1 + du + w]
        step = (depth > 0) & (nb > 0) & (np.abs(nb - depth) > np.maximum(0.1 * np.minimum(nb, depth), 0.05))
        better = step & (np.abs(nb - depth) > np.abs(other - depth) * (other > 0))
        other = np.where(better, nb, other)
    hit = (other > 0) & (pick < probability)
    near, far = np.minimum(depth, other), np.maximum(depth, other)
    return np.where(hit, near + mix * (far - near), depth)


def range_dropout(depth: np.ndarray, start: float, rng: np.random.Generator) -> np.ndarray:
    """``depth`` with far returns dropped: P(lost) = clip((z − start) / :data:`DROPOUT_RAMP_M`, 0, 1).

    Draws (H, W) uniforms."""
    lost = rng.random(depth.shape) < np.clip((depth - start) / DROPOUT_RAMP_M, 0.0, 1.0)
    return np.where(lost, 0.0, depth)


def invalid_border(depth: np.ndarray, fraction: float) -> np.ndarray:
    """``depth`` with a band of round(fraction·W) px set to 0 on every side."""
    b = round(fraction * depth.shape[1])
    if b == 0:
        return depth
    out = np.zeros_like(depth)
    out[b:-b, b:-b] = depth[b:-b, b:-b]
    return out


def desaturate(color: np.ndarray, loss: float) -> np.ndarray:
    """(H, W, 3) ``color`` with a fraction ``loss`` of its chroma removed: Y + (1 − loss)·(I − Y)."""
    grey = color.mean(axis=-1, keepdims=True)
    return grey + (1.0 - loss) * (color - grey)


def shift_image(color: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """(H, W, 3) ``color`` resampled bilinearly at (u + dx, v + dy), edges clamped (pixels)."""
    h, w = color.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    coords = [v + dy, u + dx]
    return np.stack(
        [ndimage.map_coordinates(color[..., c], coords, order=1, mode="nearest") for c in range(3)], -1
    )


def _line_kernel(length: float, angle: float) -> np.ndarray:
    """A normalised 2-D kernel: a segment of ``length`` px at ``angle`` rad, bilinearly splatted."""
    r = int(np.ceil(length / 2.0)) + 1
    kernel = np.zeros((2 * r + 1, 2 * r + 1))
    n = max(2, int(np.ceil(4 * length)) + 1)
    t = np.linspace(-length / 2.0, length / 2.0, n)
    x, y = r + t * np.cos(angle), r + t * np.sin(angle)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dy, dx, wgt in (
        (0, 0, (1 - fx) * (1 - fy)),
        (0, 1, fx * (1 - fy)),
        (1, 0, (1 - fx) * fy),
        (1, 1, fx * fy),
    ):
        np.add.at(kernel, (y0 + dy, x0 + dx), wgt)
    return kernel / kernel.sum()


def blur_image(color: np.ndarray, sigma: float, length: float, angle: float) -> np.ndarray:
    """(H, W, 3) ``color`` blurred by a Gaussian of std ``sigma`` px, then along a line of ``length`` px at
    ``angle`` rad (either 0 = skipped); borders replicate the edge pixels."""
    out = color
    if sigma > 0:
        out = ndimage.gaussian_filter(out, sigma=(sigma, sigma, 0.0), mode="nearest")
    if length > 0:
        k = _line_kernel(length, angle)
        out = np.stack([ndimage.convolve(out[..., c], k, mode="nearest") for c in range(3)], -1)
    return np.clip(out, 0.0, 1.0)
