"""What a run is made of, before anything runs: the registry, registrar specs and chains, run specs,
preprocessing pipelines and their stages, sweep curves, and the machine's cores. The lowest room."""
