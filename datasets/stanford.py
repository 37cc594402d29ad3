"""Stanford 3D Scanning Repository range scans aligned by a ``.conf`` file (e.g. the bunny's ``bun.conf``).

The conf holds lines ``bmesh <file> tx ty tz q1 q2 q3 q4`` (a ``camera`` line is ignored). Verified
convention (docs/data-sources.md §5): read q1..q4 as (qx, qy, qz, qw) and R = R(q); then
T_ref←scan = [Rᵀ | t], where
ref is the conf's common frame (the first bmesh's, whose pose is the identity for the bunny). With it,
91.4% of bun045 lands within 1 mm of bun000; using R instead of Rᵀ gives < 1%.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Modality, RootedDataset, RootKind
from regbench.datasets.io.clouds import read_cloud
from regbench.errors import DatasetError, InvalidInputError, PairLoadError
from regbench.geometry import invert, make_transform
from regbench.types import Pair

__all__ = ["StanfordDataset", "quaternion_to_rotation"]

#: The bunny scans are spaced ~0.5 mm apart; τ = a few spacings.
_TAU_M = 0.002


@dataclass(frozen=True)
class _Scan:
    """One ``bmesh`` line: the scan file and its pose T_ref←scan (4×4, metres)."""

    path: Path
    T_ref_scan: np.ndarray

    @property
    def stem(self) -> str:
        return self.path.stem


class StanfordDataset(RootedDataset):
    """Every pair (i < j, conf order) of the scans on disk: source = scan j, target = scan i.

    T_gt = inv(T_ref←i) @ T_ref←j; pair ids are ``f"{stem_j}-to-{stem_i}"``. Scans the conf lists but
    the folder lacks are left out and named by :meth:`describe`.

    Raises:
        DatasetError: from ``__init__`` when ``root`` is missing, holds no (or several) ``.conf`` files,
            or the conf cannot be parsed.
    """

    name: ClassVar[str] = "stanford"
    modality: ClassVar[Modality] = "generic"
    #: "3dmatch" (15°, 30 cm) would pass anything on a 15 cm bunny.
    default_success: ClassVar[str] = "rre_deg<2,rte_m<0.005"
    root_kind: ClassVar[RootKind] = "dir"
    root_expects: ClassVar[str] = "a folder with a .conf file"

    def __init__(
        self,
        root: str | Path | None = None,
        *,
        pairs: int | None = None,
        points: int | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__(root, pairs=pairs, points=points, seed=seed)
        assert self.root is not None
        self._conf = _find_conf(self.root)
        scans = _read_conf(self._conf)
        self._scans = [s for s in scans if s.path.is_file()]
        self._missing = [s.path.name for s in scans if not s.path.is_file()]
        if len(self._scans) < 2:
            raise DatasetError(f"{self._conf}: fewer than 2 of its {len(scans)} scans are on disk")
        combos = [(self._scans[i], self._scans[j]) for i, j in combinations(range(len(self._scans)), 2)]
        combos = combos[:pairs] if pairs is not None else combos
        self._pairs = {f"{src.stem}-to-{tgt.stem}": (src, tgt) for tgt, src in combos}

    def pair_ids(self) -> Sequence[str]:
        return list(self._pairs)

    def load(self, pair_id: str) -> Pair:
        """Load scan j (source) and scan i (target) with T_gt = T_i←j."""
        if pair_id not in self._pairs:
            raise PairLoadError(f"stanford: no pair {pair_id!r} in {self._conf}", field="pair_id")
        src, tgt = self._pairs[pair_id]
        T_gt = invert(tgt.T_ref_scan) @ src.T_ref_scan
        source, target = read_cloud(src.path), read_cloud(tgt.path)
        meta = {"scene": self._conf.stem, "source_scan": src.stem, "target_scan": tgt.stem}
        try:
            return Pair(pair_id, source, target, T_gt=T_gt, meta=meta)
        except InvalidInputError as exc:
            raise PairLoadError(f"stanford pair {pair_id}: {exc.message}") from exc

    def input_files(self) -> Sequence[Path]:
        """The conf and the scans on disk."""
        return [self._conf, *(s.path for s in self._scans)]

    def default_tau(self) -> float:
        """0.002 m: a few of the bunny scans' ~0.5 mm point spacings."""
        return _TAU_M

    def describe(self) -> dict[str, Any]:
        info = {**super().describe(), "conf": str(self._conf), "scans": [s.path.name for s in self._scans]}
        if self._missing:
            info["missing_scans"] = self._missing
            info["note"] = (
                f"{len(self._missing)} scan(s) listed in {self._conf.name} are not on disk: "
                + ", ".join(self._missing)
            )
        return info


def quaternion_to_rotation(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """(3,3) rotation of a quaternion (normalised here), Hamilton convention."""
    q = np.array([qx, qy, qz, qw], dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-12:
        raise InvalidInputError(f"quaternion {q.tolist()} has zero or non-finite length")
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _find_conf(root: Path) -> Path:
    """The single ``*.conf`` in ``root``, else in ``root/data``."""
    for folder in (root, root / "data"):
        found = sorted(folder.glob("*.conf")) if folder.is_dir() else []
        if len(found) > 1:
            raise DatasetError(f"{folder}: several .conf files ({', '.join(p.name for p in found)})")
        if found:
            return found[0]
    raise DatasetError(f"{root}: no .conf file in it or in {root / 'data'}")


def _read_conf(path: Path) -> list[_Scan]:
    """The ``bmesh`` lines of a conf, as scans (paths relative to the conf's folder) with T_ref←scan."""
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot be read ({exc})") from exc
    scans = []
    for line_no, line in enumerate(lines, start=1):
        words = line.split()
        if not words or words[0] in ("camera", "#"):
            continue
        if words[0] != "bmesh" or len(words) != 9:
            raise DatasetError(
                f"{path}: line {line_no}: expected 'bmesh <file> tx ty tz q1 q2 q3 q4', found {line!r}"
            )
        try:
            t = np.array([float(v) for v in words[2:5]])
            R = quaternion_to_rotation(*(float(v) for v in words[5:9]))
        except (ValueError, InvalidInputError) as exc:
            raise DatasetError(f"{path}: line {line_no}: {exc}") from None
        # The conf stores the rotation the other way round: p_ref = Rᵀ p_scan + t (verified numerically).
        scans.append(_Scan(path.parent / words[1], make_transform(R.T, t)))
    if not scans:
        raise DatasetError(f"{path}: holds no 'bmesh' lines")
    return scans
