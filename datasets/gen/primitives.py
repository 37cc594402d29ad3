"""Procedural shapes without rotational symmetry, for synthetic registration pairs.

A :class:`Shape` is a union of posed surface primitives (box, capped cylinder, sphere, cone, torus,
height field). Sampling picks primitives in proportion to their surface area and samples each surface
uniformly, so a cloud has the same density everywhere. Primitives are not merged by CSG: where two touch
or overlap, both surfaces are sampled (assemblies are built so that such hidden patches stay small).

Three families, all built by :func:`make_shape`:

* ``primitives``: a box with a cylinder off one corner, a cone on one side and up to two extras
  (sphere, torus, small block), all of distinct sizes.
* ``furniture``: a table (unevenly placed legs, a drawer box on one side), a chair with a tilted back,
  or a shelf unit with uneven shelves, a back panel and one divider.
* ``rubble``: a height field with bumps and ridges on a sloping, curved trend, with box blocks on it.

Lengths are metres; normals are outward unit vectors (upward for a height field).
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from regbench.geometry import as_rigid_transform, axis_angle_rotation, make_transform

FAMILIES: tuple[str, ...] = ("primitives", "furniture", "rubble")

#: (points (n,3), normals (n,3)), both float64.
Samples = tuple[np.ndarray, np.ndarray]
#: Height in metres of a rubble surface at (x, y) arrays of one shape.
HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]

_TWO_PI = 2.0 * np.pi
_Z = np.array([0.0, 0.0, 1.0])


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite length > 0, got {value}")
    return value


def _ring(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """cos φ and sin φ of n angles drawn uniformly on [0, 2π); each (n,)."""
    phi = rng.uniform(0.0, _TWO_PI, n)
    return np.cos(phi), np.sin(phi)


def _disc(n: int, radius: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """x and y of n points uniform on a disc of ``radius`` (m) about the origin; each (n,)."""
    rho = radius * np.sqrt(rng.random(n))  # sqrt: area grows with ρ², so this is uniform in area
    c, s = _ring(n, rng)
    return rho * c, rho * s


def _disc_bounds(centre: np.ndarray, axis: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounds (lo, hi), each (3,), of a circle of ``radius`` with unit normal ``axis``."""
    half = radius * np.sqrt(np.clip(1.0 - axis**2, 0.0, None))
    return centre - half, centre + half


