"""``regbench show``: PNGs of a run's pair before and after registration, or a preview of one cloud file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

HELP = """Draw a pair of a finished run, or preview one point-cloud file, as PNGs (headless, no display).

[bold]A run folder[/bold] (--pair ID): the pair is rebuilt as each registrar got it (the run's dataset,
the record's perturbation cell and repeat, its preprocessing) and drawn in three views (top, front,
side), one row each for the source at its initial pose (T_init), registered (the record's T_est) and at
ground truth (when the pair has it), over the target. One figure per record of the pair (each registrar,
and each cell, repeat and preprocessing the run has); --registrar LABEL draws one registrar's. Titles
give the pair, registrar, status and the record's RRE / RTE. --color-by error colours the source by its
distance to the nearest target point (metres, one colour bar for all rows; on sparse clouds the sample
spacing sets the floor, which the ground-truth row shows). Written to RUN/show/ unless --out.

SfM pairs (the sfm and sfm-epochs datasets; any pair with --ortho, none with --no-ortho) also get
NAME_ortho.png (1700×1100 px): orthophotos of the target, the source unregistered (T_init) and
registered (T_est) on one grid of the target's ground frame (z up), over the height differences
h(source) − h(target) at T_gt, T_init and T_est (metres, one diverging colour bar). Clouds without
colours are coloured by height.

[bold]A cloud file[/bold] (.ply, .pcd, .xyz, .txt, .pts, .npy): the cloud in the three views (its own
colours when it has them); --preprocess SPEC (the syntax of `regbench run --preprocess`) adds a row
after the pipeline, with the count kept. Written to the current folder (or --out) as NAME.png.

Each figure is 1700 px wide; 1700×1600 px for a run's pair, 1700×600 px for a file preview and
1700×1100 px with --preprocess. At most --max-points points per cloud are drawn, chosen with a fixed
seed, so the same command writes the same pictures.

[bold]Examples[/bold]

  regbench show results/latest --pair 0003-primitives
  regbench show results/latest --pair 0003-primitives --registrar icp
  regbench show results/latest --pair 0003-primitives --color-by error
  regbench show scan.ply --preprocess sor:std_ratio=2,voxel:size=0.01
"""


def show_command(
    target: Annotated[
        Path, typer.Argument(help="A run folder, or one point-cloud file.", show_default=False)
    ],
    pair: Annotated[str | None, typer.Option("--pair", help="The pair to draw (a run folder).")] = None,
    registrar: Annotated[
        str | None, typer.Option(help="Only this registrar label's record (default: every one).")
    ] = None,
    out: Annotated[Path | None, typer.Option(help="Folder to write the PNGs into.")] = None,
    color_by: Annotated[
        str, typer.Option("--color-by", help="cloud (source / target) or error (distance to the target, m).")
    ] = "cloud",
    max_points: Annotated[int, typer.Option(help="Points drawn per cloud at most.")] = 20_000,
    preprocess: Annotated[
        str | None, typer.Option(help="A cloud file only: also show it after this pipeline.")
    ] = None,
    ortho: Annotated[
        bool | None,
        typer.Option(
            "--ortho/--no-ortho",
            help="Orthophoto figure of a run's pair: always / never (default: SfM pairs only).",
            show_default=False,
        ),
    ] = None,
) -> None:
    from regbench.cli.checks import check_out_folder
    from regbench.cli.console import err
    from regbench.cli.console import out as stdout
    from regbench.errors import ConfigError

    if out is not None:
        check_out_folder(out)
    if target.is_dir():
        if preprocess is not None:
            raise ConfigError(
                "--preprocess previews a cloud file; a run's figures use each record's own pipeline"
            )
        from regbench.harness.api import show_run

        paths = show_run(
            target, pair, registrar=registrar, out=out, color_by=color_by, max_points=max_points, ortho=ortho
        )
    elif target.is_file():
        for flag, value in (("--pair", pair), ("--registrar", registrar)):
            if value is not None:
                raise ConfigError(f"{flag} names a record of a run folder, but {target} is a file")
        if ortho is not None:
            raise ConfigError(f"--ortho/--no-ortho draws a run's pair, but {target} is a file")
        if color_by != "cloud":
            raise ConfigError(
                f"--color-by {color_by}: a file preview has no target to measure distances to",
                hint="show a run's pair for error colouring",
            )
        from regbench.datasets.io.clouds import read_cloud  # the face may read files; the harness may not
        from regbench.harness.api import preview_cloud

        preview = preview_cloud(
            read_cloud(target),
            name=target.name,
            out=out or Path("."),
            preprocess=preprocess,
            max_points=max_points,
        )
        paths = [preview.path]
        if preview.n_kept is not None:
            err.print(
                f"{target.name}: {preview.n_kept} of {preview.n_points} points kept by the pipeline",
                highlight=False,
            )
    else:
        raise ConfigError(f"{target}: no such run folder or point-cloud file")
    for path in paths:
        stdout.print(str(path), highlight=False, soft_wrap=True)
