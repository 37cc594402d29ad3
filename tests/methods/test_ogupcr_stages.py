"""Unit tests of the og-upcr stages against definitions and brute force (docs/algorithms.md §6.3–6.4)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from regbench.methods.ogupcr.descriptors import color_bins, color_histograms, rgb_to_hsv, rgb_to_lab
from regbench.methods.ogupcr.matching import lowe_weights, top_k_both_ways
from regbench.methods.ogupcr.overlap import overlap_ratio, random_overlap
from regbench.methods.ogupcr.procrustes import randomized_procrustes, weighted_procrustes
from regbench.methods.ogupcr.sc2 import (
    compatibility,
    leading_eigenvector,
    length_differences,
    nms_seeds,
    sc2_register,
    second_order,
)


def _pose(rng: np.random.Generator, angle: float = 40.0, shift: float = 0.5) -> np.ndarray:
    T = np.eye(4)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    theta = np.radians(angle)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T[:3, :3] = np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K
    T[:3, 3] = rng.uniform(-shift, shift, 3)
    return T


def _move(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


# -- weighted Procrustes ----------------------------------------------------------------------------------


def test_weighted_procrustes_is_exact_on_noise_free_pairs_batched() -> None:
    rng = np.random.default_rng(1)
    poses = [_pose(rng, angle) for angle in (5.0, 60.0, 170.0)]
    p = rng.normal(size=(3, 40, 3))
    q = np.stack([_move(T, pb) for T, pb in zip(poses, p, strict=True)])
    w = rng.uniform(0.1, 1.0, size=(3, 40))
    T = weighted_procrustes(torch.from_numpy(p), torch.from_numpy(q), torch.from_numpy(w)).numpy()
    np.testing.assert_allclose(T, np.stack(poses), atol=1e-9)
    # Zero weights give the identity instead of a NaN pose.
    eye = weighted_procrustes(torch.from_numpy(p[0]), torch.from_numpy(q[0]), torch.zeros(40))
    np.testing.assert_array_equal(eye.numpy(), np.eye(4))


def test_weighted_procrustes_weights_decide_between_two_motions() -> None:
    rng = np.random.default_rng(2)
    A, B = _pose(rng), _pose(rng)
    p = rng.normal(size=(60, 3))
    q = np.concatenate([_move(A, p[:30]), _move(B, p[30:])])
    w = np.r_[np.ones(30), np.zeros(30)]
    T = weighted_procrustes(torch.from_numpy(p), torch.from_numpy(q), torch.from_numpy(w)).numpy()
    np.testing.assert_allclose(T, A, atol=1e-9)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_randomized_procrustes_picks_the_subset_with_the_lowest_weighted_residual() -> None:
    for seed in range(4):
        rng = np.random.default_rng(seed)
        A = _pose(rng)
        p = rng.normal(size=(200, 3))
        q = _move(A, p)
        q[100:] = rng.normal(size=(100, 3)) * 2  # half outliers
        w = rng.uniform(0.2, 1.0, 200)
        pt, qt, wt = (torch.from_numpy(x) for x in (p, q, w))
        T, best, scores = randomized_procrustes(pt, qt, wt, np.random.default_rng(seed), 50, 0.05)
        # Re-draw the same subsets and score every pose independently.
        idx = np.argsort(np.random.default_rng(seed).random((50, 200)), axis=1)[:, :10]
        mine = []
        for sub in idx:
            Ts = weighted_procrustes(pt[sub], qt[sub], wt[sub]).numpy()
            mine.append(np.sum(w * np.linalg.norm(_move(Ts, p) - q, axis=1)) / w.sum())
        np.testing.assert_allclose(scores.numpy(), mine, rtol=1e-9)
        assert best == int(np.argmin(mine))
        np.testing.assert_allclose(
            T.numpy(), weighted_procrustes(pt[idx[best]], qt[idx[best]], wt[idx[best]])
        )


# -- Lowe weights and top-k -----------------------------------------------------------------------------


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.mark.parametrize(
    ("mode", "block"), [("cosine", 64), ("euclidean", 64), ("cosine", 97), ("cosine", 1024)]
)
def test_lowe_weights_match_brute_force_both_ways(mode: str, block: int) -> None:
    # Tiles that divide neither side (97), several tiles per side (64) and one tile for everything (1024).
    rng = np.random.default_rng(3)
    a, b = _unit(rng.normal(size=(300, 8))), _unit(rng.normal(size=(250, 8)))
    if mode == "cosine":
        d = np.maximum(1.0 - a @ b.T, 1e-9)
    else:
        d = np.maximum(np.linalg.norm(a[:, None] - b[None], axis=2), 1e-9)
    i, w, j, v = lowe_weights(torch.from_numpy(a), torch.from_numpy(b), mode, block=block)
    srt = np.sort(d, axis=1)
    np.testing.assert_array_equal(i.numpy(), np.argmin(d, axis=1))
    np.testing.assert_allclose(w.numpy(), 1 - srt[:, 0] / srt[:, 1], atol=1e-6)
    srt = np.sort(d, axis=0)
    np.testing.assert_array_equal(j.numpy(), np.argmin(d, axis=0))
    np.testing.assert_allclose(v.numpy(), 1 - srt[0] / srt[1], atol=1e-6)


def test_lowe_weights_ties_across_tiles_keep_the_first_index() -> None:
    # b's rows 10 and 200 are equal and lie in different tiles: every a row whose nearest is that
    # descriptor must name row 10 (as one max over the whole row would) with weight 0 (1st = 2nd).
    rng = np.random.default_rng(5)
    a, b = _unit(rng.normal(size=(150, 4))), _unit(rng.normal(size=(260, 4)))
    b[200] = b[10]
    a[:5] = b[10] + 1e-3 * rng.normal(size=(5, 4))
    i, w, _, _ = lowe_weights(torch.from_numpy(_unit(a)), torch.from_numpy(b), block=64)
    assert (i[:5] == 10).all() and (w[:5] == 0).all()


def test_lowe_weights_ties_inside_a_tile_keep_the_first_index_both_ways() -> None:
    # Equal descriptors in different column groups of one tile (rows 3 and 150 of b; rows 7 and 130 of a):
    # the first index wins and the weight is 0, in both directions.
    rng = np.random.default_rng(6)
    a, b = _unit(rng.normal(size=(200, 4))), _unit(rng.normal(size=(180, 4)))
    b[150] = b[3]
    a[:4] = _unit(b[3] + 1e-3 * rng.normal(size=(4, 4)))
    a[130] = a[7]
    b[:3] = _unit(a[7] + 1e-3 * rng.normal(size=(3, 4)))
    i, w, j, v = lowe_weights(torch.from_numpy(a), torch.from_numpy(b), block=1024)
    assert (i[:4] == 3).all() and (w[:4] == 0).all()
    assert (j[:3] == 7).all() and (v[:3] == 0).all()


def test_top_k_both_ways_counts_validity_and_duplicates() -> None:
    rng = np.random.default_rng(4)
    fp, fq = _unit(rng.normal(size=(120, 6))), _unit(rng.normal(size=(100, 6)))
    vp, vq = rng.random(120) < 0.7, rng.random(100) < 0.6
    for k in (10, 1000):
        c = top_k_both_ways(*(torch.from_numpy(x) for x in (fp, fq, vp, vq)), k=k)
        assert len(c) == min(k, vp.sum()) + min(k, vq.sum())
        assert vp[c.src.numpy()].all() and vq[c.tgt.numpy()].all()
        # The P→Q half holds the k highest brute-force weights among the valid pixels.
        ip, iq = np.flatnonzero(vp), np.flatnonzero(vq)
        d = np.maximum(1.0 - fp[ip] @ fq[iq].T, 1e-9)
        srt = np.sort(d, axis=1)
        w = 1 - srt[:, 0] / srt[:, 1]
        n = min(k, len(ip))
        np.testing.assert_allclose(np.sort(c.weight.numpy()[:n]), np.sort(w)[-n:], atol=1e-6)
        np.testing.assert_array_equal(c.tgt.numpy()[:n], iq[np.argmin(d, axis=1)][np.argsort(-w)[:n]])
    # k above the valid count keeps every valid pixel once per direction, so mutual pairs repeat.
    pairs = list(zip(c.src.tolist(), c.tgt.tolist(), strict=True))
    assert len(set(pairs)) < len(pairs)


# -- SC² ------------------------------------------------------------------------------------------------


def test_compatibility_and_second_order_match_their_definitions() -> None:
    rng = np.random.default_rng(5)
    p = rng.uniform(0, 0.5, size=(12, 3))
    q = p + rng.normal(scale=0.04, size=(12, 3))
    d_thr = 0.1
    hard, soft = compatibility(length_differences(torch.from_numpy(p), torch.from_numpy(q)), d_thr)
    sc2 = second_order(hard).numpy()
    H = np.zeros((12, 12))
    for i, j in itertools.product(range(12), repeat=2):
        dij = abs(np.linalg.norm(p[i] - p[j]) - np.linalg.norm(q[i] - q[j]))
        H[i, j] = float(dij < d_thr and i != j)
        assert soft[i, j].item() == pytest.approx(0.0 if i == j else max(0.0, 1 - dij**2 / d_thr**2))
    np.testing.assert_array_equal(hard.numpy(), H)
    for i, j in itertools.product(range(12), repeat=2):
        assert sc2[i, j] == H[i, j] * sum(H[i, k] * H[k, j] for k in range(12))
    assert 0 < H.sum() < 12 * 11  # the draw exercises both outcomes


def test_nms_seeds_match_brute_force() -> None:
    for seed in range(3):
        rng = np.random.default_rng(seed)
        pts, conf = rng.uniform(0, 1, size=(80, 3)), rng.random(80)
        got = nms_seeds(torch.from_numpy(pts), torch.from_numpy(conf), 0.25, 7).numpy()
        dist = np.linalg.norm(pts[:, None] - pts[None], axis=2)
        cand = [i for i in range(80) if all(conf[i] >= conf[j] for j in range(80) if dist[i, j] < 0.25)]
        want = sorted(cand, key=lambda i: -conf[i])[:7]
        np.testing.assert_array_equal(got, want)


def test_leading_eigenvector_of_a_known_matrix() -> None:
    M = torch.tensor([[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 0.5]], dtype=torch.float64)
    v = leading_eigenvector(M, iterations=100)
    np.testing.assert_allclose(v.numpy(), [2**-0.5, 2**-0.5, 0.0], atol=1e-6)


def test_sc2_recovers_the_pose_among_many_outliers() -> None:
    for seed in range(4):
        rng = np.random.default_rng(seed)
        A = _pose(rng, 30.0, 0.3)
        p = rng.uniform(-1, 1, size=(400, 3))
        q = _move(A, p) + rng.normal(scale=0.005, size=(400, 3))
        out = rng.random(400) < 0.8  # 80 % outliers
        q[out] = rng.uniform(-1, 1, size=(int(out.sum()), 3))
        conf = torch.from_numpy(rng.random(400))
        res = sc2_register(torch.from_numpy(p), torch.from_numpy(q), conf)
        assert rotation_error(res.T.numpy(), A) < 1.0
        assert np.linalg.norm(res.T.numpy()[:3, 3] - A[:3, 3]) < 0.02
        assert abs(res.n_inliers - int((~out).sum())) <= 0.05 * 400


def rotation_error(T: np.ndarray, G: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3].T @ G[:3, :3]) - 1) / 2, -1, 1))))


# -- RO -------------------------------------------------------------------------------------------------


def test_overlap_ratio_sides_on_a_known_configuration() -> None:
    src = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], 1)
    tgt = np.stack([np.arange(4.0), np.zeros(4), np.zeros(4)], 1)  # 4 of the 10 source points
    T = np.eye(4)[None]
    assert overlap_ratio(src, tgt, T, 0.1, "source")[0] == pytest.approx(0.4)
    assert overlap_ratio(src, tgt, T, 0.1, "target")[0] == pytest.approx(1.0)
    assert overlap_ratio(src, tgt, T, 0.1, "symmetric")[0] == pytest.approx(0.7)


def test_ro_rewards_subsets_whose_pose_overlaps() -> None:
    for seed in range(4):
        rng = np.random.default_rng(seed)
        A = _pose(rng, 20.0, 0.2)
        cloud = rng.uniform(
            -1, 1, size=(3000, 3)
        )  # NN spacing ~8 cm ≫ τ = 2 cm: a wrong pose barely overlaps
        target = _move(A, cloud)
        p = cloud[:200]
        q = _move(A, p)
        out = np.zeros(200, bool)
        out[rng.choice(200, 60, replace=False)] = (
            True  # 30 % outliers: subsets of 4 are clean 24 % of the time
        )
        q[out] = rng.uniform(-1, 1, size=(60, 3))
        w0 = torch.from_numpy(rng.uniform(0.5, 1.0, 200))
        ro = random_overlap(
            torch.from_numpy(p),
            torch.from_numpy(q),
            w0,
            cloud,
            target,
            np.random.default_rng(seed),
            n_subsets=10,
            ratio=0.02,
            tau=0.02,
        )
        # Every weight moved by w_r per accepted subset holding it and w_p per rejected one.
        idx = np.random.default_rng(seed).integers(0, 200, size=(10, 4))
        factor = np.ones(200)
        for sub, ok in zip(idx, ro.accepted, strict=True):
            factor[np.unique(sub)] *= 2.0 if ok else 0.5
        np.testing.assert_allclose(ro.weights.numpy(), w0.numpy() * factor)
        clean = np.array([not out[sub].any() for sub in idx])
        assert clean.any() and ro.accepted[clean].all()
        np.testing.assert_allclose(ro.overlaps[clean], 1.0)
        assert ro.best_overlap == pytest.approx(1.0)
        gain = ro.weights.numpy() / w0.numpy()
        assert np.mean(gain[~out]) > np.mean(gain[out])


def test_colour_conversions_at_known_colours() -> None:
    rgb = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    lab = rgb_to_lab(rgb)
    np.testing.assert_allclose(lab[0], [100, 0, 0], atol=0.1)
    np.testing.assert_allclose(lab[1], [0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(lab[2], [53.24, 80.09, 67.20], atol=0.2)
    np.testing.assert_allclose(rgb_to_hsv(rgb), [[0, 0, 1], [0, 0, 0], [0, 1, 1]])
    # White sits on the a = b = 0 bin edge (rounding decides), so only black and red are pinned.
    assert color_bins(rgb, "lab", 8)[1:].tolist() == [[0, 4, 4], [4, 7, 6]]


def test_normalised_colour_histograms_ignore_a_views_gain() -> None:
    """Under I → g·I (no clipping) HSV's hue and saturation stay and V scales, so histograms over
    standardised channels (per image or per neighbourhood) do not change, while raw ones do."""
    for seed in range(3):
        rng = np.random.default_rng(seed)
        pts = rng.uniform(0, 1, size=(400, 3))
        rgb = rng.uniform(0.05, 0.6, size=(400, 3))
        gain = float(np.exp(rng.uniform(0.2, 0.4)))

        def hist(colors: np.ndarray, normalize: str, pts: np.ndarray = pts) -> np.ndarray:
            return color_histograms(pts, colors, 0.3, 30, "hsv", 8, 0.01, normalize)

        for normalize in ("image", "local"):
            np.testing.assert_allclose(hist(gain * rgb, normalize), hist(rgb, normalize), atol=1e-9)
        assert not np.allclose(hist(gain * rgb, "raw"), hist(rgb, "raw"))
        # Local standardisation bins every neighbourhood around its own mean: both halves of the range used.
        local = hist(rgb, "local").reshape(400, 3, 8).sum(0)
        assert np.all(local[:, :4].sum(1) > 0) and np.all(local[:, 4:].sum(1) > 0)


# -- FPFH from the shared neighbour lists -----------------------------------------------------------------


def _open3d_fpfh(
    points: np.ndarray, normal_radius: float, radius: float, max_nn: int
) -> tuple[np.ndarray, ...]:
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(normal_radius, 30))
    cloud.orient_normals_towards_camera_location(np.zeros(3))
    param = o3d.geometry.KDTreeSearchParamHybrid(radius, max_nn)
    ref = np.asarray(o3d.pipelines.registration.compute_fpfh_feature(cloud, param).data).T
    return np.asarray(cloud.normals), ref


def test_fpfh_from_neighbours_equals_open3d_on_a_curved_surface() -> None:
    """Open3D's FPFH, value for value, from scipy's neighbour lists, on a wavy surface seen by a camera
    (no exactly flat patch, so no pair sits on the swap test's tie, where rounding decides)."""
    from regbench.methods.ogupcr.descriptors import neighbourhoods
    from regbench.methods.ogupcr.fpfh import fpfh_from_neighbours

    rng = np.random.default_rng(3)
    x, y = rng.uniform(-0.6, 0.6, (2, 3000))
    z = 2.0 + 0.15 * np.sin(5 * x) * np.cos(4 * y) + 0.1 * x
    points = np.stack((x, y, z), 1)
    normals, ref = _open3d_fpfh(points, 0.06, 0.15, 60)
    dist, nbr = neighbourhoods(points, 0.15, 60)
    ours = fpfh_from_neighbours(points, normals, nbr, dist)
    assert (ref.sum(1) > 0).all() and ours.shape == ref.shape
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9 * float(ref.max()))


