"""Shared torch code of the PointNet-based inverse-compositional registrars (PointNetLK, FMR).

* :mod:`.se3` — the batched SE(3) exponential in torch (twist order (ω, v), as PointNetLK/FMR).
* :mod:`.pointnet` — the PointNet feature extractor φ: (B, N, 3) → (B, K), max-pooled.
* :mod:`.iclk` — the template Jacobians (numerical and analytic) and the inverse-compositional loop.
* :mod:`.checkpoints` — reading regbench's own weight files and the public ones, with explicit key maps.
* :mod:`.registrar` — the registrar base class shared by ``pointnetlk``, ``pointnetlk-analytic`` and
  ``fmr``: resampling, normalisation, convention conversion and the training hooks.

docs/algorithms.md §3–4 describe the methods; no reference code is copied.
"""
