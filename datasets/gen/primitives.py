"""Surface primitives and their unions (:class:`Shape`), sampled uniformly by area.

A :class:`Shape` is a union of posed surface primitives (box, capped cylinder, sphere, cone, torus,
height field). Sampling picks primitives in proportion to their surface area and samples each surface
uniformly, so a cloud has the same density everywhere. Primitives are not merged by CSG: where two touch
or overlap, both surfaces are sampled (assemblies are built so that such hidden patches stay small).

The families of assemblies built from them are in :mod:`regbench.datasets.gen.families`.

Lengths are metres; normals are outward unit vectors (upward for a height field).
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from regbench.geometry import as_rigid_transform

#: (points (n,3), normals (n,3)), both float64.
Samples = tuple[np.ndarray, np.ndarray]
#: Height in metres of a rubble surface at (x, y) arrays of one shape.
HeightFn = Callable[[np.ndarray, np.ndarray], np.ndarray]

_TWO_PI = 2.0 * np.pi
_Z = np.array([0.0, 0.0, 1.0])


def positive(name: str, value: float) -> float:
    """``value`` as a float once it is a finite length > 0; ValueError naming ``name`` otherwise."""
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
        h = tuple(positive("Box.half_extents", v) for v in self.half_extents)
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
        object.__setattr__(self, "radius", positive("Sphere.radius", self.radius))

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
        object.__setattr__(self, "radius", positive("Cylinder.radius", self.radius))
        object.__setattr__(self, "height", positive("Cylinder.height", self.height))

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
        object.__setattr__(self, "radius", positive("Cone.radius", self.radius))
        object.__setattr__(self, "height", positive("Cone.height", self.height))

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
        object.__setattr__(self, "major", positive("Torus.major", self.major))
        object.__setattr__(self, "minor", positive("Torus.minor", self.minor))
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
            self, "half_size", tuple(positive("HeightField.half_size", v) for v in self.half_size)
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
        family: the family it was built from (one of :data:`~regbench.datasets.gen.families.FAMILIES`,
            or any label for hand-built shapes).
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
        factor = positive("scale factor", factor)
        return Shape(self.family, tuple(p.scaled(factor) for p in self.primitives), self.kind)
