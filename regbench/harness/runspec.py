"""The run spec: what one run does (registrar labels × dataset × perturbation cells × repeats).

A spec is plain data: it is resolved from flags and an optional TOML config (flags win), saved in
``run.json`` and read back by ``--resume``, so a resumed run expands into exactly the same jobs.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from regbench.errors import ConfigError

#: The built-in default suite of ``regbench run`` with no arguments.
DEFAULT_METHODS = ("identity", "icp", "icp-plane")
DEFAULT_DATASET = "synthetic"


@dataclass
class RunSpec:
    """Everything that determines a run's jobs and how they are scored.

    Attributes:
        methods: registrar labels (``NAME``, ``NAME@PRESET``, ``A+B`` or variant names).
        variants: TOML-defined variants, label → {"use": ..., params...}.
        params: ``LABEL.KEY=VALUE`` overrides, applied after variants.
        dataset: a registered dataset name; ``dataset_root`` its file or folder, if it reads files.
        dataset_options: further keyword options of the dataset.
        pairs, points, seed: the common dataset options (None = the dataset's default).
        perturb: perturbation cells (spec strings); ``None`` = the dataset's default perturbation.
        preprocess: preprocessing pipelines (spec strings, see :mod:`regbench.harness.preprocess`); each is
            run as its own set of jobs. ``None`` = none.
        repeats: repeats per (pair, cell), each with its own random stream.
        normalize: ``unit-cube`` (Surfside) or ``unit-sphere``: registrars see both clouds mapped by one
            (c, s) from the target; length params are divided by s; errors are reported in metres and
            (``rte_norm``) in units of s. ``None``: metres throughout.
        taus: inlier distances τ in metres for hit rate / inlier RMSE; ``None`` = the dataset's default.
        success: success preset or rule string; ``None`` = the dataset's default.
        threads: thread count per job (Open3D/OpenMP, torch); ``None`` = all cores.
        device: ``cpu`` or ``cuda``.
        label: run-folder label; ``None`` = the dataset name.
    """

    methods: list[str] = field(default_factory=lambda: list(DEFAULT_METHODS))
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    params: list[str] = field(default_factory=list)
    dataset: str = DEFAULT_DATASET
    dataset_root: str | None = None
    dataset_options: dict[str, Any] = field(default_factory=dict)
    pairs: int | None = None
    points: int | None = None
    seed: int = 0
    perturb: list[str] | None = None
    preprocess: list[str] | None = None
    repeats: int = 1
    normalize: str | None = None
    taus: list[float] | None = None
    success: str | None = None
    threads: int | None = None
    device: str = "cpu"
    label: str | None = None

    def resolved_threads(self) -> int:
        """The thread count each job runs with: the flag, else every core this process may use (jobs run
        one at a time)."""
        if self.threads:
            return self.threads
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        return max(1, cores or 1)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunSpec:
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"unknown run settings: {', '.join(sorted(unknown))}")
        return cls(**data)

    def validate(self) -> None:
        """Cheap checks of plain values (names are checked when they are resolved)."""
        if not self.methods:
            raise ConfigError("no registrars given", hint="e.g. --methods icp,icp-plane")
        if self.repeats < 1:
            raise ConfigError(f"--repeats must be ≥ 1, got {self.repeats}")
        for name, value in (("--pairs", self.pairs), ("--points", self.points), ("--threads", self.threads)):
            if value is not None and value < 1:
                raise ConfigError(f"{name} must be ≥ 1, got {value}")
        if self.taus is not None and any(not t > 0 for t in self.taus):
            raise ConfigError(f"--tau values must be positive lengths in metres, got {self.taus}")
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ConfigError(f"--device must be cpu or cuda, got {self.device!r}")


def split_list(value: str | list[str] | None) -> list[str]:
    """``"a,b"`` or ``["a", "b,c"]`` → ``["a", "b", "c"]`` (empty items dropped)."""
    if value is None:
        return []
    items = [value] if isinstance(value, str) else list(value)
    return [part.strip() for item in items for part in str(item).split(",") if part.strip()]


def load_config(path: Path) -> dict[str, Any]:
    """Read a run config (TOML) into RunSpec fields.

    Layout::

        methods = ["icp", "my-icp"]
        params = ["icp.max_iteration=50"]
        [registrars.my-icp]
        use = "icp"
        max_correspondence_distance = 0.05
        [dataset]
        name = "files"          # root = "pairs.csv", pairs = 10, points = 5000, seed = 0, + options
        [run]
        repeats = 2             # seed, perturb, preprocess, tau, success, threads, device, label
    """
    return config_fields(read_toml(path), base=Path(path).parent, where=f"config file {path}")


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file; ConfigError naming the file when it is missing or malformed."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {path}: {exc}") from exc


def config_fields(data: dict[str, Any], *, base: Path, where: str) -> dict[str, Any]:
    """RunSpec fields from a parsed config table; relative dataset roots resolve against ``base``."""
    out: dict[str, Any] = {}
    top = {"methods", "params", "registrars", "dataset", "run"}
    unknown = set(data) - top
    if unknown:
        raise ConfigError(
            f"{where}: unknown tables or keys {', '.join(sorted(unknown))}",
            hint=f"known: {', '.join(sorted(top))}",
        )
    if "methods" in data:
        out["methods"] = split_list(data["methods"])
    if "params" in data:
        out["params"] = list(data["params"])
    if "registrars" in data:
        out["variants"] = {k: dict(v) for k, v in data["registrars"].items()}
    ds = dict(data.get("dataset", {}))
    if "name" in ds:
        out["dataset"] = ds.pop("name")
    if "root" in ds:
        root = Path(ds.pop("root"))
        out["dataset_root"] = str(root if root.is_absolute() else base / root)
    for key in ("pairs", "points", "seed"):
        if key in ds:
            out[key] = ds.pop(key)
    if ds:
        out["dataset_options"] = ds
    run = dict(data.get("run", {}))
    for key in ("perturb", "preprocess"):
        if key in run:
            p = run.pop(key)
            out[key] = [p] if isinstance(p, str) else list(p)
    if "tau" in run:
        t = run.pop("tau")
        out["taus"] = [float(x) for x in (t if isinstance(t, list) else [t])]
    for key in ("repeats", "seed", "success", "threads", "device", "label", "normalize"):
        if key in run:
            out[key] = run.pop(key)
    if run:
        raise ConfigError(f"{where}: unknown [run] keys {', '.join(sorted(run))}")
    return out
