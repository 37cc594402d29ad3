"""Procedural rooms for the ``rgbd-rooms`` generator: a box room with furniture and solid textures.

World frame: metres, z up, the floor at z = 0, the room spanning [0, Lx] × [0, Ly] × [0, Lz] with
Lx ∈ [3.5, 6], Ly ∈ [3, 5], Lz ∈ [2.4, 3].

**Surfaces** (:func:`make_room`): floor, ceiling and four walls (one quad each), then 5–9 furniture pieces:
boxes standing on the floor (random yaw), upright cylinders with caps, and planes — posters 1 cm in front
of a wall, or free horizontal boards (shelves, table tops) 0.4–1.1 m above the floor. Each surface is
one part of the triangle mesh, so a ray hit names its surface.

**Solid textures** (:class:`SolidTexture`) are functions of the 3-D point, so no UV mapping is needed and
one point has one colour whatever the view. Four kinds, chosen per surface: fractal value noise between
two colours, a 3-D checker, stripes along a random direction, and colour patches (Voronoi cells of random
sites, each cell a palette colour). Every kind is modulated by a fine value noise (±12 %), so even a
checker square is not flat. Feature sizes are 5–40 cm, i.e. a few pixels or more at 128×128 and 1–4 m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from regbench.datasets.gen.primitives import Box, Cylinder
from regbench.datasets.gen.satellite import Mesh, triangulate
from regbench.geometry import axis_angle_rotation, make_transform

__all__ = ["TEXTURE_KINDS", "Room", "SolidTexture", "Surface", "make_room", "value_noise"]

TEXTURE_KINDS = ("noise", "checker", "stripes", "patches")
_TABLE = 256  # lattice hash period of the value noise


def value_noise(q: np.ndarray, perm: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Trilinear value noise in [0, 1] at lattice coordinates ``q`` (N,3), smooth-stepped between cells.

    ``perm`` is a permutation of 0…255 and ``values`` (256,) the lattice values it hashes to.
    """
    base = np.floor(q)
    f = q - base
    f = f * f * (3.0 - 2.0 * f)  # smoothstep: C¹ across cell faces
    i = base.astype(np.int64) & (_TABLE - 1)
    out = np.zeros(len(q))
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1.0 - f[:, 0]
        hx = perm[(i[:, 0] + dx) & (_TABLE - 1)]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1.0 - f[:, 1]
            hy = perm[(hx + i[:, 1] + dy) & (_TABLE - 1)]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1.0 - f[:, 2]
                h = perm[(hy + i[:, 2] + dz) & (_TABLE - 1)]
                out += wx * wy * wz * values[h]
    return out


@dataclass(frozen=True, eq=False)
class SolidTexture:
    """A colour field over 3-D space (module docstring).

    Attributes:
        kind: one of :data:`TEXTURE_KINDS`.
        colors: (k, 3) palette in [0, 1] (k ≥ 2).
        scale: feature size in metres.
        direction: (3,) unit vector of the stripes.
        offset: (3,) shift of the pattern (m), so lattice boundaries do not sit on the room's planes.
        perm, values: the value-noise tables (256,).
        sites: (M, 3) patch centres in metres (patches only; empty otherwise).
    """

    kind: str
    colors: np.ndarray
    scale: float
    direction: np.ndarray
    offset: np.ndarray
    perm: np.ndarray
    values: np.ndarray
    sites: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Colours (N, 3) in [0, 1] at world points (N, 3) in metres."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3) + self.offset
        q = p / self.scale
        c0, c1 = self.colors[0], self.colors[1]
        if self.kind == "noise":
            t = 0.65 * value_noise(q, self.perm, self.values) + 0.35 * value_noise(
                2.7 * q, self.perm, self.values
            )
            t = np.clip((t - 0.5) * 2.2 + 0.5, 0.0, 1.0)  # stretch the contrast of the sum
            rgb = c0 + t[:, None] * (c1 - c0)
        elif self.kind == "checker":
            parity = np.floor(q).astype(np.int64).sum(axis=1) & 1
            rgb = np.where(parity[:, None] == 1, c1, c0)
        elif self.kind == "stripes":
            s = 0.5 + 0.5 * np.sin(2.0 * np.pi * (q @ self.direction))
            t = np.clip((s - 0.5) * 3.0 + 0.5, 0.0, 1.0)  # soft-edged bands
            rgb = c0 + t[:, None] * (c1 - c0)
        elif self.kind == "patches":
            d2 = ((p[:, None, :] - self.offset - self.sites[None]) ** 2).sum(axis=2)
            rgb = self.colors[np.argmin(d2, axis=1) % len(self.colors)]
        else:
            raise ValueError(f"unknown texture kind {self.kind!r}")
        fine = value_noise(q * 4.0 + 17.0, self.perm, self.values)
        return np.clip(rgb * (0.88 + 0.24 * fine)[:, None], 0.0, 1.0)


