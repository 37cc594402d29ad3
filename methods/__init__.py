"""Built-in registrars, installed as ``regbench.methods`` (never as a top-level ``methods`` module)."""
