"""The ``gs-scenes`` generator: 3DGS-like reconstructions of the ``sfm-epochs`` collapse site, with
per-point ground-truth classes for measuring a cleaning (docs/algorithms.md §9).

Each epoch k of the ``sfm-epochs`` site (same seed, site and edits) becomes one 3DGS-like cloud:

* **primary**: the epoch's SfM-like surface points (terrain, structures, blocks, vehicles);
* **floater**: a fraction ``floaters`` of the points: half are the epoch's isolated floaters, pulled off
  surfaces towards the cameras; half hang in dense clumps of 20–60 points 15–60 % of the way up to a
  camera, the blobs a 3DGS trainer leaves in front of its cameras (dense enough to pass a density test);
* **sky**: sparse, large Gaussians on a far partial sphere (1.5–2.5 × site_size, elevation 5–50°), the
  background a 3DGS trainer fits to the sky (``sky``);
* **ceiling**: a thin layer of 4–6 dense patches 4–8 s m (or ``ceiling_rise`` m) above the tallest
  structure (s = site_size / 100), joined to the tower's roof by three haze strands (``ceiling``): the
  "cloud-like noise above the subject" the seed strips; through the strands it belongs to the scene's
  connected component.

Per class the Gaussians get their own opacity (Beta: primary mean 0.8, isolated floaters 0.23, clumped
ones 0.62, sky 0.44, ceiling 0.55), scale (log-normal around the point spacing: primary flat, floaters
isotropic, sky ~8×, ceiling 3× and flat), a random rotation, an SH colour (``f_dc``, degree-1
``f_rest``). Attributes follow :mod:`regbench.gaussians`; ``gs_class`` holds the class, and ``labels``
is 1 primary / −1 noise (so the relative-outlier metrics count all noise). ``plain=true`` drops every
3DGS attribute but ``gs_class``: a plain SfM cloud for the 5-feature variant.

Frames: an unreferenced reconstruction's "up" is only roughly z, so each epoch's frame is the
``sfm-epochs`` epoch frame turned by ``tilt`` degrees about a random horizontal axis through the site
centre (key (11, k)); T_gt = F_i · F_j⁻¹ as in ``sfm-epochs``. Camera centres are in ``extras``
(``source_cameras``/``target_cameras``, each ``{"name", "position", "T_world_cam"}``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Dataset, Modality, hash_generator
from regbench.datasets.io.gaussians_ply import write_gaussians_ply
from regbench.datasets.options import MAX_PAIRS, WHY_PAIRS, ranged_option
from regbench.datasets.sfm_epochs import (
    CLASS_FLOATER,
    MAX_EPOCHS,
    MAX_POINTS,
    WHY_EPOCHS,
    WHY_POINTS,
    SfMEpochsDataset,
)
from regbench.errors import ConfigError, PairLoadError
from regbench.gaussians import (
    CEILING,
    F_DC,
    F_REST,
    FLOATER,
    GS_CLASS,
    OPACITY,
    PRIMARY,
    ROTATION,
    SCALE,
    SKY,
    dc_from_color,
)
from regbench.geometry import axis_angle_rotation, invert, make_transform, transform_points
from regbench.types import Pair, PointCloud

__all__ = ["GSEpoch", "GSScenesDataset"]

#: Opacity Beta(a, b) per class.
_OPACITY = {PRIMARY: (6.0, 1.5), FLOATER: (1.5, 5.0), SKY: (2.0, 2.5), CEILING: (3.0, 2.5)}
#: Base colour per sfm-epochs surface class (terrain, structure, block, vehicle) and per noise class.
_SURFACE_RGB = np.array([[0.45, 0.42, 0.36], [0.70, 0.68, 0.64], [0.55, 0.50, 0.44], [0.30, 0.35, 0.55]])
_NOISE_RGB = {SKY: (0.62, 0.76, 0.95), CEILING: (0.85, 0.86, 0.88)}
_SH_REST = 9  # degree-1 SH: 3 coefficients × 3 channels
_CLUMP = -2  # marks clumped floaters: opaque blobs, Beta(4, 2.5) opacity and isotropic splats


@dataclass(frozen=True, eq=False)
class GSEpoch:
    """One generated epoch: the cloud (its frame F_k), F_k (4,4, frame ← site) and cameras (C,3) in it."""

    cloud: PointCloud
    frame: np.ndarray
    cameras: np.ndarray


class GSScenesDataset(Dataset):
    """Every ordered pair of ``epochs`` 3DGS-like epochs of one site (module docstring).

    Options:
        pairs: use the first ``pairs`` pairs (default all epochs·(epochs − 1)).
        points: points per cloud, noise included (default 30000).
        seed: generator seed (≥ 0); the site is ``sfm-epochs``' of that seed.
        epochs: number of epochs (default 3).
        site_size: site extent in metres (default 100).
        noise: SfM noise σ in metres (default 0.002·site_size).
        floaters, sky, ceiling: fractions of the points in each noise class (defaults 0.10, 0.03, 0.05).
        tilt: degrees between an epoch's z axis and the true up (default 5).
        plain: a plain SfM cloud (no opacity, scale, rotation, SH) instead of a 3DGS export.
        ceiling_rise: height of the ceiling layer above the tallest structure in metres (default a
            uniform draw of 4–8 % of site_size per epoch); real haze layers sit anywhere above a scene.
    """

    name: ClassVar[str] = "gs-scenes"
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
        epochs: int = 3,
        site_size: float = 100.0,
        noise: float | None = None,
        floaters: float = 0.10,
        sky: float = 0.03,
        ceiling: float = 0.05,
        tilt: float = 5.0,
        plain: bool = False,
        ceiling_rise: float | None = None,
    ) -> None:
        # Checked here, under this dataset's name, before sfm-epochs (which makes the surface) sees them.
        n_points = _opt(
            "points",
            30000 if points is None else points,
            integer=True,
            low=500,
            at_most=MAX_POINTS,
            why=WHY_POINTS,
        )
        epochs = _opt("epochs", epochs, integer=True, low=2, at_most=MAX_EPOCHS, why=WHY_EPOCHS)
        site_size = _opt("site_size", site_size, low=1e-3)
        noise = None if noise is None else _opt("noise", noise)
        super().__init__(pairs=pairs, points=n_points, seed=_opt("seed", seed, integer=True))
        self.n_points = n_points
        self.fractions = {
            FLOATER: _opt("floaters", floaters, high=0.6),
            SKY: _opt("sky", sky, high=0.3),
            CEILING: _opt("ceiling", ceiling, high=0.3),
        }
        if sum(self.fractions.values()) >= 0.8:
            raise ConfigError("gs-scenes: floaters + sky + ceiling must stay below 0.8 of the points")
        self.tilt = _opt("tilt", tilt, high=45.0)
        self.ceiling_rise = None if ceiling_rise is None else _opt("ceiling_rise", ceiling_rise, low=1e-3)
        if not isinstance(plain, bool):
            raise ConfigError(f"gs-scenes: plain must be true or false, got {plain!r}")
        self.plain = plain
        self.n_noise = {c: round(f * n_points) for c, f in self.fractions.items()}
        self.n_clumped = self.n_noise[FLOATER] // 2
        n_sfm = n_points - self.n_noise[SKY] - self.n_noise[CEILING] - self.n_clumped
        isolated = (self.n_noise[FLOATER] - self.n_clumped) / n_sfm
        if isolated >= 0.5:
            raise ConfigError(
                f"gs-scenes: floaters {self.fractions[FLOATER]:g} with sky and ceiling leave "
                f"{isolated:.2f} of the surface cloud isolated floaters, over 0.5",
                hint="lower floaters, sky or ceiling",
            )
        # The sfm-epochs generator makes the surface points and the isolated floaters.
        try:
            self._sfm = SfMEpochsDataset(
                points=n_sfm,
                seed=self.seed,
                epochs=epochs,
                site_size=site_size,
                noise=noise,
                floaters=isolated,
            )
        except ConfigError as exc:  # an option checked there only: it is still this dataset's
            raise ConfigError(exc.message.replace("sfm-epochs:", "gs-scenes:", 1), hint=exc.hint) from None
        self.epochs, self.site_size, self.noise = self._sfm.epochs, self._sfm.site_size, self._sfm.noise
        ids = list(self._sfm.pair_ids())
        if pairs is not None:
            ids = ids[: _opt("pairs", pairs, integer=True, low=1, at_most=MAX_PAIRS, why=WHY_PAIRS)]
        self._ids = ids
        self._cache: dict[int, GSEpoch] = {}

    def epoch(self, k: int) -> GSEpoch:
        """Epoch ``k`` (0-based), generated on first use (a few are cached)."""
        if k not in self._cache:
            if len(self._cache) >= 4:
                self._cache.pop(next(iter(self._cache)))
            self._cache[k] = self._make_epoch(k)
        return self._cache[k]

    def _make_epoch(self, k: int) -> GSEpoch:
        base = self._sfm.epoch(k)
        site, s = self._sfm.site(), self.site_size / 100.0
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(10, k)))
        cams = base.state.cameras
        sky = _sky_points(self.n_noise[SKY], self.site_size, rng)
        tops = [b.pose[2, 3] + b.half_extents[2] for b in site.structures]
        tower = site.structures[int(np.argmax(tops))]
        ceiling = _ceiling_points(
            self.n_noise[CEILING], self.site_size, tower, max(tops), s, rng, rise=self.ceiling_rise
        )
        clumps = _floater_clumps(self.n_clumped, cams, self.site_size, s, rng)
        # Epoch frame F_k = tilt · offset (the sfm-epochs cloud is already in the offset frame).
        g = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(11, k)))
        phi = g.uniform(0, 2 * np.pi)
        tilt = axis_angle_rotation(np.array([np.cos(phi), np.sin(phi), 0.0]), np.radians(self.tilt))
        frame = make_transform(tilt) @ base.state.offset
        surface = np.asarray(base.classes)
        classes = np.concatenate(
            [
                np.where(surface == CLASS_FLOATER, FLOATER, PRIMARY),
                np.full(len(sky), SKY),
                np.full(len(ceiling), CEILING),
                np.full(len(clumps), FLOATER),
            ]
        )
        points = np.vstack(
            [
                transform_points(make_transform(tilt), base.cloud.points),
                transform_points(frame, np.vstack([sky, ceiling, clumps])),
            ]
        )
        order = rng.permutation(len(points))
        points, classes = points[order], classes[order]
        surface_kind = np.concatenate(
            [surface, np.full(len(sky) + len(ceiling), -1), np.full(len(clumps), _CLUMP)]
        )[order]
        spacing = self.site_size / math.sqrt(self.n_points) * 0.7
        attributes: dict[str, np.ndarray] = {GS_CLASS: classes}
        if not self.plain:
            attributes |= _gaussian_attributes(classes, surface_kind, spacing, rng)
        cloud = PointCloud(points, labels=np.where(classes == PRIMARY, 1, -1), attributes=attributes)
        if self.plain:
            cloud = PointCloud(
                points, colors=_colors(classes, surface_kind, rng), labels=cloud.labels, attributes=attributes
            )
        return GSEpoch(cloud, frame, transform_points(frame, cams))

    def pair_ids(self) -> Sequence[str]:
        return self._ids

    def load(self, pair_id: str) -> Pair:
        """Pair ``"e{j}-to-e{i}"``: epoch j onto epoch i with T_gt = F_i · F_j⁻¹."""
        if pair_id not in self._ids:
            raise PairLoadError(
                f"gs-scenes: unknown pair id {pair_id!r}; ids look like 'e1-to-e0'", field="pair_id"
            )
        j, i = (int(part.removeprefix("e")) for part in pair_id.split("-to-"))
        src, tgt = self.epoch(j), self.epoch(i)
        meta: dict[str, Any] = {
            "source_epoch": j,
            "target_epoch": i,
            "site_size": self.site_size,
            "plain": self.plain,
        }
        for side, ep in (("source", src), ("target", tgt)):
            cls = ep.cloud.attributes[GS_CLASS]
            meta[f"noise_fraction_{side}"] = float(np.mean(cls != PRIMARY))
        extras = {"source_cameras": _camera_dicts(src.cameras), "target_cameras": _camera_dicts(tgt.cameras)}
        T_gt = tgt.frame @ invert(src.frame)
        return Pair(pair_id, src.cloud, tgt.cloud, T_gt=T_gt, meta=meta, extras=extras)

    def write_epoch(self, k: int, path: Path | str) -> None:
        """Write epoch ``k`` as a 3DGS PLY (with its ``gs_class`` column)."""
        write_gaussians_ply(path, self.epoch(k).cloud)

    def default_tau(self) -> float:
        """τ = 1 % of the site size at 20000 points, scaled with the spacing (∝ 1/√points), metres."""
        return 0.01 * self.site_size * math.sqrt(20000 / self.n_points)

    def input_hash(self) -> str:
        return hash_generator(
            self.name,
            self.version,
            seed=self.seed,
            points=self.n_points,
            site_size=self.site_size,
            noise=self.noise,
            fractions={str(k): v for k, v in self.fractions.items()},
            tilt=self.tilt,
            plain=self.plain,
            # only when set, so the default scenes keep their hash
            **({} if self.ceiling_rise is None else {"ceiling_rise": self.ceiling_rise}),
        )

    def options(self) -> dict[str, Any]:
        return {
            **super().options(),
            "epochs": self.epochs,
            "site_size": self.site_size,
            "noise": self.noise,
            "floaters": self.fractions[FLOATER],
            "sky": self.fractions[SKY],
            "ceiling": self.fractions[CEILING],
            "tilt": self.tilt,
            "plain": self.plain,
            "ceiling_rise": self.ceiling_rise,
        }


def _opt(name: str, value: object, **bounds: Any) -> Any:
    return ranged_option("gs-scenes", name, value, **bounds)


def _sky_points(n: int, size: float, rng: np.random.Generator) -> np.ndarray:
    """(n,3) site-frame points on a far partial sphere around the site centre (radius 1.5–2.5·size)."""
    az = rng.uniform(0, 2 * np.pi, n)
    el = np.radians(rng.uniform(5, 50, n))
    r = rng.uniform(1.5, 2.5, n) * size
    return np.column_stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)])


def _ceiling_points(
    n: int,
    size: float,
    tower: Any,
    top: float,
    s: float,
    rng: np.random.Generator,
    *,
    rise: float | None = None,
) -> np.ndarray:
    """(n,3) a patchy layer ``rise`` m (default a uniform 4–8 s m) above ``top`` (4–6 discs of radius
    5–9 s m, one over the tower) plus three haze strands (2 % of the points) from the tower's roof up to
    it."""
    if n == 0:
        return np.empty((0, 3))
    height = top + rng.uniform(4, 8) * s  # drawn either way: the stream stays the same
    if rise is not None:
        height = top + rise
    n_strand = max(3, n // 50)
    n_layer = n - n_strand
    k = int(rng.integers(4, 7))
    centres = rng.uniform(-0.25, 0.25, (k, 2)) * size
    centres[0] = tower.pose[:2, 3]  # one patch sits over the tower, where the strands end
    radii = rng.uniform(5, 9, k) * s
    which = rng.choice(k, n_layer, p=radii**2 / np.sum(radii**2))  # uniform density over the patches
    ang, rad = rng.uniform(0, 2 * np.pi, n_layer), radii[which] * np.sqrt(rng.random(n_layer))
    xy = centres[which] + np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])
    wave = 0.8 * s * np.sin(xy[:, 0] / (7 * s)) * np.cos(xy[:, 1] / (9 * s))
    layer = np.column_stack([xy, height + wave + rng.normal(0, 0.15 * s, n_layer)])
    roof = tower.pose[2, 3] + tower.half_extents[2]
    feet = tower.pose[:2, 3] + rng.uniform(-0.4, 0.4, (3, 2)) * np.array(tower.half_extents[:2])
    foot = feet[rng.integers(0, 3, n_strand)]
    z = rng.uniform(roof, height, n_strand)
    strands = np.column_stack([foot + rng.normal(0, 0.1 * s, (n_strand, 2)), z])
    return np.vstack([layer, strands])


def _floater_clumps(
    n: int, cameras: np.ndarray, size: float, s: float, rng: np.random.Generator
) -> np.ndarray:
    """(n,3) floaters in dense clumps of 20–60 points (radius 0.5–1.5 s m) hanging 15–60 % of the way
    from the ground up to a random camera: the blobs a 3DGS trainer leaves in front of its cameras."""
    out, left = [], n
    while left > 0:
        m = min(left, int(rng.integers(20, 61)))
        cam = cameras[rng.integers(len(cameras))]
        ground = np.array([*rng.uniform(-0.35, 0.35, 2) * size, 0.0])
        centre = ground + rng.uniform(0.15, 0.6) * (cam - ground)
        out.append(centre + rng.normal(0, rng.uniform(0.5, 1.5) * s / 2, (m, 3)))
        left -= m
    return np.vstack(out) if out else np.empty((0, 3))


def _colors(classes: np.ndarray, surface: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(N,3) RGB in [0, 1]: surface colours by sfm class, sky blue, ceiling white, floaters random."""
    rgb = rng.uniform(0, 1, (len(classes), 3))
    prim = classes == PRIMARY
    rgb[prim] = _SURFACE_RGB[np.clip(surface[prim], 0, 3)] + rng.normal(0, 0.05, (int(prim.sum()), 3))
    for c, base in _NOISE_RGB.items():
        m = classes == c
        rgb[m] = np.array(base) + rng.normal(0, 0.04, (int(m.sum()), 3))
    return np.clip(rgb, 0.0, 1.0)