def _merge_bounds(*bounds: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    return np.min([b[0] for b in bounds], axis=0), np.max([b[1] for b in bounds], axis=0)


@dataclass(frozen=True, eq=False, kw_only=True)
class Primitive(ABC):
    """A surface in its own local frame, placed by ``pose`` (4×4 rigid, shape ← local, metres)."""

    pose: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        pose = np.array(as_rigid_transform(self.pose, f"{type(self).__name__}.pose"))
        pose.setflags(write=False)
        object.__setattr__(self, "pose", pose)
        self._validate()

    @abstractmethod
    def _validate(self) -> None:
        """Raise ValueError for a bad dimension."""

    @abstractmethod
    def area(self) -> float:
        """Surface area in m²."""

    @abstractmethod
    def _sample_local(self, n: int, rng: np.random.Generator) -> Samples:
        """n points uniform on the surface and their outward unit normals, in the local frame."""

    @abstractmethod
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact axis-aligned bounds (lo, hi), each (3,), in shape coordinates (m)."""

    @abstractmethod
    def _scaled_dims(self, factor: float) -> dict[str, object]:
        """Constructor arguments of the dimensions multiplied by ``factor``."""

    def sample(self, n: int, rng: np.random.Generator) -> Samples:
        """n points (n,3) uniform on the surface, in shape coordinates (m), and outward unit normals (n,3)."""
        pts, nrm = self._sample_local(n, rng)
        R, t = self.pose[:3, :3], self.pose[:3, 3]
        return pts @ R.T + t, nrm @ R.T

    def scaled(self, factor: float) -> Primitive:
        """The same primitive scaled by ``factor`` about the shape origin (dimensions and position)."""
        pose = np.array(self.pose)
        pose[:3, 3] *= factor
        return dataclasses.replace(self, pose=pose, **self._scaled_dims(factor))  # type: ignore[arg-type]

    @property
    def _rotation(self) -> np.ndarray:
        return self.pose[:3, :3]

    @property
    def _origin(self) -> np.ndarray:
        return self.pose[:3, 3]


@dataclass(frozen=True, eq=False)
class Box(Primitive):
    """A box centred on its local origin with half side lengths ``half_extents`` (m) along x, y, z.

    ``bottom=False`` leaves out the −z face (a block resting on, or sunk into, the ground).
    """

    half_extents: tuple[float, float, float]
    bottom: bool = True

    def _validate(self) -> None:
        if len(self.half_extents) != 3:
            raise ValueError(f"Box.half_extents must have 3 values, got {self.half_extents}")
        h = tuple(_positive("Box.half_extents", v) for v in self.half_extents)
        object.__setattr__(self, "half_extents", h)

    def _face_areas(self) -> np.ndarray:
        """Areas (6,) of the faces −x, +x, −y, +y, −z, +z in m²."""
        a, b, c = self.half_extents
        areas = np.repeat([4 * b * c, 4 * a * c, 4 * a * b], 2)
        if not self.bottom:
            areas[4] = 0.0
        return areas

    def area(self) -> float:
        return float(self._face_areas().sum())

    def _sample_local(self, n: int, rng: np.random.Generator) -> Samples:
        h = np.array(self.half_extents)
        areas = self._face_areas()
        face = np.searchsorted(np.cumsum(areas), rng.random(n) * areas.sum(), side="right")
        face = np.minimum(face, 5)
        axis, sign = face // 2, np.where(face % 2 == 1, 1.0, -1.0)
        pts = rng.uniform(-1.0, 1.0, (n, 3)) * h
        rows = np.arange(n)
        pts[rows, axis] = sign * h[axis]
        nrm = np.zeros((n, 3))
        nrm[rows, axis] = sign
        return pts, nrm

    def corners(self) -> np.ndarray:
        """The 8 corners (8,3) in shape coordinates (m)."""
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        return (signs * np.array(self.half_extents)) @ self._rotation.T + self._origin

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.corners()
        return c.min(axis=0), c.max(axis=0)

    def _scaled_dims(self, factor: float) -> dict[str, object]:
        return {"half_extents": tuple(factor * v for v in self.half_extents)}


@dataclass(frozen=True, eq=False)
class Sphere(Primitive):
    """A sphere of ``radius`` (m) about the local origin."""

    radius: float

    def _validate(self) -> None:
        object.__setattr__(self, "radius", _positive("Sphere.radius", self.radius))

    def area(self) -> float:
        return 4.0 * np.pi * self.radius**2

    def _sample_local(self, n: int, rng: np.random.Generator) -> Samples:
        # An isotropic Gaussian direction is uniform on the sphere; a zero draw has probability 0.
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return self.radius * d, d

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self._origin - self.radius, self._origin + self.radius

    def _scaled_dims(self, factor: float) -> dict[str, object]:
        return {"radius": factor * self.radius}


@dataclass(frozen=True, eq=False)
class Cylinder(Primitive):
    """A cylinder of ``radius`` and ``height`` (m) along local z, centred (z ∈ [−h/2, h/2]); optional caps."""

    radius: float
    height: float
    caps: bool = True

    def _validate(self) -> None:
        object.__setattr__(self, "radius", _positive("Cylinder.radius", self.radius))
        object.__setattr__(self, "height", _positive("Cylinder.height", self.height))

    def _part_areas(self) -> np.ndarray:
        """Areas (3,) of the side, the −z cap and the +z cap in m²."""
        cap = np.pi * self.radius**2 if self.caps else 0.0
        return np.array([_TWO_PI * self.radius * self.height, cap, cap])

    def area(self) -> float:
        return float(self._part_areas().sum())

    def _sample_local(self, n: int, rng: np.random.Generator) -> Samples:
        r, h = self.radius, self.height
        areas = self._part_areas()
        part = np.minimum(np.searchsorted(np.cumsum(areas), rng.random(n) * areas.sum(), side="right"), 2)
        pts, nrm = np.empty((n, 3)), np.zeros((n, 3))
        side = part == 0
        c, s = _ring(int(side.sum()), rng)
        pts[side] = np.column_stack([r * c, r * s, rng.uniform(-h / 2, h / 2, len(c))])
        nrm[side] = np.column_stack([c, s, np.zeros_like(c)])
        cap = ~side
        x, y = _disc(int(cap.sum()), r, rng)
        z_sign = np.where(part[cap] == 2, 1.0, -1.0)
        pts[cap] = np.column_stack([x, y, z_sign * h / 2])
        nrm[cap, 2] = z_sign
        return pts, nrm

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        axis = self._rotation[:, 2]
        half = axis * self.height / 2
        return _merge_bounds(
            _disc_bounds(self._origin - half, axis, self.radius),
            _disc_bounds(self._origin + half, axis, self.radius),
        )

    def _scaled_dims(self, factor: float) -> dict[str, object]:
        return {"radius": factor * self.radius, "height": factor * self.height}


@dataclass(frozen=True, eq=False)
class Cone(Primitive):
    """A cone with base ``radius`` (m) on local z = 0 and apex at z = ``height`` (m); optional base disc."""

    radius: float
    height: float
    base: bool = True

    def _validate(self) -> None:
        object.__setattr__(self, "radius", _positive("Cone.radius", self.radius))
        object.__setattr__(self, "height", _positive("Cone.height", self.height))

    @property
    def slant(self) -> float:
        """Slant length √(r² + h²) in m."""
        return float(np.hypot(self.radius, self.height))

    def _part_areas(self) -> np.ndarray:
        """Areas (2,) of the side and the base in m²."""
        base = np.pi * self.radius**2 if self.base else 0.0
        return np.array([np.pi * self.radius * self.slant, base])

    def area(self) -> float:
        return float(self._part_areas().sum())

    def _sample_local(self, n: int, rng: np.random.Generator) -> Samples:
        r, h, s = self.radius, self.height, self.slant
        areas = self._part_areas()
        side = rng.random(n) * areas.sum() < areas[0]
        pts, nrm = np.empty((n, 3)), np.zeros((n, 3))
        m = int(side.sum())
        q = np.sqrt(rng.random(m))  # fraction of the slant from the apex: the side's area grows as q²
        c, sn = _ring(m, rng)
        pts[side] = np.column_stack([r * q * c, r * q * sn, h * (1.0 - q)])
        nrm[side] = np.column_stack([h * c, h * sn, np.full(m, r)]) / s
        x, y = _disc(n - m, r, rng)
        pts[~side] = np.column_stack([x, y, np.zeros_like(x)])
        nrm[~side, 2] = -1.0
        return pts, nrm

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        apex = self._origin + self._rotation[:, 2] * self.height
        return _merge_bounds(_disc_bounds(self._origin, self._rotation[:, 2], self.radius), (apex, apex))

    def _scaled_dims(self, factor: float) -> dict[str, object]:
        return {"radius": factor * self.radius, "height": factor * self.height}


@dataclass(frozen=True, eq=False)
class Torus(Primitive):
    """A ring torus about local z: a tube of radius ``minor`` around a circle of radius ``major`` (m).

    ``minor`` < ``major``, so the tube does not self-intersect.
    """

    major: float
    minor: float

    def _validate(self) -> None:
        object.__setattr__(self, "major", _positive("Torus.major", self.major))
        object.__setattr__(self, "minor", _positive("Torus.minor", self.minor))
        if self.minor >= self.major:
            raise ValueError(f"Torus.minor ({self.minor}) must be smaller than Torus.major ({self.major})")

    def area(self) -> float:
        return 4.0 * np.pi**2 * self.major * self.minor

    def _tube_angles(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n tube angles θ (n,) with density ∝ R + r cos θ (the outer side has more area), by rejection."""
        ratio = self.minor / self.major
        kept: list[np.ndarray] = []
        have = 0
        while have < n:
            m = int((n - have) * (1.0 + ratio) * 1.1) + 16  # acceptance is 1 / (1 + r/R)
            theta = rng.uniform(0.0, _TWO_PI, m)
            theta = theta[rng.random(m) * (1.0 + ratio) < 1.0 + ratio * np.cos(theta)]
            kept.append(theta)
            have += len(theta)
        return np.concatenate(kept)[:n] if kept else np.empty(0)

    def _sample_local(self, n: int, rng: np.random.Generator) -> Samples:
        theta = self._tube_angles(n, rng)
        c, s = _ring(n, rng)
        ct, st = np.cos(theta), np.sin(theta)
        nrm = np.column_stack([ct * c, ct * s, st])
        ring = np.column_stack([self.major * c, self.major * s, np.zeros(n)])
        return ring + self.minor * nrm, nrm

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = _disc_bounds(self._origin, self._rotation[:, 2], self.major)
        return lo - self.minor, hi + self.minor

    def _scaled_dims(self, factor: float) -> dict[str, object]:
        return {"major": factor * self.major, "minor": factor * self.minor}


@dataclass(frozen=True, eq=False)
class HeightField(Primitive):
    """An open surface z = f(x, y) over [−a, a] × [−b, b] (``half_size`` = (a, b), m), from grid heights.

    ``heights`` is (ny, nx) in metres at the grid vertices x = linspace(−a, a, nx), y = linspace(−b, b,
    ny). Each cell is split along its (x₀, y₀)–(x₁, y₁) diagonal into two flat triangles, so the surface is
    piecewise linear; normals point to +z. A flat or planar ``heights`` gives a planar patch.
    """

    half_size: tuple[float, float]
    heights: np.ndarray

    def _validate(self) -> None:
        if len(self.half_size) != 2:
            raise ValueError(f"HeightField.half_size must have 2 values, got {self.half_size}")
        object.__setattr__(
            self, "half_size", tuple(_positive("HeightField.half_size", v) for v in self.half_size)
        )
        z = np.array(self.heights, dtype=np.float64)
        if z.ndim != 2 or min(z.shape) < 2 or not np.all(np.isfinite(z)):
            raise ValueError(
                f"HeightField.heights must be a finite (ny, nx) grid with nx, ny ≥ 2, got {z.shape}"
            )
        z.setflags(write=False)
        object.__setattr__(self, "heights", z)

    def vertices(self) -> np.ndarray:
        """Grid vertices (ny, nx, 3) in the local frame (m)."""
        (a, b), (ny, nx) = self.half_size, self.heights.shape
        X, Y = np.meshgrid(np.linspace(-a, a, nx), np.linspace(-b, b, ny))
        return np.stack([X, Y, self.heights], axis=-1)

    @cached_property
    def _mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Triangle origins (T,3), edges (T,3) and (T,3), and cumulative areas (T,), local frame."""
        v = self.vertices()
        v00, v10, v01, v11 = v[:-1, :-1], v[:-1, 1:], v[1:, :-1], v[1:, 1:]
        origin = np.concatenate([v00, v00]).reshape(-1, 3)
        e1 = np.concatenate([v10 - v00, v11 - v00]).reshape(-1, 3)  # lower triangle, then upper
        e2 = np.concatenate([v11 - v00, v01 - v00]).reshape(-1, 3)
        area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
        return origin, e1, e2, np.cumsum(area)

    def area(self) -> float:
        return float(self._mesh[3][-1])

    def _sample_local(self, n: int, rng: np.random.Generator) -> Samples:
        origin, e1, e2, cum = self._mesh
        tri = np.minimum(np.searchsorted(cum, rng.random(n) * cum[-1], side="right"), len(cum) - 1)
        u, w = rng.random(n), rng.random(n)
        flip = u + w > 1.0  # fold the far half of the parallelogram back into the triangle
        u[flip], w[flip] = 1.0 - u[flip], 1.0 - w[flip]
        pts = origin[tri] + u[:, None] * e1[tri] + w[:, None] * e2[tri]
        nrm = np.cross(e1[tri], e2[tri])  # both triangles wind counter-clockwise seen from +z
        return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        v = self.vertices().reshape(-1, 3) @ self._rotation.T + self._origin
        return v.min(axis=0), v.max(axis=0)

    def _scaled_dims(self, factor: float) -> dict[str, object]:
        return {"half_size": tuple(factor * v for v in self.half_size), "heights": factor * self.heights}


@dataclass(frozen=True, eq=False)
class Shape:
    """A union of posed primitives, in one shape frame (metres).

    Attributes:
        family: the family it was built from (one of :data:`FAMILIES`, or any label for hand-built shapes).
        primitives: the surfaces, each with its own pose.
        kind: a finer label within the family (``"table"``, ``"chair"``, ``"shelf"`` for furniture).
    """

    family: str
    primitives: tuple[Primitive, ...] = ()
    kind: str = ""

    def __post_init__(self) -> None:
        prims = tuple(self.primitives)
        if not prims or not all(isinstance(p, Primitive) for p in prims):
            raise ValueError("Shape.primitives must be a non-empty sequence of Primitive")
        object.__setattr__(self, "primitives", prims)

    def areas(self) -> np.ndarray:
        """Area (P,) of each primitive in m²."""
        return np.array([p.area() for p in self.primitives])

    def area(self) -> float:
        """Total surface area in m² (overlapping primitives count in full)."""
        return float(self.areas().sum())

    def sample(self, n: int, rng: np.random.Generator) -> Samples:
        """n points (n,3) float64 in metres, uniform over the surface, and outward unit normals (n,3)."""
        pts, nrm, _ = self.sample_with_index(n, rng)
        return pts, nrm

    def sample_with_index(
        self, n: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Like :meth:`sample`, plus the index (n,) int64 of the primitive each point lies on.

        Counts per primitive are multinomial in the area fractions; the points are shuffled, so any prefix
        of the cloud is itself a uniform sample.
        """
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"n must be an integer ≥ 0, got {n!r}")
        areas = self.areas()
        counts = rng.multinomial(int(n), areas / areas.sum())
        parts = [p.sample(int(k), rng) for p, k in zip(self.primitives, counts, strict=True)]
        pts = np.concatenate([pp for pp, _ in parts]).reshape(-1, 3)
        nrm = np.concatenate([nn for _, nn in parts]).reshape(-1, 3)
        index = np.repeat(np.arange(len(self.primitives)), counts)
        order = rng.permutation(int(n))
        return pts[order], nrm[order], index[order]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact axis-aligned bounds (lo, hi), each (3,), in metres."""
        return _merge_bounds(*(p.bounds() for p in self.primitives))

    def extent(self) -> float:
        """Largest axis-aligned bounding-box side in metres."""
        lo, hi = self.bounds()
        return float((hi - lo).max())

    def scaled(self, factor: float) -> Shape:
        """This shape scaled by ``factor`` > 0 about its origin."""
        factor = _positive("scale factor", factor)
        return Shape(self.family, tuple(p.scaled(factor) for p in self.primitives), self.kind)


def make_shape(family: str, rng: np.random.Generator, *, size: float = 1.0) -> Shape:
    """A random shape of ``family`` whose largest bounding-box extent is ``size`` metres.

    Raises:
        ValueError: for an unknown family (the message names the known ones) or a size that is not > 0.
    """
    builders: dict[str, Callable[[np.random.Generator], tuple[str, list[Primitive]]]] = {
        "primitives": lambda g: ("", _build_primitives(g)),
        "furniture": _build_furniture,
        "rubble": lambda g: ("", _build_rubble(g)),
    }
    if family not in builders:
        raise ValueError(f"unknown shape family {family!r}; known: {', '.join(FAMILIES)}")
    size = _positive("size", size)
    kind, prims = builders[family](rng)
    shape = Shape(family, tuple(prims), kind)
    return shape.scaled(size / shape.extent())


# --- pose helpers -------------------------------------------------------------------------------------


def _at(x: float, y: float, z: float, R: np.ndarray | None = None) -> np.ndarray:
    return make_transform(R, np.array([x, y, z], dtype=np.float64))


def _rot(axis: tuple[float, float, float] | np.ndarray, deg: float) -> np.ndarray:
    return axis_angle_rotation(np.asarray(axis, dtype=np.float64), np.radians(deg))


def _z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation (3,3) that takes local +z to the unit vector ``direction``."""
    axis = np.cross(_Z, direction)
    sin, cos = float(np.linalg.norm(axis)), float(direction @ _Z)
    if sin < 1e-12:
        return np.eye(3) if cos > 0 else _rot((1.0, 0.0, 0.0), 180.0)
    return axis_angle_rotation(axis, float(np.arctan2(sin, cos)))


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


