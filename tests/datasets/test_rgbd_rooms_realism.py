"""rgbd-rooms' sensor-realism switches: each changes the frames as documented, deterministically, is
validated, and with all of them off the frames are bit-identical to the generator before they existed."""

from __future__ import annotations

import pickle
from dataclasses import asdict, fields
from pathlib import Path

import numpy as np
import pytest

from regbench.datasets.gen.rgbd_render import (
    DROPOUT_RAMP_M,
    Realism,
    kinect_sigma,
    noisy_depth,
    range_dropout,
    shift_image,
)
from regbench.datasets.rgbd_rooms import EFFECT_BOUNDS, REALISM, RGBDRoomsDataset
from regbench.errors import ConfigError
from regbench.types import Pair

PID = "0000-room00-high"
EFFECTS = [f.name for f in fields(Realism)]


def _pair(seed: int, res: int = 64, **options: object) -> Pair:
    return RGBDRoomsDataset(pairs=1, seed=seed, resolution=res, **options).load(PID)


def _frames(pair: Pair) -> tuple:
    return pair.source_rgbd, pair.target_rgbd


OPTION_SETS: tuple[dict[str, object], ...] = (
    {},
    {"noise": False},
    {"photometric": False},
    {"vignetting": False},
)
#: The default generator's frames (two 32×32 pairs, seed 5, per option set), written by ``write_reference``.
REFERENCE = Path(__file__).parent / "data" / "rgbd_rooms_defaults.npz"


def _arrays(**options: object) -> dict[str, np.ndarray]:
    """Depth (m) and colour ([0, 1]) of both views of two 32×32 pairs (seed 5) per option set."""
    out = {}
    for k, opts in enumerate(OPTION_SETS):
        ds = RGBDRoomsDataset(pairs=2, seed=5, resolution=32, **opts, **options)
        for pid in ds.pair_ids():
            for side, f in zip(("source", "target"), _frames(ds.load(pid)), strict=True):
                out[f"{k}/{pid}/{side}/depth"] = np.asarray(f.depth, dtype=np.float64)
                out[f"{k}/{pid}/{side}/color"] = np.asarray(f.color, dtype=np.float64)
    return out


def write_reference() -> None:
    """Rewrite REFERENCE (only for a deliberate change of the generator):
    ``python -c "from tests.datasets.test_rgbd_rooms_realism import write_reference; write_reference()"``."""
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **{k: v.astype(np.float32) for k, v in _arrays().items()})  # 1e-7 m


def _assert_matches_reference(arrays: dict[str, np.ndarray]) -> None:
    """Equal to the reference up to the CPU: Open3D's Embree ray caster, which renders the rooms, gives
    float results that differ in the last bits between instruction sets (the sha256 of these frames
    written on one machine did not hold on an AMD EPYC one), and a ray grazing an edge may flip between
    hit and miss. So values agree to 1e-6 and at most 1 % of a frame's pixels may differ; an effect left
    on at zero strength (a shifted random stream, a gain, a blur) changes far more."""
    with np.load(REFERENCE) as ref:
        assert sorted(ref.files) == sorted(arrays)
        for key, value in arrays.items():
            close = np.isclose(value, ref[key], rtol=0, atol=1e-6, equal_nan=True)
            if close.ndim == 3:
                close = close.all(axis=2)
            assert close.mean() >= 0.99, f"{key}: {100 * (1 - close.mean()):.1f} % of the pixels differ"


def test_defaults_off_match_the_generator_before_the_effects() -> None:
    """With every effect off, the frames are those of the generator before the effects existed: the
    generator code is unchanged since (git log datasets/gen), the reference was written by it, and when
    the effects landed the default frames hashed equal to those of commit 9e71b91 on the machine it was
    checked on."""
    _assert_matches_reference(_arrays())
    zeros = dict.fromkeys(EFFECTS, 0.0)
    _assert_matches_reference(_arrays(**zeros, realism=False))  # every switch explicitly off: the same
    base, off = RGBDRoomsDataset(pairs=2), RGBDRoomsDataset(pairs=2, **zeros)
    assert off.input_hash() == base.input_hash() and off.options() == base.options()
    assert "sensor" not in base.load(PID).extras and "realism" not in base.options()
    # The pair metadata (motion, bin, room) comes from the random streams alone: exactly equal.
    assert RGBDRoomsDataset(pairs=2, seed=5, **zeros, realism=False).load(PID).meta == (
        RGBDRoomsDataset(pairs=2, seed=5).load(PID).meta
    )


