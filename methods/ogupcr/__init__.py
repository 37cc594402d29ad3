"""OG-UPCR (seed 000): RGB-D registration by Lowe-weighted matches, OCID (RO + GL) and GRPA refinement.

Modules, one stage each: :mod:`.descriptors` (hand-crafted FPFH + colour, standing in for the learned
backbone), :mod:`.matching` (Lowe weights, top-k both ways), :mod:`.procrustes` (weighted and randomized
weighted Procrustes), :mod:`.overlap` (RO), :mod:`.sc2` (GL) and :mod:`.registrar` (the ``og-upcr``
registrar, its switches and presets). GRPA is :func:`regbench.methods._gs.refine.refine_pose`. The learned
backbone (``descriptors = "learned"``, the ``@learned*`` presets, ``regbench train og-upcr``): :mod:`.network`
(the descriptor network), :mod:`.unsupervised` (its training loss; docs/algorithms.md §6.10) and
:mod:`.learned` (checkpoints, descriptors for the registrar, the training hooks).
"""

from regbench.methods.ogupcr.registrar import OGUPCR

__all__ = ["OGUPCR"]