# --- family: primitives -------------------------------------------------------------------------------


def _build_primitives(rng: np.random.Generator) -> list[Primitive]:
    """A base box with a tilted cylinder on one top corner, a cone on one side and 0–2 extras."""
    hx = rng.uniform(0.35, 0.5)
    hy = hx * rng.uniform(0.5, 0.75)  # distinct half extents: the box alone has only 180° symmetries,
    hz = hy * rng.uniform(0.45, 0.8)  # which the corner cylinder and side cone then break
    prims: list[Primitive] = [Box((hx, hy, hz))]
    sx, sy = _sign(rng), _sign(rng)

    r_cyl, h_cyl = hy * rng.uniform(0.15, 0.25), hz * rng.uniform(1.6, 2.6)
    R_cyl = _rot((-sy, sx, 0.0), rng.uniform(8.0, 25.0))  # tilt out toward the corner
    foot = np.array([sx * (hx - r_cyl), sy * (hy - r_cyl), hz])
    prims.append(Cylinder(r_cyl, h_cyl, pose=make_transform(R_cyl, foot + R_cyl @ (_Z * h_cyl / 2))))

    cone_side = _sign(rng)
    r_cone = hz * rng.uniform(0.35, 0.6)
    y_cone = rng.uniform(-1, 1) * (hy - r_cone) * 0.8
    z_cone = rng.uniform(-1, 1) * (hz - r_cone) * 0.8
    R_cone = _z_to(np.array([cone_side, 0.0, 0.0]))
    cone = Cone(
        r_cone, hx * rng.uniform(0.5, 0.9), base=False, pose=_at(cone_side * hx, y_cone, z_cone, R_cone)
    )
    prims.append(cone)

    extras = rng.permutation(["sphere", "torus", "block"])[: rng.integers(0, 3)]
    for extra in extras:
        if extra == "sphere":  # on the top, in the quadrant away from the cylinder
            r = hy * rng.uniform(0.2, 0.3)
            x, y = -sx * rng.uniform(0.2, 0.6) * hx, -sy * rng.uniform(0.2, 0.6) * hy
            prims.append(Sphere(r, pose=_at(x, y, hz + 0.5 * r)))
        elif extra == "torus":  # lying flat on the side opposite the cone
            major = hz * rng.uniform(0.35, 0.55)
            minor = major * rng.uniform(0.25, 0.4)
            y = rng.uniform(-1, 1) * (hy - major - minor) * 0.8
            R = _z_to(np.array([-cone_side, 0.0, 0.0]))
            prims.append(Torus(major, minor, pose=_at(-cone_side * (hx + minor), y, 0.0, R)))
        else:  # a small yawed block on a ±y side
            side = _sign(rng)
            h = np.array([0.3, 0.22, 0.12]) * hz * rng.uniform(0.8, 1.2, 3)
            R = _z_to(np.array([0.0, side, 0.0])) @ _rot(_Z, rng.uniform(0.0, 90.0))
            x = rng.uniform(-0.5, 0.5) * hx
            prims.append(Box(tuple(h), pose=_at(x, side * (hy + h[2]), rng.uniform(-0.3, 0.3) * hz, R)))
    return prims


