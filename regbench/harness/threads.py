"""Thread counts of the numerical back-ends (OpenMP, Open3D, torch, BLAS) for one regbench process."""

from __future__ import annotations

import logging
import os
import sys

log = logging.getLogger("regbench")


def apply_threads(threads: int) -> None:
    """Fix the thread count of the numerical back-ends for this process (for the rest of its life).

    The process is pinned to ``threads`` of its cores (``sched_setaffinity``, where the OS has it), which
    also sizes Open3D's TBB pool when Open3D is first imported after this call; OpenMP reads
    ``OMP_NUM_THREADS``; torch is set directly when it is loaded. The CLI calls this before any registrar
    module is imported; a library caller who imported Open3D earlier keeps Open3D's pool size.
    """
    os.environ["OMP_NUM_THREADS"] = str(threads)
    if hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        if threads < len(cores):
            os.sched_setaffinity(0, set(cores[:threads]))
            if "open3d" in sys.modules:
                log.debug("open3d was imported before --threads %d took effect", threads)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)
