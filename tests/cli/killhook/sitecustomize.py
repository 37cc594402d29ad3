"""Test-only start-up hook of the kill tests: SIGKILL this process right after its N-th stored record.

A test puts this folder on ``PYTHONPATH`` together with ``REGBENCH_TEST_SIGKILL_AFTER_RECORDS=N``
(:func:`tests.cli.conftest.kill_after_env`); Python imports ``sitecustomize`` at start-up, and this one wraps
``RecordStore.add`` so that the kill lands at a chosen moment inside a round rather than being raced for.
Every executor stores records through that one method in the parent process, so the count is the number
of records this process wrote. Production code holds no such hook.
"""

import os

_AFTER = os.environ.get("REGBENCH_TEST_SIGKILL_AFTER_RECORDS")

if _AFTER:
    import itertools
    import signal

    from regbench.harness.run.store import RecordStore

    _written_here = itertools.count(1)
    _add = RecordStore.add

    def _add_then_maybe_die(self, record):  # type: ignore[no-untyped-def]
        _add(self, record)
        if next(_written_here) >= int(_AFTER):
            os.kill(os.getpid(), signal.SIGKILL)

    RecordStore.add = _add_then_maybe_die  # type: ignore[method-assign]
