"""Core-level torch helpers that both the core's torch code (``regbench.cleaning``) and plug-ins use: the
core's imports plus torch, nothing of the harness (tests/regbench/test_layout.py)."""

from regbench.torchops.adam import Adam

__all__ = ["Adam"]
