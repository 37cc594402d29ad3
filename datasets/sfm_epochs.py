"""The ``sfm-epochs`` generator: SfM-like reconstructions of one procedural collapse site on several days.

**Site** (from ``SeedSequence(seed, spawn_key=(0,))``; metres, z up, centred on the origin, about
``site_size`` across; every length scales with ``s = site_size / 100``): a terrain height field — gentle
ground plus a collapsed building's rubble pile (a mound with bumps, up to ~10 s m high) — box blocks on the
pile, the building's standing remainder (a tower with balconies and a roof housing), three neighbouring
buildings, and cars and trucks parked on free ground.

**Epoch k** (k = 0, 1, …), like Surfside's daily drone surveys:

* dynamic edits: rubble removal — excavation m = 1…k (each from key (2, m)) lowers the pile in a disc and
  takes its blocks away, so removal accumulates; each vehicle stays, moves or is gone (key (1, k)).
* a survey of 9 cameras in a jittered 3×3 grid ~0.85·site_size above the site, looking down (key (1, k)).
* SfM-like sampling (key (3, k)): candidates uniform by area; hidden surfaces dropped (ground under
  buildings and vehicles, faces below the terrain, faces turned away from the nearest camera); the rest
  kept with weights for view angle, distance to the nearest camera ((h/d)²) and texture (rubble and blocks
  textured, ground and walls less), so the density is uneven. Noise along the ray from the camera has
  σ = noise·(d/h)², across it noise/8·(d/h) per axis; a fraction ``floaters`` of the points are floaters,
  pulled off the surface 2–25 % of the way towards the camera (label −1).
* a reconstruction offset T_k (epoch frame ← site frame): 1–3 s m of translation in a random direction and
  0.3–1.5° about a random axis through the site centre (Surfside's offsets averaged 2.2 m).

Pair ``f"e{j}-to-e{i}"``: source = epoch j, target = epoch i, T_gt = T_i · T_j⁻¹ (target ← source), ordered
by target, then source. Epoch k depends on seed, k, points, site_size, noise and floaters only — never on
``pairs`` or ``epochs``. Cloud labels follow the project's convention, 1 = a true surface point and −1 = a
floater (so relative-outlier metrics count the floaters); :meth:`SfMEpochsDataset.epoch` also gives each
point's class (:data:`CLASS_TERRAIN`, :data:`CLASS_STRUCTURE`, :data:`CLASS_BLOCK`, :data:`CLASS_VEHICLE`,
:data:`CLASS_FLOATER`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Dataset, Modality, hash_generator
from regbench.datasets.gen.primitives import Box, HeightField, Primitive, Shape
from regbench.datasets.options import MAX_PAIRS, WHY_PAIRS, ranged_option
from regbench.errors import PairLoadError
from regbench.geometry import (
    axis_angle_rotation,
    invert,
    make_transform,
    random_unit_vector,
    transform_points,
)
from regbench.types import Pair, PointCloud

__all__ = [
    "CLASS_BLOCK",
    "CLASS_FLOATER",
    "CLASS_STRUCTURE",
    "CLASS_TERRAIN",
    "CLASS_VEHICLE",
    "LABEL_FLOATER",
    "LABEL_SURFACE",
    "EpochCloud",
    "EpochState",
    "SfMEpochsDataset",
    "Site",
]

LABEL_SURFACE, LABEL_FLOATER = 1, -1
CLASS_FLOATER, CLASS_TERRAIN, CLASS_STRUCTURE, CLASS_BLOCK, CLASS_VEHICLE = -1, 0, 1, 2, 3
#: Sampling weight by class (terrain, structure, block, vehicle) for texture: SfM matches textured rubble
#: well, plain walls and asphalt poorly (the pile's terrain gets a bonus in :func:`_sample_epoch`).
_TEXTURE = np.array([0.4, 0.5, 1.0, 0.8])
_GRID = 121  # terrain grid vertices per side: cells of site_size / 120
_CACHE = 8  # epochs kept in memory (pairs are ordered by target, so a few suffice)
_NADIR = np.diag([1.0, -1.0, -1.0])  # camera axes (x right, y down, z forward) looking straight down
#: Most points per epoch: generating one takes about 2 KB per point (4 candidates per point, each with
#: its normal, ray, weights …; measured at 400000 points: 750 MiB for a pair's two epochs, 17 s).
MAX_POINTS = 1_000_000
WHY_POINTS = "generating an epoch takes about 2 KB per point: some 2 GiB at the limit"
#: Most epochs: the pairs grow as epochs², and epoch k replays the k excavations before it.
MAX_EPOCHS = 100
WHY_EPOCHS = "the pairs grow as epochs·(epochs − 1), and epoch k replays k excavations"


@dataclass(frozen=True, eq=False)
class Site:
    """The static site: terrain parameters, structures, blocks, vehicle sizes and parking poses (metres)."""

    size: float
    ground: np.ndarray  # (3, 4) sinusoids: amplitude, kx, ky, phase
    pile: np.ndarray  # (5,) centre x, y, half axes a, b, peak height
    bumps: np.ndarray  # (K, 4) x, y, amplitude, sigma
    structures: tuple[Box, ...]
    buildings: tuple[Box, ...]  # the structures standing on the ground (they hide the ground below)
    blocks: tuple[Box, ...]
    vehicles: np.ndarray  # (V, 3) half extents
    parking: np.ndarray  # (V, 3) x, y, yaw

    def pile_height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height (m) of the untouched rubble pile above the ground at (x, y) (arrays of one shape)."""
        shape, x, y = np.shape(x), np.ravel(x), np.ravel(y)
        cx, cy, a, b, peak = self.pile
        mask = np.clip(1.0 - ((x - cx) / a) ** 2 - ((y - cy) / b) ** 2, 0.0, None)
        z = peak * mask**2
        on = mask > 0  # the bumps live on the pile only: skip the rest of the site
        xo, yo, bumps = x[on], y[on], np.zeros(np.count_nonzero(on))
        for bx, by, amp, sig in self.bumps:
            bumps += amp * np.exp(-((xo - bx) ** 2 + (yo - by) ** 2) / (2 * sig**2))
        z[on] += mask[on] * bumps
        return z.reshape(shape)

    def height(self, x: np.ndarray, y: np.ndarray, digs: np.ndarray) -> np.ndarray:
        """Terrain height (m) at (x, y) after the excavations ``digs`` (K, 4)."""
        ground = sum(a * np.sin(kx * x + ky * y + p) for a, kx, ky, p in self.ground)
        return ground + self.pile_height(x, y) * _dig_factor(x, y, digs)


