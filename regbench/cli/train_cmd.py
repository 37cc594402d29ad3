"""``regbench train``: train a learned registrar on generated data and write its checkpoint and card."""

from __future__ import annotations

import math
import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

HELP = """Train a learned registrar (pointnetlk, pointnetlk-analytic, fmr) or og-upcr's learned backbone.

Draws --train-pairs + --val-pairs pairs from --dataset (default: the registrar's; the procedural shapes
of 'synthetic' for pointnetlk and fmr, RGB-D view pairs of 'rgbd-rooms' for og-upcr, which also trains on
your own sequences with --dataset rgbd:FOLDER_OR_LIST and never reads their ground truth),
perturbs every training pair afresh each epoch (default: the registrar's training perturbation), keeps
the weights with the lowest validation pose error (mean |G·igt − I|²_F; or --select loss) in --out, and
writes a training card (OUT.card.json: the command, generator and seed, epochs, wall time, losses,
sha256) and a loss curve (OUT.loss.png) beside it.
Every finished epoch also writes OUT.train-state.pt (the last epoch's weights, optimiser and random
state): --resume continues from it exactly as an uninterrupted training would (a changed --val-pairs or
--val-perturb re-measures the weights and the untrained network on the new split first); Ctrl-C or
SIGTERM stops at the next batch and prints the resume command; --max-minutes stops at the first epoch
end past the budget.
See docs/training.md for the card and the recipes of the shipped checkpoints.

[bold]Examples[/bold]

  regbench train pointnetlk --out my-pointnetlk.pt --epochs 10
  regbench train fmr --out fmr.pt --dataset-option families=furniture
  regbench train pointnetlk --out my-pointnetlk.pt --epochs 20 --resume
  regbench train og-upcr --out og.pt --quick
  regbench train og-upcr --out og.pt --dataset rgbd:my-seq --max-minutes 60
  regbench run -m pointnetlk --param pointnetlk.weights=my-pointnetlk.pt
"""


def _key_values(items: list[str] | None, flag: str) -> dict[str, object]:
    from regbench.errors import ConfigError
    from regbench.harness.spec.specs import parse_value

    out: dict[str, object] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"{flag} {item!r}: expected KEY=VALUE")
        out[key.strip()] = parse_value(value.strip())
    return out


def _check_options(
    *,
    out: Path,
    train_pairs: int | None,
    val_pairs: int | None,
    epochs: int | None,
    batch_size: int | None,
    lr: float | None,
    weight_decay: float | None,
    max_minutes: float | None,
    threads: int | None,
    seed: int,
) -> None:
    """One-line ConfigErrors for option values training cannot use, before torch or any data is loaded."""
    from regbench.cli.checks import check_out_file
    from regbench.errors import ConfigError
    from regbench.harness.spec.runspec import MAX_SEED, check_threads

    for flag, value in (
        ("--train-pairs", train_pairs),
        ("--val-pairs", val_pairs),
        ("--epochs", epochs),
        ("--batch-size", batch_size),
    ):
        if value is not None and value < 1:
            raise ConfigError(f"{flag} must be ≥ 1, got {value}")
    if lr is not None and not (math.isfinite(lr) and lr > 0):
        raise ConfigError(f"--lr must be a positive finite learning rate, got {lr}")
    if weight_decay is not None and not (math.isfinite(weight_decay) and weight_decay >= 0):
        raise ConfigError(f"--weight-decay must be finite and ≥ 0, got {weight_decay}")
    if max_minutes is not None and not max_minutes > 0:  # NaN fails this too
        raise ConfigError(f"--max-minutes must be > 0, got {max_minutes}")
    if not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"--seed must be between 0 and 2**63 - 1, got {seed}")
    if threads is not None:
        check_threads(threads)
    check_out_file(out)


