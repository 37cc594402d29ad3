"""Running jobs into a run folder: the planner, the job runner, executors, the record store, the run
folder and its session (lock, log, status), provenance, the watchdog, replays and data downloads.
Imports only ``spec``."""