@dataclass(frozen=True, eq=False)
class EpochState:
    """What epoch k looks like: excavations (K, 4), present blocks, vehicle poses, cameras, offset."""

    index: int
    digs: np.ndarray  # (K, 4) x, y, radius, depth fraction
    blocks: tuple[int, ...]
    vehicles: dict[int, tuple[float, float, float]]  # vehicle → (x, y, yaw)
    cameras: np.ndarray  # (C, 3) site frame
    offset: np.ndarray  # (4, 4) epoch frame ← site frame

    def keys(self) -> set[tuple[Any, ...]]:
        """Identities of the surfaces present: a key absent from another epoch marks a changed surface."""
        return {("block", b) for b in self.blocks} | {("vehicle", v, *p) for v, p in self.vehicles.items()}


@dataclass(frozen=True, eq=False)
class EpochCloud:
    """One generated epoch.

    Attributes:
        cloud: the reconstruction, (n,3) metres in the epoch's frame; labels 1 surface, −1 floater.
        classes: (n,) class of each point (``CLASS_*``).
        clean: (n,3) noise-free surface positions in the site frame (a floater: the point it left).
        rays: (n,3) unit viewing rays (camera → point) in the site frame.
        element: (n,) index into ``keys`` of each point's surface, −1 for floaters.
        keys: surface identities (``("terrain",)``, ``("structure", s)``, ``("block", b)``, …).
        state: the epoch's edits, cameras and offset.
    """

    cloud: PointCloud
    classes: np.ndarray
    clean: np.ndarray
    rays: np.ndarray
    element: np.ndarray
    keys: tuple[tuple[Any, ...], ...]
    state: EpochState


