"""File readers: point clouds (one module per format, :mod:`~regbench.datasets.io.clouds` dispatches by
suffix), matrices and ground-truth logs, meshes, SfM models and the ToF folder layout.

Every reader treats its file as untrusted: counts in a header are checked against the file's size before
anything is allocated, and every defect raises :class:`~regbench.errors.PairLoadError` (or
:class:`~regbench.errors.DatasetError` for whole-dataset files) naming the file and what is wrong.
"""
