"""ModelNet40 shapes as registration pairs, in the PointNetLK / FMR protocol (docs/protocols.md §2).

``root`` is one of three layouts, detected in this order:

* the PointNet HDF5 release (``regbench data fetch modelnet40``): ``ply_data_<split>*.h5`` files, each with
  ``data`` (N, 2048, 3) surface samples and ``label`` (N, 1), and ``shape_names.txt`` (one category a line,
  in label order). Reading it needs the optional ``h5py`` (``pip install "regbench[modelnet]"``);
* the Princeton OFF release (``ModelNet40.zip``, what PointNetLK and FMR read): ``<category>/<split>/*.off``;
* a flat folder of mesh files (``.off``, ``.ply``, ``.obj``), each file's category read from its name
  (``airplane_0004.off``, ``open3d_bathtub_0154.ply``: the longest category name the stem, less its
  trailing ``_<digits>``, ends with).

Each shape is one pair. Its points (mesh vertices, as PointNetLK's ``ModelNet`` loader takes them, or the
HDF5 samples) are normalised as PointNetLK's ``OnUnitCube``: divided by the largest bounding-box extent,
then centred on their mean; then ``points`` of them (default 1024) are drawn without replacement (with
replacement when the shape has fewer), seeded per shape. Source and target are the **same** points and
T_gt is the identity: the run's perturbation (``rotate=…,translate=…,noise=…``) moves the source, as the
protocol's ``p1 = exp(x)·p0`` does.

``categories``: ``"half2"`` (laptop … xbox, the 20 categories PointNetLK and FMR hold out: "unseen"),
``"half1"`` (airplane … lamp, the training half), ``"all"`` or a comma-separated list of names.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Modality, RootedDataset, RootKind, hash_files
from regbench.datasets.io.meshes import read_mesh
from regbench.errors import ConfigError, DatasetError, PairLoadError
from regbench.types import Pair, PointCloud

__all__ = ["CATEGORIES", "HALF1", "HALF2", "ModelNet40Dataset", "category_of"]

#: The 40 categories in label order (shape_names.txt); half1 / half2 as in PointNetLK's and FMR's
#: ``modelnet40_half1.txt`` / ``modelnet40_half2.txt`` (docs/protocols.md).
CATEGORIES = (
    "airplane", "bathtub", "bed", "bench", "bookshelf", "bottle", "bowl", "car", "chair", "cone",
    "cup", "curtain", "desk", "door", "dresser", "flower_pot", "glass_box", "guitar", "keyboard", "lamp",
    "laptop", "mantel", "monitor", "night_stand", "person", "piano", "plant", "radio", "range_hood", "sink",
    "sofa", "stairs", "stool", "table", "tent", "toilet", "tv_stand", "vase", "wardrobe", "xbox",
)  # fmt: skip
HALF1 = CATEGORIES[:20]
HALF2 = CATEGORIES[20:]
_SETS = {"half1": HALF1, "half2": HALF2, "all": CATEGORIES}
_MESH_SUFFIXES = (".off", ".ply", ".obj")
_SPLITS = ("test", "train")
_TRAILING_INDEX = re.compile(r"_\d+$")


def category_of(stem: str) -> str | None:
    """The ModelNet40 category a file stem names (``open3d_bathtub_0154`` → ``bathtub``), or None."""
    base = _TRAILING_INDEX.sub("", stem).lower()
    hits = [c for c in CATEGORIES if base == c or base.endswith("_" + c)]
    return max(hits, key=len) if hits else None


def _categories_option(value: object) -> tuple[str, ...]:
    if not isinstance(value, str):
        raise ConfigError(
            f"modelnet40: categories must be half1, half2, all or a list of names, got {value!r}"
        )
    if value in _SETS:
        return _SETS[value]
    names = tuple(n.strip() for n in value.split(",") if n.strip())
    bad = [n for n in names if n not in CATEGORIES]
    if bad or not names:
        raise ConfigError(
            f"modelnet40: unknown categor{'ies' if len(bad) > 1 else 'y'} {', '.join(bad) or value!r}",
            hint="half1, half2, all, or names from shape_names.txt (airplane, bathtub, …)",
        )
    return names


class ModelNet40Dataset(RootedDataset):
    """One pair per ModelNet40 shape of the chosen categories and split (see the module docstring).

    Pair ids are ``<category>/<file stem>`` (meshes) or ``<category>/<h5 file>:<index>`` (HDF5);
    ``meta`` holds ``category``, ``half`` (half1 / half2) and ``shape``.

    Raises:
        DatasetError: from ``__init__`` when ``root`` holds none of the layouts, or no shape of the
            chosen categories; ConfigError for a bad option.
    """

    name: ClassVar[str] = "modelnet40"
    modality: ClassVar[Modality] = "generic"
    default_success: ClassVar[str] = "synthetic"
    root_kind: ClassVar[RootKind] = "dir"
    root_expects: ClassVar[str] = "a ModelNet40 folder (PointNet HDF5, Princeton OFF tree, or mesh files)"
    samples_points: ClassVar[bool] = True

    def __init__(
        self,
        root: str | Path | None = None,
        *,
        pairs: int | None = None,
        points: int | None = None,
        seed: int = 0,
        categories: str = "all",
        split: str = "test",
        per_category: int | None = None,
    ) -> None:
        super().__init__(root, pairs=pairs, points=points, seed=seed)
        assert self.root is not None
        self.categories = _categories_option(categories)
        self.category_set = categories
        if split not in _SPLITS:
            raise ConfigError(f"modelnet40: split must be test or train, got {split!r}")
        self.split = split
        if per_category is not None and (
            isinstance(per_category, bool) or not isinstance(per_category, int) or per_category < 1
        ):
            raise ConfigError(f"modelnet40: per_category must be an integer ≥ 1, got {per_category!r}")
        self.per_category = per_category
        self.n_points = 1024 if points is None else int(points)
        if self.n_points < 3:
            raise ConfigError(f"modelnet40: points must be ≥ 3, got {points!r}")
        h5 = sorted(self.root.glob(f"ply_data_{split}*.h5"))
        if h5:
            self.layout = "hdf5"
            shapes = self._hdf5_shapes(h5)
        else:
            tree = sorted(self.root.glob(f"*/{split}/*.off"))
            self.layout = "off-tree" if tree else "files"
            shapes = (
                [(f"{p.parent.parent.name}/{p.stem}", p.parent.parent.name, p, None) for p in tree]
                if tree
                else self._flat_shapes()
            )
        wanted = set(self.categories)
        shapes = [s for s in shapes if s[1] in wanted]
        if per_category is not None:  # the first per_category shapes of each category, in file order
            taken: dict[str, int] = {}
            kept = []
            for shape in shapes:
                if taken.get(shape[1], 0) < per_category:
                    taken[shape[1]] = taken.get(shape[1], 0) + 1
                    kept.append(shape)
            shapes = kept
        if pairs is not None:
            shapes = shapes[:pairs]
        if not shapes:
            raise DatasetError(
                f"modelnet40: no {split} shape of categories {categories!r} in {self.root} "
                f"({self.layout} layout)"
            )
        self._shapes = {pid: (cat, path, index) for pid, cat, path, index in shapes}

    # -- the three layouts ---------------------------------------------------------------------------

    def _flat_shapes(self) -> list[tuple[str, str, Path, int | None]]:
        assert self.root is not None
        out = []
        for path in sorted(p for p in self.root.iterdir() if p.suffix.lower() in _MESH_SUFFIXES):
            category = category_of(path.stem)
            if category is not None:
                out.append((f"{category}/{path.stem}", category, path, None))
        if not out:
            raise DatasetError(
                f"modelnet40: {self.root} holds no ply_data_{self.split}*.h5, no "
                f"<category>/{self.split}/*.off and no mesh file named after a ModelNet40 category"
            )
        return out

    def _hdf5_shapes(self, files: list[Path]) -> list[tuple[str, str, Path, int | None]]:
        names_file = self.root / "shape_names.txt"  # type: ignore[operator]
        try:
            names = [line.strip() for line in names_file.read_text().splitlines() if line.strip()]
        except OSError as exc:
            raise DatasetError(f"modelnet40: {names_file} cannot be read ({exc})") from exc
        h5py = _h5py()
        out = []
        for path in files:
            try:
                with h5py.File(path, "r") as f:
                    labels = np.asarray(f["label"]).reshape(-1).astype(int)
            except (OSError, KeyError) as exc:
                raise DatasetError(f"modelnet40: {path}: not a PointNet HDF5 file ({exc})") from exc
            for k, label in enumerate(labels):
                if not 0 <= label < len(names):
                    raise DatasetError(f"modelnet40: {path}: label {label} of shape {k} not in {names_file}")
                out.append((f"{names[label]}/{path.name}:{k}", names[label], path, k))
        return out

    # -- the Dataset interface -----------------------------------------------------------------------

    def pair_ids(self) -> Sequence[str]:
        return list(self._shapes)

    def load(self, pair_id: str) -> Pair:
        if pair_id not in self._shapes:
            raise PairLoadError(f"modelnet40: no pair {pair_id!r}", field="pair_id")
        category, path, index = self._shapes[pair_id]
        if index is None:
            vertices, _ = read_mesh(path)
        else:
            with _h5py().File(path, "r") as f:
                vertices = np.asarray(f["data"][index], dtype=np.float64)
        points = _sample(_on_unit_cube(vertices, pair_id), self.n_points, self._shape_seed(pair_id))
        cloud = PointCloud(points)
        meta: dict[str, Any] = {
            "category": category,
            "half": "half1" if category in HALF1 else "half2",
            "shape": pair_id.split("/", 1)[1],
        }
        return Pair(pair_id, cloud, cloud, T_gt=np.eye(4), meta=meta)

    def _shape_seed(self, pair_id: str) -> int:
        digest = hashlib.sha256(f"{self.seed}\x1f{pair_id}".encode()).digest()
        return int.from_bytes(digest[:8], "little")

    def input_files(self) -> Sequence[Path]:
        files = [path for _, path, _ in self._shapes.values()]
        if self.layout == "hdf5":
            files = [self.root / "shape_names.txt", *files]  # type: ignore[operator]
        return list(dict.fromkeys(files))

    def input_hash(self) -> str:
        return hash_files(list(self.input_files()))

    def options(self) -> dict[str, Any]:
        return {
            **super().options(),
            "categories": self.category_set,
            "split": self.split,
            "per_category": self.per_category,
        }

    def describe(self) -> dict[str, Any]:
        cats = sorted({c for c, _, _ in self._shapes.values()})
        return {
            **super().describe(),
            "layout": self.layout,
            "note": f"{len(self._shapes)} {self.split} shapes of {len(cats)} categories ({', '.join(cats)})",
        }


def _on_unit_cube(vertices: np.ndarray, where: str) -> np.ndarray:
    """PointNetLK's ``OnUnitCube`` (method1): divide by the largest extent, then centre on the mean."""
    if len(vertices) < 3:
        raise PairLoadError(f"modelnet40 {where}: {len(vertices)} vertices, need at least 3")
    extent = float(np.max(vertices.max(axis=0) - vertices.min(axis=0)))
    if not extent > 0:
        raise PairLoadError(f"modelnet40 {where}: all vertices coincide")
    v = vertices / extent
    return v - v.mean(axis=0)


def _sample(points: np.ndarray, n: int, seed: int) -> np.ndarray:
    """``n`` of ``points``: a seeded draw without replacement, with replacement when there are fewer."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(points), size=n, replace=len(points) < n)
    return points[idx]


def _h5py() -> Any:
    try:
        import h5py
    except ImportError:
        raise DatasetError(
            'modelnet40: reading the PointNet HDF5 files needs h5py: pip install "regbench[modelnet]" '
            "(or point root at the Princeton OFF tree, which needs nothing)"
        ) from None
    return h5py
