"""The rgbd-rooms generator: determinism, exact GT, overlap bins, photometric model, depth noise, options."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

import regbench.datasets.rgbd_rooms as rooms_module
from regbench.datasets.gen.rgbd_render import kinect_sigma, noisy_depth, scannet_intrinsics
from regbench.datasets.rgbd_rooms import BINS, Bin, RGBDRoomsDataset, RoomPairViews
from regbench.errors import ConfigError, PairLoadError
from regbench.geometry import transform_points
from regbench.types import Pair


def _exact(seed: int, n: int = 4, **options: object) -> RGBDRoomsDataset:
    return RGBDRoomsDataset(pairs=n, seed=seed, noise=False, photometric=False, **options)


@pytest.fixture(scope="module")
def exact_pairs() -> list[tuple[Pair, RoomPairViews]]:
    """Four noise-free pairs (two per bin) at the default 128×128."""
    ds = _exact(3)
    views = [ds.views(pid) for pid in ds.pair_ids()]
    return [(ds.pair(v), v) for v in views]


def test_ids_options_and_pair_contents(exact_pairs: list[tuple[Pair, RoomPairViews]]) -> None:
    ds = _exact(3)
    assert ds.pair_ids() == ("0000-room00-high", "0001-room01-low", "0002-room02-high", "0003-room03-low")
    assert ds.options()["resolution"] == [128, 128] and ds.options()["bin"] == "both"
    json.dumps(ds.describe())
    K = scannet_intrinsics(128, 128)
    assert K[0, 0] == pytest.approx(115.52) and K[1, 1] == pytest.approx(154.027, abs=1e-3)
    for pair, views in exact_pairs:
        src, tgt = pair.source_rgbd, pair.target_rgbd
        assert src is not None and tgt is not None and src.shape == (128, 128)
        assert len(pair.source) == int(src.valid.sum()) and pair.source.colors is not None
        assert set(pair.meta) == {
            "room",
            "bin",
            "overlap",
            "rotation_deg",
            "translation_m",
            "noise",
            "photometric",
        }
        spec = BINS[pair.meta["bin"]]
        assert spec.rotation_deg[0] - 1e-9 <= pair.meta["rotation_deg"] <= spec.rotation_deg[1] + 1e-9
        assert spec.translation_m[0] - 1e-9 <= pair.meta["translation_m"] <= spec.translation_m[1] + 1e-9
        assert pair.extras["room_size_m"] == views.room.size.tolist()


def test_deterministic_and_pair_independent_of_count() -> None:
    a = RGBDRoomsDataset(pairs=3, seed=11, resolution=64)
    b = RGBDRoomsDataset(pairs=6, seed=11, resolution=64)
    pid = a.pair_ids()[2]
    assert b.pair_ids()[2] == pid
    p1, p2, p3 = a.load(pid), b.load(pid), a.load(pid)
    for other in (p2, p3):
        np.testing.assert_array_equal(p1.T_gt, other.T_gt)
        for x, y in ((p1.source_rgbd, other.source_rgbd), (p1.target_rgbd, other.target_rgbd)):
            np.testing.assert_array_equal(x.depth, y.depth)
            np.testing.assert_array_equal(x.color, y.color)
        assert p1.meta == other.meta and p1.extras == other.extras
    assert a.input_hash() == b.input_hash()
    c = RGBDRoomsDataset(pairs=3, seed=12, resolution=64).load(pid)
    assert not np.allclose(c.T_gt, p1.T_gt)


def _interp_depth_error(pair: Pair, views: RoomPairViews, T: np.ndarray) -> tuple[np.ndarray, int]:
    """|z − z_target| for source pixels whose projection into the target falls between four target
    pixels that all see the same triangle as the source pixel: there 1/z is affine in (u, v), so bilinear
    interpolation of the target's 1/z is exact. Returns the errors (m) and the number of valid pixels."""
    src, tgt = pair.source_rgbd, pair.target_rgbd
    tri_s, tri_t = views.clean[0].triangle.reshape(-1), views.clean[1].triangle
    keep = src.valid.reshape(-1)
    cam = transform_points(T, src.camera_points()[keep])
    K = tgt.K
    u = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
    v = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
    h, w = tgt.shape
    inside = (cam[:, 2] > 0) & (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
    u, v, z, tri = u[inside], v[inside], cam[inside, 2], tri_s[keep][inside]
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    same = np.ones(len(u), dtype=bool)
    inv = np.zeros(len(u))
    for dv, du, wgt in (
        (0, 0, (1 - fu) * (1 - fv)),
        (0, 1, fu * (1 - fv)),
        (1, 0, (1 - fu) * fv),
        (1, 1, fu * fv),
    ):
        d = tgt.depth[v0 + dv, u0 + du]
        same &= (tri_t[v0 + dv, u0 + du] == tri) & (d > 0)
        inv += wgt * np.where(d > 0, 1.0 / np.where(d > 0, d, 1.0), 0.0)
    return np.abs(z[same] - 1.0 / inv[same]), int(keep.sum())


def test_ground_truth_is_exact(exact_pairs: list[tuple[Pair, RoomPairViews]]) -> None:
    for pair, views in exact_pairs:
        err, n_valid = _interp_depth_error(pair, views, pair.T_gt)
        # Enough pixels take part for the check to mean something (fewer in the low-overlap bin).
        assert len(err) >= (0.2 if pair.meta["bin"] == "high" else 0.02) * n_valid, pair.pair_id
        assert err.max() < 1e-6, pair.pair_id
        # The same check fails for a ground truth off by 1 mm along the target's optical axis.
        off = pair.T_gt.copy()
        off[2, 3] += 0.001
        err_off, _ = _interp_depth_error(pair, views, off)
        assert np.median(err_off) > 2e-4, pair.pair_id


def _nearest_pixel_overlap(pair: Pair) -> float:
    """An independent, cruder overlap: nearest target pixel, depth within 3 cm + 3 %."""
    src, tgt = pair.source_rgbd, pair.target_rgbd
    cam = transform_points(pair.T_gt, src.camera_points()[src.valid.reshape(-1)])
    K = tgt.K
    u = np.rint(K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]).astype(int)
    v = np.rint(K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]).astype(int)
    h, w = tgt.shape
    inside = (cam[:, 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    zt = np.zeros(len(u))
    zt[inside] = tgt.depth[v[inside], u[inside]]
    return float(np.mean(inside & (zt > 0) & (np.abs(cam[:, 2] - zt) < 0.03 + 0.03 * zt)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_overlap_bins_respected(seed: int) -> None:
    ds = _exact(seed, 4, resolution=64)
    for i, pid in enumerate(ds.pair_ids()):
        pair = ds.load(pid)
        which = "high" if i % 2 == 0 else "low"
        assert pair.meta["bin"] == which and pid.endswith(which)
        lo, hi = BINS[which].overlap
        assert lo <= pair.meta["overlap"] <= hi, pid
        assert abs(_nearest_pixel_overlap(pair) - pair.meta["overlap"]) < 0.1, pid
    low = RGBDRoomsDataset(pairs=1, seed=seed, bin="low", resolution=64).load("0000-room00-low")
    assert BINS["low"].overlap[0] <= low.meta["overlap"] <= BINS["low"].overlap[1]


@pytest.mark.parametrize("seed", [4, 5])
def test_photometric_switch_is_exactly_the_recorded_gain_and_bias(seed: int) -> None:
    pid = "0000-room00-high"
    off = RGBDRoomsDataset(pairs=1, seed=seed, resolution=64, photometric=False).load(pid)
    gain = RGBDRoomsDataset(pairs=1, seed=seed, resolution=64, vignetting=False, specular=False).load(pid)
    full = RGBDRoomsDataset(pairs=1, seed=seed, resolution=64).load(pid)
    np.testing.assert_array_equal(off.T_gt, full.T_gt)  # the poses ignore the photometric switch
    assert off.extras["source_photometric"] == {"alpha": 0.0, "beta": 0.0, "vignetting": 0.0, "specular": 0.0}
    for view in ("source", "target"):
        clean = getattr(off, f"{view}_rgbd").color
        p = gain.extras[f"{view}_photometric"]
        assert p["vignetting"] == 0.0 and p["specular"] == 0.0 and abs(p["alpha"]) > 1e-3
        expected = np.clip(np.exp(p["alpha"]) * clean + p["beta"], 0.0, 1.0)
        np.testing.assert_allclose(getattr(gain, f"{view}_rgbd").color, expected, rtol=0, atol=1e-12)
        assert np.abs(getattr(gain, f"{view}_rgbd").color - clean).mean() > 0.01
        q = full.extras[f"{view}_photometric"]
        assert (
            (q["alpha"], q["beta"]) == (p["alpha"], p["beta"]) and q["vignetting"] > 0 and q["specular"] > 0
        )
        # Vignetting darkens the corners relative to the gain/bias-only image.
        corner = np.s_[:6, :6]
        assert (
            getattr(full, f"{view}_rgbd").color[corner].mean()
            < getattr(gain, f"{view}_rgbd").color[corner].mean()
        )
    assert gain.extras["source_photometric"] != gain.extras["target_photometric"]


@pytest.mark.parametrize("z", [0.8, 2.0, 3.5])
def test_depth_noise_sigma_at_known_depth(z: float) -> None:
    expected = float(kinect_sigma(z))
    for seed in range(3):
        depth = noisy_depth(np.full((256, 256), z), np.random.default_rng(seed))
        valid = depth > 0
        holes = 1.0 - valid.mean()
        assert 1e-4 < holes < 0.1
        r = depth[valid] - z
        assert np.std(r) == pytest.approx(expected, rel=0.03)
        assert abs(np.mean(r)) < 4 * expected / np.sqrt(r.size)


def test_dataset_noise_is_the_kinect_model() -> None:
    pid = "0000-room00-high"
    clean = RGBDRoomsDataset(pairs=1, seed=7, noise=False).load(pid)
    noisy = RGBDRoomsDataset(pairs=1, seed=7).load(pid)
    np.testing.assert_array_equal(clean.T_gt, noisy.T_gt)  # the poses ignore the noise switch
    for view in ("source_rgbd", "target_rgbd"):
        z0, z1 = getattr(clean, view).depth, getattr(noisy, view).depth
        both = (z0 > 0) & (z1 > 0)
        assert 0.0 < 1.0 - both.sum() / (z0 > 0).sum() < 0.1  # some holes, not many
        r = (z1[both] - z0[both]) / kinect_sigma(z0[both])
        assert np.std(r) == pytest.approx(1.0, abs=0.05) and abs(np.mean(r)) < 0.05


def test_colour_is_informative(exact_pairs: list[tuple[Pair, RoomPairViews]]) -> None:
    for pair, views in exact_pairs:
        for frame, clean in zip(views.frames, views.clean, strict=True):
            assert frame.color.std(axis=(0, 1)).min() > 0.03
            lum = frame.color.mean(axis=2)
            big = [
                k for k in np.unique(clean.surface) if k >= 0 and np.count_nonzero(clean.surface == k) > 400
            ]
            assert big, pair.pair_id
            for k in big:  # textured within every large surface, not one flat colour
                values = lum[clean.surface == k]
                assert values.std() > 0.01 and len(np.unique(np.round(values, 3))) > 50, (pair.pair_id, k)
        surfaces_seen = np.unique(views.clean[1].surface)
        assert len(surfaces_seen[surfaces_seen >= 0]) >= 3


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"bin": "middle"}, "unknown bin 'middle'; known: high, low, both"),
        ({"resolution": 0}, "resolution must be an integer ≥ 16"),
        ({"resolution": [64]}, "resolution must be"),
        ({"rooms": 0}, "rooms must be an integer ≥ 1"),
        ({"noise": "yes"}, "noise must be true or false"),
        ({"photometric": 1}, "photometric must be true or false"),
        ({"pairs": 0}, "pairs must be an integer ≥ 1"),
        ({"seed": -1}, "seed must be an integer ≥ 0"),
    ],
)
def test_bad_options_are_one_line_errors(options: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError) as info:
        RGBDRoomsDataset(**options)
    message = str(info.value)
    assert message.startswith("rgbd-rooms: ") and needle in message and "\n" not in message


def test_unknown_pair_and_unfillable_bin(monkeypatch: pytest.MonkeyPatch) -> None:
    ds = RGBDRoomsDataset(pairs=2, resolution=32)
    with pytest.raises(PairLoadError, match="unknown pair id 'nope'"):
        ds.load("nope")
    first = ds.load("0000-room00-high")
    shipped = pickle.loads(pickle.dumps(ds))  # a process pool ships datasets; the Open3D scene is rebuilt
    np.testing.assert_array_equal(shipped.load("0000-room00-high").source_rgbd.depth, first.source_rgbd.depth)
    monkeypatch.setitem(BINS, "high", Bin((0.999, 1.0), (40.0, 45.0), (0.9, 1.0)))
    monkeypatch.setattr(rooms_module, "MAX_TARGETS", 3)
    with pytest.raises(PairLoadError) as info:
        ds.load("0000-room00-high")
    assert "pair 0000-room00-high: no 'high'-bin view pair (overlap 0.999–1.0)" in str(info.value)
    assert "\n" not in str(info.value)
