"""How a run folder that is not complete stands: one line, with the command that continues it."""

from __future__ import annotations

from pathlib import Path

from regbench.harness.run.runfolder import SWEEP, kind_of, read_run_json, resume_command
from regbench.harness.run.session import lock_holder
from regbench.harness.run.store import RecordStore
from regbench.harness.run.watchdog import ISOLATE


def run_state(run_dir: Path | str) -> str | None:
    """One line saying how a run folder that is not complete stands (None when it is complete).

    Jobs planned vs recorded (a sweep plans as it goes: recorded and left out), and the command that
    continues it; a folder whose run.json still says ``running`` is either being written now (its lock
    is held) or was left by a process that ended without closing it (killed).
    """
    run_dir = Path(run_dir)
    info = read_run_json(run_dir)
    status = info.get("status", "complete")
    if status == "complete":
        return None
    with RecordStore(run_dir / "records.sqlite", readonly=True) as store:
        recorded = len(store)
    if kind_of(info) is SWEEP:
        counts = f"{recorded} jobs recorded so far (a sweep plans its rounds from them)"
        if status == "capped":
            counts = f"{recorded} jobs recorded, {info.get('left_out_jobs', '?')} planned jobs left out"
    else:
        counts = f"{recorded} of {info.get('n_jobs', '?')} planned jobs recorded"
    command = resume_command(run_dir, info)
    if status == "capped":
        cap = info["sweep"].get("max_jobs")
        return f"capped: --max-jobs {cap} reached; {counts}; continue with: {command} --max-jobs N"
    if status == "running":
        pid = lock_holder(run_dir)
        if pid is not None:
            return f"running: being written by regbench process {pid or '?'} now; {counts}"
        status = "stopped (its process ended without closing it, e.g. killed)"
    elif status == "crashed" and isinstance(info.get("crash"), dict):  # its in-process watchdog's word
        crash = info["crash"]
        status += f" (its process died while running {crash.get('label')} on pair {crash.get('pair')})"
        command += f" {ISOLATE}"  # in a worker process, such a crash is that job's failed record
    elif status == "crashed":
        status += f" (the traceback is in {run_dir / 'run.log'})"
    return f"incomplete run, {status}: {counts}; continue with: {command}"
