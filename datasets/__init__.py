"""Built-in datasets, installed as ``regbench.datasets`` (never as a top-level ``datasets`` module)."""
