"""Cleaning of 3DGS and SfM reconstructions (seed 002 §4): ground frame, features, pseudo-labels, MLP,
connectivity and ceiling removal, and the cleaning scores. numpy/scipy/torch only; no harness imports.
"""

from regbench.cleaning.ground import GroundFrame, ground_frame, level_frame, point_spacing
from regbench.cleaning.gsfilter import GSFilterConfig, GSFilterResult, gsfilter
from regbench.cleaning.metrics import SCORES, ablation_table, cleaning_scores, markdown_table

__all__ = [
    "SCORES",
    "GSFilterConfig",
    "GSFilterResult",
    "GroundFrame",
    "ablation_table",
    "cleaning_scores",
    "ground_frame",
    "gsfilter",
    "level_frame",
    "markdown_table",
    "point_spacing",
]
