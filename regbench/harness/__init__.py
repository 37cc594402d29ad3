"""The harness: plans runs, executes jobs, stores records, renders reports (imports the core, finds plug-ins
through the registry, never imports the CLI)."""