def test_the_reference_check_catches_an_effect_left_on() -> None:
    """The tolerance is far below what a weak effect does (a 0.3 px blur of the colour)."""
    with pytest.raises(AssertionError, match="% of the pixels differ"):
        _assert_matches_reference(_arrays(blur=0.3))


def test_realism_preset_and_overrides() -> None:
    ds = RGBDRoomsDataset(pairs=2, realism=True, blur=0.7)
    assert ds.effects == Realism(**{**asdict(REALISM), "blur": 0.7})
    assert ds.options()["realism"] is True and ds.options()["blur"] == 0.7
    assert ds.input_hash() != RGBDRoomsDataset(pairs=2).input_hash()
    assert ds.input_hash() != RGBDRoomsDataset(pairs=2, realism=True).input_hash()
    # The recorded options rebuild the same dataset.
    opts = {k: v for k, v in ds.options().items() if k not in ("pairs", "points")}
    assert RGBDRoomsDataset(pairs=2, **opts).input_hash() == ds.input_hash()
    # Explicit 0 switches one effect off under the preset.
    assert RGBDRoomsDataset(realism=True, projector_baseline=0).effects.projector_baseline == 0.0
    assert all(getattr(REALISM, name) > 0 for name in EFFECTS if name != "blur")


@pytest.mark.parametrize("seed", [21, 22])
def test_realism_keeps_poses_and_is_deterministic(seed: int) -> None:
    plain, a, b = _pair(seed), _pair(seed, realism=True), _pair(seed, realism=True)
    np.testing.assert_array_equal(plain.T_gt, a.T_gt)
    assert plain.meta == a.meta
    for x, y, z in zip(_frames(a), _frames(b), _frames(plain), strict=True):
        np.testing.assert_array_equal(x.depth, y.depth)
        np.testing.assert_array_equal(x.color, y.color)
        assert not np.array_equal(x.depth, z.depth) and not np.array_equal(x.color, z.color)
    assert a.extras == b.extras and a.extras["sensor"]["blur"] == REALISM.blur
    # One effect's draws do not move when another is switched on.
    mb = _pair(seed, motion_blur=3.0).extras["sensor"]
    mb_fly = _pair(seed, motion_blur=3.0, flying_pixels=0.5).extras["sensor"]
    assert mb["source_motion_blur"] == mb_fly["source_motion_blur"]
    assert mb["source_motion_blur"] != mb["target_motion_blur"]
    shipped = pickle.loads(pickle.dumps(RGBDRoomsDataset(pairs=1, seed=seed, resolution=64, realism=True)))
    np.testing.assert_array_equal(shipped.load(PID).source_rgbd.depth, a.source_rgbd.depth)


@pytest.mark.parametrize("seed", [30, 31, 32])
def test_projector_shadow_falls_beside_nearer_occluders_towards_the_projector(seed: int) -> None:
    clean = _pair(seed, 96, noise=False)
    counts = []
    for baseline in (0.075, 0.2):
        shadowed = _pair(seed, 96, noise=False, projector_baseline=baseline)
        n = 0
        for c, s in zip(_frames(clean), _frames(shadowed), strict=True):
            lost = (c.depth > 0) & (s.depth == 0)
            np.testing.assert_array_equal(s.depth[~lost], c.depth[~lost])  # nothing else moves
            explained = 0
            for r, col in zip(*np.nonzero(lost), strict=True):
                # The projector sits at +x, so the occluder lies on the same row to the right (larger u)
                # and nearer; it may be out of the camera's view or thinner than a pixel (a board seen
                # edge-on), so most, not all, shadowed pixels show it.
                right = c.depth[r, col + 1 :]
                explained += bool(np.any((right > 0) & (right < c.depth[r, col] - 0.05)))
            assert explained >= 0.9 * lost.sum(), (baseline, explained, int(lost.sum()))
            n += int(lost.sum())
        counts.append(n)
    assert 0 < counts[0] < counts[1]  # a wider baseline casts wider shadows


