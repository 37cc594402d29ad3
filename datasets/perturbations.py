"""The ``perturbations`` dataset: published fixed-perturbation sets applied to shapes, as PointNetLK/FMR test.

A perturbation set is a CSV file with one rigid motion per row, six numbers separated by commas (or
whitespace); ``#`` comments, blank lines and one header line of names are skipped:

* ``format="rotvec"`` (FMR's ``pert_000.csv`` / ``pert_010.csv``): a rotation vector ``w`` (radians,
  axis·angle) then a translation ``t``; the motion is ``g = [exp(w) | t]``.
* ``format="twist"`` (PointNetLK-Revisited's ``gt_poses.csv``): an se(3) twist ``ξ = (ω, v)``; the motion
  is ``g = exp(ξ)``, the SE(3) exponential (:func:`~regbench.geometry.se3_exp`, so ``t = V v``).

Both codes move the template ``p0`` to the source ``p1 = g · p0``. Here the template is the **target**, so
the ground truth (target ← source) is ``T_gt = g⁻¹`` and ``T_init`` is the identity. Pair ``(shape k,
row r)`` samples the (normalised) shape twice, independently, from two children of
``SeedSequence(seed, spawn_key=(k, r))``: sample A is the target, ``g`` applied to sample B is the source.
Lengths are those of the normalised shape (``normalize="unit-cube"``, the units the CSV translations are
written in) or the file's own units (``normalize="none"``).

Pair ids are ``"{shape stem}/{row:04d}"`` (rows counted from 0), shape-major. Generated shapes are named
``"{k:02d}-{family}"``.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Dataset, Modality, hash_files, hash_generator
from regbench.datasets.gen.families import FAMILIES, make_shape
from regbench.datasets.gen.primitives import Shape
from regbench.datasets.gen.sampling import sample_surface, sample_vertices
from regbench.datasets.io.meshes import MESH_SUFFIXES, read_mesh
from regbench.datasets.options import MAX_PAIRS, integer_option, pair_count_limit, pairs_option
from regbench.errors import ConfigError, InvalidInputError, PairLoadError
from regbench.geometry import Normalizer, invert, make_transform, se3_exp, so3_exp
from regbench.types import Pair, PointCloud

__all__ = ["PerturbationSetDataset", "perturbation_transform", "read_perturbations"]

FORMATS: tuple[str, ...] = ("rotvec", "twist")
SAMPLINGS: tuple[str, ...] = ("vertices", "surface")
NORMALIZATIONS: tuple[str, ...] = ("unit-cube", "none")
DEFAULT_POINTS = 1024
#: Most points per cloud: sampling a shape's surface takes about 230 bytes per point, as ``synthetic``.
MAX_POINTS = 5_000_000
_WHY_POINTS = "sampling a pair takes about 230 bytes per point: some 1.1 GiB at the limit"
_WHY_COUNT = "shapes × rows are the pairs, planned in memory before the run"
DEFAULT_COUNT = 3
DEFAULT_SHAPES = "generated:primitives,furniture,rubble"
_GENERATED = "generated:"
#: What a shapes folder contributes (``.txt``/``.pts`` only when named: folders hold README/licence texts).
FOLDER_SUFFIXES: tuple[str, ...] = (".off", ".obj", ".ply", ".pcd", ".xyz", ".npy")
_CELLS = re.compile(r"\s*,\s*|\s+")


# ------------------------------------------------------------------------------------------------------
# The perturbation file
# ------------------------------------------------------------------------------------------------------


def read_perturbations(path: Path | str) -> np.ndarray:
    """The rows of a perturbation CSV as (M,6) float64, in file order.

    Raises:
        ConfigError: ``"<file> line <n>: <what is wrong>"`` (1-based lines) for a row without exactly six
            cells, a cell that is not a finite number, or a file that is missing, unreadable or empty.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(f"{path}: perturbation file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot be read as a perturbation CSV ({exc})") from exc
    rows: list[list[float]] = []
    first = True
    for line_no, line in enumerate(text.splitlines(), start=1):
        content = line.split("#", 1)[0].strip()
        if not content:
            continue
        cells = _CELLS.split(content)
        if first and not any(_is_number(c) for c in cells):
            first = False
            continue  # a header line of column names
        first = False
        rows.append(_row(path, line_no, cells))
    if not rows:
        raise ConfigError(f"{path}: holds no perturbation rows")
    return np.array(rows, dtype=np.float64)


