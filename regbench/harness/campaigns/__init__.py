"""The kinds of run folder and their lifecycles: a run, a sweep, a study. Imports every room but
``train``."""