def _palette(rng: np.random.Generator, k: int) -> np.ndarray:
    """k colours (k, 3) with well-separated luminance: alternating dark and light, random hues."""
    hue = rng.uniform(0.0, 1.0) + np.arange(k) * rng.uniform(0.15, 0.45)
    light = np.where(np.arange(k) % 2 == 0, rng.uniform(0.15, 0.4), rng.uniform(0.6, 0.9))
    sat = rng.uniform(0.3, 0.8, k)
    # HSV-like: a cosine colour wheel around the grey of the given lightness.
    phase = 2.0 * np.pi * (hue[:, None] + np.array([0.0, 1.0 / 3.0, 2.0 / 3.0]))
    rgb = light[:, None] * (1.0 + sat[:, None] * 0.6 * np.cos(phase))
    return np.clip(rgb, 0.03, 0.97)


def random_texture(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray) -> SolidTexture:
    """A random texture for a surface whose bounding box is [lo, hi] (each (3,), metres)."""
    kind = TEXTURE_KINDS[int(rng.integers(len(TEXTURE_KINDS)))]
    k = 4 if kind == "patches" else 2
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    sites = np.zeros((0, 3))
    if kind == "patches":
        n_sites = int(rng.integers(8, 20))
        sites = rng.uniform(lo - 0.05, hi + 0.05, size=(n_sites, 3))
    return SolidTexture(
        kind=kind,
        colors=_palette(rng, k),
        scale=float(rng.uniform(0.05, 0.4)),
        direction=direction,
        offset=rng.uniform(0.0, 10.0, 3),
        perm=rng.permutation(_TABLE),
        values=rng.random(_TABLE),
        sites=sites,
    )


@dataclass(frozen=True, eq=False)
class Surface:
    """One textured surface: a name (``"floor"``, ``"box2"``…), its triangles and its texture.

    ``shininess`` (Blinn–Phong exponent) and ``specular`` (strength 0–1) drive the view-dependent
    highlights of the photometric model; ``furniture`` is False for the floor, ceiling and walls.
    """

    name: str
    mesh: Mesh
    texture: SolidTexture
    shininess: float
    specular: float
    furniture: bool


@dataclass(frozen=True, eq=False)
class Room:
    """A generated room (module docstring).

    Attributes:
        size: (3,) Lx, Ly, Lz in metres.
        surfaces: every surface; the mesh's part id of a triangle indexes this tuple.
        light: (3,) position (m) of the point light under the ceiling (shading and highlights).
        obstacles: (K, 2, 3) axis-aligned boxes (lo, hi) of the furniture, where a camera may not stand.
    """

    size: np.ndarray
    surfaces: tuple[Surface, ...]
    light: np.ndarray
    obstacles: np.ndarray

    @cached_property
    def mesh(self) -> Mesh:
        """All surfaces in one mesh; a triangle's ``part`` is its surface index."""
        return Mesh.concat([Mesh(s.mesh.vertices, s.mesh.triangles, k) for k, s in enumerate(self.surfaces)])

    @cached_property
    def triangle_normals(self) -> np.ndarray:
        """(F, 3) unit normals of :attr:`mesh`'s triangles (winding order; rendering ignores the sign)."""
        m = self.mesh
        a, b, c = (m.vertices[m.triangles[:, k]] for k in range(3))
        n = np.cross(b - a, c - a)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def free(self, position: np.ndarray, margin: float = 0.25) -> bool:
        """Whether a camera at ``position`` (3,) is ≥ ``margin`` m inside the walls and off the furniture."""
        p = np.asarray(position, dtype=np.float64)
        if np.any(p < margin) or np.any(p > self.size - margin):
            return False
        lo, hi = self.obstacles[:, 0] - margin, self.obstacles[:, 1] + margin
        return not bool(np.any(np.all((p >= lo) & (p <= hi), axis=1)))


def _quad(centre: np.ndarray, a: np.ndarray, b: np.ndarray) -> Mesh:
    """A rectangle centre ± a ± b (half-side vectors, m) as two triangles."""
    verts = np.array([centre - a - b, centre + a - b, centre + a + b, centre - a + b])
    return Mesh(verts, np.array([[0, 1, 2], [0, 2, 3]]), 0)


def _bounds(mesh: Mesh) -> np.ndarray:
    return np.array([mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)])


def _surface(rng: np.random.Generator, name: str, mesh: Mesh, *, furniture: bool) -> Surface:
    lo, hi = _bounds(mesh)
    return Surface(
        name,
        mesh,
        random_texture(rng, lo, hi),
        shininess=float(rng.uniform(15.0, 60.0)),
        specular=float(rng.uniform(0.3, 1.0)),
        furniture=furniture,
    )


