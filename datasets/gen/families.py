"""Procedural shapes without rotational symmetry, for synthetic registration pairs.

Three families, all built by :func:`make_shape`:

* ``primitives``: a box with a cylinder off one corner, a cone on one side and up to two extras
  (sphere, torus, small block), all of distinct sizes.
* ``furniture``: a table (unevenly placed legs, a drawer box on one side), a chair with a tilted back,
  or a shelf unit with uneven shelves, a back panel and one divider.
* ``rubble``: a height field with bumps and ridges on a sloping, curved trend, with box blocks on it.

Each family is a union of posed :mod:`~regbench.datasets.gen.primitives`; lengths are metres.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from regbench.datasets.gen.primitives import (
    Box,
    Cone,
    Cylinder,
    HeightField,
    HeightFn,
    Primitive,
    Shape,
    Sphere,
    Torus,
    positive,
)
from regbench.geometry import axis_angle_rotation, make_transform

FAMILIES: tuple[str, ...] = ("primitives", "furniture", "rubble")

_TWO_PI = 2.0 * np.pi
_Z = np.array([0.0, 0.0, 1.0])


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
    size = positive("size", size)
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
