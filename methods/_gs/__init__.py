"""Differentiable Gaussian rendering and GRPA pose refinement for OG-UPCR (docs/algorithms.md §6.5).

Private groundwork, not a registrar: :mod:`.gaussians` builds one isotropic Gaussian per valid RGB-D pixel,
:mod:`.raster` splats them with a windowed-pair CPU rasteriser (pure torch, also runs on CUDA tensors),
:mod:`.points` is the "GRPA off" point renderer on the same machinery, and :mod:`.refine` holds the
photometric adaptation, the symmetric cross-rendering loss and the pose refinement.

Convention throughout: a pose T is a 4×4 matrix mapping P-frame → Q-frame (target ← source),
x_Q = R x_P + t (docs/algorithms.md §0).
"""
