"""``regbench train``: the training loop, its card and its resumable state. Imports every room but
``campaigns``."""
