"""The ``regbench`` command line (the face floor: nothing imports it)."""
