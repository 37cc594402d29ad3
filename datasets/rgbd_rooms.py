"""The ``rgbd-rooms`` generator: RGB-D view pairs ray-cast in procedural rooms, with exact ground truth.

**Rooms** (:mod:`regbench.datasets.gen.rooms`): room r is drawn from ``SeedSequence(seed, spawn_key=(0,
r))``; pair i uses room ``i % rooms``.

**Pairs.** Pair i draws its poses from key (1, i, 0) by rejection sampling:

1. a target camera 0.9–1.8 m above the floor, ≥ 0.25 m from the walls and the furniture, looking at a
   random furniture piece (± 0.2 m) with ±8° roll; kept when ≥ 60 % of its pixels have depth, the
   10th-percentile depth is ≥ 0.5 m (not a blank wall at arm's length) and furniture covers ≥ 5 % of
   the image;
2. up to 8 source cameras per target: target pose ∘ (rotation about a random axis, translation in a
   random direction) with the bin's magnitudes (:data:`BINS`), kept when the camera stands free, ≥ 60 %
   of its pixels have depth, its 10th-percentile depth is ≥ 0.4 m and the overlap (noise-free, see
   :func:`regbench.datasets.gen.rgbd_render.overlap`) lies in the bin's range.

At most :data:`MAX_TARGETS` targets are tried; a bin that cannot be filled is a PairLoadError naming the
pair and the bin. ``bin = "both"`` gives even pairs the high bin and odd pairs the low one.

**Frames.** Each view is rendered noise-free (:func:`~regbench.datasets.gen.rgbd_render.render_clean`),
then, with ``noise``, gets Kinect-like depth noise and holes from key (1, i, 1, view) (view 0 = source,
1 = target), and, with ``photometric``, its own gain/bias, vignetting and highlights from key
(1, i, 2, view). The poses do not depend on ``noise``, ``photometric``, ``pairs`` or ``rooms``-independent
options; the recorded parameters are the ones applied (all 0 when ``photometric`` is off or for a
disabled part).

**Sensor realism** (all off by default; :class:`~regbench.datasets.gen.rgbd_render.Realism` and the
module docstring of :mod:`~regbench.datasets.gen.rgbd_render` define each effect). Options, each 0 = off:
``projector_baseline`` (m), ``flying_pixels`` (probability), ``noise_floor`` (m, with ``noise``),
``range_dropout`` (m), ``invalid_border`` (fraction of the width), ``desaturation`` (fraction of chroma),
``exposure`` (largest |α|, with ``photometric``), ``misregistration`` (px), ``blur`` (px),
``motion_blur`` (px). ``realism = true`` sets every effect not given explicitly to :data:`REALISM`, the
values measured on the shared SUN3D frames by ``bench/rooms_realism.py`` (docs/algorithms.md §6.7). The
per-view draws come from keys (1, i, 3, view, k) (k = 0 flying pixels, 1 range dropout, 2 motion blur)
and the pair's misregistration direction from (1, i, 3, 2), so no effect changes another's draws, the
poses, the noise or the photometric draws; with every effect off the frames are bit-identical to the
generator without them, and the records' options and input hash are unchanged.

**Pair contents.** Clouds = ``frame.to_cloud()`` of each view (camera coordinates, coloured);
``source_rgbd``/``target_rgbd`` with their camera-to-world poses; T_gt = ``relative_pose`` (target ←
source), exact; ``meta``: room, bin, overlap, rotation_deg, translation_m, noise, photometric;
``extras``: ``source_photometric``/``target_photometric`` (α, β, vignetting, specular) and the room size,
plus, with some sensor effect on, ``sensor``: the effect values and each view's draws (the misregistration
shift (dx, dy) in px, the motion-blur length in px and angle in rad).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Dataset, Modality, hash_generator
from regbench.datasets.gen.rgbd_render import (
    MAX_RANGE_M,
    CleanView,
    Photometric,
    Realism,
    RoomCaster,
    blur_image,
    desaturate,
    flying_pixels,
    invalid_border,
    look_at,
    noisy_depth,
    overlap,
    projector_shadow,
    range_dropout,
    render_clean,
    scannet_intrinsics,
    shade,
    shift_image,
    view_color,
)
from regbench.datasets.gen.rooms import Room, make_room
from regbench.datasets.options import MAX_PAIRS, integer_option, pairs_option, size_limit
from regbench.errors import ConfigError, PairLoadError
from regbench.geometry import axis_angle_rotation, make_transform, random_unit_vector, rotation_error_deg
from regbench.rgbd import RGBDFrame, relative_pose
from regbench.types import Pair

__all__ = ["BINS", "EFFECT_BOUNDS", "MAX_TARGETS", "REALISM", "Bin", "RGBDRoomsDataset", "RoomPairViews"]

DEFAULT_PAIRS = 30
DEFAULT_RESOLUTION = 128
DEFAULT_ROOMS = 6
#: Target cameras tried per pair before giving up (each with up to _SOURCES_PER_TARGET sources).
MAX_TARGETS = 60
_SOURCES_PER_TARGET = 8
_CACHE = 8  # rooms kept with their ray casters
#: Longest image side: a pair takes about 520 bytes per pixel to render (measured at 512×512).
MAX_SIDE = 1536
_WHY_SIDE = "rendering a pair takes about 520 bytes per pixel: some 1.2 GiB at 1536×1536"
#: The photometric draw's own largest |α| (Photometric.draw), which ``exposure`` rescales.
_ALPHA_MAX = 0.4

#: Accepted closed range [low, high] of each sensor effect option (units in :class:`Realism`).
EFFECT_BOUNDS: dict[str, tuple[float, float]] = {
    "projector_baseline": (0.0, 0.5),
    "flying_pixels": (0.0, 1.0),
    "noise_floor": (0.0, 0.1),
    "range_dropout": (0.0, MAX_RANGE_M),
    "invalid_border": (0.0, 0.2),
    "desaturation": (0.0, 1.0),
    "exposure": (0.0, _ALPHA_MAX),
    "misregistration": (0.0, 8.0),
    "blur": (0.0, 8.0),
    "motion_blur": (0.0, 16.0),
}

#: ``realism = true``: effects set to what the shared SUN3D frames show at 128×128 (bench/rooms_realism.py).
REALISM = Realism(
    projector_baseline=0.075,
    flying_pixels=0.8,
    noise_floor=0.006,
    range_dropout=3.5,
    invalid_border=0.02,
    desaturation=0.5,
    exposure=0.05,
    misregistration=0.5,
    blur=0.0,
    motion_blur=1.0,
)


@dataclass(frozen=True)
class Bin:
    """An overlap bin: the accepted overlap [lo, hi] and the motion drawn for it (degrees, metres)."""

    overlap: tuple[float, float]
    rotation_deg: tuple[float, float]
    translation_m: tuple[float, float]


#: ``high``: ScanNet 20-frame-apart-like pairs; ``low``: ScanNet1500-like wide baselines.
BINS: dict[str, Bin] = {
    "high": Bin((0.5, 1.0), (5.0, 15.0), (0.1, 0.35)),
    "low": Bin((0.1, 0.4), (15.0, 45.0), (0.3, 1.0)),
}
BIN_CHOICES = (*BINS, "both")


@dataclass(frozen=True, eq=False)
class RoomPairViews:
    """Everything generated for one pair: its id, the room, both clean renders, the delivered frames, the
    photometric parameters applied to each (source first) and the sensor effects' record ({} when off)."""

    pair_id: str
    room_index: int
    room: Room
    bin: str
    clean: tuple[CleanView, CleanView]
    frames: tuple[RGBDFrame, RGBDFrame]
    photometric: tuple[Photometric, Photometric]
    overlap: float
    sensor: dict[str, Any] = field(default_factory=dict)