def train_command(
    name: Annotated[str, typer.Argument(help="The registrar to train (NAME or NAME@PRESET).")],
    out: Annotated[Path, typer.Option(help="Checkpoint to write (and to resume from).")],
    dataset: Annotated[
        str | None,
        typer.Option("--dataset", "-d", help="Training data, NAME or NAME:ROOT (default: the registrar's)."),
    ] = None,
    option: Annotated[
        list[str] | None,
        typer.Option(
            "--dataset-option",
            "--option",
            help="Dataset option KEY=VALUE, repeatable (e.g. points=2048); --option is the old name.",
        ),
    ] = None,
    param: Annotated[
        list[str] | None, typer.Option(help="Registrar param KEY=VALUE, repeatable (e.g. num_points=512).")
    ] = None,
    train_pairs: Annotated[int | None, typer.Option(help="Training pairs (default: registrar's).")] = None,
    val_pairs: Annotated[
        int | None, typer.Option(help="Validation pairs, fixed perturbation each (default: registrar's).")
    ] = None,
    epochs: Annotated[int | None, typer.Option(help="Total epochs (default: the registrar's).")] = None,
    batch_size: Annotated[int | None, typer.Option(help="Pairs per step.")] = None,
    lr: Annotated[float | None, typer.Option(help="Adam learning rate.")] = None,
    weight_decay: Annotated[float | None, typer.Option(help="Adam weight decay.")] = None,
    perturb: Annotated[
        str | None, typer.Option(help="Training perturbation, e.g. rotate=0..90,translate=0..0.3.")
    ] = None,
    val_perturb: Annotated[
        str | None, typer.Option(help="Validation perturbation (default: the registrar's).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Data seed and random-init seed.")] = 0,
    device: Annotated[str, typer.Option(help="cpu, cuda, cuda:1 …")] = "cpu",
    threads: Annotated[int | None, typer.Option(help="torch CPU threads.")] = None,
    max_minutes: Annotated[float | None, typer.Option(help="Stop at the first epoch end past this.")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from --out and its card.")] = False,
    select: Annotated[
        str | None,
        typer.Option(help="Best epoch by validation pose_error or loss (default: the registrar's)."),
    ] = None,
    quick: Annotated[
        bool, typer.Option("--quick", help="The registrar's quick profile (a smoke test).")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    from regbench.cli.console import err
    from regbench.cli.console import out as stdout
    from regbench.cli.progress import Progress
    from regbench.harness.api import TrainSpec, card_path, curve_path, train

    _check_options(
        out=out,
        train_pairs=train_pairs,
        val_pairs=val_pairs,
        epochs=epochs,
        batch_size=batch_size,
        lr=lr,
        weight_decay=weight_decay,
        max_minutes=max_minutes,
        threads=threads,
        seed=seed,
    )
    if threads is not None:
        import torch

        torch.set_num_threads(threads)
    options = _key_values(option, "--dataset-option")
    if dataset is not None:  # NAME:ROOT, as `regbench run --dataset` reads it
        dataset, _, root = dataset.partition(":")
        if root:
            options = {"root": root, **options}
    spec = TrainSpec(
        registrar=name,
        out=out,
        params=_key_values(param, "--param"),
        dataset=dataset or None,
        dataset_options=options,
        train_pairs=train_pairs,
        val_pairs=val_pairs,
        epochs=epochs,
        batch_size=batch_size,
        lr=lr,
        weight_decay=weight_decay,
        perturbation=perturb,
        val_perturbation=val_perturb,
        seed=seed,
        device=device,
        max_minutes=max_minutes,
        resume=resume,
        select=select,
        quick=quick,
        command=shlex.join(["regbench", *sys.argv[1:]]),
    )
    bar = Progress(quiet)
    state = {"stage": None}

    def on_progress(stage: str, done: int, total: int, loss: float) -> None:
        if quiet:
            return
        if stage != state["stage"]:
            state["stage"] = stage
            bar.begin(total, stage)
        if bar.bar is not None:
            text = stage if loss != loss else f"{stage} loss {loss:.4g}"  # NaN while loading
            bar.bar.update(bar.task, completed=done, description=text)

    try:  # Ctrl-C / SIGTERM: train() keeps the last finished epoch, raises RunInterrupted with --resume
        outcome = train(spec, on_progress)
    finally:
        bar.end()
    card = outcome.card
    pose = "val pose error (GT, monitoring only)" if "ground_truth" in card else "val pose error"
    new_splits = {int(x["epochs"][0]): x for x in card["sessions"] if x.get("new_validation_split")}
    for h in card["history"]:
        if h["epoch"] in new_splits:  # numbers above and below this line are not comparable
            change = new_splits[h["epoch"]]
            stdout.print(
                f"new validation split from epoch {h['epoch']}: resumed checkpoint "
                f"{change['resumed_checkpoint']['val_pose_error']:.5g}, untrained "
                f"{change['untrained']['val_pose_error']:.5g}",
                highlight=False,
            )
        extras = h.get("extras", {})
        spread = (
            f"  (median {extras['pose_error_median']:.3g}, converged {extras['converged']:.0%})"
            if "converged" in extras
            else ""
        )
        stdout.print(
            f"epoch {h['epoch']:>3}  train {h['train_loss']:.5g}  val {h['val_loss']:.5g}  "
            f"{pose} {h['val_pose_error']:.5g}{spread}",
            highlight=False,
        )
    best = card["best"]
    # An unsupervised training keeps the epoch of the lowest validation loss, and says that one.
    key, what = ("val_loss", "val loss") if "ground_truth" in card else ("val_pose_error", "val pose error")
    stdout.print(
        f"best epoch {best['epoch']}: {what} {best[key]:.5g} (untrained {card['untrained'][key]:.5g})",
        highlight=False,
    )
    if outcome.stopped_early:
        err.print(
            f"[yellow]stopped:[/yellow] {outcome.stopped_early}; continue with --resume", highlight=False
        )
    if not quiet:
        err.print(
            f"checkpoint {outcome.checkpoint} ({card['size_bytes'] / 1e6:.1f} MB, "
            f"sha256 {card['sha256'][:12]}), "
            f"card {card_path(outcome.checkpoint)}, curve {curve_path(outcome.checkpoint)}",
            highlight=False,
        )