def _dig_factor(x: np.ndarray, y: np.ndarray, digs: np.ndarray) -> np.ndarray:
    """Π_m (1 − depth_m·w_m): w = 1 inside half the radius, a cos² fall-off to 0 at the radius."""
    f = np.ones(np.shape(x))
    for dx, dy, r, depth in digs:
        rho = np.hypot(x - dx, y - dy) / r
        w = np.where(rho < 0.5, 1.0, np.cos(np.clip(rho - 0.5, 0.0, 0.5) * np.pi) ** 2)
        f = f * (1.0 - depth * w)
    return f


def _box(half: Sequence[float], x: float, y: float, z: float, R: np.ndarray | None = None) -> Box:
    return Box(tuple(float(h) for h in half), bottom=False, pose=make_transform(R, np.array([x, y, z])))


def _yaw(angle: float) -> np.ndarray:
    return axis_angle_rotation(np.array([0.0, 0.0, 1.0]), angle)


def _in_footprints(xy: np.ndarray, boxes: Sequence[Box], margin: float = 0.0) -> np.ndarray:
    """(N,) whether points (N,2) lie inside the xy footprint of any yaw-only box (grown by ``margin``)."""
    inside = np.zeros(len(xy), dtype=bool)
    for box in boxes:
        local = (xy - box.pose[:2, 3]) @ box.pose[:2, :2]
        half = np.array(box.half_extents[:2]) + margin
        inside |= np.all(np.abs(local) < half, axis=1)
    return inside


def _free_spot(site: Site, rng: np.random.Generator) -> tuple[float, float, float]:
    """A random (x, y, yaw) on open ground: off the pile and clear of the buildings."""
    cx, cy, a, b, _ = site.pile
    for _ in range(200):
        x, y = rng.uniform(-0.45, 0.45, 2) * site.size
        if ((x - cx) / a) ** 2 + ((y - cy) / b) ** 2 > 1.3 and not _in_footprints(
            np.array([[x, y]]), site.buildings, 0.04 * site.size
        )[0]:
            break
    return float(x), float(y), float(rng.uniform(0, 2 * np.pi))