# --- family: furniture --------------------------------------------------------------------------------


def _build_furniture(rng: np.random.Generator) -> tuple[str, list[Primitive]]:
    """One of a table, a chair or a shelf unit, chosen uniformly; returns (kind, primitives)."""
    kind = ("table", "chair", "shelf")[int(rng.integers(3))]
    build = {"table": _build_table, "chair": _build_chair, "shelf": _build_shelf}[kind]
    return kind, build(rng)


def _build_table(rng: np.random.Generator) -> list[Primitive]:
    """A table top on four round legs at unequal insets, with a drawer box under one side."""
    L, t, H = rng.uniform(1.0, 1.6), rng.uniform(0.03, 0.05), rng.uniform(0.68, 0.78)
    W = L * rng.uniform(0.45, 0.65)
    prims: list[Primitive] = [Box((L / 2, W / 2, t / 2), pose=_at(0.0, 0.0, H - t / 2))]
    r_leg, h_leg = rng.uniform(0.02, 0.035), H - t
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            ix, iy = rng.uniform(0.05, 0.3) * L / 2, rng.uniform(0.05, 0.3) * W / 2  # each leg its own inset
            prims.append(Cylinder(r_leg, h_leg, pose=_at(sx * (L / 2 - ix), sy * (W / 2 - iy), h_leg / 2)))
    # The drawer stays within |x| < 0.27 L, inside the legs (which stand at |x| ≥ 0.35 L).
    hd = np.array([L * rng.uniform(0.1, 0.15), W * rng.uniform(0.25, 0.33), rng.uniform(0.05, 0.08)])
    prims.append(Box(tuple(hd), pose=_at(_sign(rng) * 0.12 * L, 0.0, H - t - hd[2])))
    return prims


