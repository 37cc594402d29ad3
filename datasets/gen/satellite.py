"""A seeded procedural satellite CAD model, its triangle mesh and a ray caster for depth cameras.

The model (:func:`make_satellite`) is a union of posed primitives from :mod:`regbench.datasets.gen.primitives`
plus an open paraboloid :class:`Dish`, in the **model frame** (metres): origin at the bus centre, x along
the solar-panel booms, z "up" (the face the model hangs from), the antenna dish on the −y face.

Parts (names in :data:`PART_NAMES`, indices = part ids):

* ``bus``: a box of three distinct side lengths;
* ``boom+x``, ``boom-x``: open cylinders of different lengths along ±x, one above and one below the
  bus's mid-height;
* ``panel+x``, ``panel-x``: thin panels of different sizes on the booms, tilted about x by different
  angles and opposite signs;
* ``dish``, ``dish-mast``: a paraboloid dish on a short mast, off-centre on the −y face, tilted up;
* ``star-tracker`` (top), ``thruster`` (a cone under the bottom), ``sensor-front`` (−y face, away from the
  dish) and ``sensor-back`` (+y face).

No 180° turn or mirror maps the model onto itself: the panels differ in size, boom length, height and
tilt, and the dish and instruments sit off every symmetry plane of the bus (a test checks that each such
map leaves over a fifth of the surface more than 1 cm away). The whole model is scaled so that
its largest bounding-box side is ``size`` (default 0.7 m).

:meth:`Satellite.sample` samples the analytic surfaces uniformly by area (as a CAD-derived target
cloud); :meth:`Satellite.mesh` triangulates them (chord error < 0.1 mm at the default resolution) for
:class:`RayCaster`, which finds for each ray the first hit distance and the part it hit (Open3D's
Embree-based ``RaycastingScene``, headless, two-sided triangles).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import open3d as o3d

from regbench.datasets.gen.primitives import Box, Cone, Cylinder, Primitive, Samples, Shape, Sphere
from regbench.geometry import axis_angle_rotation, make_transform, transform_points

__all__ = [
    "PART_NAMES",
    "Dish",
    "Mesh",
    "RayCaster",
    "Satellite",
    "make_satellite",
    "triangulate",
]

#: Part names in part-id order.
PART_NAMES: tuple[str, ...] = (
    "bus",
    "boom+x",
    "boom-x",
    "panel+x",
    "panel-x",
    "dish",
    "dish-mast",
    "star-tracker",
    "thruster",
    "sensor-front",
    "sensor-back",
)

_X, _Y, _Z = np.eye(3)


@dataclass(frozen=True, eq=False)
class Dish(Primitive):
    """An open paraboloid z = ρ²/(4f) for ρ ≤ ``radius`` (m), vertex at the local origin, opening to +z.

    ``depth`` (m) is the rim height h, so the focal length is f = R²/(4h). Normals point into the bowl
    (the +z side).
    """

    radius: float
    depth: float

    def _validate(self) -> None:
        for name in ("radius", "depth"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"Dish.{name} must be a finite length > 0, got {value}")
            object.__setattr__(self, name, value)

    @property
    def focal(self) -> float:
        """Focal length f = R²/(4h) in m."""
        return self.radius**2 / (4.0 * self.depth)

    def _cumulative_area(self, rho: np.ndarray | float) -> np.ndarray:
        """Area (m²) of the part of the bowl within radius ρ: (8π f²/3)·((1 + ρ²/4f²)^{3/2} − 1)."""
        f = self.focal
        return 8.0 * np.pi * f**2 / 3.0 * ((1.0 + np.asarray(rho) ** 2 / (4.0 * f**2)) ** 1.5 - 1.0)

    def area(self) -> float:
        return float(self._cumulative_area(self.radius))

    def _sample_local(self, n: int, rng: np.random.Generator) -> Samples:
        f = self.focal
        # Invert the cumulative area in closed form: uniform u ↦ ρ with A(ρ) = u·A(R).
        s = 1.0 + rng.random(n) * ((1.0 + self.radius**2 / (4.0 * f**2)) ** 1.5 - 1.0)
        rho = 2.0 * f * np.sqrt(np.maximum(s ** (2.0 / 3.0) - 1.0, 0.0))
        phi = rng.uniform(0.0, 2.0 * np.pi, n)
        x, y = rho * np.cos(phi), rho * np.sin(phi)
        pts = np.column_stack([x, y, rho**2 / (4.0 * f)])
        nrm = np.column_stack([-x / (2.0 * f), -y / (2.0 * f), np.ones(n)])
        return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        R, o = self.pose[:3, :3], self.pose[:3, 3]
        axis = R[:, 2]
        rim = o + axis * self.depth
        half = self.radius * np.sqrt(np.clip(1.0 - axis**2, 0.0, None))  # circle of the rim
        return np.minimum(rim - half, o), np.maximum(rim + half, o)

    def _scaled_dims(self, factor: float) -> dict[str, object]:
        return {"radius": factor * self.radius, "depth": factor * self.depth}


# --------------------------------------------------------------------------------------------------------
# Triangle meshes
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle soup with a part id per triangle.

    Attributes:
        vertices: (V,3) float64 positions in metres.
        triangles: (F,3) int64 vertex indices.
        part: (F,) int64 part id of each triangle (a label the ray caster reports).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    part: np.ndarray

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        f = np.asarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        p = np.broadcast_to(np.asarray(self.part, dtype=np.int64), (len(f),)).copy()
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("Mesh.triangles index a vertex that does not exist")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", f)
        object.__setattr__(self, "part", p)

    @staticmethod
    def concat(meshes: Sequence[Mesh]) -> Mesh:
        """One mesh holding all of ``meshes`` (vertex indices shifted)."""
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate([m.triangles + k for m, k in zip(meshes, offsets, strict=True)]),
            np.concatenate([m.part for m in meshes]),
        )

    def transformed(self, T: np.ndarray) -> Mesh:
        """This mesh moved by a 4×4 rigid transform."""
        return Mesh(transform_points(T, self.vertices), self.triangles, self.part)

    def triangle_areas(self) -> np.ndarray:
        """Area (F,) of each triangle in m²."""
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)

    def sample(self, n: int, rng: np.random.Generator) -> Samples:
        """n points (n,3) uniform by area on the triangles and their unit face normals (n,3).

        Degenerate (zero-area) triangles are never drawn; normals follow the triangle winding.
        """
        areas = self.triangle_areas()
        if not np.any(areas > 0):
            raise ValueError("Mesh.sample: the mesh has no triangle with a positive area")
        cum = np.cumsum(areas)
        tri = np.minimum(np.searchsorted(cum, rng.random(n) * cum[-1], side="right"), len(cum) - 1)
        u, w = rng.random(n), rng.random(n)
        flip = u + w > 1.0  # fold the far half of the parallelogram back into the triangle
        u[flip], w[flip] = 1.0 - u[flip], 1.0 - w[flip]
        a, b, c = (self.vertices[self.triangles[tri, k]] for k in range(3))
        pts = a + u[:, None] * (b - a) + w[:, None] * (c - a)
        nrm = np.cross(b - a, c - a)
        return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _grid_triangles(rows: int, cols: int, *, wrap: bool) -> np.ndarray:
    """Two triangles per cell of a (rows, cols) vertex grid (row-major); ``wrap`` joins the last column."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap else cols - 1), indexing="ij")
    r, c = r.ravel(), c.ravel()
    c1 = (c + 1) % cols
    a, b, d, e = r * cols + c, r * cols + c1, (r + 1) * cols + c, (r + 1) * cols + c1
    return np.concatenate([np.column_stack([a, b, e]), np.column_stack([a, e, d])])