def _make_site(size: float, rng: np.random.Generator) -> Site:
    """The static site of extent ``size`` (m); layout in the module docstring."""
    s = size / 100.0
    u = rng.uniform
    theta, wavenumber = u(0, 2 * np.pi, 3), 2 * np.pi / (u(30, 80, 3) * s)
    ground = np.column_stack(
        [u(0.1, 0.3, 3) * s, wavenumber * np.cos(theta), wavenumber * np.sin(theta), u(0, 2 * np.pi, 3)]
    )
    a, b = u(18, 22) * s, u(14, 18) * s
    pile = np.array([-8 * s + u(-2, 2) * s, u(-3, 3) * s, a, b, u(7, 10) * s])
    phi, rad = u(0, 2 * np.pi, 40), 0.85 * np.sqrt(u(0, 1, 40))
    bumps = np.column_stack(
        [
            pile[0] + a * rad * np.cos(phi),
            pile[1] + b * rad * np.sin(phi),
            u(0.5, 2.5, 40) * s,
            u(1.5, 4.0, 40) * s,
        ]
    )
    site = Site(size, ground, pile, bumps, (), (), (), np.empty((0, 3)), np.empty((0, 3)))
    digs0 = np.empty((0, 4))

    def on_ground(x: float, y: float, hz: float) -> float:
        return float(site.height(np.array(x), np.array(y), digs0)) + hz

    # The standing remainder of the building, against the pile's +x side, with balconies and a roof box.
    hx, hy, hz = u(5, 7) * s, u(12, 16) * s, u(12, 18) * s
    tx, ty = pile[0] + a + hx + 1.0 * s, pile[1] + u(-5, 5) * s
    structures = [_box((hx, hy, hz), tx, ty, on_ground(tx, ty, hz))]
    buildings = [structures[0]]
    base = structures[0].pose[2, 3] - hz
    for floor in rng.choice(np.arange(2, int(2 * hz / (3 * s)) - 1), size=4, replace=False):
        structures.append(_box((0.8 * hx, 0.9 * s, 0.12 * s), tx, ty + hy + 0.9 * s, base + 3 * s * floor))
    structures.append(
        _box((2 * s, 3 * s, 1.5 * s), tx + u(-2, 2) * s, ty + u(-6, 6) * s, base + 2 * hz + 1.5 * s)
    )
    # Three neighbours in three of the four corners.
    for corner in rng.choice(4, size=3, replace=False):
        half = (u(4, 8) * s, u(4, 8) * s, u(2, 5) * s)
        x, y = (np.array([corner % 2, corner // 2]) * 2 - 1) * 0.37 * size + u(-2, 2, 2) * s
        buildings.append(_box(half, x, y, on_ground(x, y, half[2]), _yaw(u(-0.2, 0.2))))
        structures.append(buildings[-1])
    blocks = []
    for _ in range(int(rng.integers(8, 15))):
        half = np.sort(u(0.6, 2.5, 3))[::-1] * s  # flattest side down, as blocks come to rest
        phi, rad = u(0, 2 * np.pi), 0.75 * np.sqrt(u(0, 1))
        x, y = pile[0] + a * rad * np.cos(phi), pile[1] + b * rad * np.sin(phi)
        R = axis_angle_rotation(np.array([np.cos(phi), np.sin(phi), 0.0]), u(0, 0.45)) @ _yaw(u(0, 2 * np.pi))
        blocks.append(_box(half, x, y, on_ground(x, y, 0.6 * half[2]), R))  # sunk 40 % into the rubble
    n_cars, n_trucks = int(rng.integers(5, 9)), int(rng.integers(1, 4))
    vehicles = np.array([[2.3, 0.95, 0.75]] * n_cars + [[4.0, 1.25, 1.6]] * n_trucks) * s
    parts = (tuple(structures), tuple(buildings), tuple(blocks), vehicles)
    site = Site(size, ground, pile, bumps, *parts, np.empty((0, 3)))
    parking = np.array([_free_spot(site, rng) for _ in vehicles])
    return Site(size, ground, pile, bumps, *parts, parking)


def _make_state(site: Site, k: int, seed: int) -> EpochState:
    """Epoch k's edits (excavations 1…k, vehicles), survey cameras and reconstruction offset."""
    s, size = site.size / 100.0, site.size
    digs = []
    for m in range(1, k + 1):  # excavation m happens before epoch m and stays
        g = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2, m)))
        phi, rad = g.uniform(0, 2 * np.pi), 0.7 * np.sqrt(g.random())
        cx, cy, a, b, _ = site.pile
        digs.append(
            [
                cx + a * rad * np.cos(phi),
                cy + b * rad * np.sin(phi),
                g.uniform(6, 10) * s,
                g.uniform(0.4, 0.8),
            ]
        )
    digs_arr = np.array(digs).reshape(-1, 4)
    kept = tuple(
        i
        for i, blk in enumerate(site.blocks)
        if not np.any(np.hypot(*(blk.pose[:2, 3, None] - digs_arr[:, :2].T)) < digs_arr[:, 2])
    )
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1, k)))
    vehicles = {}
    for v, pose in enumerate(site.parking):
        u = rng.random()
        if u < 0.55:
            vehicles[v] = tuple(float(p) for p in pose)
        elif u < 0.8:
            vehicles[v] = _free_spot(site, rng)
    grid = np.array([(x, y) for x in (-0.3, 0.0, 0.3) for y in (-0.3, 0.0, 0.3)]) * size
    cameras = np.column_stack(
        [grid + rng.normal(0, 0.02 * size, grid.shape), rng.normal(0.85, 0.01, 9) * size]
    )
    R = axis_angle_rotation(random_unit_vector(rng), np.radians(rng.uniform(0.3, 1.5)))
    offset = make_transform(R, random_unit_vector(rng) * rng.uniform(1.0, 3.0) * s)
    return EpochState(k, digs_arr, kept, vehicles, cameras, offset)