@pytest.mark.parametrize("probability", [0.3, 0.8])
def test_flying_pixels_mix_the_two_surfaces_at_steps(probability: float) -> None:
    moved, steps = 0, 0
    for seed in (40, 41, 42):
        clean = _pair(seed, noise=False)
        fly = _pair(seed, noise=False, flying_pixels=probability)
        for c, f in zip(_frames(clean), _frames(fly), strict=True):
            z = c.depth
            pad = np.pad(z, 1)
            nbs = [
                pad[1 + dv : 1 + dv + z.shape[0], 1 + du : 1 + du + z.shape[1]]
                for dv, du in ((-1, 0), (1, 0), (0, -1), (0, 1))
            ]
            lo = np.min([np.where(n > 0, n, np.inf) for n in nbs], axis=0)
            hi = np.max(nbs, axis=0)
            step = np.zeros(z.shape, dtype=bool)
            for n in nbs:
                step |= (z > 0) & (n > 0) & (np.abs(n - z) > np.maximum(0.1 * np.minimum(n, z), 0.05))
            changed = f.depth != z
            assert not np.any(changed & ~step)  # only pixels at a step move
            # ... and they land between the nearest and farthest of themselves and their neighbours.
            assert np.all(f.depth[changed] >= np.minimum(lo, z)[changed] - 1e-12)
            assert np.all(f.depth[changed] <= np.maximum(hi, z)[changed] + 1e-12)
            moved += int(changed.sum())
            steps += int(step.sum())
    assert steps > 200 and moved / steps == pytest.approx(probability, abs=0.06)


@pytest.mark.parametrize("floor", [0.003, 0.01])
def test_noise_floor_adds_in_quadrature_at_every_range(floor: float) -> None:
    for z in (0.8, 2.0, 3.5):
        expected = float(np.hypot(kinect_sigma(z), floor))
        for seed in range(3):
            depth = noisy_depth(np.full((256, 256), z), np.random.default_rng(seed), floor)
            r = depth[depth > 0] - z
            assert np.std(r) == pytest.approx(expected, rel=0.03), (z, seed)
    # Through the dataset: the residual against the clean depth, normalised by the documented σ.
    rs = []
    for seed in (50, 51):
        clean, noisy = _pair(seed, 128, noise=False), _pair(seed, 128, noise_floor=floor)
        for c, n in zip(_frames(clean), _frames(noisy), strict=True):
            both = (c.depth > 0) & (n.depth > 0)
            rs.append((n.depth[both] - c.depth[both]) / np.hypot(kinect_sigma(c.depth[both]), floor))
    r = np.concatenate(rs)
    assert np.std(r) == pytest.approx(1.0, abs=0.04) and abs(np.mean(r)) < 0.03


def test_range_dropout_rises_linearly_beyond_its_start() -> None:
    start = 2.0
    for fraction in (-0.1, 0.25, 0.5, 0.75, 1.1):
        z = start + fraction * DROPOUT_RAMP_M
        for seed in range(3):
            out = range_dropout(np.full((200, 200), z), start, np.random.default_rng(seed))
            assert np.mean(out == 0) == pytest.approx(np.clip(fraction, 0, 1), abs=0.015), (z, seed)
    clean = _pair(60, noise=False)
    dropped = _pair(60, noise=False, range_dropout=start)
    for c, d in zip(_frames(clean), _frames(dropped), strict=True):
        near = (c.depth > 0) & (c.depth <= start)
        np.testing.assert_array_equal(d.depth[near], c.depth[near])
        assert np.all(d.depth[c.depth >= start + DROPOUT_RAMP_M] == 0)
        mid = (c.depth > start + 0.3) & (c.depth < start + DROPOUT_RAMP_M - 0.3)
        if mid.sum() > 50:
            assert 0.05 < np.mean(d.depth[mid] == 0) < 0.95


@pytest.mark.parametrize(("fraction", "px"), [(0.02, 1), (0.05, 3), (0.1, 6)])
def test_invalid_border_is_a_band_of_the_documented_width(fraction: float, px: int) -> None:
    clean = _pair(61, noise=False)
    cut = _pair(61, noise=False, invalid_border=fraction)
    for c, d in zip(_frames(clean), _frames(cut), strict=True):
        band = np.ones(c.shape, dtype=bool)
        band[px:-px, px:-px] = False
        assert np.all(d.depth[band] == 0)
        np.testing.assert_array_equal(d.depth[~band], c.depth[~band])


@pytest.mark.parametrize("loss", [0.25, 0.5, 1.0])
def test_desaturation_scales_chroma(loss: float) -> None:
    clean = _pair(62, photometric=False)
    grey = _pair(62, photometric=False, desaturation=loss)
    for c, g in zip(_frames(clean), _frames(grey), strict=True):
        np.testing.assert_array_equal(g.depth, c.depth)
        y = c.color.mean(axis=2, keepdims=True)
        np.testing.assert_allclose(g.color, y + (1 - loss) * (c.color - y), atol=1e-12)
        chroma = np.ptp(g.color, axis=2).mean() / np.ptp(c.color, axis=2).mean()
        assert chroma == pytest.approx(1 - loss, abs=1e-9)