def _fan(centre: int, ring: np.ndarray) -> np.ndarray:
    """Triangles joining vertex ``centre`` to consecutive vertices of a closed ``ring`` of indices."""
    return np.column_stack([np.full(len(ring), centre), ring, np.roll(ring, -1)])


def _local_mesh(prim: Primitive, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V,3) and triangles (F,3) of a primitive in its own frame."""
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(segments)])
    if isinstance(prim, Box):
        h = np.array(prim.half_extents)
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
        quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
        # Face order −x, +x, −y, +y, −z, +z; quad (0, 2, 6, 4) is the −z face.
        quads = [q for k, q in enumerate(quads) if prim.bottom or k != 4]
        tris = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
        return signs * h, np.array(tris)
    if isinstance(prim, Cylinder):
        r, hh = prim.radius, prim.height / 2
        verts = np.concatenate([r * ring - [0, 0, hh], r * ring + [0, 0, hh], [[0, 0, -hh], [0, 0, hh]]])
        tris = [_grid_triangles(2, segments, wrap=True)]
        if prim.caps:
            tris += [
                _fan(2 * segments, np.arange(segments)),
                _fan(2 * segments + 1, segments + np.arange(segments)),
            ]
        return verts, np.concatenate(tris)
    if isinstance(prim, Cone):
        verts = np.concatenate([prim.radius * ring, [[0, 0, prim.height], [0, 0, 0]]])
        tris = [_fan(segments, np.arange(segments))]
        if prim.base:
            tris.append(_fan(segments + 1, np.arange(segments)))
        return verts, np.concatenate(tris)
    if isinstance(prim, Sphere):
        theta = np.linspace(0.0, np.pi, segments // 2 + 1)[1:-1]
        rings = [np.sin(t) * ring[:, :2] for t in theta]
        body = np.concatenate(
            [np.column_stack([xy, np.full(segments, np.cos(t))]) for xy, t in zip(rings, theta, strict=True)]
        )
        verts = prim.radius * np.concatenate([body, [[0, 0, 1], [0, 0, -1]]])
        top, bottom = len(body), len(body) + 1
        tris = [
            _grid_triangles(len(theta), segments, wrap=True),
            _fan(top, np.arange(segments)),
            _fan(bottom, (len(theta) - 1) * segments + np.arange(segments)),
        ]
        return verts, np.concatenate(tris)
    if isinstance(prim, Dish):
        rho = prim.radius * np.linspace(0.0, 1.0, max(segments // 4, 4) + 1)[1:]
        body = np.concatenate(
            [np.column_stack([p * ring[:, :2], np.full(segments, p**2 / (4 * prim.focal))]) for p in rho]
        )
        verts = np.concatenate([body, [[0.0, 0.0, 0.0]]])
        tris = [_grid_triangles(len(rho), segments, wrap=True), _fan(len(body), np.arange(segments))]
        return verts, np.concatenate(tris)
    raise TypeError(f"triangulate: no mesh for {type(prim).__name__}")


def triangulate(prim: Primitive, part: int = 0, *, segments: int = 64) -> Mesh:
    """A triangle mesh of a box, cylinder, cone, sphere or dish, in shape coordinates (m).

    Curved surfaces get ``segments`` vertices per circle (vertices on the true surface, so the chord error
    is r·(1 − cos(π/segments)): 0.03 mm for r = 2.5 cm at 64).
    """
    verts, tris = _local_mesh(prim, segments)
    return Mesh(transform_points(prim.pose, verts), tris, np.full(len(tris), part))


class RayCaster:
    """First hits of rays on a :class:`Mesh` (two-sided triangles), via Open3D's RaycastingScene.

    Float32 inside Open3D: hit distances are exact to ~1e-7 relative (0.1 µm at 1 m).
    """

    def __init__(self, mesh: Mesh) -> None:
        self._part = mesh.part
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor(mesh.vertices.astype(np.float32)),
            o3d.core.Tensor(mesh.triangles.astype(np.uint32)),
        )

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hit distance and part id per ray.

        Args:
            origins: (N,3) or (3,) ray origins in metres.
            directions: (N,3) directions; with unit directions the distance is in metres along the ray.

        Returns:
            ``(t, part)``: (N,) float64 distances in units of ‖direction‖ (``inf`` on a miss) and (N,)
            int64 part ids (−1 on a miss).
        """
        directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        origins = np.broadcast_to(np.asarray(origins, dtype=np.float64), directions.shape)
        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        hit = self._scene.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy().astype(np.float64)
        prim = hit["primitive_ids"].numpy().astype(np.int64)
        missed = ~np.isfinite(t)
        part = np.where(missed, -1, self._part[np.where(missed, 0, prim)])
        return np.where(missed, np.inf, t), part