def _build_chair(rng: np.random.Generator) -> list[Primitive]:
    """A seat on four square legs with a back slab tilted backwards at the rear edge."""
    S, t, Hs = rng.uniform(0.4, 0.5), rng.uniform(0.03, 0.05), rng.uniform(0.42, 0.48)
    D = S * rng.uniform(0.9, 1.1)
    prims: list[Primitive] = [Box((S / 2, D / 2, t / 2), pose=_at(0.0, 0.0, Hs - t / 2))]
    a, h_leg = rng.uniform(0.015, 0.025), Hs - t
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            prims.append(Box((a, a, h_leg / 2), pose=_at(sx * (S / 2 - a), sy * (D / 2 - a), h_leg / 2)))
    tb, hb = rng.uniform(0.02, 0.035), rng.uniform(0.35, 0.5)
    R = _rot((1.0, 0.0, 0.0), -rng.uniform(5.0, 15.0))  # negative about x tips the top toward +y (back)
    foot = np.array([0.0, D / 2 - tb / 2, Hs])
    prims.append(Box((S / 2, tb / 2, hb / 2), pose=make_transform(R, foot + R @ (_Z * hb / 2))))
    return prims


def _build_shelf(rng: np.random.Generator) -> list[Primitive]:
    """A shelf unit: sides, top, raised bottom, back, 2–4 unevenly spaced shelves, a divider, 2–4 items."""
    W, H, D, t = (
        rng.uniform(0.6, 1.0),
        rng.uniform(1.0, 1.8),
        rng.uniform(0.25, 0.4),
        rng.uniform(0.015, 0.025),
    )
    inner = W / 2 - t
    prims: list[Primitive] = [
        Box((t / 2, D / 2, H / 2), pose=_at(s * (W / 2 - t / 2), 0.0, H / 2)) for s in (-1, 1)
    ]
    z_bottom = rng.uniform(0.03, 0.1)
    prims.append(Box((inner, D / 2, t / 2), pose=_at(0.0, 0.0, H - t / 2)))
    prims.append(Box((inner, D / 2, t / 2), pose=_at(0.0, 0.0, z_bottom + t / 2)))
    prims.append(Box((W / 2, t / 4, H / 2), pose=_at(0.0, D / 2 + t / 4, H / 2)))
    # Uneven gaps: random weights, so no two compartments need be the same height.
    gaps = rng.uniform(0.5, 1.5, int(rng.integers(3, 6)))
    levels = z_bottom + t + np.cumsum(gaps / gaps.sum() * (H - 2 * t - z_bottom))[:-1]
    for z in levels:
        prims.append(Box((inner, D / 2 * 0.95, t / 2), pose=_at(0.0, -D / 2 * 0.05, z)))
    # Compartment k runs from the board below it to the board above it; the divider fills one.
    lows, highs = np.append(z_bottom + t, levels + t / 2), np.append(levels - t / 2, H - t)
    k = int(rng.integers(len(lows)))
    lo, hi = lows[k], highs[k]
    x = rng.uniform(-0.35, 0.35) * W
    prims.append(Box((t / 2, D / 2 * 0.95, (hi - lo) / 2), pose=_at(x, -D / 2 * 0.05, (lo + hi) / 2)))
    # A few boxes and jars on the boards: the panels alone are nearly unchanged by small turns about
    # the vertical (each shelf stays in its own plane), the items are not.
    for _ in range(int(rng.integers(2, 5))):
        k = int(rng.integers(len(lows)))
        h_item = (highs[k] - lows[k]) * rng.uniform(0.3, 0.75)
        foot = D * rng.uniform(0.1, 0.2)
        x = rng.uniform(-1, 1) * (inner - foot)
        y = rng.uniform(-1, 1) * (D / 2 * 0.9 - foot)
        if rng.random() < 0.5:
            half = (foot, foot * rng.uniform(0.4, 1.0), h_item / 2)
            prims.append(Box(half, pose=_at(x, y, lows[k] + h_item / 2, _rot(_Z, rng.uniform(0.0, 90.0)))))
        else:
            prims.append(Cylinder(foot * 0.8, h_item, pose=_at(x, y, lows[k] + h_item / 2)))
    return prims


