"""Every generator bounds every size it takes, and refuses one past the bound at once, before allocating,
in one line that names the dataset, the option, the limit and the reason; every error a generator's
options raise names that generator (gs-scenes' named sfm-epochs, whose generator it uses).

A dataset is opened in the run's own process to plan the jobs, before any worker (and any --max-memory)
exists: gs-scenes with epochs = 1000000 grew that process to 22 GB until the kernel killed it.
"""

from __future__ import annotations

import inspect
import math
import re
import time
import tracemalloc
from pathlib import Path
from typing import Any

import pytest

from regbench.datasets import perturbations, rgbd_rooms, sfm_epochs, synthetic, tof
from regbench.datasets.options import MAX_PAIRS
from regbench.errors import ConfigError, RegbenchError
from regbench.harness.spec.registry import dataset_class

GENERATORS = ("synthetic", "sfm-epochs", "gs-scenes", "tof", "rgbd-rooms", "perturbations")

#: (dataset, option, limit, value of the option at a size n): every size option of every generator.
SIZES: list[tuple[str, str, int, Any]] = [
    ("synthetic", "pairs", MAX_PAIRS, int),
    ("synthetic", "points", synthetic.MAX_POINTS, int),
    ("sfm-epochs", "pairs", MAX_PAIRS, int),
    ("sfm-epochs", "points", sfm_epochs.MAX_POINTS, int),
    ("sfm-epochs", "epochs", sfm_epochs.MAX_EPOCHS, int),
    ("gs-scenes", "pairs", MAX_PAIRS, int),
    ("gs-scenes", "points", sfm_epochs.MAX_POINTS, int),
    ("gs-scenes", "epochs", sfm_epochs.MAX_EPOCHS, int),
    ("tof", "pairs", MAX_PAIRS, int),
    ("tof", "points", tof.MAX_TARGET_SIZE, int),
    ("tof", "target_size", tof.MAX_TARGET_SIZE, int),
    ("tof", "target_size", tof.MAX_TARGET_SIZE, lambda n: f"1000,{n}"),  # any item of the list
    ("tof", "frames_per_setting", tof.MAX_FRAMES_PER_SETTING, int),
    ("rgbd-rooms", "pairs", MAX_PAIRS, int),
    ("rgbd-rooms", "points", rgbd_rooms.MAX_SIDE**2, int),
    ("rgbd-rooms", "resolution", rgbd_rooms.MAX_SIDE, int),
    ("rgbd-rooms", "resolution", rgbd_rooms.MAX_SIDE, lambda n: [64, n]),  # either side
    ("rgbd-rooms", "rooms", MAX_PAIRS, int),
    ("perturbations", "pairs", MAX_PAIRS, int),
    ("perturbations", "points", perturbations.MAX_POINTS, int),
    ("perturbations", "rows", MAX_PAIRS, int),
    ("perturbations", "count", MAX_PAIRS, int),
]


@pytest.fixture
def base(tmp_path: Path) -> dict[str, dict[str, Any]]:
    """Options each generator needs besides the one tested (a one-row perturbation CSV)."""
    csv = tmp_path / "pert.csv"
    csv.write_text("0.1,0.2,0.3,0.01,0.02,0.03\n")
    return {name: {"perturbations": str(csv)} if name == "perturbations" else {} for name in GENERATORS}


def _open(name: str, options: dict[str, Any]) -> float:
    """Open dataset ``name`` with ``options``: the seconds it took."""
    start = time.perf_counter()
    dataset_class(name)(**options)
    return time.perf_counter() - start