# --------------------------------------------------------------------------------------------------------
# The satellite
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Satellite:
    """A satellite CAD model: named parts in the model frame (metres); part ids index ``parts``."""

    parts: tuple[tuple[str, Primitive], ...]
    shape: Shape = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "parts", tuple(self.parts))
        object.__setattr__(self, "shape", Shape("satellite", tuple(p for _, p in self.parts), "satellite"))

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.parts)

    def sample(self, n: int, rng: np.random.Generator) -> Samples:
        """n points (n,3) uniform by area on the analytic surfaces (m) and their unit normals (n,3)."""
        return self.shape.sample(n, rng)

    def sample_with_parts(
        self, n: int, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Like :meth:`sample`, plus the part id (n,) of each point."""
        return self.shape.sample_with_index(n, rng)

    def mesh(self, segments: int = 64) -> Mesh:
        """The model triangulated, each triangle tagged with its part id (cached at the default 64)."""
        return self._mesh if segments == 64 else self._triangulate(segments)

    @cached_property
    def _mesh(self) -> Mesh:
        return self._triangulate(64)

    def _triangulate(self, segments: int) -> Mesh:
        return Mesh.concat([triangulate(p, k, segments=segments) for k, (_, p) in enumerate(self.parts)])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi), each (3,), in metres."""
        return self.shape.bounds()

    def extent(self) -> float:
        """Largest bounding-box side in metres."""
        return self.shape.extent()

    def area(self) -> float:
        """Total surface area in m² (hidden contact patches included)."""
        return self.shape.area()

    def top(self) -> np.ndarray:
        """The point (3,) the model hangs from: the centre of the bus's +z face (m)."""
        bus = self.parts[0][1]
        assert isinstance(bus, Box)
        return transform_points(bus.pose, np.array([[0.0, 0.0, bus.half_extents[2]]]))[0]


def _pose(R: np.ndarray | None, x: float, y: float, z: float) -> np.ndarray:
    return make_transform(R, np.array([x, y, z], dtype=np.float64))


def _rot(axis: np.ndarray, deg: float) -> np.ndarray:
    return axis_angle_rotation(axis, np.radians(deg))


#: Local +z of a primitive turned onto +x, −x, −y, −z and +z.
_Z_TO = {
    "+x": _rot(_Y, 90.0),
    "-x": _rot(_Y, -90.0),
    "-y": _rot(_X, 90.0),
    "-z": _rot(_X, 180.0),
    "+z": np.eye(3),
}


def make_satellite(rng: np.random.Generator, *, size: float = 0.7) -> Satellite:
    """A random satellite whose largest bounding-box side is ``size`` metres (see the module docstring).

    Dimensions before scaling are those of a ~0.75 m model; each is jittered by a few to 15 %.
    """
    if not np.isfinite(size) or size <= 0:
        raise ValueError(f"size must be a finite length > 0, got {size}")
    j = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    hx, hy, hz = 0.11 * j(0.94, 1.06), 0.09 * j(0.94, 1.06), 0.13 * j(0.94, 1.06)
    parts: list[tuple[str, Primitive]] = [("bus", Box((hx, hy, hz)))]

    # Booms and panels: lengths, panel sizes and tilts all differ between the two sides.
    r_boom, t_panel = 0.007, 0.008
    len_p, len_m = j(0.04, 0.06), j(0.075, 0.1)
    # The booms leave the bus above and below its mid-height: centred booms would leave the bus and
    # panels unchanged by a 180° turn about x, which only the small dish and instruments would break.
    z_p, z_m = hz * j(0.2, 0.3), -hz * j(0.1, 0.2)
    boom_p = Cylinder(r_boom, len_p, caps=False, pose=_pose(_Z_TO["+x"], hx + len_p / 2, 0, z_p))
    boom_m = Cylinder(r_boom, len_m, caps=False, pose=_pose(_Z_TO["-x"], -hx - len_m / 2, 0, z_m))
    parts += [("boom+x", boom_p), ("boom-x", boom_m)]
    w_p, h_p, tilt_p = j(0.22, 0.26), j(0.14, 0.17), j(15.0, 30.0)
    w_m, h_m, tilt_m = j(0.16, 0.19), j(0.11, 0.13), -j(35.0, 50.0)
    panel_p = Box((w_p / 2, t_panel / 2, h_p / 2), pose=_pose(_rot(_X, tilt_p), hx + len_p + w_p / 2, 0, z_p))
    panel_m = Box(
        (w_m / 2, t_panel / 2, h_m / 2), pose=_pose(_rot(_X, tilt_m), -hx - len_m - w_m / 2, 0, z_m)
    )
    parts += [("panel+x", panel_p), ("panel-x", panel_m)]

    # The dish faces −y from a short mast, off-centre toward +x and +z, its axis tilted up.
    r_dish = j(0.06, 0.072)
    mast = j(0.015, 0.025)
    dx, dz = j(0.02, 0.035), j(0.01, 0.035)
    R_dish = _rot(_X, -j(10.0, 20.0)) @ _Z_TO["-y"]  # about x by −θ turns the −y axis toward +z
    vertex = np.array([dx, -hy - mast, dz])
    parts.append(("dish", Dish(r_dish, r_dish * j(0.3, 0.4), pose=make_transform(R_dish, vertex))))
    parts.append(("dish-mast", Cylinder(0.008, mast, pose=_pose(_Z_TO["-y"], dx, -hy - mast / 2, dz))))

    # Small instruments, each on a different face and off-centre.
    h_st = j(0.04, 0.05)
    R_st = _rot(_Y, j(10.0, 20.0))
    foot = np.array([-hx * j(0.4, 0.6), hy * j(0.3, 0.5), hz])
    parts.append(
        ("star-tracker", Cylinder(0.018, h_st, pose=make_transform(R_st, foot + R_st @ (_Z * h_st / 2))))
    )
    parts.append(
        (
            "thruster",
            Cone(0.022, j(0.035, 0.045), base=False, pose=_pose(_Z_TO["-z"], hx * 0.35, -hy * 0.25, -hz)),
        )
    )
    h_sf = np.array([0.025, 0.012, 0.02]) * j(0.9, 1.1)
    parts.append(("sensor-front", Box(tuple(h_sf), pose=_pose(None, -hx * 0.6, -hy - h_sf[1], -hz * 0.5))))
    h_sb = np.array([0.03, 0.015, 0.025]) * j(0.9, 1.1)
    parts.append(("sensor-back", Box(tuple(h_sb), pose=_pose(None, -hx * 0.4, hy + h_sb[1], -hz * 0.3))))

    assert tuple(name for name, _ in parts) == PART_NAMES
    model = Satellite(tuple(parts))
    factor = size / model.extent()
    return Satellite(tuple((name, prim.scaled(factor)) for name, prim in parts))