def _row(path: Path, line_no: int, cells: list[str]) -> list[float]:
    where = f"{path} line {line_no}"
    if len(cells) != 6:
        raise ConfigError(f"{where}: has {len(cells)} values, expected 6 (3 rotation, then 3 translation)")
    bad = next((c for c in cells if not _is_number(c)), None)
    if bad is not None:
        raise ConfigError(f"{where}: {bad!r} is not a number")
    values = [float(c) for c in cells]
    if not all(np.isfinite(values)):
        raise ConfigError(f"{where}: holds a non-finite value ({', '.join(cells)})")
    return values


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def perturbation_transform(row: np.ndarray, fmt: str) -> np.ndarray:
    """The 4×4 motion ``g`` (template → source) of one (6,) CSV row in ``fmt`` (``rotvec`` or ``twist``)."""
    row = np.asarray(row, dtype=np.float64)
    if fmt == "rotvec":
        return make_transform(so3_exp(row[:3]), row[3:])
    if fmt == "twist":
        return se3_exp(row)
    raise ConfigError(f"perturbations: format must be one of {', '.join(FORMATS)}, got {fmt!r}")


# ------------------------------------------------------------------------------------------------------
# Shapes
# ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _ShapeSource:
    """Where shape ``index`` comes from: a file (``path``) or a generated ``family``."""

    index: int
    stem: str
    path: Path | None = None
    family: str | None = None


@dataclass(frozen=True, eq=False)
class _Surface:
    """A loaded, normalised shape: mesh vertices (V,3) and faces (F,3), or a generated shape + normaliser."""

    vertices: np.ndarray
    faces: np.ndarray
    shape: Shape | None = None
    normalizer: Normalizer | None = None

    def sample(self, n: int, rng: np.random.Generator, sampling: str) -> PointCloud:
        """n points (normalised units); generated shapes are always sampled on their surface, with normals."""
        if self.shape is not None:
            points, normals = self.shape.sample(n, rng)
            return PointCloud(self.normalizer.points(points) if self.normalizer else points, normals)
        if sampling == "surface":
            return PointCloud(sample_surface(self.vertices, self.faces, n, rng))
        return PointCloud(sample_vertices(self.vertices, n, rng))


def _file_surface(path: Path, normalize: str) -> _Surface:
    """Read and normalise a shape file; PairLoadError naming the file when it is corrupt or flat."""
    vertices, faces = read_mesh(path)
    if normalize == "unit-cube":
        extent = float((vertices.max(axis=0) - vertices.min(axis=0)).max())
        if not extent > 0:
            raise PairLoadError(f"{path}: every vertex is the same point; cannot normalise", path=str(path))
        vertices = Normalizer.unit_cube(vertices).points(vertices)
    return _Surface(vertices, faces)


def _generated_surface(shape: Shape, normalize: str) -> _Surface:
    normalizer = None
    if normalize == "unit-cube":
        lo, hi = shape.bounds()
        normalizer = Normalizer(center=(lo + hi) / 2.0, scale=float((hi - lo).max()))
    return _Surface(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), shape, normalizer)


def _shape_sources(value: str | Path | Sequence[str | Path], count: int | None) -> list[_ShapeSource]:
    """Parse the ``shapes`` option: ``generated:FAMILY[,…]``, or files and folders (comma-separated or a
    sequence). ConfigError for a missing path, an unreadable suffix, an empty folder or a repeated stem."""
    if isinstance(value, str) and value.strip().startswith(_GENERATED):
        families = [f.strip() for f in value.strip()[len(_GENERATED) :].split(",") if f.strip()]
        if not families or any(f not in FAMILIES for f in families):
            raise ConfigError(
                f"perturbations: shapes {value!r} names no family or an unknown one",
                hint=f"known families: {', '.join(FAMILIES)}",
            )
        n = (
            DEFAULT_COUNT
            if count is None
            else _int_option("count", count, 1, at_most=MAX_PAIRS, why=_WHY_COUNT)
        )
        return [
            _ShapeSource(k, f"{k:02d}-{families[k % len(families)]}", family=families[k % len(families)])
            for k in range(n)
        ]
    if count is not None:
        raise ConfigError("perturbations: count applies only to shapes = 'generated:FAMILY,…'")
    listed = [value] if isinstance(value, str | Path) else value
    if not isinstance(listed, Sequence) or not all(isinstance(v, str | Path) for v in listed):
        raise ConfigError(f"perturbations: shapes must be paths or 'generated:FAMILY,…', got {value!r}")
    items = value.split(",") if isinstance(value, str) else [value] if isinstance(value, Path) else value
    paths = [p for item in items for p in _expand(Path(str(item).strip()).expanduser()) if str(item).strip()]
    if not paths:
        raise ConfigError(f"perturbations: shapes {value!r} names no shape file")
    seen: dict[str, Path] = {}
    for path in paths:
        if path.stem in seen:
            raise ConfigError(
                f"perturbations: shapes {seen[path.stem]} and {path} share the stem {path.stem!r}, "
                "which names their pairs"
            )
        seen[path.stem] = path
    return [_ShapeSource(k, path.stem, path=path) for k, path in enumerate(paths)]


