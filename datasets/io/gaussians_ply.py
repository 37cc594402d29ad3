"""Writing 3DGS-style PLY files (binary little endian), the layout 3DGS trainers export.

Properties, in order: x y z, nx ny nz (zeros), f_dc_0..2, f_rest_*, opacity (logit), scale_0..2 (log),
rot_0..3 (w first), and ``gs_class`` (int) when the cloud has ground-truth classes. Reading is the ordinary
PLY reader (:func:`regbench.datasets.io.clouds.read_cloud`), which turns these into attributes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from regbench.gaussians import F_DC, F_REST, GS_CLASS, OPACITY, ROTATION, SCALE, dc_from_color, logit
from regbench.types import PointCloud


def write_gaussians_ply(path: Path | str, cloud: PointCloud) -> None:
    """Write ``cloud`` with its 3DGS attributes; missing ones get neutral values (α 0.5, scale 1 cm,
    identity rotation, grey or the cloud's colours)."""
    n, a = len(cloud), cloud.attributes
    dc = a.get(F_DC)
    if dc is None:
        dc = dc_from_color(cloud.colors if cloud.colors is not None else np.full((n, 3), 0.5))
    rest = a.get(F_REST, np.zeros((n, 0)))
    opacity = logit(a.get(OPACITY, np.full(n, 0.5)))
    scale = np.log(np.maximum(a.get(SCALE, np.full((n, 3), 0.01)), 1e-30))
    rot = a.get(ROTATION, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)))
    columns = [("x", cloud.points[:, 0]), ("y", cloud.points[:, 1]), ("z", cloud.points[:, 2])]
    columns += [(c, np.zeros(n)) for c in ("nx", "ny", "nz")]
    columns += [(f"f_dc_{i}", dc[:, i]) for i in range(3)]
    columns += [(f"f_rest_{i}", rest[:, i]) for i in range(rest.shape[1])]
    columns += [("opacity", opacity)]
    columns += [(f"scale_{i}", scale[:, i]) for i in range(3)]
    columns += [(f"rot_{i}", rot[:, i]) for i in range(4)]
    dtype = [(name, "<f4") for name, _ in columns]
    if GS_CLASS in a:
        dtype.append((GS_CLASS, "<i4"))
    data = np.empty(n, dtype=dtype)
    for name, values in columns:
        data[name] = values
    if GS_CLASS in a:
        data[GS_CLASS] = a[GS_CLASS]
    props = "".join(f"property {'int' if name == GS_CLASS else 'float'} {name}\n" for name, _ in dtype)
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n{props}end_header\n"
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(data.tobytes())