@pytest.mark.parametrize(
    ("name", "option", "limit", "value"), SIZES, ids=[f"{d}-{o}-{i}" for i, (d, o, *_) in enumerate(SIZES)]
)
def test_every_size_is_taken_at_its_limit_and_refused_past_it_at_once_saying_why(
    name: str, option: str, limit: int, value: Any, base: dict[str, dict[str, Any]]
) -> None:
    # At the limit it opens (opening builds ids only; the clouds are generated per pair, later) …
    assert _open(name, {**base[name], option: value(limit)}) < 5.0
    # … one past it, it is refused before anything is built.
    start = time.perf_counter()
    tracemalloc.start()
    try:
        with pytest.raises(ConfigError) as caught:
            dataset_class(name)(**{**base[name], option: value(limit + 1)})
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    seconds = time.perf_counter() - start
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"{name}: {option} must be ≤ {limit}, got "), message
    assert message.endswith(")") and " (" in message, message  # the reason
    # Refused before anything is built: an options check, not an allocation of limit + 1 of anything.
    assert seconds < 1.0 and peak < 4 << 20, (seconds, peak)


@pytest.mark.parametrize(
    ("name", "options", "said"),
    [
        # 4 fps × 5 poses × 6 sizes × 1000 frames = 120000 pairs, each option within its own limit
        (
            "tof",
            {
                "fps": "all",
                "poses": "camera,aligned,pose1,pose2,pose3",
                "frames_per_setting": 1000,
                "target_size": "100,200,300,400,500,600",
            },
            "tof: frames_per_setting × fps × poses × target_size = 120000 pairs, over the limit of 100000",
        ),
        (
            "perturbations",
            {"count": 1000, "rows": 200},
            "perturbations: shapes × rows = 200000 pairs, over the limit",
        ),
    ],
)
def test_options_that_multiply_past_the_pair_limit_are_refused(
    name: str, options: dict[str, Any], said: str, tmp_path: Path
) -> None:
    if name == "perturbations":
        csv = tmp_path / "pert.csv"
        csv.write_text("0.1,0.2,0.3,0.01,0.02,0.03\n" * 200)
        options = {**options, "perturbations": str(csv)}
    with pytest.raises(ConfigError, match="^" + re.escape(said)) as caught:
        dataset_class(name)(**options)
    assert "\n" not in str(caught.value)
    if name == "perturbations":  # with pairs = N only the first N are taken: allowed
        assert len(dataset_class(name)(**options, pairs=10)) == 10


def _bad_values() -> list[tuple[str, str, Any]]:
    """Every keyword option of every generator, each with wrong values: negative, text, huge, NaN."""
    cases = []
    for name in GENERATORS:
        for param in inspect.signature(dataset_class(name).__init__).parameters.values():
            if param.name in ("self", "root") or param.kind is not param.KEYWORD_ONLY:
                continue
            if name == "perturbations" and param.name == "perturbations":
                continue  # a file path: its errors name the file
            path = name == "perturbations" and param.name == "shapes"  # "x" is a file, named as such
            for bad in (-1, 1e300, math.nan) if path else (-1, "x", 1e300, math.nan):
                cases.append((name, param.name, bad))
    return cases


@pytest.mark.parametrize(("name", "option", "bad"), _bad_values())
def test_every_generators_option_errors_name_that_generator(
    name: str, option: str, bad: Any, base: dict[str, dict[str, Any]]
) -> None:
    """Any wrong value is refused (or, for lengths, taken) with a regbench error naming the dataset
    itself: gs-scenes' epochs, site_size and noise said "sfm-epochs: …"."""
    try:
        dataset_class(name)(**{**base[name], option: bad})
    except RegbenchError as exc:
        assert str(exc).startswith(f"{name}: "), str(exc)
        assert "\n" not in str(exc)


@pytest.mark.parametrize("option", ["epochs", "site_size", "noise", "floaters"])
def test_gs_scenes_range_errors_name_gs_scenes(option: str) -> None:
    bad = {"epochs": 1, "site_size": 0.0, "noise": -1.0, "floaters": 0.59}[option]
    extra = {"sky": 0.1, "ceiling": 0.1} if option == "floaters" else {}
    with pytest.raises(ConfigError, match=f"^gs-scenes: {option}") as caught:
        dataset_class("gs-scenes")(**{option: bad}, **extra)
    assert "sfm-epochs" not in str(caught.value)
