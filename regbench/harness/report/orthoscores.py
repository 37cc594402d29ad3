"""Orthophoto similarity of a run's records: PSNR and SSIM between the target's orthophoto and the source's
at the initial, estimated and ground-truth poses (seed 002 reports such numbers between orthophotos).

A record stores transforms, not clouds, so each record's pair is rebuilt from its run folder exactly as its
registrar got it (:mod:`regbench.harness.run.replay`, preprocessing included), then the three orthophotos of
the source and the target's are rendered on one ground grid (:func:`regbench.harness.report.orthoviews.
pair_orthophotos`). The scores are a qualitative aid, as the seed uses them: PSNR in dB and SSIM over the
pixels both footprints hold, on the clouds' colours where both have them, else on their height
pseudo-colour (which makes a height error visible as a colour error).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from regbench.errors import ConfigError, RegbenchError
from regbench.harness.report.orthoviews import pair_orthophotos
from regbench.harness.run.replay import check_rebuilt, open_run_dataset, rebuild_pair
from regbench.harness.stats.summaries import load_run

#: Pose names of the score columns (``ortho_psnr_<pose>`` / ``ortho_ssim_<pose>``) and their record field.
POSES: dict[str, str] = {"init": "T_init", "est": "T_est", "gt": "T_gt"}
SCORE_COLUMNS: tuple[str, ...] = tuple(f"ortho_{m}_{p}" for m in ("psnr", "ssim") for p in POSES)


def ortho_scores(run_dir: Path | str, *, passes: int = 8) -> pd.DataFrame:
    """One row per ``ok`` record of the run in ``run_dir``: its keys (``registrar``, ``preprocess``,
    ``pair_id``, ``cell``, ``repeat``) and :data:`SCORE_COLUMNS` (PSNR dB, SSIM in [−1, 1]; NaN where a
    pose is missing or the footprints do not overlap).

    Raises:
        ConfigError: the folder has no run.json, or a pair no longer rebuilds as recorded.
    """
    run_dir = Path(run_dir)
    data = load_run(run_dir)
    if not data.info:
        raise ConfigError(f"{run_dir} has no run.json, so its pairs cannot be rebuilt for orthophotos")
    spec, dataset = open_run_dataset(data.info, str(run_dir))
    records = data.records[data.records["status"] == "ok"]
    rows = []
    # The records of one (pair, cell, repeat, pipeline) share its clouds, T_init and T_gt: one call
    # renders the target and those two poses once, and each registrar's estimate beside them.
    keys = ["pair_id", "cell", "repeat", "preprocess"]
    for key_values, group in records.groupby(keys, sort=False, dropna=False):
        key = (str(key_values[0]), str(key_values[1]), int(key_values[2]), str(key_values[3] or ""))
        first = group.iloc[0].to_dict()
        where = f"{run_dir}: pair {key[0]}"
        try:
            pair = rebuild_pair(spec, dataset, *key)
        except RegbenchError as exc:
            message = f"{where}: the pair cannot be rebuilt for its orthophotos: {exc.message}"
            raise ConfigError(message) from exc
        check_rebuilt(pair, first, where)
        labels = [str(label) for label in group["registrar_label"]]
        poses = {"init": _pose(first.get("T_init")), "gt": _pose(first.get("T_gt"))}
        poses |= {f"est:{label}": _pose(T) for label, T in zip(labels, group["T_est"], strict=True)}
        both_coloured = pair.source.colors is not None and pair.target.colors is not None
        ortho = pair_orthophotos(
            pair.source.points,
            pair.target.points,
            poses,
            source_colors=pair.source.colors if both_coloured else None,
            target_colors=pair.target.colors if both_coloured else None,
            passes=passes,
        )
        shared = {pose: ortho.similarity(pose) for pose in ("init", "gt")}
        for label in labels:
            scores = {}
            for name, similarity in (*shared.items(), ("est", ortho.similarity(f"est:{label}"))):
                psnr, ssim = similarity if similarity is not None else (np.nan, np.nan)
                scores[f"ortho_psnr_{name}"], scores[f"ortho_ssim_{name}"] = psnr, ssim
            rows.append(
                {
                    "registrar": label,
                    "preprocess": key[3] or "none",
                    "pair_id": key[0],
                    "cell": key[1],
                    "repeat": key[2],
                    "status": "ok",
                    **scores,
                }
            )
    columns = ["registrar", "preprocess", "pair_id", "cell", "repeat", "status", *SCORE_COLUMNS]
    return pd.DataFrame(rows, columns=columns)


def _pose(value: object) -> np.ndarray | None:
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return None
    return np.asarray(value, dtype=np.float64).reshape(4, 4)