def _shell(rng: np.random.Generator, size: np.ndarray) -> list[Surface]:
    lx, ly, lz = size
    ex, ey, ez = np.eye(3)
    c = size / 2
    quads = {
        "floor": _quad(np.array([c[0], c[1], 0.0]), ex * lx / 2, ey * ly / 2),
        "ceiling": _quad(np.array([c[0], c[1], lz]), ex * lx / 2, ey * ly / 2),
        "wall-y0": _quad(np.array([c[0], 0.0, c[2]]), ex * lx / 2, ez * lz / 2),
        "wall-y1": _quad(np.array([c[0], ly, c[2]]), ex * lx / 2, ez * lz / 2),
        "wall-x0": _quad(np.array([0.0, c[1], c[2]]), ey * ly / 2, ez * lz / 2),
        "wall-x1": _quad(np.array([lx, c[1], c[2]]), ey * ly / 2, ez * lz / 2),
    }
    return [_surface(rng, name, mesh, furniture=False) for name, mesh in quads.items()]


def _poster(rng: np.random.Generator, size: np.ndarray) -> Mesh:
    """A flat panel 1 cm in front of a random wall, 0.4–1.2 m wide, its centre 0.9–1.8 m high."""
    wall = int(rng.integers(4))
    axis = 0 if wall < 2 else 1  # walls x = 0 / x = Lx, then y = 0 / y = Ly
    along = 1 - axis
    w, h = rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.5)
    centre = np.zeros(3)
    centre[axis] = 0.01 if wall % 2 == 0 else size[axis] - 0.01
    centre[along] = rng.uniform(w + 0.2, size[along] - w - 0.2)
    centre[2] = min(rng.uniform(0.9, 1.8), size[2] - h - 0.1)
    a = np.zeros(3)
    a[along] = w
    return _quad(centre, a, np.array([0.0, 0.0, h]))


def _footprint(rng: np.random.Generator, size: np.ndarray, radius: float, taken: list[tuple]) -> np.ndarray:
    """A floor position (2,) for a piece of footprint ``radius`` (m), clear of the walls and the others."""
    xy = rng.uniform(radius + 0.05, size[:2] - radius - 0.05)
    for _ in range(30):
        if all(np.hypot(*(xy - c)) > radius + r + 0.1 for c, r in taken):
            break
        xy = rng.uniform(radius + 0.05, size[:2] - radius - 0.05)
    taken.append((xy, radius))
    return xy


def make_room(rng: np.random.Generator) -> Room:
    """A random room: shell, furniture and textures (module docstring); deterministic in ``rng``."""
    size = np.array([rng.uniform(3.5, 6.0), rng.uniform(3.0, 5.0), rng.uniform(2.4, 3.0)])
    surfaces = _shell(rng, size)
    obstacles: list[np.ndarray] = []
    taken: list[tuple] = []
    counts = {"box": 0, "cylinder": 0, "plane": 0}
    for _ in range(int(rng.integers(5, 10))):
        kind = ("box", "box", "cylinder", "plane")[int(rng.integers(4))]
        if kind == "box":
            half = (rng.uniform(0.15, 0.6), rng.uniform(0.15, 0.5), rng.uniform(0.15, 0.6))
            xy = _footprint(rng, size, float(np.hypot(half[0], half[1])), taken)
            R = axis_angle_rotation(np.array([0.0, 0.0, 1.0]), rng.uniform(0.0, np.pi))
            prim = Box(half, pose=make_transform(R, np.array([xy[0], xy[1], half[2]])))
            mesh = triangulate(prim)
        elif kind == "cylinder":
            radius, height = rng.uniform(0.1, 0.35), rng.uniform(0.3, 1.5)
            xy = _footprint(rng, size, radius, taken)
            prim = Cylinder(radius, height, pose=make_transform(None, np.array([xy[0], xy[1], height / 2])))
            mesh = triangulate(prim, segments=32)
        elif rng.random() < 0.5:
            mesh = _poster(rng, size)
        else:
            half = np.array([rng.uniform(0.25, 0.6), rng.uniform(0.2, 0.45)])
            xy = _footprint(rng, size, float(np.hypot(*half)), taken)
            R = axis_angle_rotation(np.array([0.0, 0.0, 1.0]), rng.uniform(0.0, np.pi))
            centre = np.array([xy[0], xy[1], rng.uniform(0.4, 1.1)])
            mesh = _quad(centre, R[:, 0] * half[0], R[:, 1] * half[1])
        name = f"{kind}{counts[kind]}"
        counts[kind] += 1
        surfaces.append(_surface(rng, name, mesh, furniture=True))
        lo, hi = _bounds(mesh)
        if kind != "plane" or np.ptp(mesh.vertices[:, 2]) < 1e-9:  # a poster on a wall blocks nobody
            obstacles.append(np.array([lo, hi]))
    light = np.array([size[0] * rng.uniform(0.3, 0.7), size[1] * rng.uniform(0.3, 0.7), size[2] - 0.1])
    return Room(size, tuple(surfaces), light, np.array(obstacles).reshape(-1, 2, 3))
