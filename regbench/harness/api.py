"""The public face of the harness: ``run`` / ``resume``, ``run_sweep`` / ``resume_sweep``, ``run_study``,
``report`` / ``report_runs``, ``compare``, ``show_run``, ``train``, the data catalogue's downloads
(``fetch_dataset``, ``register_dataset``, ``verify_dataset``, …), ``run_state``, and what is registered
(``catalogue`` for ``list``, ``describe`` for ``info``).

Each is callable from Python; the CLI only parses flags, calls one of these and prints. This module holds
no logic and nothing in the harness imports it: each name lives in its room (docs/architecture.md).
"""

from __future__ import annotations

from regbench.harness.campaigns.runs import RunResult, resume, run
from regbench.harness.campaigns.study import StudyResult, run_study
from regbench.harness.campaigns.sweep_run import resume_sweep, run_sweep
from regbench.harness.report.exports import write_records_csv
from regbench.harness.report.html_report import write_html_report
from regbench.harness.report.rerender import Report, report, report_runs
from regbench.harness.report.show import preview_cloud, show_run
from regbench.harness.run.datafetch import copy_to_verify, fetched_path, find_entry
from regbench.harness.run.datafetch import fetch as fetch_dataset
from regbench.harness.run.datafetch import register as register_dataset
from regbench.harness.run.datafetch import verify as verify_dataset
from regbench.harness.run.progress import ProgressObserver
from regbench.harness.run.session import RunInterrupted, UnexpectedError
from regbench.harness.run.state import run_state
from regbench.harness.spec.components import Catalogue, Description, catalogue, describe
from regbench.harness.stats.verdict import Verdict, compare
from regbench.harness.train.train import TrainSpec, card_path, curve_path, train

__all__ = [
    "Catalogue",
    "Description",
    "ProgressObserver",
    "Report",
    "RunInterrupted",
    "RunResult",
    "StudyResult",
    "TrainSpec",
    "UnexpectedError",
    "Verdict",
    "card_path",
    "catalogue",
    "compare",
    "copy_to_verify",
    "curve_path",
    "describe",
    "fetch_dataset",
    "fetched_path",
    "find_entry",
    "preview_cloud",
    "register_dataset",
    "report",
    "report_runs",
    "resume",
    "resume_sweep",
    "run",
    "run_state",
    "run_study",
    "run_sweep",
    "show_run",
    "train",
    "verify_dataset",
    "write_html_report",
    "write_records_csv",
]