# --- family: rubble -----------------------------------------------------------------------------------


def _rubble_height(rng: np.random.Generator, a: float, b: float) -> HeightFn:
    """A random height function over [−a, a] × [−b, b]: a sloping, curved trend plus bumps and ridges."""
    slope_dir, curve_dir = (np.array([np.cos(p), np.sin(p)]) for p in rng.uniform(0.0, _TWO_PI, 2))
    slope, curve = rng.uniform(0.15, 0.25), _sign(rng) * rng.uniform(0.3, 0.6)
    k = int(rng.integers(14, 22))
    centres = rng.uniform(-1, 1, (k, 2)) * (a, b)
    amps, sigmas = rng.uniform(0.03, 0.09, k), rng.uniform(0.03, 0.1, k)
    m = int(rng.integers(2, 4))
    r_centres = rng.uniform(-0.6, 0.6, (m, 2)) * (a, b)
    r_angles = rng.uniform(0.0, np.pi, m)
    r_amps, r_widths, r_lengths = (
        rng.uniform(0.03, 0.07, m),
        rng.uniform(0.02, 0.05, m),
        rng.uniform(0.15, 0.3, m),
    )

    def height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        xy = np.stack([x, y], axis=-1)
        z = slope * (xy @ slope_dir) + curve * (xy @ curve_dir) ** 2  # the trend breaks in-plane rotations
        for c, amp, sig in zip(centres, amps, sigmas, strict=True):
            z = z + amp * np.exp(-np.sum((xy - c) ** 2, axis=-1) / (2 * sig**2))
        for c, ang, amp, w, length in zip(r_centres, r_angles, r_amps, r_widths, r_lengths, strict=True):
            d = xy - c
            along, across = d @ [np.cos(ang), np.sin(ang)], d @ [-np.sin(ang), np.cos(ang)]
            z = z + amp * np.exp(-(across**2) / (2 * w**2) - along**2 / (2 * length**2))
        return z

    return height