def _expand(path: Path) -> list[Path]:
    """A shape file as itself, a folder as its shape files (sorted by name)."""
    if path.is_dir():
        found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in FOLDER_SUFFIXES)
        if not found:
            raise ConfigError(f"{path}: holds no shape files ({', '.join(FOLDER_SUFFIXES)})")
        return found
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ConfigError(f"{path}: unknown shape format {path.suffix!r} (known: {', '.join(MESH_SUFFIXES)})")
    if not path.is_file():
        raise ConfigError(f"{path}: shape file not found")
    return [path]


# ------------------------------------------------------------------------------------------------------
# Options
# ------------------------------------------------------------------------------------------------------


def _int_option(
    name: str, value: object, minimum: int = 1, *, at_most: int | None = None, why: str = ""
) -> int:
    return integer_option("perturbations", name, value, minimum, digit_strings=True, at_most=at_most, why=why)


def _choice_option(name: str, value: object, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ConfigError(f"perturbations: {name} must be one of {', '.join(choices)}, got {value!r}")
    return str(value)


def _csv_option(root: str | Path | None, perturbations: str | Path | None) -> Path:
    """The CSV path from ``perturbations`` or its alias ``root`` (``--dataset perturbations:FILE.csv``)."""
    if root is not None and perturbations is not None and Path(root) != Path(perturbations):
        raise ConfigError(f"perturbations: root {root} and perturbations {perturbations} differ")
    given = perturbations if perturbations is not None else root
    if given is not None and not isinstance(given, str | Path):
        raise ConfigError(f"perturbations: perturbations must be the path of a CSV file, got {given!r}")
    if given is None:
        raise ConfigError(
            "perturbations: needs perturbations = a perturbation CSV",
            hint="e.g. --dataset perturbations:pert_010.csv, or perturbations = ... in the [dataset] table",
        )
    path = Path(given).expanduser()
    if not path.is_file():
        raise ConfigError(f"{path}: perturbation file not found")
    return path


class PerturbationSetDataset(Dataset):
    """Shapes × rows of a fixed perturbation CSV (FMR / PointNetLK evaluation sets).

    Options (keyword-only):
        perturbations: the CSV file (required; ``root`` is an alias, for ``--dataset perturbations:FILE``).
        format: ``rotvec`` (default; FMR's pert_*.csv) or ``twist`` (se(3) twists, Revisited gt_poses.csv).
        shapes: a mesh/cloud file, a folder of them (``*.off``, ``*.obj``, ``*.ply``, ``*.pcd``, ``*.xyz``,
            ``*.npy``, sorted), a comma-separated list or sequence of those, or ``generated:FAMILY[,…]``
            (procedural shapes of :mod:`regbench.datasets.gen.families`, cycled; default
            ``generated:primitives,furniture,rubble``).
        count: the number of generated shapes (default 3; only with ``generated:``).
        rows: use the first ``rows`` rows of the CSV (default: all).
        pairs: use only the first ``pairs`` pairs (shape-major).
        points: points per cloud (default 1024).
        sampling: ``vertices`` (default: mesh vertices resampled, as PointNetLK/FMR do) or ``surface``
            (area-weighted uniform on the faces; vertices when a file has none). Generated shapes have no
            vertices and are always sampled on their surface.
        normalize: ``unit-cube`` (default: bounding-box centre to the origin, divided by the largest
            bounding-box extent) or ``none``; applied to each shape before sampling.
        seed: seed of the samplings (≥ 0).

    Raises:
        ConfigError: from ``__init__``, naming the option, the missing file, or the CSV file and line.
    """

    name: ClassVar[str] = "perturbations"
    modality: ClassVar[Modality] = "synthetic"
    version: ClassVar[str] = "1"
    samples_points: ClassVar[bool] = True
    default_success: ClassVar[str] = "synthetic"
    default_perturbation: ClassVar[str] = ""  # the perturbation is the CSV's

    def __init__(
        self,
        *,
        root: str | Path | None = None,
        perturbations: str | Path | None = None,
        format: str = "rotvec",
        shapes: str | Path | Sequence[str | Path] = DEFAULT_SHAPES,
        count: int | None = None,
        rows: int | None = None,
        pairs: int | None = None,
        points: int | None = None,
        sampling: str = "vertices",
        normalize: str = "unit-cube",
        seed: int = 0,
    ) -> None:
        self.format = _choice_option("format", format, FORMATS)
        self.sampling = _choice_option("sampling", sampling, SAMPLINGS)
        self.normalize = _choice_option("normalize", normalize, NORMALIZATIONS)
        self.n_points = _int_option(
            "points", DEFAULT_POINTS if points is None else points, 1, at_most=MAX_POINTS, why=_WHY_POINTS
        )
        n_pairs = None if pairs is None else pairs_option("perturbations", pairs, digit_strings=True)
        self.rows = None if rows is None else _int_option("rows", rows, 1, at_most=MAX_PAIRS, why=_WHY_COUNT)
        super().__init__(pairs=n_pairs, points=self.n_points, seed=_int_option("seed", seed, 0))
        self.csv = _csv_option(root, perturbations)
        self.count = count
        self.sources = _shape_sources(shapes, count)
        self.shapes_option = str(shapes) if isinstance(shapes, str | Path) else ",".join(map(str, shapes))
        table = read_perturbations(self.csv)
        self.table = table[: self.rows] if self.rows is not None else table
        count = len(self.sources) * len(self.table)
        if n_pairs is None:
            pair_count_limit("perturbations", count, "shapes × rows")
        ids = (f"{s.stem}/{r:04d}" for s in self.sources for r in range(len(self.table)))
        self._ids = tuple(itertools.islice(ids, n_pairs if n_pairs is not None else count))
        self._index = {pid: i for i, pid in enumerate(self._ids)}
        self._cached: tuple[int, _Surface | PairLoadError] | None = None

    # -- Dataset API ----------------------------------------------------------------------------------

    def pair_ids(self) -> Sequence[str]:
        return self._ids

    def load(self, pair_id: str) -> Pair:
        """Sample pair ``pair_id`` (``"airplane_0004/0007"``).

        Raises:
            PairLoadError: for an unknown id, or naming the shape file (and line) when it is corrupt.
        """
        index = self._index.get(pair_id)
        if index is None:
            raise PairLoadError(f"perturbations: no pair {pair_id!r}", field="pair_id")
        source_info = self.sources[index // len(self.table)]
        row = index % len(self.table)
        surface = self._surface(source_info)
        g = perturbation_transform(self.table[row], self.format)
        rng_a, rng_b = (
            np.random.default_rng(child)
            for child in np.random.SeedSequence(self.seed, spawn_key=(source_info.index, row)).spawn(2)
        )
        target = surface.sample(self.n_points, rng_a, self.sampling)
        moved = surface.sample(self.n_points, rng_b, self.sampling)
        meta = {
            "row": row,
            "angle_deg": float(np.degrees(np.linalg.norm(self.table[row, :3]))),
            "translation_norm": float(np.linalg.norm(g[:3, 3])),
            "shape": source_info.stem,
            "shape_file": source_info.path.name if source_info.path else f"generated:{source_info.family}",
            "csv_file": self.csv.name,
        }
        try:
            return Pair(pair_id, moved.transformed(g), target, T_gt=invert(g), T_init=np.eye(4), meta=meta)
        except InvalidInputError as exc:
            raise PairLoadError(f"{self.csv} row {row}: {exc.message}", path=str(self.csv)) from exc

    def input_hash(self) -> str:
        """sha256 over the CSV and shape files' bytes and the sampling settings (``rows``/``pairs`` left out:
        a pair is the same whatever they are)."""
        files = [self.csv, *(s.path for s in self.sources if s.path is not None)]
        return hash_generator(
            self.name,
            self.version,
            files=hash_files(files),
            shapes=[s.stem for s in self.sources],
            format=self.format,
            points=self.n_points,
            sampling=self.sampling,
            normalize=self.normalize,
            seed=self.seed,
        )

    def default_tau(self) -> float | None:
        """τ = 0.02·√(5000 / points) unit-cube units, as the synthetic dataset's at size 1 (None unscaled)."""
        return 0.02 * float(np.sqrt(5000 / self.n_points)) if self.normalize == "unit-cube" else None

    def options(self) -> dict[str, Any]:
        return {
            **super().options(),
            "perturbations": str(self.csv),
            "format": self.format,
            "shapes": self.shapes_option,
            "count": self.count,
            "rows": self.rows,
            "sampling": self.sampling,
            "normalize": self.normalize,
        }

    # -- shapes ---------------------------------------------------------------------------------------

    def _surface(self, source: _ShapeSource) -> _Surface:
        """The normalised shape, read once per run of consecutive pairs (pairs are shape-major)."""
        if self._cached is None or self._cached[0] != source.index:
            self._cached = (source.index, self._read_surface(source))
        found = self._cached[1]
        if isinstance(found, PairLoadError):
            raise found
        return found

    def _read_surface(self, source: _ShapeSource) -> _Surface | PairLoadError:
        if source.path is None:
            rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(source.index,)))
            return _generated_surface(make_shape(str(source.family), rng), self.normalize)
        try:
            return _file_surface(source.path, self.normalize)
        except PairLoadError as exc:
            return exc