def _sample_epoch(
    site: Site, state: EpochState, n: int, noise: float, floaters: float, seed: int
) -> EpochCloud:
    """n SfM-like points of the site as it is in ``state`` (module docstring), floaters included."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(3, state.index)))
    size, digs = site.size, state.digs
    X, Y = np.meshgrid(*(np.linspace(-size / 2, size / 2, _GRID),) * 2)
    parts: list[tuple[Primitive, tuple[Any, ...], int]] = [
        (HeightField((size / 2, size / 2), site.height(X, Y, digs)), ("terrain",), CLASS_TERRAIN)
    ]
    parts += [(box, ("structure", i), CLASS_STRUCTURE) for i, box in enumerate(site.structures)]
    parts += [(site.blocks[b], ("block", b), CLASS_BLOCK) for b in state.blocks]
    cars = []
    for v, (x, y, yaw) in state.vehicles.items():
        z = float(site.height(np.array(x), np.array(y), digs)) + site.vehicles[v][2]
        cars.append(_box(site.vehicles[v], x, y, z, _yaw(yaw)))
        parts.append((cars[-1], ("vehicle", v, x, y, yaw), CLASS_VEHICLE))
    prims, keys, labels = zip(*parts, strict=True)
    n_float = round(floaters * n)
    n_surf = n - n_float
    pts, nrm, prim = Shape("sfm-site", prims).sample_with_index(4 * n_surf, rng)
    lab = np.array(labels)[prim]
    cams = state.cameras
    nearest = np.argmin(((pts[:, None, :] - cams[None]) ** 2).sum(-1), axis=1)
    ray = pts - cams[nearest]
    dist = np.linalg.norm(ray, axis=1)
    ray /= dist[:, None]
    facing = -(nrm * ray).sum(1)
    h = float(np.median(cams[:, 2]))
    weight = np.where(facing > 0, 0.25 + 0.75 * facing, 0.0) * (h / dist) ** 2 * _TEXTURE[lab]
    terrain = lab == CLASS_TERRAIN
    rubble = np.clip(site.pile_height(pts[:, 0], pts[:, 1]) / (2.0 * size / 100), 0.0, 1.0)
    weight[terrain] *= 1.0 + 1.5 * rubble[terrain]  # the pile is textured, the plain ground is not
    hidden = terrain & _in_footprints(pts[:, :2], (*site.buildings, *cars))
    above = pts[~terrain]
    hidden[~terrain] = above[:, 2] < site.height(above[:, 0], above[:, 1], digs)
    weight[hidden] = 0.0
    # Weighted sampling without replacement (Efraimidis–Spirakis): keep the n_surf largest u^(1/w).
    score = np.log(rng.random(len(pts))) / np.maximum(weight, 1e-300)
    take = np.argpartition(-score, n_surf - 1)[:n_surf]
    clean, ray, dist, elem, lab = pts[take], ray[take], dist[take], prim[take], lab[take]
    helper = np.where(np.abs(ray[:, 2:3]) > 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    e1 = np.cross(ray, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(ray, e1)
    z = rng.standard_normal((n_surf, 3))
    along, across = noise * (dist / h) ** 2, noise / 8 * dist / h
    noisy = clean + ray * (z[:, :1] * along[:, None]) + (e1 * z[:, 1:2] + e2 * z[:, 2:3]) * across[:, None]
    src = rng.integers(0, n_surf, n_float)  # floaters: pulled off random surface points towards the camera
    pull = rng.uniform(0.02, 0.25, n_float)[:, None] * dist[src, None]
    floating = clean[src] - ray[src] * pull + rng.normal(0.0, noise, (n_float, 3))
    order = rng.permutation(n)
    cloud = PointCloud(
        transform_points(state.offset, np.vstack([noisy, floating]))[order],
        labels=np.concatenate([np.full(n_surf, LABEL_SURFACE), np.full(n_float, LABEL_FLOATER)])[order],
    )
    return EpochCloud(
        cloud,
        np.concatenate([lab, np.full(n_float, CLASS_FLOATER)])[order],
        np.vstack([clean, clean[src]])[order],
        np.vstack([ray, ray[src]])[order],
        np.concatenate([elem, np.full(n_float, -1)])[order],
        keys,
        state,
    )


def _option(name: str, value: object, **bounds: Any) -> Any:
    return ranged_option("sfm-epochs", name, value, **bounds)


class SfMEpochsDataset(Dataset):
    """Every ordered pair of ``epochs`` generated SfM epochs of one site (module docstring).

    Options:
        pairs: use the first ``pairs`` pairs (default: all epochs·(epochs − 1)).
        points: points per cloud (default 20000), floaters included.
        seed: generator seed (≥ 0).
        epochs: number of epochs (default 5: 20 ordered pairs, as Surfside's).
        site_size: site extent in metres (default 100).
        noise: σ along the viewing ray at the flight altitude in metres (default 0.002·site_size).
        floaters: fraction of points that are floaters (default 0.03).
    """

    name: ClassVar[str] = "sfm-epochs"
    modality: ClassVar[Modality] = "sfm"
    version: ClassVar[str] = "1"
    samples_points: ClassVar[bool] = True
    default_success: ClassVar[str] = "surfside"
    default_perturbation: ClassVar[str] = ""

    def __init__(
        self,
        *,
        pairs: int | None = None,
        points: int | None = None,
        seed: int = 0,
        epochs: int = 5,
        site_size: float = 100.0,
        noise: float | None = None,
        floaters: float = 0.03,
    ) -> None:
        n_points = _option(
            "points",
            20000 if points is None else points,
            integer=True,
            low=100,
            at_most=MAX_POINTS,
            why=WHY_POINTS,
        )
        super().__init__(pairs=pairs, points=n_points, seed=_option("seed", seed, integer=True))
        self.n_points = n_points
        self.epochs = _option("epochs", epochs, integer=True, low=2, at_most=MAX_EPOCHS, why=WHY_EPOCHS)
        self.site_size = _option("site_size", site_size, low=1e-3)
        self.noise = _option("noise", 0.002 * self.site_size if noise is None else noise)
        self.floaters = _option("floaters", floaters, high=0.5)
        ids = [f"e{j}-to-e{i}" for i in range(self.epochs) for j in range(self.epochs) if i != j]
        if pairs is not None:
            ids = ids[: _option("pairs", pairs, integer=True, low=1, at_most=MAX_PAIRS, why=WHY_PAIRS)]
        self._ids = ids
        self._site: Site | None = None
        self._cache: dict[int, EpochCloud] = {}

    def site(self) -> Site:
        """The static site, drawn from ``SeedSequence(seed, spawn_key=(0,))`` on first use."""
        if self._site is None:
            rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(0,)))
            self._site = _make_site(self.site_size, rng)
        return self._site

    def epoch(self, k: int) -> EpochCloud:
        """Epoch ``k`` (0-based), generated on first use and kept in a small cache."""
        if k not in self._cache:
            if len(self._cache) >= _CACHE:
                self._cache.pop(next(iter(self._cache)))
            state = _make_state(self.site(), k, self.seed)
            self._cache[k] = _sample_epoch(
                self.site(), state, self.n_points, self.noise, self.floaters, self.seed
            )
        return self._cache[k]

    def pair_ids(self) -> Sequence[str]:
        return self._ids

    def load(self, pair_id: str) -> Pair:
        """Pair ``"e{j}-to-e{i}"``: epoch j onto epoch i with T_gt = T_i · T_j⁻¹."""
        if pair_id not in self._ids:
            raise PairLoadError(
                f"sfm-epochs: unknown pair id {pair_id!r}; ids look like 'e1-to-e0'", field="pair_id"
            )
        j, i = (int(part.removeprefix("e")) for part in pair_id.split("-to-"))
        src, tgt = self.epoch(j), self.epoch(i)
        changed = _changed(self.site(), src, tgt)
        surface = src.element >= 0
        meta = {
            "source_epoch": j,
            "target_epoch": i,
            "n_floaters": int(np.count_nonzero(~surface)),
            "n_floaters_target": int(np.count_nonzero(tgt.element < 0)),
            "changed_fraction": float(changed[surface].mean()),
            "site_size": self.site_size,
        }
        extras = {"source_cameras": _cameras(src), "target_cameras": _cameras(tgt)}
        T_gt = tgt.state.offset @ invert(src.state.offset)
        return Pair(pair_id, src.cloud, tgt.cloud, T_gt=T_gt, meta=meta, extras=extras)

    def default_tau(self) -> float:
        """τ = 1 % of the site size at 20000 points, scaled with the point spacing (∝ 1/√points), metres."""
        return 0.01 * self.site_size * math.sqrt(20000 / self.n_points)

    def input_hash(self) -> str:
        # ``pairs`` and ``epochs`` are left out: epoch k is the same whatever either is.
        return hash_generator(
            self.name,
            self.version,
            seed=self.seed,
            points=self.n_points,
            site_size=self.site_size,
            noise=self.noise,
            floaters=self.floaters,
        )

    def options(self) -> dict[str, Any]:
        return {
            **super().options(),
            "epochs": self.epochs,
            "site_size": self.site_size,
            "noise": self.noise,
            "floaters": self.floaters,
        }


def _changed(site: Site, src: EpochCloud, tgt: EpochCloud) -> np.ndarray:
    """(n,) whether each point of ``src`` lies on a surface that ``tgt`` does not share.

    Structures never change; a block or vehicle (at its pose) changes when the target lacks it; terrain
    changes where the rubble removed differs between the epochs by more than 0.5 s m.
    """
    target_keys = tgt.state.keys()
    changed = np.zeros(len(src.element), dtype=bool)
    for index, key in enumerate(src.keys[1:], start=1):
        changed[src.element == index] = key[0] != "structure" and key not in target_keys
    terrain = src.element == 0
    x, y = src.clean[terrain, 0], src.clean[terrain, 1]
    lowered = site.pile_height(x, y) * np.abs(
        _dig_factor(x, y, src.state.digs) - _dig_factor(x, y, tgt.state.digs)
    )
    changed[terrain] = lowered > 0.005 * site.size
    return changed


def _cameras(epoch: EpochCloud) -> list[dict[str, Any]]:
    """The survey's cameras in the epoch's frame: name, camera-to-world T_world_cam (4,4), position (3,)."""
    out = []
    for c, position in enumerate(epoch.state.cameras):
        T = epoch.state.offset @ make_transform(_NADIR, position)
        out.append({"name": f"cam{c:02d}", "T_world_cam": T, "position": T[:3, 3].copy()})
    return out
