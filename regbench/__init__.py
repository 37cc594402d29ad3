"""regbench: benchmark rigid point-cloud registration methods on your data.

The library functions behind each CLI command are importable from here lazily, so ``import regbench``
stays cheap (no Open3D, no pandas) until one is used::

    import regbench
    result = regbench.run(methods=["icp"], dataset="synthetic", pairs=4)
    print(result.summary, result.run_dir)
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "run": "regbench.harness.api",
    "report": "regbench.harness.api",
    "report_runs": "regbench.harness.api",
    "resume": "regbench.harness.api",
    "run_sweep": "regbench.harness.api",
    "resume_sweep": "regbench.harness.api",
    "run_study": "regbench.harness.api",
    "compare": "regbench.harness.api",
    "show_run": "regbench.harness.report.show",
    "preview_cloud": "regbench.harness.report.show",
    # how jobs run: regbench.run(..., execution=Execution(jobs=2))
    "Execution": "regbench.harness.run.executors",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'regbench' has no attribute {name!r}")