def _seeded(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def _int_option(name: str, value: object, minimum: int = 1) -> int:
    return integer_option("rgbd-rooms", name, value, minimum)


def _bool_option(name: str, value: object) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise ConfigError(f"rgbd-rooms: {name} must be true or false, got {value!r}")
    return bool(value)


def _resolution_option(value: object) -> tuple[int, int]:
    """``128`` (square) or ``[height, width]``; each side ≥ 16 px."""
    sides = list(value) if isinstance(value, list | tuple) else [value, value]
    ok = len(sides) == 2 and all(
        not isinstance(s, bool) and isinstance(s, Integral) and int(s) >= 16 for s in sides
    )
    if not ok:
        raise ConfigError(
            f"rgbd-rooms: resolution must be an integer ≥ 16 (square) or [height, width], got {value!r}"
        )
    size_limit("rgbd-rooms", "resolution", max(int(s) for s in sides), MAX_SIDE, _WHY_SIDE)
    return int(sides[0]), int(sides[1])


def _effect_option(name: str, value: object) -> float:
    """A sensor effect's value, a number in its :data:`EFFECT_BOUNDS` range, else a one-line ConfigError."""
    lo, hi = EFFECT_BOUNDS[name]
    if isinstance(value, bool) or not isinstance(value, Real) or not lo <= float(value) <= hi:
        raise ConfigError(f"rgbd-rooms: {name} must be a number in [{lo:g}, {hi:g}], got {value!r}")
    return float(value)


def _realism(realism: bool, given: dict[str, object]) -> Realism:
    """The effects: each given value (checked), else the :data:`REALISM` value with ``realism``, else 0."""
    values = {}
    for f in fields(Realism):
        value = given.get(f.name)
        values[f.name] = (
            _effect_option(f.name, value)
            if value is not None
            else getattr(REALISM, f.name)
            if realism
            else 0.0
        )
    return Realism(**values)


def _depth_ok(view: CleanView, min_p10: float) -> bool:
    valid = view.depth > 0
    return valid.mean() >= 0.6 and float(np.percentile(view.depth[valid], 10)) >= min_p10


class RGBDRoomsDataset(Dataset):
    """RGB-D view pairs in procedural rooms with exact GT and overlap bins (module docstring).

    Options:
        pairs: number of pairs (default 30).
        seed: generator seed (≥ 0).
        resolution: image size, an integer (square) or a two-item list (height, width) (default 128).
        rooms: number of distinct rooms, cycled over the pairs (default 6).
        bin: ``"high"``, ``"low"`` or ``"both"`` (alternating; default).
        noise: Kinect-like depth noise and holes (default true; false = exact depth, no holes).
        photometric: per-view gain/bias, vignetting and highlights (default true).
        vignetting, specular: switch those two parts of ``photometric`` off alone (default true).
        realism: the measured sensor effects, :data:`REALISM` (default false).
        projector_baseline, flying_pixels, noise_floor, range_dropout, invalid_border, desaturation,
        exposure, misregistration, blur, motion_blur: one sensor effect each (module docstring; default
        0 = off, or the :data:`REALISM` value with ``realism``).
    """

    name: ClassVar[str] = "rgbd-rooms"
    modality: ClassVar[Modality] = "rgbd"
    version: ClassVar[str] = "1"
    samples_points: ClassVar[bool] = False
    default_success: ClassVar[str] = "3dmatch"
    default_perturbation: ClassVar[str] = ""

    def __init__(
        self,
        *,
        pairs: int | None = None,
        points: int | None = None,
        seed: int = 0,
        resolution: int | Sequence[int] = DEFAULT_RESOLUTION,
        rooms: int = DEFAULT_ROOMS,
        bin: str = "both",  # shadows the builtin: the option is documented as `bin`
        noise: bool = True,
        photometric: bool = True,
        vignetting: bool = True,
        specular: bool = True,
        realism: bool = False,
        projector_baseline: float | None = None,
        flying_pixels: float | None = None,
        noise_floor: float | None = None,
        range_dropout: float | None = None,
        invalid_border: float | None = None,
        desaturation: float | None = None,
        exposure: float | None = None,
        misregistration: float | None = None,
        blur: float | None = None,
        motion_blur: float | None = None,
    ) -> None:
        n_pairs = pairs_option("rgbd-rooms", DEFAULT_PAIRS if pairs is None else pairs)
        if points is not None:  # the runner's subsampling: a count, at most the image's pixels
            points = integer_option(
                "rgbd-rooms",
                "points",
                points,
                1,
                at_most=MAX_SIDE**2,
                why="a view has at most that many pixels",
            )
        super().__init__(pairs=n_pairs, points=points, seed=_int_option("seed", seed, 0))
        self.resolution = _resolution_option(resolution)
        self.rooms = integer_option(
            "rgbd-rooms",
            "rooms",
            rooms,
            1,
            at_most=MAX_PAIRS,
            why="rooms are cycled over at most that many pairs",
        )
        if not isinstance(bin, str) or bin.strip().lower() not in BIN_CHOICES:
            raise ConfigError(f"rgbd-rooms: unknown bin {bin!r}; known: {', '.join(BIN_CHOICES)}")
        self.bin = bin.strip().lower()
        self.noise = _bool_option("noise", noise)
        self.photometric = _bool_option("photometric", photometric)
        self.vignetting = _bool_option("vignetting", vignetting)
        self.specular = _bool_option("specular", specular)
        self.realism = _bool_option("realism", realism)
        self.effects = _realism(
            self.realism,
            {
                "projector_baseline": projector_baseline,
                "flying_pixels": flying_pixels,
                "noise_floor": noise_floor,
                "range_dropout": range_dropout,
                "invalid_border": invalid_border,
                "desaturation": desaturation,
                "exposure": exposure,
                "misregistration": misregistration,
                "blur": blur,
                "motion_blur": motion_blur,
            },
        )
        self.K = scannet_intrinsics(*self.resolution)
        self._ids = tuple(f"{i:04d}-room{i % self.rooms:02d}-{self.pair_bin(i)}" for i in range(n_pairs))
        self._index = {pid: i for i, pid in enumerate(self._ids)}
        self._casters: dict[int, RoomCaster] = {}

    def __getstate__(self) -> dict[str, Any]:
        # Open3D's scene does not pickle (a process pool may ship the dataset): rebuild it on demand.
        return {**self.__dict__, "_casters": {}}

    def pair_bin(self, index: int) -> str:
        """The overlap bin of pair ``index``."""
        if self.bin == "both":
            return "high" if index % 2 == 0 else "low"
        return self.bin

    def caster(self, room_index: int) -> RoomCaster:
        """The ray caster of room ``room_index`` (the room from key (0, room_index)), cached."""
        if room_index not in self._casters:
            if len(self._casters) >= _CACHE:
                self._casters.pop(next(iter(self._casters)))
            self._casters[room_index] = RoomCaster(make_room(_seeded(self.seed, 0, room_index)))
        return self._casters[room_index]

    def pair_ids(self) -> Sequence[str]:
        return self._ids

    def _poses(self, index: int, caster: RoomCaster, which: str, pair_id: str) -> tuple[CleanView, CleanView]:
        """(source, target) clean views of pair ``index`` by rejection sampling (module docstring)."""
        room, spec, rng = caster.room, BINS[which], _seeded(self.seed, 1, index, 0)
        furniture = [s for s in room.surfaces if s.furniture]
        lo_o, hi_o = spec.overlap
        for _ in range(MAX_TARGETS):
            position = np.array([*rng.uniform(0.25, room.size[:2] - 0.25), rng.uniform(0.9, 1.8)])
            aim = furniture[int(rng.integers(len(furniture)))].mesh.vertices.mean(axis=0)
            aim = aim + rng.normal(0.0, 0.2, 3)
            T_wt = look_at(position, aim, np.radians(rng.uniform(-8.0, 8.0)))
            if not room.free(position) or np.linalg.norm(aim - position) < 0.3:
                continue
            target = render_clean(caster, T_wt, self.K, self.resolution, shaded=False)
            furnished = np.isin(target.surface, [k for k, s in enumerate(room.surfaces) if s.furniture])
            if not _depth_ok(target, 0.5) or furnished.mean() < 0.05:
                continue
            for _ in range(_SOURCES_PER_TARGET):
                angle = np.radians(rng.uniform(*spec.rotation_deg))
                R = axis_angle_rotation(random_unit_vector(rng), angle)
                t = random_unit_vector(rng) * rng.uniform(*spec.translation_m)
                T_ws = T_wt @ make_transform(R, t)
                if not room.free(T_ws[:3, 3]):
                    continue
                source = render_clean(caster, T_ws, self.K, self.resolution, shaded=False)
                if _depth_ok(source, 0.4) and lo_o <= overlap(source, target) <= hi_o:
                    return shade(source, room), shade(target, room)
        raise PairLoadError(
            f"rgbd-rooms: pair {pair_id}: no {which!r}-bin view pair (overlap {lo_o}–{hi_o}) found in "
            f"{MAX_TARGETS} target cameras × {_SOURCES_PER_TARGET} sources; try another seed",
            field="bin",
        )

    def views(self, pair_id: str) -> RoomPairViews:
        """Generate pair ``pair_id`` with its clean renders and photometric parameters."""
        index = self._index.get(pair_id)
        if index is None:
            raise PairLoadError(
                f"rgbd-rooms: unknown pair id {pair_id!r}; ids run {self._ids[0]!r} … {self._ids[-1]!r}",
                field="pair_id",
            )
        room_index, which = index % self.rooms, self.pair_bin(index)
        caster = self.caster(room_index)
        clean = self._poses(index, caster, which, pair_id)
        fx = self.effects
        shift = (0.0, 0.0)
        if fx.misregistration > 0:
            angle = float(_seeded(self.seed, 1, index, 3, 2).uniform(0.0, 2.0 * np.pi))
            shift = (fx.misregistration * np.cos(angle), fx.misregistration * np.sin(angle))
        frames, params, sensor = [], [], {}
        for view, (name, c) in enumerate(zip(("source", "target"), clean, strict=True)):
            depth = self._depth(c, caster, index, view)
            p = Photometric.draw(_seeded(self.seed, 1, index, 2, view))
            if not self.photometric:
                p = Photometric()
            else:
                if fx.exposure > 0:  # the same deviates, narrowed (unscaled when off: bit-identical)
                    p = replace(
                        p, alpha=p.alpha * fx.exposure / _ALPHA_MAX, beta=p.beta * fx.exposure / _ALPHA_MAX
                    )
                p = Photometric(
                    p.alpha,
                    p.beta,
                    p.vignetting if self.vignetting else 0.0,
                    p.specular if self.specular else 0.0,
                )
            color, drawn = self._color(c, caster.room, p, index, view, shift)
            frames.append(RGBDFrame(color, depth, self.K, c.T_world_cam, frame_id=f"{pair_id}/{name}"))
            params.append(p)
            sensor[f"{name}_motion_blur"] = drawn
        sensor = {**asdict(fx), "misregistration_px": list(shift), **sensor} if fx.any else {}
        return RoomPairViews(
            pair_id,
            room_index,
            caster.room,
            which,
            clean,
            (frames[0], frames[1]),
            (params[0], params[1]),
            overlap(clean[0], clean[1]),
            sensor,
        )

    def _depth(self, c: CleanView, caster: RoomCaster, index: int, view: int) -> np.ndarray:
        """The delivered (H, W) depth (m) of clean view ``c``: shadows, flying pixels, noise, dropout,
        border (module docstring); exactly the old noise-or-clean depth with every effect off."""
        fx, depth = self.effects, c.depth
        if fx.projector_baseline > 0:
            depth = np.where(projector_shadow(caster, c, fx.projector_baseline), 0.0, depth)
        if fx.flying_pixels > 0:
            depth = flying_pixels(depth, fx.flying_pixels, _seeded(self.seed, 1, index, 3, view, 0))
        if self.noise:
            depth = noisy_depth(depth, _seeded(self.seed, 1, index, 1, view), fx.noise_floor)
        if fx.range_dropout > 0:
            depth = range_dropout(depth, fx.range_dropout, _seeded(self.seed, 1, index, 3, view, 1))
        if fx.invalid_border > 0:
            depth = invalid_border(depth, fx.invalid_border)
        return depth

    def _color(
        self, c: CleanView, room: Room, p: Photometric, index: int, view: int, shift: tuple[float, float]
    ) -> tuple[np.ndarray, list[float]]:
        """The delivered (H, W, 3) colour of clean view ``c`` and its motion blur [length px, angle rad]:
        desaturation, the photometric change ``p``, misregistration by ``shift`` (dx, dy) px, blur."""
        fx = self.effects
        if fx.desaturation > 0:
            c = replace(c, color=desaturate(c.color, fx.desaturation))
        color = view_color(c, room, p)
        if shift != (0.0, 0.0):
            color = shift_image(color, *shift)
        length = angle = 0.0
        if fx.motion_blur > 0:
            rng = _seeded(self.seed, 1, index, 3, view, 2)
            length, angle = (float(x) for x in rng.uniform([0.0, 0.0], [fx.motion_blur, np.pi]))
        if fx.blur > 0 or length > 0:
            color = blur_image(color, fx.blur, length, angle)
        return color, [length, angle]

    def load(self, pair_id: str) -> Pair:
        """Pair ``pair_id`` (``"0003-room03-low"``); PairLoadError for an unknown id or an unfillable bin."""
        return self.pair(self.views(pair_id))

    def pair(self, v: RoomPairViews) -> Pair:
        """The :class:`Pair` of generated views (what :meth:`load` returns)."""
        src, tgt = v.frames
        T_gt = relative_pose(src, tgt)
        meta = {
            "room": v.room_index,
            "bin": v.bin,
            "overlap": v.overlap,
            "rotation_deg": rotation_error_deg(T_gt[:3, :3], np.eye(3)),
            "translation_m": float(np.linalg.norm(T_gt[:3, 3])),
            "noise": self.noise,
            "photometric": self.photometric,
        }
        extras = {
            "source_photometric": v.photometric[0].as_dict(),
            "target_photometric": v.photometric[1].as_dict(),
            "room_size_m": v.room.size.tolist(),
            **({"sensor": v.sensor} if v.sensor else {}),
        }
        return Pair(
            v.pair_id,
            src.to_cloud(),
            tgt.to_cloud(),
            T_gt=T_gt,
            meta=meta,
            extras=extras,
            source_rgbd=src,
            target_rgbd=tgt,
        )

    def default_tau(self) -> float:
        """τ = 5 cm (about three pixel footprints at 2 m and 128 px wide), metres."""
        return 0.05

    def input_hash(self) -> str:
        # ``pairs`` is left out: pair i is the same whatever the count.
        return hash_generator(
            self.name,
            self.version,
            seed=self.seed,
            resolution=list(self.resolution),
            rooms=self.rooms,
            bin=self.bin,
            noise=self.noise,
            photometric=self.photometric,
            vignetting=self.vignetting,
            specular=self.specular,
            **self._effect_options(),
        )

    def _effect_options(self) -> dict[str, Any]:
        """``realism`` and the effects, only when some effect is on (old records keep their hash)."""
        return {"realism": self.realism, **asdict(self.effects)} if self.effects.any else {}

    def options(self) -> dict[str, Any]:
        return {
            **super().options(),
            "resolution": list(self.resolution),
            "rooms": self.rooms,
            "bin": self.bin,
            "noise": self.noise,
            "photometric": self.photometric,
            "vignetting": self.vignetting,
            "specular": self.specular,
            **self._effect_options(),
        }
