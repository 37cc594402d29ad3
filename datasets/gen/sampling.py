"""Points drawn from a triangle mesh: uniform on its surface, or from its vertices."""

from __future__ import annotations

import numpy as np

__all__ = ["sample_surface", "sample_vertices"]


def sample_vertices(vertices: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` of the (V,3) ``vertices`` as (n,3) float64, as PointNetLK and FMR resample a mesh.

    V ≥ n: ``n`` distinct vertices (drawn without replacement). V < n: concatenated random permutations,
    so every vertex appears ⌊n/V⌋ or ⌈n/V⌉ times (a draw with replacement, balanced), then shuffled.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    count = len(vertices)
    if count == 0:
        raise ValueError("cannot sample from zero vertices")
    if count >= n:
        return vertices[rng.choice(count, size=n, replace=False)]
    blocks = [rng.permutation(count) for _ in range(n // count)]
    blocks.append(rng.choice(count, size=n % count, replace=False))
    return vertices[rng.permutation(np.concatenate(blocks))]


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,3) float64 points uniform on the surface of a triangle mesh (area-weighted faces, uniform
    barycentric coordinates). Without faces, or when every face has zero area, it falls back to
    :func:`sample_vertices`."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return sample_vertices(vertices, n, rng)
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = float(areas.sum())
    if not total > 0:
        return sample_vertices(vertices, n, rng)
    pick = rng.choice(len(faces), size=n, p=areas / total)
    root = np.sqrt(rng.random(n))[:, None]  # sqrt: uniform in area, not clustered at the first corner
    r = rng.random(n)[:, None]
    return (1.0 - root) * a[pick] + root * (1.0 - r) * b[pick] + root * r * c[pick]