@pytest.mark.parametrize("seed", [63, 64])
def test_exposure_narrows_the_gain_and_bias_draws(seed: int) -> None:
    full, narrow = _pair(seed), _pair(seed, exposure=0.1)
    for view in ("source", "target"):
        p, q = full.extras[f"{view}_photometric"], narrow.extras[f"{view}_photometric"]
        assert q["alpha"] == pytest.approx(p["alpha"] * 0.25, rel=1e-12) and abs(q["alpha"]) <= 0.1
        assert q["beta"] == pytest.approx(p["beta"] * 0.25, rel=1e-12)
        assert (q["vignetting"], q["specular"]) == (p["vignetting"], p["specular"])
    # With vignetting and highlights off, the colour ratio between views is the recorded gain.
    gain = _pair(seed, exposure=0.1, vignetting=False, specular=False)
    off = _pair(seed, photometric=False)
    for view in ("source", "target"):
        p = gain.extras[f"{view}_photometric"]
        expected = np.clip(np.exp(p["alpha"]) * getattr(off, f"{view}_rgbd").color + p["beta"], 0, 1)
        np.testing.assert_allclose(getattr(gain, f"{view}_rgbd").color, expected, atol=1e-12)


@pytest.mark.parametrize("seed", [65, 66, 67])
def test_misregistration_shifts_colour_against_depth(seed: int) -> None:
    off = _pair(seed, photometric=False)
    moved = _pair(seed, photometric=False, misregistration=2.0)
    dx, dy = moved.extras["sensor"]["misregistration_px"]
    assert np.hypot(dx, dy) == pytest.approx(2.0, rel=1e-12)
    for c, m in zip(_frames(off), _frames(moved), strict=True):
        np.testing.assert_array_equal(m.depth, c.depth)
        np.testing.assert_allclose(m.color, shift_image(c.color, dx, dy), atol=1e-12)
        # Independently: the integer shift that best re-aligns the colour is the rounded (dx, dy).
        inner = np.s_[4:-4, 4:-4]
        errs = {
            (i, j): np.abs(np.roll(c.color, (-j, -i), axis=(0, 1))[inner] - m.color[inner]).mean()
            for i in range(-3, 4)
            for j in range(-3, 4)
        }
        best = min(errs, key=errs.get)
        assert abs(best[0] - dx) <= 0.75 and abs(best[1] - dy) <= 0.75, (best, dx, dy)


def _laplacian_std(color: np.ndarray) -> float:
    y = color.mean(axis=2)
    return float((4 * y[1:-1, 1:-1] - y[:-2, 1:-1] - y[2:, 1:-1] - y[1:-1, :-2] - y[1:-1, 2:]).std())


@pytest.mark.parametrize("seed", [68, 69])
def test_blur_and_motion_blur_soften_the_colour(seed: int) -> None:
    sharp = _pair(seed)
    stds = [[_laplacian_std(f.color) for f in _frames(sharp)]]
    for sigma in (0.7, 1.5):
        stds.append([_laplacian_std(f.color) for f in _frames(_pair(seed, blur=sigma))])
    for view in range(2):  # each step of σ takes away a good part of the fine detail
        assert stds[0][view] > 1.3 * stds[1][view] and stds[1][view] > 1.3 * stds[2][view]
    streaked = _pair(seed, motion_blur=6.0)
    record = streaked.extras["sensor"]
    for view, f, s in zip(("source", "target"), _frames(sharp), _frames(streaked), strict=True):
        length, angle = record[f"{view}_motion_blur"]
        assert 0.0 <= length <= 6.0 and 0.0 <= angle < np.pi
        np.testing.assert_array_equal(s.depth, f.depth)
        if length > 2.0:
            assert _laplacian_std(s.color) < 0.9 * _laplacian_std(f.color)


@pytest.mark.parametrize("name", EFFECTS)
@pytest.mark.parametrize("bad", ["high", -0.01, True, None])
def test_bad_effect_values_are_one_line_errors(name: str, bad: object) -> None:
    lo, hi = EFFECT_BOUNDS[name]
    value = hi * 1.01 + 0.01 if bad == "high" else "lots" if bad is None else bad
    with pytest.raises(ConfigError) as info:
        RGBDRoomsDataset(**{name: value})
    message = str(info.value)
    assert message.startswith(f"rgbd-rooms: {name} must be a number in [{lo:g}, {hi:g}]"), message
    assert "\n" not in message
    RGBDRoomsDataset(**{name: hi})  # the bounds themselves are accepted


def test_bad_realism_flag() -> None:
    with pytest.raises(ConfigError, match=r"^rgbd-rooms: realism must be true or false, got 'yes'$"):
        RGBDRoomsDataset(realism="yes")
