"""Unit tests of the og-upcr stages against definitions and brute force (docs/algorithms.md §6.3–6.4)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from regbench.methods.ogupcr.descriptors import color_bins, rgb_to_hsv, rgb_to_lab
from regbench.methods.ogupcr.matching import lowe_weights, top_k_both_ways
from regbench.methods.ogupcr.overlap import overlap_ratio, random_overlap
from regbench.methods.ogupcr.procrustes import randomized_procrustes, weighted_procrustes
from regbench.methods.ogupcr.sc2 import (
    compatibility,
    leading_eigenvector,
    length_differences,
    nms_seeds,
    sc2_register,
    second_order,
)
from regbench.geometry import random_rotation


def _pose(rng: np.random.Generator, angle: float = 40.0, shift: float = 0.5) -> np.ndarray:
    T = np.eye(4)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    theta = np.radians(angle)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    T[:3, :3] = np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K
    T[:3, 3] = rng.uniform(-shift, shift, 3)
    return T


def _move(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]