def _gaussian_attributes(
    classes: np.ndarray, surface: np.ndarray, spacing: float, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Opacity, scale (m), rotation, SH colour per point, drawn per class (module docstring)."""
    n = len(classes)
    alpha = np.empty(n)
    scale = np.empty((n, 3))
    for c, (a, b) in _OPACITY.items():
        m = classes == c
        k = int(m.sum())
        alpha[m] = rng.beta(a, b, k)
        base = {PRIMARY: 1.0, FLOATER: 0.6, SKY: 8.0, CEILING: 3.0}[c] * spacing
        sc = base * np.exp(rng.normal(0, 0.7 if c == FLOATER else 0.35, (k, 3)))
        if c in (PRIMARY, CEILING):
            sc[:, 2] *= 0.15  # flat splats on surfaces and in the layer
        scale[m] = sc
    clump = surface == _CLUMP
    alpha[clump] = rng.beta(4.0, 2.5, int(clump.sum()))
    scale[clump] = spacing * np.exp(rng.normal(0, 0.35, (int(clump.sum()), 3)))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return {
        OPACITY: np.clip(alpha, 1e-4, 1 - 1e-4),
        SCALE: scale,
        ROTATION: q,
        F_DC: dc_from_color(_colors(classes, surface, rng)),
        F_REST: rng.normal(0, 0.05, (n, _SH_REST)),
    }


def _camera_dicts(cameras: np.ndarray) -> list[dict[str, Any]]:
    return [{"name": f"cam{c:02d}", "position": p.copy()} for c, p in enumerate(cameras)]