def _build_rubble(rng: np.random.Generator) -> list[Primitive]:
    """A 1 m-long rubble height field with 3–6 tilted box blocks resting (partly sunk) on it."""
    a = 0.5
    b = a * rng.uniform(0.55, 0.8)  # a non-square footprint: no 90° symmetry
    nx = 49
    ny = max(9, round(nx * b / a))
    height = _rubble_height(rng, a, b)
    X, Y = np.meshgrid(np.linspace(-a, a, nx), np.linspace(-b, b, ny))
    prims: list[Primitive] = [HeightField((a, b), height(X, Y))]
    for _ in range(int(rng.integers(3, 7))):
        h = np.sort(rng.uniform(0.02, 0.08, 3))[::-1]  # flattest side down, as blocks come to rest
        x, y = rng.uniform(-0.8, 0.8) * a, rng.uniform(-0.8, 0.8) * b
        tilt_dir = rng.uniform(0.0, _TWO_PI)
        tilt_axis = np.array([np.cos(tilt_dir), np.sin(tilt_dir), 0.0])
        R = _rot(tilt_axis, rng.uniform(0.0, 20.0)) @ _rot(_Z, rng.uniform(0.0, 360.0))
        z = float(height(np.array(x), np.array(y))) + 0.7 * h[2]  # sunk by 30 % of its height
        prims.append(Box(tuple(h), bottom=False, pose=_at(x, y, z, R)))
    return prims