def test_descriptors_agree_with_open3d_fpfh_on_a_real_frame() -> None:
    """On a SUN3D frame the descriptors stay those built on Open3D's FPFH: the only differences
    are pairs on the exact tie of Open3D's swap test (flat, fronto-parallel patches of quantised depth),
    where the two summation orders round differently."""
    from regbench.methods.ogupcr.descriptors import _unit_rows, neighbourhoods
    from regbench.methods.ogupcr.fpfh import fpfh_from_neighbours

    from .ogupcr_frames import sun3d

    frame = sun3d(116, 64)  # 64×64 keeps the test cheap; the same radii as at 128×128
    points = frame.camera_points()[frame.valid.reshape(-1)]
    normals, ref = _open3d_fpfh(points, 0.05, 0.125, 100)
    dist, nbr = neighbourhoods(points, 0.125, 100)
    ours = fpfh_from_neighbours(points, normals, nbr, dist)
    lonely = ref.sum(1) == 0  # points without a neighbour: zero in both
    assert np.array_equal(ours.sum(1) == 0, lonely) and lonely.mean() < 0.05
    cos = (_unit_rows(ours) * _unit_rows(ref)).sum(1)[~lonely]
    # Measured at writing (frame 116 at 64×64): 96 % identical, 99.3 % above 0.9999, the lowest 0.981.
    assert float(np.mean(cos > 1 - 1e-12)) > 0.9
    assert float(np.mean(cos > 0.9999)) > 0.98 and float(cos.min()) > 0.95
