"""PointNetLK (Aoki et al., CVPR 2019) and PointNetLK-revisited (Li et al., CVPR 2021), our torch code.

* ``pointnetlk``: learning3d's / the original architecture (PointNet 3→64→64→64→128→1024, max-pool) and
  the numerical template Jacobian (backward differences with steps δ, 1e-2 or a file's learned ``dt``).
* ``pointnetlk-analytic``: the revisited architecture (3→64→128→1024) and its closed-form Jacobian.

Both run the inverse-compositional loop of :mod:`regbench.methods._lk.iclk` on the target's unit cube and
return target ← source in metres (:mod:`regbench.methods._lk.registrar`). ``NAME@random`` is the same
network with seeded random weights, a control. Public checkpoints load with ``weights=PATH``: learning3d's
``best_model.t7`` / ``best_ptnet_model.t7`` for ``pointnetlk``, the revisited ModelNet40 file for
``pointnetlk-analytic``.
"""

from __future__ import annotations

from typing import ClassVar

from regbench.methods._lk.pointnet import WIDTHS_ORIGINAL, WIDTHS_REVISITED
from regbench.methods._lk.registrar import PARAMS_DOC, ICLKRegistrar

__all__ = ["PointNetLK", "PointNetLKAnalytic"]


class PointNetLK(ICLKRegistrar):
    __doc__ = "PointNetLK (learning3d architecture), numerical Jacobian.\n\n" + PARAMS_DOC

    name: ClassVar[str] = "pointnetlk"
    widths: ClassVar[tuple[int, ...]] = WIDTHS_ORIGINAL
    jacobian: ClassVar[str] = "numerical"


class PointNetLKAnalytic(ICLKRegistrar):
    __doc__ = "PointNetLK-revisited: analytic Jacobian (delta is unused).\n\n" + PARAMS_DOC

    name: ClassVar[str] = "pointnetlk-analytic"
    widths: ClassVar[tuple[int, ...]] = WIDTHS_REVISITED
    jacobian: ClassVar[str] = "analytic"
